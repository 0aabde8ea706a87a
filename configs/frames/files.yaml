# One JPEG file per frame: frames/<session>/<camera>/<state:06d>.jpg (the default; fine for small logs).
layout: files           # how generate, import and convert-frames write camera frames (files | shards)
shard_mb: 1024          # target size of one tar shard, used by layout=shards only [MB]
