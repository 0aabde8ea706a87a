"""Low-rate and gappy GNSS traces: each trace's fix interval measured, one WARNING naming the setting when
the traces are sparser than ``format.max_gap_s`` keeps, chords (not curves) between far fixes, and hours
that count driving apart from standing (docs/data-format.md, "Low-rate pose-only sessions")."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from _import_helpers import artifact, manifest, run
from e2e_scale.geo.frames import EARTH_RADIUS_M
from e2e_scale.importers.tracks import on_chords, resample_track

LAT0, LON0 = 40.75, -73.98


def write_taxi(folder: Path, cabs: int = 2, hours: float = 2.0, every_s: float = 60.0) -> Path:
    """Cabs reporting a fix every ``every_s``: 10 min driving east at 5 m/s, then 10 min standing, in turn."""
    folder.mkdir(parents=True)
    t = np.arange(0.0, hours * 3600, every_s)
    driving = (t // 600) % 2 == 0
    step = np.where(driving, 5.0 * every_s, 0.0)
    east_m = np.concatenate([[0.0], np.cumsum(step[:-1])])
    for cab in range(cabs):
        lon = LON0 + np.degrees(east_m / (EARTH_RADIUS_M * np.cos(np.radians(LAT0))))
        pd.DataFrame({"time_s": 1_700_000_000.0 + t, "lat": LAT0 + 0.01 * cab, "lon": lon}).to_csv(
            folder / f"cab{cab}.csv", index=False
        )
    return folder


def test_chords_between_far_fixes_are_straight_and_counted() -> None:
    t = np.array([0.0, 60.0, 120.0, 121.0, 122.0])
    x = np.array([0.0, 300.0, 300.0, 310.0, 320.0])  # a 300 m step, a stand, two 10 m steps
    y = np.array([0.0, 0.0, 300.0, 300.0, 300.0])
    curved = resample_track(t, x, y)
    straight = resample_track(t, x, y, chord_beyond_m=50.0)
    first = straight.timestamp_s < 60.0
    on_line = 5.0 * straight.timestamp_s[first]
    assert np.allclose(straight.x[first], on_line)  # constant speed on the chord
    assert not np.allclose(curved.x[first], on_line, atol=1.0)  # the cubic eases into the stand
    chords = on_chords(t, x, y, straight.timestamp_s, 50.0)
    assert chords.sum() == 1200 and not chords[straight.timestamp_s >= 120.0].any()
    near = straight.timestamp_s > 120.0
    assert np.allclose(straight.x[near], curved.x[near])  # fixes close together: the curve as before


def test_low_rate_traces_warn_once_and_the_manifest_records_them(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    source = write_taxi(tmp_path / "taxi")
    root = tmp_path / "root"
    args = ["import", "format=gnss", f"source={source}", f"paths.root={root}", "importer.workers=1"]
    assert run(monkeypatch, *args) == 1  # every fix isolated by the 5 s default: no session at all
    out = capsys.readouterr()
    assert "no session" in out.err
    assert run(monkeypatch, *args, "format.max_gap_s=30") == 1
    capsys.readouterr()

    assert run(monkeypatch, *args, "format.max_gap_s=180") == 0
    out = capsys.readouterr().out
    assert "WARNING" not in out  # 60 s fixes kept by a 180 s gap rule: nothing to warn about
    summary = manifest(artifact(root, "import"))["summary"]
    sampling = summary["sampling"]
    assert sampling["traces"] == 2 and sampling["median_fix_interval_s"] == pytest.approx(60.0)
    assert sampling["traces_sparse_for_max_gap_s"] == 0 and sampling["fixes_dropped"] == 0
    assert summary["dropped_or_repaired"]["states_on_chords_between_far_fixes"] > 0
    # half the time driving, half standing: hours_moving about half of hours
    assert summary["hours"] == pytest.approx(2 * (2.0 - 60 / 3600), rel=1e-3)
    assert summary["hours_moving"] == pytest.approx(summary["hours"] / 2, rel=0.05)


def test_gappy_traces_warn_with_the_setting_to_change(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """A 1 Hz trace with a fix every 10 s over its second half: a third of its fixes isolated."""
    source = tmp_path / "gappy"
    source.mkdir()
    t = np.concatenate([np.arange(0.0, 100.0), np.arange(100.0, 1100.0, 10.0)])
    lat = LAT0 + np.degrees(3.0 * t / EARTH_RADIUS_M)
    pd.DataFrame({"time_s": t, "lat": lat, "lon": LON0}).to_csv(source / "gappy.csv", index=False)
    root = tmp_path / "root"
    assert run(monkeypatch, "import", "format=gnss", f"source={source}", f"paths.root={root}") == 0
    warnings = [line for line in capsys.readouterr().out.splitlines() if "WARNING" in line]
    assert len(warnings) == 1, warnings
    assert "1 of 1 trace(s)" in warnings[0] and "format.max_gap_s=" in warnings[0]
    assert "99 of 200 fixes dropped" in warnings[0]
    summary = manifest(artifact(root, "import"))["summary"]
    assert summary["warnings"] == [warnings[0].split("WARNING e2e_scale.stages.importer: ")[1]]
    assert summary["sampling"]["traces_sparse_for_max_gap_s"] == 1
