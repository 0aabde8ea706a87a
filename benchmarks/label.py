"""Speed of the labeler: frames labelled per second on one core, synthetic world and Lanelet2.

Each case is labelled twice in the same run: with the lane sequence matched once per stretch and reused by
every snapshot (the labeler's default) and with every snapshot matching its own anchor paths (``reuse=False``,
the reference); the ratio and the share of frames whose action both agree on are printed.
Frames: every 10 Hz state (the paper's data) and sparse camera frames (the world's ``camera.stride``,
and one per 50 states, the demo's), which need nearly as many snapshots as dense frames.
Speeds are per CPU-second of this process (one core; robust to other load) with wall time beside.
Synthetic: a generate artifact folder (--world), else a profile=test world generated into a temporary
folder first. Lanelet2: random routes through ../shared/data/lanelet2/mapping_example.osm (successors, turns
at forks, lane changes). Map loading is timed apart: it is paid once per map, not per frame; it is timed
both ways, parsing the protobuf and building the lane graph (with imputed lateral links) against loading
the graph from the lane-graph cache (``labeling/maps.py``, keyed by the map file's hash), ratio beside.
Target: >= 2,000 frames/s per core on both maps.

With ``--stage`` the label stage itself is timed on the synthetic world (one worker, CPU s of this
process): without the lane-graph cache, filling it, and reading it.

    .venv/bin/python benchmarks/label.py [--world PATH] [--maps N] [--routes N] [--stride N] [--stage]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

from e2e_scale.labeling import lanelet2
from e2e_scale.labeling.actions import label_session
from e2e_scale.labeling.graph import lane_graph_from_vector_map
from e2e_scale.labeling.maps import read_lane_graph
from e2e_scale.labeling.params import LabelParams
from e2e_scale.logs import io

REPO = Path(__file__).resolve().parents[1]
OSM = REPO.parent / "shared" / "data" / "lanelet2" / "mapping_example.osm"
LOOP_M = 250.0  # a random route drives a lane again only this far after it last did [m]


def timed_labels(
    sessions: list[tuple], every: int, p: LabelParams, reuse: bool
) -> tuple[int, float, float, list]:
    """Label every session's frames (one per ``every`` states): frames, CPU s, wall s, actions per frame."""
    frames_n, cpu, wall, out = 0, 0.0, 0.0, []
    for g, t, x, y, h in sessions:
        fr = np.arange(0, len(t), every)
        c0, w0 = time.process_time(), time.perf_counter()
        table, _, _ = label_session(g, t, x, y, h, fr, p, reuse=reuse)
        cpu += time.process_time() - c0
        wall += time.perf_counter() - w0
        frames_n += len(fr)
        out.append(table["action"].to_numpy(object))
    return frames_n, cpu, wall, out


def compare(name: str, sessions: list[tuple], strides: list[int], p: LabelParams, repeats: int) -> None:
    """Both approaches on the same frames; the reusing one, fast, as the best of ``repeats`` runs."""
    for every in strides:
        runs = [timed_labels(sessions, every, p, reuse=True) for _ in range(repeats)]
        n, cpu, wall, fast = min(runs, key=lambda r: r[1])
        n0, cpu0, wall0, ref = timed_labels(sessions, every, p, reuse=False)
        agree = np.mean(np.concatenate([a == b for a, b in zip(fast, ref, strict=True)]))
        print(
            f"{name}, a frame every {every:>3} state(s), {n:>7} frames: "
            f"{n / cpu:8.0f} frames/s/core ({n / wall:6.0f} wall) reusing the stretch's lane sequence | "
            f"{n0 / cpu0:6.0f} ({n0 / wall0:6.0f} wall) matching each snapshot on its own | "
            f"{cpu0 / cpu:5.1f}x | same action {agree:.2%}"
        )


def world_sessions(world: Path, maps: int, cache: Path) -> tuple[list[tuple], float, float, int]:
    """Sessions of the first ``maps`` maps; map loading per map (CPU s) without and with the graph cache."""
    ego_all = io.read_table(world, "ego_states.parquet")
    map_ids = sorted(ego_all["map_id"].unique())[:maps]
    sessions, cold, warm = [], 0.0, 0.0
    for mid in map_ids:
        path = io.map_file(world, mid)
        t0 = time.process_time()
        read_lane_graph(path, None)  # protobuf and graph, no cache
        t1 = time.process_time()
        if not cold:  # the first map also paid trajdata's and protobuf's imports: once more
            t0 = time.process_time()
            read_lane_graph(path, None)
            t1 = time.process_time()
        read_lane_graph(path, cache)  # writes the cache entry
        t2 = time.process_time()
        g = read_lane_graph(path, cache)  # reads it
        warm += time.process_time() - t2
        cold += t1 - t0
        for _sid, e in ego_all[ego_all["map_id"] == mid].groupby("session_id"):
            e = e.sort_values("state_index")
            cols = ("timestamp_s", "x", "y", "heading")
            sessions.append((g, *(e[c].to_numpy(float) for c in cols)))
    n = max(len(map_ids), 1)
    return sessions, cold / n, warm / n, len(map_ids)


def onward(g, steps: int = 200) -> np.ndarray:
    """How many successor steps (up to ``steps``) each lane can be followed before a dead end."""
    depth = np.zeros(len(g), int)
    for _ in range(steps):
        depth = np.array([1 + max((depth[s] for s in g.successors[i]), default=-1) for i in range(len(g))])
    return depth


def random_route(g, depth: np.ndarray, rng: np.random.Generator, length_m: float) -> np.ndarray:
    """A drive along successors, away from dead ends while it can, with lane changes onto neighbours; it
    may drive a lane again only ``LOOP_M`` after it last did (round the block, not round a roundabout)."""
    lane = int(rng.choice(np.flatnonzero(depth == depth.max())))
    start = int(rng.integers(0, max(len(g.centers[lane]) - 2, 1)))  # a drive starts anywhere on a lane
    pts = [g.centers[lane][start:]]
    total = g.lengths[lane] - g.arcs[lane][start]
    last = {lane: 0.0}  # where each lane was last driven [m]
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
            last[lane] = total
        succ = [s for s in g.successors[lane] if total - last.get(s, -np.inf) > LOOP_M]
        if not succ:
            break
        deepest = max(depth[s] for s in succ)
        choice = [s for s in succ if depth[s] == deepest]
        lane = choice[int(rng.integers(len(choice)))]
        last[lane] = total
        pts.append(g.centers[lane][1:])
        total += g.lengths[lane]
    return np.concatenate(pts)


def lanelet2_sessions(routes: int) -> tuple[list[tuple], float, int]:
    t0 = time.perf_counter()
    vec_map, _ = lanelet2.vector_map(OSM)
    g = lane_graph_from_vector_map(vec_map)
    load = time.perf_counter() - t0
    rng = np.random.default_rng(0)
    depth = onward(g)
    sessions = []
    for _ in range(routes):
        path = random_route(g, depth, rng, 1500.0)
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
        if s[-1] < 60:
            continue
        t = np.arange(0.0, s[-1] / 9.0, 0.1)
        x, y = np.interp(t * 9.0, s, path[:, 0]), np.interp(t * 9.0, s, path[:, 1])
        sessions.append((g, t, x, y, np.arctan2(np.gradient(y), np.gradient(x))))
    return sessions, load, len(g)


def time_stage(root: Path) -> None:
    """``e2e-scale label`` on the world under ``root`` (one worker): CPU s and wall s per build."""
    from e2e_scale.cli import main as cli

    common = ["profile=test", f"paths.root={root}", "label.workers=1"]
    assert cli(["validate", *common]) in (0, None)
    for name, extra in (
        ("warm-up (imports), no cache", ["label.graph_cache=false"]),
        ("no lane-graph cache", ["label.graph_cache=false"]),
        ("filling the cache", []),
        ("from the cache", []),
    ):
        c0, w0 = time.process_time(), time.perf_counter()
        assert cli(["label", *common, "force=true", *extra]) in (0, None)
        cpu, wall = time.process_time() - c0, time.perf_counter() - w0
        print(f"label stage, {name}: {cpu:.2f} CPU s ({wall:.2f} wall s)")


def test_world(root: Path) -> Path:
    from e2e_scale.cli import main as cli

    print(f"synthetic: no --world given, generating a profile=test world into {root} ...")
    assert cli(["generate", "profile=test", f"paths.root={root}"]) in (0, None)
    return next((root / "generate").glob("test-*"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--world", type=Path, default=None, help="a generate artifact folder")
    ap.add_argument("--maps", type=int, default=3, help="maps of the world to label")
    ap.add_argument("--routes", type=int, default=40, help="random Lanelet2 routes")
    ap.add_argument("--stride", type=int, default=None, help="sparse frames: states per frame")
    ap.add_argument("--repeats", type=int, default=3, help="runs of the fast approach (the best is kept)")
    ap.add_argument("--stage", action="store_true", help="also time the label stage on a profile=test world")
    args = ap.parse_args()
    p = LabelParams()
    from e2e_scale.training.hardware import facts_line, machine_facts

    print(f"machine: {facts_line(machine_facts(threads=1))}")
    print(f"load average before: {os.getloadavg()}, {os.cpu_count()} CPUs")
    with tempfile.TemporaryDirectory(prefix="label-bench-") as tmp:
        world = args.world or test_world(Path(tmp))
        strides = {1, args.stride or 50}
        if args.stride is None and (world / "config.yaml").is_file():
            strides.add(int(yaml.safe_load((world / "config.yaml").read_text())["camera"]["stride"]))
        sessions, cold, warm, maps = world_sessions(world, args.maps, Path(tmp) / "graph-cache")
        states = sum(len(s[1]) for s in sessions)
        print(
            f"synthetic {world.name}: {maps} maps, {len(sessions)} sessions, {states} states; map loading "
            f"per map (CPU s): protobuf + lane graph {cold:.2f} s, from the lane-graph cache {warm:.3f} s "
            f"({cold / max(warm, 1e-9):.0f}x)"
        )
        compare("synthetic", sessions, sorted(strides), p, args.repeats)
        if args.stage and args.world is None:
            time_stage(Path(tmp))
    if not OSM.is_file():
        print(f"lanelet2: {OSM} absent, skipped")
    else:
        sessions, load_s, lanes = lanelet2_sessions(args.routes)
        print(
            f"lanelet2 Karlsruhe: {lanes} lanes, parsed in {load_s:.2f} s; {len(sessions)} random routes, "
            f"{sum(len(s[1]) for s in sessions)} states"
        )
        compare("lanelet2", sessions, sorted({1, args.stride or 50}), p, args.repeats)
    print(f"load average after: {os.getloadavg()}")


if __name__ == "__main__":
    main()
