"""Dataclass fields: copying same-named fields from one object (a config section, a folder scan) into
another's constructor, and declaring a config setting with its unit and help (:func:`setting`)."""

from __future__ import annotations

import copy
from collections.abc import Callable, Mapping
from dataclasses import MISSING, field, is_dataclass
from typing import Any


def pick(source: object, *names: str) -> dict[str, Any]:
    """``{name: source.name}`` for each name: keyword arguments that carry fields over under the same name,
    each name written once instead of ``name=source.name`` per field."""
    return {name: getattr(source, name) for name in names}


def setting(
    default: Any = MISSING,
    unit: str = "",
    help: str = "",
    *,
    factory: Callable[[], Any] | None = None,
    keys: Mapping[str, str] | None = None,
    note: str = "",
) -> Any:
    """A dataclass field of a config section with its description: the default, its unit and its help,
    written once here; ``e2e_scale.configs_gen`` writes the commented section YAML from them.

    A mutable default (list, dict) is copied for each instance; a dataclass type is its default factory
    (a nested section). ``keys`` comments the entries of a mapping default, ``note`` is a longer text written
    below the key.
    """
    metadata = {"help": help, "unit": unit, "keys": dict(keys or {}), "note": note}
    if factory is not None:
        return field(default_factory=factory, metadata=metadata)
    if isinstance(default, type) and is_dataclass(default):
        return field(default_factory=default, metadata=metadata)
    if isinstance(default, list | dict | set):
        frozen = copy.deepcopy(default)
        return field(default_factory=lambda: copy.deepcopy(frozen), metadata=metadata)
    return field(default=default, metadata=metadata)
