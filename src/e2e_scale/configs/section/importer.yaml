# @package _global_
# `e2e-scale import`: the format's own settings are under format.* (format=<name>, src/e2e_scale/importers/).
importer:
  workers: 2                   # processes converting units (files, scenarios, logs); does not change the output [processes]
  link_frames: true            # hard-link source JPEGs into frames/ where the file system allows (false: copy) [-]
