"""Speed of the labeler (issue #4): frames labelled per second on one core, synthetic world and Lanelet2.

Synthetic: the sessions of a generated world (a generate artifact folder, e.g. /tmp/demo2/generate/demo-*),
labelled at every 10 Hz state (the paper's data) and at the world's own camera stride. Lanelet2: random
routes through ../shared/data/lanelet2/mapping_example.osm (successors, turns at forks, lane changes),
labelled at every state. Map loading is timed apart: it is paid once per map, not per frame.
Run: .venv/bin/python benchmarks/label.py [--world PATH] [--maps N]
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np

from e2e_scale.labeling import lanelet2
from e2e_scale.labeling.actions import LabelParams, label_session
from e2e_scale.labeling.graph import lane_graph_from_vector_map
from e2e_scale.logs import io

REPO = Path(__file__).resolve().parents[1]
OSM = REPO.parent / "shared" / "data" / "lanelet2" / "mapping_example.osm"


def bench_world(world: Path, maps: int, stride: int, p: LabelParams) -> None:
    ego_all = io.read_table(world, "ego_states.parquet")
    map_ids = sorted(ego_all["map_id"].unique())[:maps]
    load_s = 0.0
    for every in (1, stride):
        frames_n, secs = 0, 0.0
        for mid in map_ids:
            t0 = time.perf_counter()
            g = lane_graph_from_vector_map(io.load_vector_map(io.map_file(world, mid)))
            load_s += time.perf_counter() - t0
            for _sid, e in ego_all[ego_all["map_id"] == mid].groupby("session_id"):
                e = e.sort_values("state_index")
                fr = np.arange(0, len(e), every)
                t0 = time.perf_counter()
                label_session(
                    g,
                    e["timestamp_s"].to_numpy(),
                    e["x"].to_numpy(),
                    e["y"].to_numpy(),
                    e["heading"].to_numpy(),
                    fr,
                    p,
                )
                secs += time.perf_counter() - t0
                frames_n += len(fr)
        print(
            f"synthetic, {len(map_ids)} maps, a frame every {every:>3} state(s): {frames_n:>8} frames in "
            f"{secs:6.2f} s = {frames_n / secs:8.0f} frames/s on one core"
        )
    print(f"  map loading + lane graph: {load_s / (2 * len(map_ids)):.2f} s per map (once per map)")


def random_route(g, rng: np.random.Generator, length_m: float) -> np.ndarray:
    """A drive along successors with lane changes onto neighbours where there are any."""
    lane = int(rng.integers(len(g)))
    pts = [g.centers[lane]]
    total = g.lengths[lane]
    while total < length_m:
        nb = [n for n in (g.left[lane], g.right[lane]) if n is not None]
        if nb and g.lengths[lane] > 30 and rng.random() < 0.5:
            other = nb[int(rng.integers(len(nb)))]
            n = 60
            sa = np.linspace(0, g.lengths[lane], n)
            sb = np.linspace(0, g.lengths[other], n)
            a = np.column_stack([np.interp(sa, g.arcs[lane], g.centers[lane][:, i]) for i in (0, 1)])
            b = np.column_stack([np.interp(sb, g.arcs[other], g.centers[other][:, i]) for i in (0, 1)])
            u = np.clip((np.arange(n) - 0.2 * n) / (0.6 * n), 0, 1)[:, None]
            pts[-1] = (1 - u * u * (3 - 2 * u)) * a + u * u * (3 - 2 * u) * b
            lane = other
        if not g.successors[lane]:
            break
        lane = g.successors[lane][int(rng.integers(len(g.successors[lane])))]
        pts.append(g.centers[lane][1:])
        total += g.lengths[lane]
    return np.concatenate(pts)


def bench_lanelet2(p: LabelParams, routes: int) -> None:
    if not OSM.is_file():
        print(f"lanelet2: {OSM} absent, skipped")
        return
    t0 = time.perf_counter()
    vec_map, _ = lanelet2.vector_map(OSM)
    g = lane_graph_from_vector_map(vec_map)
    load = time.perf_counter() - t0
    rng = np.random.default_rng(0)
    frames_n, secs, labelled = 0, 0.0, 0
    for _ in range(routes):
        path = random_route(g, rng, 600.0)
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
        if s[-1] < 60:
            continue
        t = np.arange(0.0, s[-1] / 9.0, 0.1)
        x, y = np.interp(t * 9.0, s, path[:, 0]), np.interp(t * 9.0, s, path[:, 1])
        h = np.arctan2(np.gradient(y), np.gradient(x))
        t1 = time.perf_counter()
        table, _, _ = label_session(g, t, x, y, h, np.arange(len(t)), p)
        secs += time.perf_counter() - t1
        frames_n += len(t)
        labelled += int((table["status"] == "labelled").sum())
    print(
        f"lanelet2 Karlsruhe ({len(g)} lanes, parsed in {load:.2f} s): {frames_n} frames of {routes} random "
        f"routes in {secs:.2f} s = {frames_n / secs:.0f} frames/s on one core "
        f"({labelled / frames_n:.1%} labelled; the rest: the routes' last 3 s)"
    )


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--world", type=Path, default=None, help="a generate artifact folder")
    ap.add_argument("--maps", type=int, default=3, help="maps of the world to label")
    ap.add_argument("--routes", type=int, default=40, help="random Lanelet2 routes")
    args = ap.parse_args()
    p = LabelParams()
    print(f"load average before: {os.getloadavg()}")
    if args.world is None:
        found = sorted(Path("/tmp/demo2/generate").glob("demo-*"))
        args.world = found[0] if found else None
    if args.world is not None:
        cfg_stride = 50
        cfg = args.world / "config.yaml"
        if cfg.is_file():
            import yaml

            cfg_stride = int(yaml.safe_load(cfg.read_text())["camera"]["stride"])
        bench_world(args.world, args.maps, cfg_stride, p)
    else:
        print("synthetic: no world given (--world a generate artifact folder), skipped")
    bench_lanelet2(p, args.routes)
    print(f"load average after: {os.getloadavg()}")


if __name__ == "__main__":
    main()
