# One camera: the front feature goes straight to the prediction module.
name: front             # camera set name, part of the run's artifact name
views: [front]          # cameras fed to the model, front first [names in cameras.parquet]
