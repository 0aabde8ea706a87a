"""Shared fixtures: paths to the shared material and a small generated world."""

from __future__ import annotations

import logging
from pathlib import Path

import pytest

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
