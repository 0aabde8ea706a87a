"""Shared fixtures: paths to the shared material, and a home of the session's own."""

from __future__ import annotations

import logging
import os
import shutil
from collections.abc import Iterator
from pathlib import Path

import pytest

from e2e_scale.stages import registry

#: every stage's primary config offered to Hydra (tests compose ``train``, ``validate``, ... directly)
registry.stages()

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    if not SHARED.is_dir():
        pytest.skip(f"../shared is absent ({SHARED}): these tests need the workplace's shared folder")
    return SHARED


@pytest.fixture(autouse=True)
def _no_log_file_outlives_its_test():
    """A stage run in-process leaves Hydra's job log (a FileHandler into the test's tmp_path) on the root
    logger; that folder is removed when the test passes, and a later test's log line would then fail to
    reopen it. Handlers a test added are closed and removed as it ends."""
    root = logging.getLogger()
    before = set(root.handlers)
    yield
    for handler in [h for h in root.handlers if h not in before and isinstance(h, logging.FileHandler)]:
        root.removeHandler(handler)
        handler.close()


@pytest.fixture(scope="session", autouse=True)
def temporary_home(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """``HOME`` and ``XDG_CACHE_HOME`` in a temporary folder for the whole session, subprocesses included:
    nothing the suite builds (the precision probe cache ``~/.cache/e2e-scale``, libraries' caches) reaches
    the user's home, where a later real run could read it. The user's probe cache is copied in (read, never
    written), so a machine probed once is not probed again by every session."""
    from e2e_scale.training.precision import machine_cache

    user_probes = machine_cache()
    home = tmp_path_factory.mktemp("home")
    saved = {k: os.environ.get(k) for k in ("HOME", "XDG_CACHE_HOME", "E2E_SCALE_PROBE_CACHE")}
    os.environ.pop("E2E_SCALE_PROBE_CACHE", None)  # a user's own probe cache stays untouched too
    os.environ["HOME"] = str(home)
    os.environ["XDG_CACHE_HOME"] = str(home / ".cache")
    probes = machine_cache()
    if user_probes is not None and probes is not None and user_probes.is_dir():
        shutil.copytree(user_probes, probes)
    yield home
    for key, value in saved.items():
        if value is None:
            os.environ.pop(key, None)
        else:
            os.environ[key] = value
