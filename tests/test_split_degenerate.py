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


def _one_city(spokes: int = 24, per_spoke: int = 3) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A single city's fleet: every trip starts downtown (a few shared cells) and drives out along one of
    ``spokes`` radial streets, ``per_spoke`` trips a street: one geofence cluster. Fixes every 5 m at
    1 Hz; (session code, lat, lon, state index) per fix."""
    sess, lat, lon, idx = [], [], [], []
    r = np.arange(0.0, 1500.0, 5.0)  # metres out from the centre
    for k in range(spokes):
        a = 2 * np.pi * k / spokes
        for j in range(per_spoke):
            code = k * per_spoke + j
            north, east = r * np.sin(a) + j * 0.5, r * np.cos(a)
            lat.append(LAT0 + np.degrees(north / EARTH_RADIUS_M))
            lon.append(LON0 + np.degrees(east / (EARTH_RADIUS_M * np.cos(np.radians(LAT0)))))
            sess.append(np.full(len(r), code))
            idx.append(np.arange(len(r)))
    return (np.concatenate(sess), np.concatenate(lat), np.concatenate(lon), np.concatenate(idx))


def test_cut_giant_gives_a_single_city_a_leak_free_split_of_usable_shares() -> None:
    from e2e_scale.geo import allocation, audit, cells, clusters, cut, odd

    sess, lat, lon, idx = _one_city()
    n = int(sess.max()) + 1
    inc = cells.session_cells(sess, lat, lon, 11, 5.0, 1)
    code, uniques = clusters.relabel(inc.cell)
    hours = np.bincount(sess, minlength=n) / 3600.0  # a state a second
    label = clusters.session_clusters(inc.session, code, n, len(uniques))
    assert label.max() == 0  # one giant cluster
    ratios = np.array([0.8, 0.1, 0.1])

    found = cut.cut_giant(inc.session, code, hours, len(uniques), ratios[0])
    assert found.fits and found.rounds >= 1 and found.largest_share_before == pytest.approx(1.0)
    assert found.largest_share_after <= ratios[0] and 0 < found.estimated_lost_hours < 0.25 * hours.sum()
    dropped_ids = uniques[found.dropped]
    # the busiest cells go first: the downtown cells every trip visits
    visits = pd.Series(inc.cell).value_counts()
    assert visits[dropped_ids[0]] == n

    # the states inside them are lost (counted from the states), the rest keep their sessions
    ego = pd.DataFrame(
        {
            "session_id": [f"s{c}" for c in sess],
            "code": sess,
            "state_index": idx,
            "timestamp_s": idx.astype(float),
            "lat": lat,
            "lon": lon,
            "road_type": "urban",
            "speed_mps": 5.0,
        }
    )
    sessions = pd.DataFrame(
        {
            "session_id": [f"s{c}" for c in range(n)],
            "road_surface": "dry",
            "start_time_utc": pd.Timestamp("2024-06-01 12:00", tz="UTC"),
        }
    )
    loss = cut.Loss(np.zeros(n), np.zeros((n, len(odd.LAYOUT.columns))))
    loss.add_chunk(ego, sessions, n, dropped_ids, 11, 1)
    runs = np.concatenate(loss.runs)
    assert (runs[:, 1] == 0).all() and len(runs) == n  # each trip loses its downtown start, in one run
    assert np.isclose(loss.hours.sum(), (runs[:, 2] - runs[:, 1]).sum() / 3600.0, rtol=0.02)
    assert np.allclose(loss.odd[:, odd.LAYOUT.columns.index("road_type:urban")], loss.hours)

    keep = ~np.isin(inc.cell, dropped_ids)
    kcode, kuniq = clusters.relabel(inc.cell[keep])
    label = clusters.session_clusters(inc.session[keep], kcode, n, len(kuniq))
    kept_hours = hours - loss.hours
    cluster_hours = np.bincount(label, weights=kept_hours)
    assert cluster_hours.max() <= ratios[0] * kept_hours.sum()
    cluster_odd = np.zeros((len(cluster_hours), len(odd.LAYOUT.columns)))
    cluster_odd[:, 0] = cluster_hours
    target = np.zeros(len(odd.LAYOUT.columns))
    result = allocation.allocate(cluster_hours, cluster_odd, ratios, target, restarts=5, progress=False)
    split_hours = np.bincount(result.split, weights=cluster_hours, minlength=3)
    assert allocation.degenerate(split_hours, ratios, cluster_hours, 0.5) == []
    split_of_session = np.asarray(["train", "val", "test"], dtype=object)[result.split[label]]
    assert audit.audit_leakage(inc.cell[keep], split_of_session[inc.session[keep]]).passed
    # without the cut the same assignment would share the downtown cells
    assert not audit.audit_leakage(inc.cell, split_of_session[inc.session]).passed


def test_cut_giant_gives_up_where_sessions_themselves_join_the_city() -> None:
    from e2e_scale.geo import cells, clusters, cut

    t = np.arange(0.0, 300.0)
    east = np.degrees(8.0 * t / (EARTH_RADIUS_M * np.cos(np.radians(LAT0))))
    sess = np.repeat(np.arange(3), len(t))  # three cabs on the same street: every cell joins all three
    inc = cells.session_cells(sess, np.full(len(sess), LAT0), LON0 + np.tile(east, 3), 11, 5.0, 1)
    code, uniques = clusters.relabel(inc.cell)
    found = cut.cut_giant(inc.session, code, np.ones(3), len(uniques), 0.8, max_loss=0.25)
    assert not found.fits and found.estimated_lost_hours <= 0.25 * 3
    assert found.trail[-1]["largest_share"] == pytest.approx(1.0)


def test_cut_giant_off_leaves_the_split_key_as_it_was() -> None:
    from omegaconf import OmegaConf

    from e2e_scale.config import SplitConfig
    from e2e_scale.stages.split import STAGE

    cfg = OmegaConf.create({"run_name": "demo", "split": OmegaConf.structured(SplitConfig)})
    off = STAGE.identity(cfg)[1]
    assert "cut_giant" not in off and "cut_max_loss" not in off and "resolution" in off
    cfg.split.cut_giant = True
    on = STAGE.identity(cfg)[1]
    assert on["cut_giant"] is True and on["cut_max_loss"] == 0.25


@pytest.mark.slow
def test_cut_giant_publishes_a_single_city_split_with_its_hours_lost(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    sess, lat, lon, idx = _one_city(spokes=16, per_spoke=2)
    fleet = tmp_path / "fleet"
    fleet.mkdir()
    for code in np.unique(sess):
        m = sess == code
        pd.DataFrame({"time_s": 1_700_000_000.0 + 4000 * code + idx[m], "lat": lat[m], "lon": lon[m]}).to_csv(
            fleet / f"trip{code:03d}.csv", index=False
        )
    common = ["profile=test", "format=gnss", f"source={fleet}", f"paths.root={tmp_path / 'root'}"]
    for stage in ("import", "validate"):
        assert run(monkeypatch, stage, *common) == 0
    assert run(monkeypatch, "split", *common) == 1  # one giant cluster: stops
    assert run(monkeypatch, "split", *common, "split.cut_giant=true") == 0
    folder = artifact(tmp_path / "root", "split")
    summary = manifest(folder)["summary"]
    cut = summary["cut_giant"]
    assert cut["fits"] and cut["cells_dropped"] > 0 and 0 < cut["share_lost"] < 0.25
    assert summary["audit"]["passed"] and "degenerate" not in summary
    for name, v in summary["splits"].items():
        assert v["share"] >= 0.5 * v["target_share"], name
    assert "hours_lost" in cut and f"**{cut['hours_lost']} h lost**" in (folder / "report.md").read_text()
    dropped = pd.read_parquet(folder / "dropped_states.parquet")
    assert len(dropped) and (dropped["end"] > dropped["start"]).all()
