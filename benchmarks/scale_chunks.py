"""Peak memory of split's and make-splits' ego-state reading against the hours, whole table vs chunks.

Run: ``.venv/bin/python benchmarks/scale_chunks.py --world <generate artifact folder> [--copies 1,10]``.
Generating a 100 h world takes long on 2 cores; this replicates a finished one instead (``--copies`` times,
session ids suffixed, so every session is whole and the table is session-contiguous as generate writes it)
and, in one child process per size and mode, runs what the two stages do with the ego states: the fix
screening pass and the per-session pass of split (H3 cells, ODD hours, map fixes), and make-splits' train
states (one unit per session), each with ``logs.io.CHUNK_ROWS`` as shipped ("chunks") or larger than the
table ("whole": the whole table read at once). It prints wall, CPU and the child's peak RSS of each
and the growth exponent over the sizes. Allocation, audit and the rungs (per-session work) are left out.
"""

from __future__ import annotations

import argparse
import logging
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

log = logging.getLogger("scale_chunks")


def replicate(world: Path, copies: int, out: Path) -> None:
    """A log folder (sessions + ego states) holding ``copies`` copies of ``world``'s sessions."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from e2e_scale.logs import io, schema

    sessions = io.read_table(world, "sessions.parquet")
    out.mkdir(parents=True, exist_ok=True)
    pd.concat(
        [sessions.assign(session_id=sessions["session_id"] + f"-c{k}") for k in range(copies)],
        ignore_index=True,
    ).to_parquet(out / "sessions.parquet", index=False)
    writer = None
    for k in range(copies):
        for batch in io.scan_table(world, "ego_states.parquet", schema.EGO_STATES.names):
            df = batch.to_pandas()
            df["session_id"] = df["session_id"] + f"-c{k}"
            table = pa.Table.from_pandas(df, preserve_index=False)
            if writer is None:
                writer = pq.ParquetWriter(out / "ego_states.parquet", table.schema)
            writer.write_table(table.cast(writer.schema))
    writer.close()


def child(folder: Path, chunk_rows: int) -> None:
    from omegaconf import OmegaConf

    from e2e_scale.geo import sessions as split_sessions
    from e2e_scale.logs import io
    from e2e_scale.stages import make_splits

    io.CHUNK_ROWS = chunk_rows
    sessions = io.read_table(folder, "sessions.parquet")
    stats = pd.concat(
        [
            split_sessions.fix_stats(c)
            for c in io.session_chunks(folder, "ego_states.parquet", ["session_id", "lat", "lon"])
        ]
    )
    stats = stats.groupby(level=0, sort=False).sum()
    code = pd.Index(sessions["session_id"])
    s = OmegaConf.create({"resolution": 11, "max_gap_m": 5.0, "workers": 1, "map_stride": 20})
    per = split_sessions.session_pass(folder, sessions, code, stats, s)
    st = make_splits.train_states(folder, sessions, code, per_state=False)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024 / 1e9
    print(f"RESULT {len(per.incidences.session)} {len(st.state_index)} {peak:.3f}")


def main() -> None:
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    if sys.argv[1:2] == ["--child"]:
        child(Path(sys.argv[2]), int(sys.argv[3]))
        return
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--world", required=True, help="a generate artifact (log folder) to replicate")
    ap.add_argument("--copies", default="1,10", help="world sizes as copies of --world, comma-separated")
    ap.add_argument("--modes", default="whole,chunks", help="whole (one chunk), chunks (as shipped) or both")
    ap.add_argument("--scratch", default=None)
    args = ap.parse_args()

    from e2e_scale.logs import io
    from e2e_scale.training.hardware import facts_line, machine_facts

    world = Path(args.world)
    hours0 = float(io.read_table(world, "sessions.parquet")["duration_s"].sum()) / 3600.0
    scratch = Path(tempfile.mkdtemp(prefix="scale-chunks-", dir=args.scratch))
    log.info("machine: %s", facts_line(machine_facts()))
    rows = []
    for copies in [int(c) for c in args.copies.split(",")]:
        folder = scratch / f"x{copies}"
        replicate(world, copies, folder)
        modes = {"whole": 10**12, "chunks": io.CHUNK_ROWS}
        for mode, chunk in [(m, modes[m]) for m in args.modes.split(",")]:
            load = os.getloadavg()[0]
            t0 = time.perf_counter()
            proc = subprocess.Popen(
                [sys.executable, __file__, "--child", str(folder), str(chunk)],
                stdout=subprocess.PIPE,
                text=True,
            )
            _, status, usage = os.wait4(proc.pid, 0)
            out = proc.stdout.read()
            line = [x for x in out.splitlines() if x.startswith("RESULT")]
            if os.waitstatus_to_exitcode(status) != 0 or not line:
                raise SystemExit(f"child failed for {folder} ({mode})")
            _, incidences, states, _ = line[0].split()
            rows.append(
                {
                    "hours": round(hours0 * copies, 1),
                    "mode": mode,
                    "states": int(states),
                    "incidences": int(incidences),
                    "wall_s": round(time.perf_counter() - t0, 1),
                    "cpu_s": round(usage.ru_utime + usage.ru_stime, 1),
                    "peak_rss_gb": round(usage.ru_maxrss * 1024 / 1e9, 3),
                    "load_before": round(load, 2),
                }
            )
            log.info("%s", rows[-1])
        shutil.rmtree(folder, ignore_errors=True)
    df = pd.DataFrame(rows)
    print(df.to_string(index=False))
    for mode, g in df.groupby("mode", sort=False):
        if g["hours"].nunique() > 1:
            k = np.polyfit(np.log(g["hours"]), np.log(g["peak_rss_gb"]), 1)[0]
            c = np.polyfit(np.log(g["hours"]), np.log(g["cpu_s"]), 1)[0]
            print(f"{mode}: growth exponent peak RSS {k:.2f}, CPU {c:.2f}")


if __name__ == "__main__":
    main()
