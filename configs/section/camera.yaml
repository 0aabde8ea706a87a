# @package _global_
# The camera rig of the synthetic world (written to cameras.parquet for every log).
# Generated from the schema's field metadata by `python -m e2e_scale.configs_gen`: edit the fields, not this.
camera:
  names: [front, left, right]  # cameras rendered, in this order
  width: 128                   # image width; the paper used 734 [px]
  height: 48                   # image height; the paper used 270 [px]
  hfov_deg: 100.0              # horizontal field of view of each (wide-angle) camera [deg]
  side_yaw_deg: 70.0           # yaw of the left/right cameras from straight ahead [deg]
  mount_height_m: 1.5          # camera height above the road [m]
  mount_forward_m: 1.0         # camera position ahead of the ego reference point [m]
  stride: 50                   # keep every n-th 10 Hz ego state as a camera frame [states]
  jpeg_quality: 90             # JPEG quality of written frames [0-100]
