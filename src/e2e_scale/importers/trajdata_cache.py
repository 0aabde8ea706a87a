"""Reading trajdata's cache for ``format=trajdata`` (:mod:`e2e_scale.importers.trajdata`): a scene's agent
states as arrays, whether its location has a vector map, and a trajdata ``VectorMap``'s lanes as the
importers' lanes with the links into lanes drawn the other way dropped."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from e2e_scale.importers.base import Converted
from e2e_scale.importers.maps import Lane

#: trajdata rasterises every map it caches; we read the vector map only, so the raster is kept tiny [px/m]
RASTER_PX_PER_M = 0.05
#: a successor whose start is further than this from a lane's end (and its end nearer) runs the other way [m]
REVERSED_GAP_M = 2.0


def has_map(cache: Path, scene) -> bool:
    """Whether trajdata cached a vector map for the scene's location."""
    from trajdata.caching.df_cache import DataFrameCache

    if not scene.location:
        return False
    return DataFrameCache.get_map_paths(cache, scene.env_name, scene.location, RASTER_PX_PER_M)[1].exists()


AGENT_COLUMNS = ("agent_id", "scene_ts", "x", "y", "vx", "vy")


def scene_columns(cache: Path, scene) -> dict[str, np.ndarray]:
    """The scene's agent states from trajdata's scene cache, as arrays (agent_id, scene_ts, x, y, vx, vy,
    heading or sin_heading/cos_heading).

    The cache's own agent file (``SceneCache.scene_cache_dir`` / ``DataFrameCache._agent_data_file``) read
    with pyarrow: ``DataFrameCache`` builds an indexed DataFrame and a row dictionary per scene, 30 times the
    cost of the states we take from it (``tests/test_import_trajdata.py`` checks both give the same). A
    scene cached at another rate than its own goes through ``DataFrameCache`` (it interpolates).
    """
    import pyarrow.feather as feather
    from trajdata.caching.df_cache import DataFrameCache
    from trajdata.caching.scene_cache import SceneCache

    path = SceneCache.scene_cache_dir(cache, scene.env_name, scene.name) / DataFrameCache._agent_data_file(
        scene.dt
    )
    if path.exists():
        table = feather.read_table(path, memory_map=True)
        return {name: table.column(name).to_numpy() for name in table.column_names}
    df = DataFrameCache(cache, scene).scene_data_df.reset_index()
    return {name: df[name].to_numpy() for name in df.columns}


def agent_arrays(cols: dict[str, np.ndarray], names: set[str]) -> dict[str, tuple[np.ndarray, ...]]:
    """Per agent of ``names``: timesteps, x, y, heading [rad] and speed [m/s] from a scene's columns
    (:func:`scene_columns`; heading as ``heading`` or ``sin_heading``/``cos_heading``), in time order."""
    ids = np.asarray(cols["agent_id"]).astype(str)
    ts = np.asarray(cols["scene_ts"]).astype(float)
    order = np.lexsort((ts, ids))
    ids, ts = ids[order], ts[order]

    def col(name: str) -> np.ndarray:
        return np.asarray(cols[name], dtype=float)[order]

    x, y = col("x"), col("y")
    speed = np.hypot(col("vx"), col("vy"))
    heading = col("heading") if "heading" in cols else np.arctan2(col("sin_heading"), col("cos_heading"))
    uniq, start = np.unique(ids, return_index=True)
    bounds = dict(
        zip(uniq.tolist(), zip(start.tolist(), [*start[1:].tolist(), len(ids)], strict=True), strict=True)
    )
    out = {}
    for name in names:
        if name in bounds:
            a, b = bounds[name]
            out[name] = (ts[a:b], x[a:b], y[a:b], heading[a:b], speed[a:b])
    return out


def trajdata_lanes(vec, conv: Converted) -> list[Lane]:
    """A trajdata VectorMap's road lanes as the importers' lanes (edges where the map has them)."""
    lanes = []
    for lane in vec.lanes:
        center = np.asarray(lane.center.xy, float)
        if len(center) < 2:
            conv.count("lanes_degenerate")
            continue
        left = None if lane.left_edge is None else np.asarray(lane.left_edge.xy, float)
        right = None if lane.right_edge is None else np.asarray(lane.right_edge.xy, float)
        if left is None or right is None or len(left) < 2 or len(right) < 2:
            conv.count("lane_edges_derived")  # a 3.5 m lane around the centre line
            d = np.gradient(center, axis=0)
            normal = np.column_stack([-d[:, 1], d[:, 0]]) / np.maximum(np.hypot(*d.T), 1e-9)[:, None]
            left, right = center + 1.75 * normal, center - 1.75 * normal
        lanes.append(
            Lane(
                id=str(lane.id),
                center=center,
                left=left,
                right=right,
                next={str(i) for i in lane.next_lanes},
                prev={str(i) for i in lane.prev_lanes},
                left_adj={str(i) for i in lane.adj_lanes_left},
                right_adj={str(i) for i in lane.adj_lanes_right},
            )
        )
    return lanes


def drop_reversed_links(lanes: list[Lane]) -> int:
    """Drop successor/predecessor links to a lane that runs the other way; how many (in place).

    Lanelet2's routing graph enters a two-way lanelet (``one_way=no``) against its drawn direction, but
    trajdata keeps one lane per lanelet id, drawn one way: the link then joins this lane's end to the far
    end of its successor, a jump a vehicle cannot drive (validate's ``disconnected_successor``).
    """
    by_id = {lane.id: lane for lane in lanes}
    dropped = 0
    for lane in lanes:
        end, start = lane.center[-1], lane.center[0]
        for attr, here, near, far in (("next", end, 0, -1), ("prev", start, -1, 0)):
            keep = set()
            for other in getattr(lane, attr):
                o = by_id.get(other)
                if o is not None:
                    gap, gap_other_end = (float(np.hypot(*(here - o.center[i]))) for i in (near, far))
                    if gap > REVERSED_GAP_M and gap_other_end < gap:
                        dropped += 1
                        continue
                keep.add(other)
            setattr(lane, attr, keep)
    return dropped
