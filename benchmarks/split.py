"""Speed of the split's hot paths: cell conversion, clustering, networkx ratio, allocation.

Builds a synthetic fleet graph: 100,000 sessions and 50 million session-cell incidences, clustered like real
fleets (each session drives in one district and draws its cells from that district's cells, so sessions
share cells within districts). Run: .venv/bin/python benchmarks/split.py [--incidences N]
The clustering runs in a child process so its peak memory (max RSS, inputs included) is measured alone.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import resource
import time

import numpy as np

from e2e_scale.geo import allocation, cells, clusters
from e2e_scale.geo.odd import LAYOUT, resolve_targets
from e2e_scale.training.hardware import facts_line, machine_facts

PAPER_TARGETS = {
    "road_type": {"motorway": 0.36, "urban": 0.52, "residential": 0.08, "rural": 0.04},
    "daylight": {"day": 0.84, "night": 0.09, "twilight": 0.07},
    "surface": {"dry": 0.70, "wet": 0.25, "snow": 0.05},
}


def fleet_graph(
    sessions: int, incidences: int, districts: int, seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """(session int32, cell uint64): each session draws its cells from its district's cell range."""
    rng = np.random.default_rng(seed)
    per = incidences // sessions
    district = rng.integers(0, districts, sessions)
    cells_per_district = 4 * per
    session = np.repeat(np.arange(sessions, dtype=np.int32), per)
    offset = rng.integers(0, cells_per_district, incidences, dtype=np.int64)
    local = np.repeat(district.astype(np.int64), per) * cells_per_district + offset
    # H3-like 64-bit ids: mode/resolution bits of a res-11 cell, scrambled low bits
    cell = np.uint64(0x08B0000000000000) | (
        (local.astype(np.uint64) * np.uint64(0x9E3779B1)) & np.uint64(2**44 - 1)
    )
    return session, cell


def bench_conversion(points: int) -> None:
    rng = np.random.default_rng(1)
    lat = rng.uniform(47.0, 49.0, points)
    lon = rng.uniform(10.0, 12.0, points)
    n1 = min(points, 2_000_000)
    t = time.perf_counter()
    cells.latlng_to_cells(lat[:n1], lon[:n1], 11)
    single = n1 / (time.perf_counter() - t)
    t = time.perf_counter()
    cells.latlng_to_cells_parallel(lat, lon, 11, workers=2)
    both = points / (time.perf_counter() - t)
    print(
        f"lat/lon -> cell: {single / 1e6:.2f} M/s on one core; {both / 1e6:.2f} M/s with 2 workers "
        f"({points / 1e6:.0f} M points)"
    )


def _components_child(n_sessions: int, n_inc: int, districts: int, q: mp.Queue) -> None:
    session, cell = fleet_graph(n_sessions, n_inc, districts)
    base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6
    t0 = time.perf_counter()
    code, uniques = clusters.relabel(cell)
    t1 = time.perf_counter()
    label = clusters.session_clusters(session, code, n_sessions, len(uniques))
    t2 = time.perf_counter()
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6
    q.put((t1 - t0, t2 - t1, base, peak, len(uniques), int(label.max()) + 1))


def bench_components(n_sessions: int, n_inc: int, districts: int) -> None:
    q: mp.Queue = mp.get_context("spawn").Queue()
    p = mp.get_context("spawn").Process(target=_components_child, args=(n_sessions, n_inc, districts, q))
    p.start()
    relabel_s, graph_s, base, peak, n_cells, n_clusters = q.get()
    p.join()
    print(
        f"clusters of {n_inc / 1e6:.0f} M incidences ({n_sessions} sessions, {n_cells / 1e6:.2f} M cells, "
        f"{n_clusters} clusters): {relabel_s + graph_s:.2f} s end to end (relabel {relabel_s:.2f} s, graph "
        f"build + components {graph_s:.2f} s); peak RSS {peak:.2f} GB (inputs alone {base:.2f} GB)"
    )


def bench_networkx(n_inc: int, districts: int) -> None:
    per = 500
    n_sessions = n_inc // per
    session, cell = fleet_graph(n_sessions, n_inc, max(1, districts * n_sessions // 100_000))
    t = time.perf_counter()
    code, uniques = clusters.relabel(cell)
    ours = clusters.session_clusters(session, code, n_sessions, len(uniques))
    t_ours = time.perf_counter() - t
    t = time.perf_counter()
    code2, _ = clusters.relabel(cell)
    ref = clusters.session_clusters_networkx(session, code2, n_sessions)
    t_nx = time.perf_counter() - t
    assert np.array_equal(ours, ref), "scipy and networkx disagree"
    print(
        f"1 M-incidence subgraph: ours {t_ours:.3f} s ({n_inc / t_ours / 1e6:.1f} M inc/s), networkx "
        f"{t_nx:.2f} s ({n_inc / t_nx / 1e6:.2f} M inc/s): {t_nx / t_ours:.0f}x faster, same clusters"
    )


def bench_allocation(n_clusters: int, restarts: int) -> None:
    rng = np.random.default_rng(2)
    hours = rng.pareto(1.2, n_clusters) + 0.05
    odd = np.concatenate(
        [rng.dirichlet(np.ones(len(c)) * 3, n_clusters) * hours[:, None] for c in LAYOUT.categories], axis=1
    )
    target = LAYOUT.target_vector(resolve_targets(PAPER_TARGETS, odd.sum(axis=0)))  # speed: the pool mix
    t = time.perf_counter()
    res = allocation.allocate(
        hours, odd, np.array([0.96, 0.02, 0.02]), target, restarts=restarts, progress=False
    )
    dt = time.perf_counter() - t
    share = np.bincount(res.split, weights=hours, minlength=3) / hours.sum()
    print(
        f"allocation: {restarts} restarts over {n_clusters} clusters in {dt:.2f} s (objective "
        f"{res.objective:.3f}; hour shares {np.round(share, 4).tolist()})"
    )


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sessions", type=int, default=100_000)
    ap.add_argument("--incidences", type=int, default=50_000_000)
    ap.add_argument("--districts", type=int, default=2_000)
    ap.add_argument("--points", type=int, default=16_000_000)
    args = ap.parse_args()
    print(f"machine: {facts_line(machine_facts(threads=1))}; load average (1 min) {os.getloadavg()[0]:.1f}")
    bench_conversion(args.points)
    bench_components(args.sessions, args.incidences, args.districts)
    bench_networkx(1_000_000, args.districts)
    bench_allocation(10_000, 20)


if __name__ == "__main__":
    main()
