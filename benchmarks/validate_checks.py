"""Time of validate's checks on one log folder, in one process: the cost of the per-state and per-lane checks.

Run: ``PYTHONPATH=<src> .venv/bin/python benchmarks/validate_checks.py LOG_FOLDER [--repeat 3] [--decode]``
(a log folder, e.g. a finished demo world ``<root>/generate/demo-<key>/logs``). It times
``checks.check_folder`` with one worker, frames checked for existence only unless ``--decode`` (decoding
JPEGs is the same before and after a change of the table checks, and dominates otherwise), and prints the
best of ``--repeat`` runs with sessions, states and states/s, the machine and the 1-minute load average.
Point ``PYTHONPATH`` at two checkouts to compare them on the same folder (the signature used is the one
both share). Cost grows linearly with the states (every check is a vectorised pass over sorted arrays) and
with the map vertices (the lane checks); 10 -> 100 -> 1,000 h multiplies it by about 10 each step.
"""

from __future__ import annotations

import argparse
import inspect
import logging
import os
import time
from pathlib import Path

import pyarrow.parquet as pq

import e2e_scale
from e2e_scale.logs import checks
from e2e_scale.training.hardware import facts_line, machine_facts


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("logs", type=Path)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--decode", action="store_true", help="decode every JPEG too")
    ap.add_argument("--breakdown", action="store_true", help="also time the ego and lane-graph checks alone")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    states = pq.ParquetDataset(args.logs / "ego_states.parquet").read(columns=["session_id"]).num_rows
    times, report = [], None
    for _ in range(max(1, args.repeat)):
        started = time.perf_counter()
        report = checks.check_folder(
            args.logs, max_speed_mps=90.0, max_jump_slack_m=5.0, decode_frames=args.decode, workers=1
        )
        times.append(time.perf_counter() - started)
    assert report is not None
    best = min(times)
    print(f"e2e_scale from {Path(e2e_scale.__file__).parent}")
    print(f"machine: {facts_line(machine_facts())}; load average (1 min) {os.getloadavg()[0]:.1f}")
    print(
        f"check_folder({args.logs.name}, decode_frames={args.decode}): best {best:.2f} s of "
        f"{[round(t, 2) for t in times]}; {len(report.sessions)} sessions, {states} states, "
        f"{states / best:,.0f} states/s; defects {report.counts_by_check() or 'none'}"
    )
    if args.breakdown:
        breakdown(args.logs, max(1, args.repeat))


def breakdown(logs: Path, repeat: int) -> None:
    """The ego-state checks and the lane-graph checks on data read once (this checkout's functions: run it
    with the checkout before a change too, where the lane-graph checks are absent and take 0 s)."""
    import pandas as pd

    from e2e_scale.logs import io

    ego = pd.read_parquet(logs / "ego_states.parquet")
    for c in ("session_id", "map_id", "road_type"):
        ego[c] = ego[c].astype("category")
    maps = pd.read_parquet(logs / "maps.parquet")
    origins = {
        m: (la, lo) for m, la, lo in zip(maps["map_id"], maps["origin_lat"], maps["origin_lon"], strict=True)
    }
    sessions = list(pd.read_parquet(logs / "sessions.parquet")["session_id"])
    # the frame check's origins where this checkout has it (before: the ego checks without the new ones)
    extra = {"origins": origins} if "origins" in inspect.signature(checks.check_ego_states).parameters else {}
    started = time.perf_counter()
    lanes = {m: list(io.load_vector_map(io.map_file(logs, m)).lanes or []) for m in maps["map_id"]}
    read_s = time.perf_counter() - started
    ego_s, lane_s = [], []
    for _ in range(repeat):
        started = time.perf_counter()
        checks.check_ego_states(ego, sessions, set(origins), 90.0, 5.0, **extra)
        ego_s.append(time.perf_counter() - started)
        started = time.perf_counter()
        for m, ls in lanes.items():
            if hasattr(checks, "check_lane_geometry"):  # a checkout without the lane-graph checks
                checks.check_lane_geometry(m, ls, str(io.map_file(logs, m)), 2.0, 90.0)
        lane_s.append(time.perf_counter() - started)
    n_lanes = sum(len(v) for v in lanes.values())
    print(
        f"breakdown: reading {len(lanes)} maps ({n_lanes} lanes) {read_s:.2f} s; ego checks on {len(ego)} "
        f"states best {min(ego_s):.3f} s ({len(ego) / min(ego_s):,.0f} states/s); lane-graph checks best "
        f"{min(lane_s):.3f} s"
    )


if __name__ == "__main__":
    main()
