# @package _global_
# `e2e-scale import`: the format's own settings are under format.* (format=<name>, src/e2e_scale/importers/).
# Generated from the schema's field metadata by `python -m e2e_scale.configs_gen`: edit the fields, not this.
importer:
  workers: 2                   # processes converting units (files, scenarios, logs); does not change the output [processes]
  link_frames: true            # hard-link source JPEGs into frames/ where the file system allows (false: copy) [-]
  on_error: fail               # fail | skip: a corrupt, truncated or unreadable unit stops the import, or is quarantined (counted by reason in the manifest, listed in quarantined.json) and the rest imported [-]
