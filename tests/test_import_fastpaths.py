"""The importers' bulk code paths (issue #15's speed work) give exactly what the per-item code gave.

Each fast path is compared, bit for bit, with the code it replaced: av2's own per-pose reader and per-point
projection, the per-segment densify loop, densify and np.gradient line by line, two PCHIP interpolators,
one ego DataFrame per session.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from e2e_scale.importers.tracks import Track, resample_track
from e2e_scale.labeling.graph import densify


def _densify_loop(points: np.ndarray, spacing: float = 1.0) -> np.ndarray:
    """The per-segment loop densify was before (reference)."""
    pts = np.asarray(points, dtype=float)[:, :2]
    if len(pts) < 2:
        return pts
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    keep = np.concatenate([[True], seg > 1e-9])
    pts, seg = pts[keep], seg[keep[1:]]
    if len(pts) < 2 or seg.max() <= spacing:
        return pts
    out = [pts[:1]]
    for a, b, length in zip(pts[:-1], pts[1:], seg, strict=True):
        n = int(np.ceil(length / spacing))
        out.append(a + (b - a) * (np.arange(1, n + 1)[:, None] / n))
    return np.concatenate(out)


def test_densify_equals_the_segment_loop() -> None:
    rng = np.random.default_rng(0)
    for _ in range(200):
        n = int(rng.integers(1, 12))
        pts = np.cumsum(rng.normal(0, rng.choice([0.3, 2.0, 15.0]), (n, 2)), axis=0)
        if n > 3:
            pts[2] = pts[1]  # a repeated vertex
        spacing = float(rng.choice([0.5, 1.0, 2.5]))
        assert np.array_equal(densify(pts, spacing), _densify_loop(pts, spacing))


def test_whole_map_densify_and_gradients_equal_lane_by_lane(monkeypatch: pytest.MonkeyPatch) -> None:
    """``densify_many`` and ``row_gradients`` (a map's lanes in one pass) give each line's ``densify`` and
    ``np.gradient`` bit for bit: duplicate vertices, lines of 0-2 points, lines needing no new vertex."""
    from e2e_scale.labeling.graph import densify_many, row_gradients

    rng = np.random.default_rng(7)
    lines = []
    for _ in range(400):
        p = np.cumsum(rng.normal(0, 1.5, (int(rng.integers(0, 12)), 2)), axis=0)
        if len(p) > 4 and rng.random() < 0.3:
            p[2] = p[1]  # a repeated vertex
            p[4] = p[3] = p[2]
        lines.append(p * (0.1 if rng.random() < 0.2 else 1.0))  # some with every segment under 1 m
    lines += [np.zeros((3, 2)), np.array([[0.0, 0.0], [0.0, 0.0], [5.0, 0.0]]), np.zeros((1, 3))]
    from e2e_scale.labeling import graph

    flat = [p[:, :2] for p in lines]
    for limit in (graph.PASS_POINTS, 16):  # one pass, and passes of a few lines each
        graph.PASS_POINTS = limit
        try:
            for one, many in zip(lines, densify_many(lines), strict=True):
                assert np.array_equal(densify(one), many)
            for one, grad in zip(flat, row_gradients(flat), strict=True):
                if len(one) >= 2:
                    assert np.array_equal(np.gradient(one, axis=0), grad)
        finally:
            graph.PASS_POINTS = 1 << 15
    assert densify_many([]) == [] and row_gradients([]) == []
    from e2e_scale.passes import point_groups

    assert point_groups([5, 20, 3, 3, 0, 9], limit=10) == [
        slice(0, 1),
        slice(1, 2),
        slice(2, 5),
        slice(5, 6),
    ]


def _offset_edges(center: np.ndarray, width: float) -> tuple[np.ndarray, np.ndarray]:
    """The line-by-line lane edges offset_edges_many replaced (reference)."""
    d = np.gradient(center, axis=0)
    normal = np.column_stack([-d[:, 1], d[:, 0]]) / np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-9)[:, None]
    return center + width / 2 * normal, center - width / 2 * normal


def test_whole_map_lane_edges_equal_lane_by_lane(monkeypatch: pytest.MonkeyPatch) -> None:
    """nuScenes' lane edges offset for the whole location at once equal the old code's line by line."""
    from e2e_scale.importers.nuscenes_map import offset_edges_many

    rng = np.random.default_rng(11)
    centers = [np.cumsum(rng.normal(0, 2.0, (int(rng.integers(2, 30)), 2)), axis=0) for _ in range(300)]
    widths = list(rng.uniform(2.0, 6.0, len(centers)))
    from e2e_scale.labeling import graph

    for limit in (graph.PASS_POINTS, 40):
        monkeypatch.setattr(graph, "PASS_POINTS", limit)
        for c, w, (left, right) in zip(centers, widths, offset_edges_many(centers, widths), strict=True):
            one_left, one_right = _offset_edges(c, w)
            assert np.array_equal(one_left, left) and np.array_equal(one_right, right)


def test_resample_track_interpolates_x_and_y_as_two_pchips() -> None:
    from scipy.interpolate import PchipInterpolator

    rng = np.random.default_rng(1)
    t = np.cumsum(rng.uniform(0.03, 0.07, 300))
    x, y = np.cumsum(rng.normal(1, 0.2, 300)), np.cumsum(rng.normal(0, 0.2, 300))
    track = resample_track(t, x, y)
    grid = track.timestamp_s
    assert np.array_equal(track.x, PchipInterpolator(t - t[0], x)(grid))
    assert np.array_equal(track.y, PchipInterpolator(t - t[0], y)(grid))
    two = resample_track(t[:2], x[:2], y[:2])  # two fixes: linear
    assert np.array_equal(two.x, np.interp(two.timestamp_s, t[:2] - t[0], x[:2]))


def test_ego_table_equals_one_frame_per_session(tmp_path: Path) -> None:
    import pyarrow.parquet as pq

    from e2e_scale.importers.base import Session
    from e2e_scale.importers.writer import ego_table
    from e2e_scale.logs import io, schema

    def session(sid: str, n: int, map_id: str | None) -> Session:
        a = np.arange(n, dtype=float)
        return Session(sid, Track(a / 10, a, -a, a * 0, a + 1, a * 2, a * 3), a + 48, a + 11, map_id=map_id)

    sessions = [session("s1", 5, "m:1"), session("s2", 3, None), session("s3", 4, "m:2")]
    per_session = pd.concat(
        [
            pd.DataFrame(
                {
                    "session_id": np.full(len(s.track), s.session_id, dtype=object),
                    "state_index": np.arange(len(s.track), dtype=np.int32),
                    "timestamp_s": s.track.timestamp_s,
                    "lat": s.lat,
                    "lon": s.lon,
                    "x": s.track.x,
                    "y": s.track.y,
                    "heading": s.track.heading,
                    "speed_mps": s.track.speed_mps,
                    "accel_mps2": s.track.accel_mps2,
                    "jerk_mps3": s.track.jerk_mps3,
                    "road_type": np.full(len(s.track), s.road_type, dtype=object),
                    "map_id": np.full(len(s.track), s.map_id, dtype=object),
                }
            )
            for s in sessions
        ],
        ignore_index=True,
    )
    # the same table once written (a null map_id may be None or NaN in memory, as pandas infers it)
    for name, df in (("fast", ego_table(sessions)), ("slow", per_session)):
        io.write_table(df, tmp_path / f"{name}.parquet", schema.EGO_STATES)
    fast, slow = (pq.read_table(tmp_path / f"{n}.parquet") for n in ("fast", "slow"))
    assert fast.equals(slow) and fast.column("map_id").null_count == 3


@pytest.fixture(scope="module")
def av2_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    pytest.importorskip("av2", reason="format=av2 needs the av2 package: pip install -e '.[av2]'")
    import _av2_fixture as fixture

    return fixture.write_log(tmp_path_factory.mktemp("av2") / "val", "fast-0000", cameras=False)


def test_av2_poses_equal_read_city_se3_ego(av2_log: Path) -> None:
    from av2.utils.io import read_city_SE3_ego

    from e2e_scale.importers.av2 import city_poses

    poses = read_city_SE3_ego(av2_log)
    stamps = np.array(sorted(poses), dtype=np.int64)
    xy = np.array([poses[t].translation[:2] for t in stamps])
    yaw = np.array([np.arctan2(poses[t].rotation[1, 0], poses[t].rotation[0, 0]) for t in stamps])
    got = city_poses(av2_log)
    assert np.array_equal(got[0], stamps) and np.array_equal(got[1], xy) and np.array_equal(got[2], yaw)


def test_av2_lat_lon_equal_convert_city_coords_to_wgs84() -> None:
    pytest.importorskip("av2")
    from av2.geometry.utm import CityName, convert_city_coords_to_wgs84

    from e2e_scale.importers.av2 import city_to_wgs84

    pts = np.column_stack([np.linspace(-3000, 5000, 57), np.linspace(800, -1200, 57)])
    for city in (CityName.PIT, CityName.MIA, CityName.PAO):
        assert np.array_equal(city_to_wgs84(pts, city), convert_city_coords_to_wgs84(pts, city))
