"""How the data stages' cost grows with the hours of driving: wall, CPU time and peak RSS per stage and size.

Run: ``.venv/bin/python benchmarks/scale.py [--hours 10,100,1000] [--root DIR] [--out scale.json]
[hydra overrides]``. For every size it builds a pose-dense world (``profile=demo world.hours=H
camera.stride=6000``: 10 Hz ego states, one frame per 10 minutes, so the data stages and not the renderer
dominate) and runs generate -> validate -> split -> label -> make-splits, each as its own subprocess of the
CLI, then builds the training samples of one rung (``--rung``, the sample table train builds) in one more
subprocess. Each child's figures come from ``os.wait4``: wall time, user+system CPU time and peak RSS
(``ru_maxrss``: the largest resident set of the child or of any of its worker processes, not their sum).

It prints one table per size and stage, the growth exponent of each figure (the slope of log(figure) over
log(hours), least squares over the sizes: 1.0 grows in proportion to the hours, 0 stays flat), the machine
line (``training/hardware.py``) and the load average around each stage (the machine may be shared). The
figures go to ``--out`` as JSON too: ``e2e-scale plan plan.scale_table=<that file>`` projects them to the
paper's 8,192 h. Every size builds in a fresh folder under ``--root`` (removed afterwards unless
``--keep``), so a finished artifact is never a no-op timing; ``--reuse --stages split,make-splits`` reruns
those stages (``force=true``) on the folders a ``--keep`` run left, e.g. to time a change to them.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

log = logging.getLogger("scale")

STAGES = ("generate", "validate", "split", "label", "make-splits")
STAGES_ORDER = {s: i for i, s in enumerate((*STAGES, "samples"))}
SAMPLES = "samples"
POSE_DENSE = ("profile=demo", "camera.stride=6000")


def cli_command(stage: str, overrides: list[str]) -> list[str]:
    """The CLI as a child process of this interpreter (so PYTHONPATH and the venv carry over)."""
    return [sys.executable, "-m", "e2e_scale.cli", stage, *overrides]


def samples_command(overrides: list[str], rung: str) -> list[str]:
    return [sys.executable, str(Path(__file__).resolve()), "--child-samples", rung, *overrides]


def run_child(cmd: list[str], log_path: Path) -> dict:
    """Run ``cmd`` to completion; its wall [s], CPU [s] and peak RSS [GB] from ``os.wait4``."""
    load = os.getloadavg()[0]
    started = time.perf_counter()
    with open(log_path, "w") as fh:
        proc = subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT)
        _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - started
    proc.returncode = os.waitstatus_to_exitcode(status)
    return {
        "rc": proc.returncode,
        "wall_s": wall,
        "cpu_s": usage.ru_utime + usage.ru_stime,
        "peak_rss_gb": usage.ru_maxrss * 1024 / 1e9,  # Linux reports KiB
        "load_before": load,
        "load_after": os.getloadavg()[0],
    }


def growth_exponent(sizes: list[float], values: list[float]) -> float | None:
    """Least-squares slope of log(value) over log(size); None with fewer than two sizes."""
    pairs = [(s, v) for s, v in zip(sizes, values, strict=True) if v > 0]
    if len({s for s, _ in pairs}) < 2:
        return None
    x, y = np.log([s for s, _ in pairs]), np.log([v for _, v in pairs])
    return float(np.polyfit(x, y, 1)[0])


def measure(
    hours: float, root: Path, extra: list[str], rung: str, stages: list[str], on_row=lambda rows: None
) -> list[dict]:
    """Every stage of one size, in order; stops at the first failing stage (its log tail printed).
    ``on_row(rows)`` after every stage (the JSON is written then: a stage that finished counts)."""
    overrides = [*POSE_DENSE, f"world.hours={hours:g}", f"paths.root={root}", *extra]
    rows = []
    for stage in stages:
        cmd = samples_command(overrides, rung) if stage == SAMPLES else cli_command(stage, overrides)
        log_path = root / f"{stage}.log"
        root.mkdir(parents=True, exist_ok=True)
        r = run_child(cmd, log_path)
        rows.append({"hours": hours, "stage": stage, **r})
        on_row(rows)
        log.info(
            "%6g h %-11s wall %7.1f s  cpu %7.1f s  peak RSS %5.2f GB  (load %.2f -> %.2f)%s",
            hours,
            stage,
            r["wall_s"],
            r["cpu_s"],
            r["peak_rss_gb"],
            r["load_before"],
            r["load_after"],
            "" if r["rc"] == 0 else f"  FAILED rc={r['rc']}",
        )
        if r["rc"] != 0:
            sys.stderr.write("".join(log_path.read_text().splitlines(keepends=True)[-30:]))
            break
    return rows


def report(rows: list[dict]) -> str:
    """The per-size table and the growth exponents, as markdown."""
    sizes = sorted({r["hours"] for r in rows})
    lines = [
        "| stage | " + " | ".join(f"{h:g} h: wall s, CPU s, peak RSS GB" for h in sizes) + " | "
        "exponent wall | exponent CPU | exponent RSS | wall per hour [s/h] |",
        "|---" * (len(sizes) + 5) + "|",
    ]
    stages = list(dict.fromkeys(r["stage"] for r in rows))
    for stage in stages:
        by = {r["hours"]: r for r in rows if r["stage"] == stage and r["rc"] == 0}
        cells = [
            f"{by[h]['wall_s']:.1f}, {by[h]['cpu_s']:.1f}, {by[h]['peak_rss_gb']:.2f}" if h in by else "-"
            for h in sizes
        ]
        hs = sorted(by)
        exps = [growth_exponent(hs, [by[h][k] for h in hs]) for k in ("wall_s", "cpu_s", "peak_rss_gb")]
        per_hour = ", ".join(f"{by[h]['wall_s'] / h:.2f}" for h in hs)
        lines.append(
            f"| {stage} | "
            + " | ".join(cells)
            + " | "
            + " | ".join("-" if e is None else f"{e:.2f}" for e in exps)
            + f" | {per_hour} |"
        )
    return "\n".join(lines)


def child_samples(rung: str, overrides: list[str]) -> None:
    """Build one rung's training samples the way train does (the frame cache left out)."""
    from e2e_scale.stages import registry
    from e2e_scale.study import compose
    from e2e_scale.training import samples

    cfg = compose([*overrides, f"dataset={rung}"], "train")
    segments = registry.read("make-splits", cfg).rung(str(cfg.dataset.name))
    labelled = registry.read("label", cfg)
    source = registry.read("validate", cfg).usable_source()
    with tempfile.TemporaryDirectory(prefix="scale-samples-") as spill:
        s = samples.build_chunked(
            source,
            lambda ids: labelled.labels(ids, frames_only=True),
            list(cfg.cameras.views),
            segments,
            spill=Path(spill),
        )
        log.info("rung %s: %d samples; left out %s", rung, len(s), s.excluded)


def write_json(path: Path, machine: str, overrides: list[str], rows: list[dict]) -> None:
    path.write_text(
        json.dumps({"machine": machine, "overrides": [*POSE_DENSE, *overrides], "rows": rows}, indent=1)
    )


def main() -> None:
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    if len(sys.argv) > 2 and sys.argv[1] == "--child-samples":
        child_samples(sys.argv[2], sys.argv[3:])
        return
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hours", default="10,100,1000", help="world sizes [h], comma-separated")
    ap.add_argument("--root", default=None, help="scratch folder for the worlds (a temporary one by default)")
    ap.add_argument("--out", default="scale.json", help="JSON file the figures are written to")
    ap.add_argument("--rung", default="8h", help="the rung whose training samples are built ('' to skip)")
    ap.add_argument("--samples-at", default=None, help="build samples only at this size [h] (default: all)")
    ap.add_argument("--stages", default=",".join(STAGES), help="stages to run, in order")
    ap.add_argument("--keep", action="store_true", help="keep each size's folder")
    ap.add_argument(
        "--reuse",
        action="store_true",
        help="run --stages on the folders a --keep run left (force=true: rebuilt, timed afresh)",
    )
    ap.add_argument(
        "--tables",
        nargs="+",
        default=None,
        metavar="JSON",
        help="print the table of earlier --out files (merged; a later file's stage and size wins) and exit",
    )
    ap.add_argument(
        "--merge-to",
        default=None,
        metavar="JSON",
        help="with --tables: also write the merged rows there (src/e2e_scale/logs/scale_measured.json is "
        "the table `e2e-scale plan` projects from by default)",
    )
    ap.add_argument("overrides", nargs="*", help="extra Hydra overrides for every stage")
    args = ap.parse_args()
    if args.tables:
        merged: dict[tuple[float, str], dict] = {}
        machines, overrides = [], []
        for path in args.tables:
            data = json.loads(Path(path).read_text())
            log.info("%s: %s", path, data["machine"])
            machines.append(data["machine"])
            overrides += [o for o in data["overrides"] if o not in overrides and o not in POSE_DENSE]
            merged.update({(r["hours"], r["stage"]): r for r in data["rows"] if r["rc"] == 0})
        rows = sorted(merged.values(), key=lambda r: (r["hours"], STAGES_ORDER.get(r["stage"], 99)))
        sys.stdout.write(report(rows) + "\n")
        if args.merge_to:
            if len(set(machines)) > 1:
                log.warning("merging tables of different machines: %s", sorted(set(machines)))
            write_json(Path(args.merge_to), machines[-1], overrides, rows)
            log.info("merged table written to %s", args.merge_to)
        return

    from e2e_scale.training.hardware import facts_line, machine_facts

    sizes = [float(h) for h in args.hours.split(",") if h]
    scratch = Path(args.root) if args.root else Path(tempfile.mkdtemp(prefix="e2e-scale-"))
    machine = facts_line(machine_facts())
    log.info("machine: %s", machine)
    log.info("load average before: %s", ", ".join(f"{x:.2f}" for x in os.getloadavg()))
    rows: list[dict] = []
    for h in sizes:
        stages = [s for s in args.stages.split(",") if s]  # --stages '': the samples only
        if args.rung and (args.samples_at is None or float(args.samples_at) == h):
            stages.append(SAMPLES)
        folder = scratch / f"{h:g}h"
        extra = list(args.overrides)
        if args.reuse:
            extra.append("force=true")
        else:
            shutil.rmtree(folder, ignore_errors=True)
        done = list(rows)
        rows += measure(
            h,
            folder,
            extra,
            args.rung,
            stages,
            lambda size_rows, done=done: write_json(
                Path(args.out), machine, list(args.overrides), done + size_rows
            ),
        )
        if not (args.keep or args.reuse):
            shutil.rmtree(folder, ignore_errors=True)
        write_json(
            Path(args.out), machine, list(args.overrides), rows
        )  # after every size: a partial run counts
    table = report(rows)
    sys.stdout.write(f"\nmachine: {machine}\nconfig: {' '.join(POSE_DENSE)} {' '.join(args.overrides)}\n\n")
    sys.stdout.write(table + "\n")
    log.info("figures written to %s", args.out)


if __name__ == "__main__":
    main()
