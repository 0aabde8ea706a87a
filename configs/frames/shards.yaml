# Tar shards of about shard_mb each, indexed by frames.parquet (shard, offset, size): the layout
# WebDataset-style loaders read (docs/data-format.md). For logs of hundreds of hours and more.
layout: shards          # how generate, import and convert-frames write camera frames (files | shards)
shard_mb: 1024          # target size of one tar shard; a shard closes at the first sample past it [MB]
