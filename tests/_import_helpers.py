"""Shared by the importer tests: running the CLI, finding artifacts, checking tables against the contract,
and the end-to-end chain import -> validate -> split -> label that depends on issue #14.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from e2e_scale import cli
from e2e_scale.logs import schema

#: validate, split and label of pose-only, map-less logs (issue #14): no longer skipped; kept as a marker of
#: the tests that run the chain import -> validate -> split -> label.
NEEDS_ISSUE14 = pytest.mark.import_chain


def run(monkeypatch: pytest.MonkeyPatch, *args: str) -> int:
    """``e2e-scale <args>`` in this process; the exit status."""
    monkeypatch.setattr(sys, "argv", list(sys.argv))
    try:
        return cli.main(list(args))
    except SystemExit as exc:  # one-line user errors exit 1
        return int(exc.code or 0)


def artifact(root: Path, stage: str) -> Path:
    """The one finished artifact of ``stage`` under ``root``."""
    found = [p for p in (root / stage).iterdir() if not p.name.startswith(".") and (p / "COMPLETE").exists()]
    assert len(found) == 1, f"expected one {stage} artifact under {root}, found {found}"
    return found[0]


def manifest(folder: Path) -> dict:
    return json.loads((folder / "manifest.json").read_text())


def assert_contract_schema(log_dir: Path) -> None:
    """Every table present has the contract's columns with the contract's types; cameras all-or-none."""
    for name, table in schema.TABLES.items():
        path = log_dir / name
        if not path.exists():
            continue
        got = pq.read_schema(path)
        for f in table:
            assert f.name in got.names, f"{name}: column {f.name} missing"
            assert got.field(f.name).type == f.type, f"{name}.{f.name}: {got.field(f.name).type} != {f.type}"
    camera_parts = [(log_dir / p).exists() for p in (schema.FRAMES_FILE, "frames", schema.CAMERAS_FILE)]
    assert all(camera_parts) or not any(camera_parts), f"cameras partly present: {camera_parts}"
    map_parts = [(log_dir / p).exists() for p in (schema.MAPS_FILE, "maps")]
    assert all(map_parts) or not any(map_parts), f"maps partly present: {map_parts}"


def downstream(monkeypatch: pytest.MonkeyPatch, root: Path, fmt_args: list[str]) -> dict[str, Path]:
    """validate -> split -> label on the import of ``fmt_args`` (the #14 part of the chain)."""
    common = [f"paths.root={root}", "profile=test", *fmt_args]
    out = {}
    for stage in ("validate", "split", "label"):
        if stage == "split":  # a fixture is a place or two: one cluster holds most hours, published to go on
            common.append("split.allow_degenerate=true")
        assert run(monkeypatch, stage, *common) == 0, f"e2e-scale {stage} {' '.join(common)} failed"
        out[stage] = artifact(root, stage)
    return out
