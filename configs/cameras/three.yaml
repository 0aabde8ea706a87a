# Three cameras: F_img = F_f + CrossAttn_l(F_f, F_l) + CrossAttn_r(F_f, F_r) (paper appendix).
name: three                     # camera set name, part of the run's artifact name
views: [front, left, right]     # cameras fed to the model, front first [names in cameras.parquet]
