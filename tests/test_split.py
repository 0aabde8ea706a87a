"""Issue #3: geofenced split and the cumulative ladder, from pure functions up to the two stages."""

from __future__ import annotations

import json
from pathlib import Path

import h3
import networkx as nx
import numpy as np
import pandas as pd
import pytest

from e2e_scale.cli import main
from e2e_scale.geo import allocation, audit, cells, clusters, ladder, odd

MUNICH = (48.137, 11.575)
PAPER_TARGETS = {  # §3.2; speed has no printed target: the pool's own mix
    "road_type": {"motorway": 0.36, "urban": 0.52, "residential": 0.08, "rural": 0.04},
    "daylight": {"day": 0.84, "night": 0.09, "twilight": 0.07},
    "surface": {"dry": 0.7, "wet": 0.25, "snow": 0.05},
}


def _offset(lat: float, lon: float, east_m: float, north_m: float) -> tuple[float, float]:
    dlat = np.degrees(north_m / cells.R_EARTH_M)
    dlon = np.degrees(east_m / (cells.R_EARTH_M * np.cos(np.radians(lat))))
    return lat + dlat, lon + dlon


def _clusters_of(tracks: list[list[tuple[float, float]]], rings: int = 0) -> np.ndarray:
    session = np.concatenate([[i] * len(t) for i, t in enumerate(tracks)])
    pts = np.array([p for t in tracks for p in t])
    inc = cells.session_cells(session, pts[:, 0], pts[:, 1], res=11, max_gap_m=5.0, workers=1)
    code, uniques = clusters.relabel(inc.cell)
    links = clusters.ring_links(uniques, rings)
    return clusters.session_clusters(inc.session, code, len(tracks), len(uniques), links)


# ----------------------------------------------------------------------------------------- cells, clusters


def test_conversion_matches_h3_public_api():
    rng = np.random.default_rng(0)
    lat, lon = rng.uniform(-80, 80, 5000), rng.uniform(-179, 179, 5000)
    ours = cells.latlng_to_cells(lat, lon, 11)
    ref = [h3.api.basic_int.latlng_to_cell(a, b, 11) for a, b in zip(lat, lon, strict=True)]
    assert ours.tolist() == ref
    assert cells.latlng_to_cells_parallel(lat, lon, 11, workers=2).tolist() == ref


@pytest.mark.parametrize("seed", range(6))
def test_clusters_equal_networkx_on_random_graphs(seed):
    rng = np.random.default_rng(seed)
    n_sessions, n_cells = int(rng.integers(5, 200)), int(rng.integers(5, 400))
    m = int(rng.integers(1, 3 * n_sessions))
    session, cell = rng.integers(0, n_sessions, m), rng.integers(0, n_cells, m)
    ours = clusters.session_clusters(session, cell, n_sessions, n_cells)
    ref = clusters.session_clusters_networkx(session, cell, n_sessions)
    assert np.array_equal(ours, ref)
    graph = nx.Graph([(int(s), n_sessions + int(c)) for s, c in zip(session, cell, strict=True)])
    graph.add_nodes_from(range(n_sessions))
    assert ours.max() + 1 == sum(1 for comp in nx.connected_components(graph) if min(comp) < n_sessions)


def test_sessions_sharing_one_cell_form_one_cluster_and_near_misses_do_not():
    a = [_offset(*MUNICH, x, 0.0) for x in np.arange(0.0, 300.0, 1.5)]  # eastwards
    shared = h3.api.basic_int.latlng_to_cell(*a[-1], 11)
    b = [a[-1], *[_offset(*a[-1], 0.0, y) for y in np.arange(1.5, 300.0, 1.5)]]  # starts where a ends
    assert _clusters_of([a, b]).tolist() == [0, 0]
    assert h3.api.basic_int.latlng_to_cell(*b[0], 11) == shared
    # c runs parallel to a, one cell row further north: a few metres from a's cells, never in them
    a_cells = set(cells.latlng_to_cells(np.array(a)[:, 0], np.array(a)[:, 1], 11).tolist())
    c = None
    for north in np.arange(20.0, 80.0, 1.0):
        cand = [_offset(*p, 0.0, north) for p in a]
        cc = set(cells.latlng_to_cells(np.array(cand)[:, 0], np.array(cand)[:, 1], 11).tolist())
        if not cc & a_cells:
            c = cand
            break
    assert c is not None and north < 60.0  # within a few metres of a's cells
    assert _clusters_of([a, c]).tolist() == [0, 1]
    assert _clusters_of([a, c], rings=1).tolist() == [0, 0]


def test_fixes_200m_apart_mark_every_cell_between():
    start = _offset(*MUNICH, 3.0, 7.0)
    end = _offset(*start, 160.0, 120.0)  # 200 m away
    t = np.linspace(0, 1, 801)  # 0.25 m steps: the reference path
    dense_lat = start[0] + t * (end[0] - start[0])
    dense_lon = start[1] + t * (end[1] - start[1])
    dense = cells.latlng_to_cells(dense_lat, dense_lon, 11)
    chord = pd.Series(0.25, index=dense).groupby(level=0).sum()
    must = set(chord[chord >= 5.0].index)  # every cell the segment crosses over >= max_gap_m
    inc = cells.session_cells(
        np.array([0, 0]),
        np.array([start[0], end[0]]),
        np.array([start[1], end[1]]),
        res=11,
        max_gap_m=5.0,
        workers=1,
    )
    marked = set(inc.cell.tolist())
    assert len(must) >= 4  # the segment crosses several cells (43 m across at resolution 11)
    assert must <= marked
    assert marked <= set(dense.tolist()) | set().union(*[set(h3.api.basic_int.grid_disk(c, 1)) for c in must])


# ------------------------------------------------------------------------------------------------- audit


def test_audit_rejects_a_leaking_assignment_and_passes_a_clean_one():
    session = np.array([0, 0, 1, 1, 2])
    cell = np.array([10, 11, 11, 12, 99], dtype=np.uint64) + np.uint64(0x08B1FB46622D8000)
    leaking = audit.audit_leakage(cell, np.array(["train", "test", "val"])[session])
    assert not leaking.passed and leaking.shared_cells == 1
    clean = audit.audit_leakage(cell, np.array(["train", "train", "val"])[session])
    assert clean.passed and clean.shared_cells == 0 and clean.cells_checked == 4


def test_audit_with_buffer_rejects_neighbouring_cells_of_two_splits():
    c = h3.api.basic_int.latlng_to_cell(*MUNICH, 11)
    nbr = next(x for x in h3.api.basic_int.grid_disk(c, 1) if x != c)
    far = h3.api.basic_int.latlng_to_cell(*_offset(*MUNICH, 500.0, 0.0), 11)
    cell = np.array([c, nbr, far], dtype=np.uint64)
    split = np.array(["train", "test", "val"])
    assert audit.audit_leakage(cell, split, buffer_rings=0).passed
    buffered = audit.audit_leakage(cell, split, buffer_rings=1)
    assert not buffered.passed and buffered.adjacent_pairs == 1


# -------------------------------------------------------------------------------------------- allocation


def _random_clusters(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    hours = rng.pareto(1.5, n) + 0.1
    parts = [rng.dirichlet(np.ones(len(c)) * 5, n) * hours[:, None] for c in odd.LAYOUT.categories]
    return hours, np.concatenate(parts, axis=1)


def test_allocation_hits_hour_shares_and_sends_giant_clusters_to_train():
    hours, mix = _random_clusters(2000, 1)
    hours[0] = hours.sum()  # one cluster holds half of all hours: more than any val/test target
    mix[0] = hours[0] * odd.LAYOUT.target_vector(
        {d: dict(zip(c, [1.0] * len(c), strict=True)) for d, c in odd.DIMENSIONS.items()}
    )
    ratios = np.array([0.96, 0.02, 0.02])
    target = odd.LAYOUT.target_vector(odd.resolve_targets(PAPER_TARGETS, mix.sum(axis=0)))
    res = allocation.allocate(hours, mix, ratios, target, seed=0, restarts=3, progress=False)
    assert res.split[0] == 0
    share = np.bincount(res.split, weights=hours, minlength=3) / hours.sum()
    assert np.allclose(share, ratios, atol=0.005)
    again = allocation.allocate(hours, mix, ratios, target, seed=0, restarts=3, progress=False)
    assert np.array_equal(res.split, again.split) and res.objective == min(res.objectives)
    # a cluster bigger than the whole train share: reported by the stage, never a crash here
    giant = hours.copy()
    giant[0] = 100 * hours.sum()
    assert allocation.allocate(giant, mix, ratios, target, restarts=1, progress=False).split[0] == 0


def test_speed_bins_are_the_appendix_10_kmh_bins_and_default_to_the_pool_mix():
    assert odd.DIMENSIONS["speed"][:2] == ("0-10", "10-20") and odd.DIMENSIONS["speed"][-1] == "130+"
    kmh = np.array([0.0, 9.99, 10.0, 55.0, 129.9, 130.0, 250.0, -1.0, np.nan])
    codes = odd.speed_bin_codes(kmh / 3.6)
    assert codes.tolist() == [0, 0, 1, 5, 12, 13, 13, 0, -1]
    pool = np.zeros(len(odd.LAYOUT.columns))
    col = {c: i for i, c in enumerate(odd.LAYOUT.columns)}
    pool[col["speed:30-40"]], pool[col["speed:90-100"]] = 3.0, 1.0
    resolved = odd.resolve_targets(PAPER_TARGETS, pool)
    assert resolved["speed"]["30-40"] == 0.75 and resolved["speed"]["90-100"] == 0.25
    assert resolved["road_type"]["urban"] == 0.52  # given targets are kept
    odd.check_targets(PAPER_TARGETS, "split.odd_targets")  # speed may be left out
    with pytest.raises(Exception, match="speed"):
        odd.check_targets({**PAPER_TARGETS, "speed": {"0-10": 0.5}}, "split.odd_targets")


def test_allocation_balances_speed_too():
    # clusters alike in every dimension but speed: half all slow (20-30 km/h), half all fast (110-120 km/h).
    # Without the speed dimension a 2 % split can end up all slow or all fast (TV up to 1).
    rng = np.random.default_rng(3)
    n = 400
    hours = rng.uniform(0.5, 1.5, n)
    base = odd.LAYOUT.target_vector(odd.resolve_targets(PAPER_TARGETS, np.ones(len(odd.LAYOUT.columns))))
    mix = hours[:, None] * base[None, :]
    speed = [c.startswith("speed:") for c in odd.LAYOUT.columns]
    mix[:, speed] = 0.0
    slow, fast = odd.LAYOUT.columns.index("speed:20-30"), odd.LAYOUT.columns.index("speed:110-120")
    mix[: n // 2, slow], mix[n // 2 :, fast] = hours[: n // 2], hours[n // 2 :]
    target = odd.LAYOUT.target_vector(odd.resolve_targets(PAPER_TARGETS, mix.sum(axis=0)))
    res = allocation.allocate(hours, mix, np.array([0.8, 0.1, 0.1]), target, restarts=3, progress=False)
    split_odd = np.stack([mix[res.split == k].sum(axis=0) for k in range(3)])
    tv_speed = odd.tv_distance(split_odd, target)[:, odd.LAYOUT.dims.index("speed")]
    assert tv_speed.max() < 0.05, tv_speed


# ------------------------------------------------------------------------------------------------ ladder


def _cluster_table(hours: np.ndarray, mix: np.ndarray) -> pd.DataFrame:
    return pd.concat([pd.DataFrame({"hours": hours}), pd.DataFrame(mix, columns=odd.LAYOUT.columns)], axis=1)


def test_cluster_ladder_nests_whole_clusters_within_one_percent_and_balanced():
    hours, mix = _random_clusters(3000, 4)
    hours = hours / 20  # many clusters far smaller than the smallest rung: every size reachable
    mix = mix / 20
    target = odd.LAYOUT.target_vector(odd.resolve_targets({}, mix.sum(axis=0)))  # the pool's mix: reachable
    sizes = ladder.ladder_sizes(2.0, 64.0)
    grown = ladder.cluster_ladder(_cluster_table(hours, mix), sizes, target, restarts=3)
    member = grown.first_rung[None, :] <= np.arange(len(sizes))[:, None]
    assert (member[:-1] <= member[1:]).all()  # nested: a cluster in rung k is in every larger rung
    assert np.allclose(member @ hours, grown.hours)
    assert np.all(np.abs(grown.hours / np.asarray(sizes) - 1) <= 0.01), grown.hours
    tv = odd.tv_distance(grown.odd, target)
    assert tv[1:].max() < 0.1, tv  # from 4 h on, every dimension within 0.1 of the target
    again = ladder.cluster_ladder(_cluster_table(hours, mix), sizes, target, restarts=3)
    assert np.array_equal(grown.first_rung, again.first_rung)


def test_cluster_ladder_states_what_large_clusters_allow():
    # the smallest cluster is bigger than the first rung: that rung cannot be held, and says so
    hours = np.array([0.3, 0.35, 0.4, 0.5, 0.6, 0.8, 1.0, 1.2, 2.5, 3.0])
    share = odd.LAYOUT.target_vector(odd.resolve_targets({}, np.ones(len(odd.LAYOUT.columns))))
    mix = hours[:, None] * share[None, :]
    target = share
    sizes = ladder.ladder_sizes(0.25, 4.0)
    grown = ladder.cluster_ladder(_cluster_table(hours, mix), sizes, target, restarts=5)
    assert np.isclose(grown.hours[0], 0.3)  # the best it can do: the smallest cluster alone, +20 %
    assert np.all(np.diff(grown.hours) >= 0)
    # 0.5 h: 0.3 + 0.35 (+30 %, nothing of 0.2 h is left); 1, 2, 4 h within 5, 5, 1.25 % (by hand)
    err = np.abs(grown.hours / np.asarray(sizes) - 1)
    assert np.all(err <= np.array([0.2, 0.3, 0.05, 0.05, 0.0125]) + 1e-9), grown.hours


def test_ladder_sizes_and_dataset_names():
    names = [ladder.rung_name(s) for s in ladder.ladder_sizes(16, 8192)]
    assert names[::3] == ["16h", "128h", "1024h", "8192h"] and len(names) == 10
    assert ladder.rung_name(0.125) == "0.125h"
    with pytest.raises(Exception, match=r"sizes: 0\.125h, 0\.25h"):
        ladder.check_dataset("3h", ladder.ladder_sizes(0.125, 0.25))
    with pytest.raises(Exception, match="power of two"):
        ladder.ladder_sizes(1, 3)


# ------------------------------------------------------------------------------------------- bad input


def test_bad_sessions_are_listed_with_their_reason():
    from e2e_scale.geo.sessions import screen_sessions

    sessions = pd.DataFrame({"session_id": ["ok", "nan", "out", "empty", "quar"]})
    ego = pd.DataFrame(
        {
            "session_id": ["ok", "ok", "nan", "nan", "out", "out", "quar", "ghost"],
            "lat": [48.0, np.nan, np.nan, np.nan, 48.0, 95.0, 48.0, 48.0],
            "lon": [11.0, 11.0, np.nan, 11.0, 11.0, 11.0, 11.0, 11.0],
        }
    )
    verdicts = pd.DataFrame({"session_id": ["quar"], "status": ["quarantined"], "reason": ["speed jump"]})
    reason = screen_sessions(sessions, ego, verdicts).set_index("session_id")["reason"]
    assert reason["ok"] == ""
    assert "all coordinates NaN" in reason["nan"]
    assert "outside WGS84" in reason["out"]
    assert "no fix" in reason["empty"]
    assert "quarantined by validate: speed jump" in reason["quar"]
    assert "missing from sessions.parquet" in reason["ghost"]


# -------------------------------------------------------------------------------- stages on the test world


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("split")
    args = ["profile=test", f"paths.root={root}"]
    for stage in ("generate", "validate", "split", "make-splits"):
        assert main([stage, *args]) == 0, stage
    (split_dir,) = (root / "split").glob("test-*")
    (ladder_dir,) = (root / "make-splits").glob("test-*")
    return {"root": root, "split": split_dir, "ladder": ladder_dir, "args": args}


def test_split_tables_audit_and_odd_bound(built):
    out = built["split"]
    summary = json.loads((out / "manifest.json").read_text())["summary"]
    assert summary["audit"]["passed"] and summary["audit"]["shared_cells"] == 0
    s = pd.read_parquet(out / "sessions.parquet")
    inc = pd.read_parquet(out / "cells.parquet")
    split_of = s.set_index("session_id")["split"]
    assert (
        inc.assign(split=inc["session_id"].astype(str).map(split_of)).groupby("cell")["split"].nunique() == 1
    ).all()
    assert set(s["split"]) == {"train", "val", "test"}
    assert (s.groupby("cluster")["split"].nunique() == 1).all()
    for f in (
        "clusters.parquet",
        "odd_report.parquet",
        "excluded.parquet",
        "odd_report.png",
        "map.png",
        "cluster_sizes.png",
        "report.md",
    ):
        assert (out / f).is_file(), f
    # stated bound: the train split's ODD mix within TV 0.25 of the target in every dimension (16 sessions;
    # the test world's own surface mix is already 0.09 from the paper's target)
    assert max(summary["splits"]["train"]["tv"].values()) < 0.25
    assert abs(summary["splits"]["train"]["share"] - 0.8) < 0.1  # the test profile's ratios: 0.8/0.1/0.1
    assert summary["splits"]["val"]["hours"] > 0 and summary["splits"]["test"]["hours"] > 0


def test_same_seed_same_split_bit_identical(built):
    before = {f: pd.read_parquet(built["split"] / f) for f in ("sessions.parquet", "clusters.parquet")}
    assert main(["split", *built["args"], "force=true"]) == 0
    for f, df in before.items():
        pd.testing.assert_frame_equal(df, pd.read_parquet(built["split"] / f), check_exact=True)


def _rung_states(seg: pd.DataFrame) -> set[tuple[str, int]]:
    return {(r.session_id, i) for r in seg.itertuples() for i in range(r.start_state, r.end_state)}


def test_cluster_rungs_nest_whole_clusters_and_state_their_size(built):
    out = built["ladder"]
    summary = json.loads((out / "manifest.json").read_text())["summary"]
    assert summary["granularity"] == "cluster"  # the paper's growth is the default
    assert summary["rungs"] == ["0.0625h", "0.125h", "0.25h"] and summary["nested"]
    sessions = pd.read_parquet(built["split"] / "sessions.parquet")
    train = sessions.query("split == 'train'")
    table = pd.read_parquet(out / "ladder.parquet").set_index("name")
    prev = None
    for name in summary["rungs"]:
        seg = ladder.load_rung(out, name)
        assert set(seg["session_id"]) <= set(train["session_id"])
        # whole clusters: every train session of a cluster in the rung is in the rung, whole
        held = train[train["cluster"].isin(seg["cluster"])]
        assert set(held["session_id"]) == set(seg["session_id"])
        assert np.isclose(seg["hours"].sum(), held["hours"].sum())
        row = table.loc[name]
        assert np.isclose(row["hours"], seg["hours"].sum()) and row["nominal_hours"] == float(name[:-1])
        assert row["within_tolerance"] == (abs(row["hours"] / row["nominal_hours"] - 1) <= 0.01)
        assert (name in summary["outside_tolerance"]) == (not row["within_tolerance"])
        states = _rung_states(seg)
        if prev is not None:
            assert prev <= states
        prev = states
    assert max(json.loads((out / "rungs" / "0.25h.json").read_text())["tv"].values()) < 0.3
    assert "speed" in json.loads((out / "rungs" / "0.25h.json").read_text())["tv"]
    assert (out / "ladder_odd.png").is_file() and (out / "val.parquet").is_file()


def test_segment_rungs_nest_and_hold_their_size(built):
    args = [*built["args"], "ladder.granularity=segment"]
    assert main(["make-splits", *args]) == 0
    (out,) = [
        p
        for p in (built["root"] / "make-splits").glob("test-*")
        if json.loads((p / "manifest.json").read_text())["summary"]["granularity"] == "segment"
    ]
    summary = json.loads((out / "manifest.json").read_text())["summary"]
    assert summary["nested"] and not summary["outside_tolerance"]
    prev = None
    for name in summary["rungs"]:
        seg = ladder.load_rung(out, name)
        assert abs(seg["hours"].sum() / float(name[:-1]) - 1) < 0.01
        states = _rung_states(seg)
        if prev is not None:
            assert prev <= states
        prev = states
        assert max(json.loads((out / "rungs" / f"{name}.json").read_text())["tv"].values()) < 0.2


def test_one_line_errors(built, capsys):
    args = built["args"]
    assert main(["make-splits", *args, "dataset=16h"]) == 1
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "sizes: 0.0625h, 0.125h, 0.25h" in err
    assert main(["make-splits", *args, "ladder.max_hours=1.0", "ladder.min_hours=0.5"]) == 1
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "h available" in err
    # a rung smaller than any train cluster (the test world's are >= 2 min): the stage says what to do
    assert main(["make-splits", *args, "ladder.min_hours=0.015625", "ladder.max_hours=0.25"]) == 1
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "got no cluster" in err and "ladder.granularity=segment" in err
    assert main(["split", *args, "split.ratios.val=0.05"]) == 1
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "must sum to 1" in err
