"""``format=native`` (the default): ``source=`` is a folder already in the log format; nothing is imported.

validate checks that folder directly (keyed by its file listing), as before importers existed.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class NativeFormat:
    """A log folder in the project's own format (docs/data-format.md)."""

    _target_: str = "e2e_scale.importers.native.NativeFormat"
    name: str = "native"


FORMAT = NativeFormat  # offered as format=native (importers.FORMATS)
