"""Splits that cannot be made are never published silently: a pool whose largest cluster holds more than
the train share, or whose splits miss their targets beyond ``split.share_tolerance``, stops split with one
line (the shares, the cluster, the options); ``split.allow_degenerate=true`` publishes it with a WARNING
and a line in its report."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from _import_helpers import artifact, manifest, run
from e2e_scale.geo.allocation import degenerate
from e2e_scale.geo.frames import EARTH_RADIUS_M

LAT0, LON0 = 48.137, 11.575


def test_degenerate_names_the_giant_cluster_and_the_short_splits() -> None:
    ratios = np.array([0.8, 0.1, 0.1])
    assert degenerate(np.array([8.0, 1.0, 1.0]), ratios, np.array([4.0, 4.0, 1.0, 1.0]), 0.5) == []
    giant = degenerate(np.array([10.0, 0.0, 0.0]), ratios, np.array([9.0, 1.0]), 0.5)
    assert len(giant) == 2 and "largest cluster (0) holds 90.00%" in giant[0] and "2 split(s)" in giant[1]
    short = degenerate(np.array([9.0, 0.4, 0.6]), ratios, np.ones(10), 0.5)
    assert short == ["1 split(s) short of their target by more than 50% of it"]  # val at 4 % of a 10 % target


def write_one_street(folder: Path, cabs: int = 3) -> Path:
    """Cabs driving the same street in turn: one geofence cluster holds every hour."""
    folder.mkdir(parents=True)
    t = np.arange(0.0, 600.0)
    for cab in range(cabs):
        east = LON0 + np.degrees(8.0 * t / (EARTH_RADIUS_M * np.cos(np.radians(LAT0))))
        pd.DataFrame({"time_s": 1_700_000_000.0 + 3600 * cab + t, "lat": LAT0, "lon": east}).to_csv(
            folder / f"cab{cab}.csv", index=False
        )
    return folder


def test_one_giant_cluster_stops_split_unless_allowed(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    source = write_one_street(tmp_path / "fleet")
    common = ["profile=test", "format=gnss", f"source={source}", f"paths.root={tmp_path / 'root'}"]
    for stage in ("import", "validate"):
        assert run(monkeypatch, stage, *common) == 0
    capsys.readouterr()
    assert run(monkeypatch, "split", *common) == 1
    stderr = capsys.readouterr().err
    errors = [line for line in stderr.splitlines() if "error:" in line]  # tqdm's bars aside
    assert len(errors) == 1 and "Traceback" not in stderr, stderr
    err = errors[0]
    assert "largest cluster (0) holds 100.00% of the hours, more than the train share of 80%" in err
    assert "train 100.00% (target 80%)" in err and "split.allow_degenerate=true" in err
    assert not (tmp_path / "root" / "split").exists() or not list(
        (tmp_path / "root" / "split").glob("*/COMPLETE")
    )

    assert run(monkeypatch, "split", *common, "split.allow_degenerate=true") == 0
    out = capsys.readouterr().out
    assert "WARNING" in out and "no leak-free split reaches the targets" in out
    folder = artifact(tmp_path / "root", "split")
    summary = manifest(folder)["summary"]
    assert "largest cluster (0)" in summary["degenerate"] and summary["audit"]["passed"]
    assert (
        "Degenerate split, published with split.allow_degenerate=true" in (folder / "report.md").read_text()
    )
    assert run(monkeypatch, "split", *common) == 1  # the published one is not taken without the setting
    assert "was published with it" in capsys.readouterr().err
