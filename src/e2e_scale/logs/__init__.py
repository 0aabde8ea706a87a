"""The on-disk log format (docs/data-format.md): table schemas, paths, readers and writers."""
