"""Copying same-named fields from one object (a config section, a folder scan) into another's constructor."""

from __future__ import annotations

from typing import Any


def pick(source: object, *names: str) -> dict[str, Any]:
    """``{name: source.name}`` for each name: keyword arguments that carry fields over under the same name,
    each name written once instead of ``name=source.name`` per field."""
    return {name: getattr(source, name) for name in names}
