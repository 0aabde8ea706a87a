"""Memory and time of `e2e-scale import` against the hours: 10 / 100 / 1,000 h through
``format=gnss`` and ``format=commonroad``.

Fixtures are made on the fly in a temp folder. GNSS: traces at 1 Hz of 30 min each (a slow curve with
speed and course), plus, from 100 h on, one huge trace holding a third of the hours (at 1,000 h a single
file of 12 M states), as a fleet's long recordings are; ``gnss-10hz-file``: all the hours in one trace at
10 Hz (at 333 h, 12 M fixes and states in one file); ``--huge N``: N Parquet traces of 12 M fixes at
10 Hz each (333 h a file), imported on their own (the row's hours are theirs). CommonRoad: copies of the
freeway scenario at NGSIM US-101's scale (tests/_commonroad_fixture.py: 100 cars of up to 40 s at 10 Hz,
~0.75 h of states a file). Each import runs as its own CLI process (``importer.workers`` as configured);
its wall time, user+system CPU time and peak RSS come from ``os.wait4`` (the largest of the process and
its workers), and the growth exponents are the slopes of log(figure) over log(hours).

    .venv/bin/python benchmarks/import_scale.py [--hours 10,100] [--out x.json]
        [--formats gnss,gnss-10hz-file,commonroad] [--huge 1,3]
"""

from __future__ import annotations

import argparse
import json
import logging
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))  # the fixtures' writers
sys.path.insert(0, str(Path(__file__).resolve().parent))
from scale import cli_command, growth_exponent, run_child  # noqa: E402

log = logging.getLogger("import_scale")

TRACE_S = 1800.0  # one ordinary GNSS trace [s]
HUGE_SHARE = 1 / 3  # share of the hours in one huge trace, from HUGE_FROM_H on [-]
HUGE_FROM_H = 100.0  # pools this large get a huge trace [h]
HUGE_FIXES = 12_000_000  # fixes (and states) in one huge trace of --huge [fixes]
FREEWAY_H = 0.75  # hours of states in one freeway scenario (~27,000 states at 10 Hz) [h]


def _trace(path: Path, seconds: float, k: int, hz: float = 1.0) -> None:
    """A trace of ``seconds`` at ``hz`` on a slow circle (400 m radius), written in pieces of 1 M fixes
    (CSV, or Parquet where ``path`` ends so: a file of millions of fixes written in seconds)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from e2e_scale.geo.frames import EARTH_RADIUS_M

    step = 1_000_000 / hz
    writer = None
    for i, start in enumerate(np.arange(0.0, seconds, step)):
        t = np.arange(start * hz, min(seconds, start + step) * hz) / hz
        a = t / 300.0 + k
        lat = 48.0 + k * 0.001 + np.degrees(400 * np.sin(a) / EARTH_RADIUS_M)
        lon = 11.0 + np.degrees(400 * np.cos(a) / (EARTH_RADIUS_M * np.cos(np.radians(48.0))))
        course = (np.degrees(-a) + 360.0) % 360.0
        df = pd.DataFrame({"time_s": 1.7e9 + t, "lat": lat, "lon": lon, "speed_mps": 4 / 3, "course": course})
        if path.suffix == ".parquet":
            table = pa.Table.from_pandas(df, preserve_index=False)
            writer = writer or pq.ParquetWriter(path, table.schema)
            writer.write_table(table)
        else:
            df.to_csv(path, index=False, mode="w" if i == 0 else "a", header=i == 0, float_format="%.8f")
    if writer is not None:
        writer.close()


def gnss_fixture(folder: Path, hours: float) -> list[str]:
    folder.mkdir(parents=True)
    left = hours * 3600.0
    if hours >= HUGE_FROM_H:
        huge = left * HUGE_SHARE
        _trace(folder / "huge_000.csv", huge, 0)
        left -= huge
    for k in range(int(np.ceil(left / TRACE_S))):
        _trace(folder / f"trace_{k:05d}.csv", min(TRACE_S, left - k * TRACE_S), k + 1)
    return ["format=gnss", f"source={folder}"]


def gnss_10hz_file_fixture(folder: Path, hours: float) -> list[str]:
    """All the hours in one trace at 10 Hz: as many fixes as states (333 h: 12 M of each)."""
    folder.mkdir(parents=True)
    _trace(folder / "huge_10hz.csv", hours * 3600.0, 0, hz=10.0)
    return ["format=gnss", f"source={folder}"]


def commonroad_fixture(folder: Path, hours: float) -> list[str]:
    import _commonroad_fixture as crf

    folder.mkdir(parents=True)
    first = folder / "USA_US101-1_1_T-1.xml"
    crf.write_freeway(first, dt=0.1)
    for k in range(2, max(1, round(hours / FREEWAY_H)) + 1):
        shutil.copy(first, folder / f"USA_US101-{k}_1_T-1.xml")
    return ["format=commonroad", f"source={folder}"]


def gnss_huge_fixture(folder: Path, files: float) -> list[str]:
    """``files`` traces of :data:`HUGE_FIXES` fixes at 10 Hz each (Parquet): as many states in one unit."""
    folder.mkdir(parents=True)
    for k in range(int(files)):
        _trace(folder / f"huge_{k:02d}.parquet", HUGE_FIXES / 10.0, k, hz=10.0)
    return ["format=gnss", f"source={folder}"]


FIXTURES = {"gnss": gnss_fixture, "gnss-10hz-file": gnss_10hz_file_fixture, "commonroad": commonroad_fixture}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--hours", default="10,100", help="pool sizes [h], comma-separated")
    p.add_argument("--formats", default="gnss,commonroad")
    p.add_argument("--out", type=Path, default=None, help="write the rows as JSON here too")
    p.add_argument(
        "--huge", default="", help="also import N traces of 12 M fixes at 10 Hz each (comma-separated N's)"
    )
    args = p.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    from e2e_scale.training.hardware import facts_line, machine_facts

    log.info("machine: %s", facts_line(machine_facts()))
    rows = []
    cases = [(fmt, float(h)) for fmt in args.formats.split(",") if fmt for h in args.hours.split(",")]
    cases += [("gnss-huge", float(n)) for n in args.huge.split(",") if n]
    for fmt, hours in cases:
        with tempfile.TemporaryDirectory(prefix=f"import-scale-{fmt}-") as tmp:
            root = Path(tmp)
            if fmt == "gnss-huge":  # ``hours`` is the count of huge files here
                fmt_args = gnss_huge_fixture(root / "src", hours)
                hours = hours * HUGE_FIXES / 10.0 / 3600.0
            else:
                fmt_args = FIXTURES[fmt](root / "src", hours)
            cmd = cli_command("import", [*fmt_args, f"paths.root={root / 'store'}"])
            r = run_child(cmd, root / "import.log")
            manifest = next((root / "store" / "import").glob("*/manifest.json"), None)
            got = json.loads(manifest.read_text()).get("summary", {}) if manifest else {}
            if r["rc"]:
                sys.stderr.write("".join((root / "import.log").read_text().splitlines(keepends=True)[-20:]))
            row = {"format": fmt, "hours": hours, **r, "states": got.get("ego_states")}
            rows.append(row)
            log.info(
                "%-10s %7g h: wall %7.1f s  cpu %7.1f s  peak RSS %5.2f GB  states %s  (load %.2f -> %.2f)%s",
                fmt,
                hours,
                r["wall_s"],
                r["cpu_s"],
                r["peak_rss_gb"],
                row["states"],
                r["load_before"],
                r["load_after"],
                "" if r["rc"] == 0 else f"  FAILED rc={r['rc']}",
            )
    for fmt in dict.fromkeys(r["format"] for r in rows):
        ok = [r for r in rows if r["format"] == fmt and r["rc"] == 0]
        hs = [r["hours"] for r in ok]
        exps = {k: growth_exponent(hs, [r[k] for r in ok]) for k in ("wall_s", "cpu_s", "peak_rss_gb")}
        log.info(
            "%s growth exponents over %s h: %s",
            fmt,
            ", ".join(f"{h:g}" for h in hs),
            ", ".join(f"{k} {'-' if e is None else f'{e:.2f}'}" for k, e in exps.items()),
        )
    if args.out:
        args.out.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
