# @package _global_
# `e2e-scale convert-frames`: the log folder with its frames in another layout (frames.shard_mb sizes shards).
# Generated from the schema's field metadata by `python -m e2e_scale.configs_gen`: edit the fields, not this.
convert_frames:
  to: null                     # files | shards: the study reads the log folder converted to this layout; null: as written [-]
  workers: 2                   # processes converting sessions, each writing its own shards; does not change the frames [processes]
