"""What trajdata 1.4.0 needs around it to build its cache here: numpy 2's names, and a faster pickler.

trajdata writes one ``scene_metadata_dt*.dill`` per scene with ``dill.dump``. dill's pickler is the pure-
Python ``pickle._Pickler``; for a trajdata ``Scene`` (plain classes, lists, enums, all importable) the
standard C pickler writes the same bytes many times faster, and that dump is a large part of a first read
(docs/benchmarks.md, ``benchmarks/import.py``). :func:`fast_scene_pickles` swaps it in while the cache is
built: ``dill.load`` reads what ``pickle`` wrote, and anything the C pickler cannot take falls back to dill
itself.
"""

from __future__ import annotations

import contextlib
import pickle
from collections.abc import Iterator
from typing import IO, Any

import numpy as np

#: trajdata's modules whose ``dill.dump`` writes per-scene (env_cache) and per-map (df_cache) pickles
PATCHED_MODULES = ("trajdata.caching.env_cache", "trajdata.caching.df_cache")


def numpy2_compat() -> None:
    """trajdata 1.4.0 still spells ``np.string_`` (numpy 2 removed the alias; ``np.bytes_`` is the type)."""
    if "string_" not in np.__dict__:
        np.string_ = np.bytes_  # type: ignore[attr-defined]


class _CPickledDill:
    """``dill`` as trajdata's cache modules call it, with ``dump`` done by the C pickler where it can."""

    def __init__(self, dill: Any) -> None:
        self._dill = dill

    def __getattr__(self, name: str) -> Any:
        return getattr(self._dill, name)  # load, loads, settings, ...: dill's own

    def dumps(self, obj: Any, protocol: int | None = None, *args: Any, **kwargs: Any) -> bytes:
        proto = self._dill.settings["protocol"] if protocol is None else protocol
        if not args and not kwargs:
            try:
                return pickle.dumps(obj, protocol=proto)
            except (pickle.PicklingError, TypeError, AttributeError):
                pass  # a lambda, a local class, ...: what dill exists for
        return self._dill.dumps(obj, protocol, *args, **kwargs)

    def dump(self, obj: Any, file: IO[bytes], protocol: int | None = None, *args: Any, **kwargs: Any) -> None:
        file.write(self.dumps(obj, protocol, *args, **kwargs))  # whole or not at all, never half a pickle


@contextlib.contextmanager
def fast_scene_pickles() -> Iterator[None]:
    """While trajdata builds its cache, its ``dill.dump`` calls go through :class:`_CPickledDill`."""
    import importlib

    modules = [importlib.import_module(name) for name in PATCHED_MODULES]
    saved = [m.dill for m in modules]
    try:
        for m, dill in zip(modules, saved, strict=True):
            m.dill = _CPickledDill(dill)
        yield
    finally:
        for m, dill in zip(modules, saved, strict=True):
            m.dill = dill
