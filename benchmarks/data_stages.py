"""Scaling of the per-session data stages (generate, validate, label) from 1 to 2 worker processes.

Run: ``.venv/bin/python benchmarks/data_stages.py [--root ROOT] [hydra overrides]`` (``profile=demo`` by
default, e.g. ``--root /tmp/exp/out world.hours=18`` for an 18 h demo world built before). validate and
label read the finished generate and validate artifacts of that config under the root (built there first,
untimed, when missing) and write only into a temporary folder, so a finished run is reused read-only.
Each stage runs its own plan (``e2e_scale.stages._shards``) with ``<stage>.workers=1`` and then ``=2`` on
the same units, and prints sessions/s of each and their ratio, with the 1-minute load average before each
run (the machine is shared: a ratio measured while other processes hold the cores means little).

``--generate-share`` / ``--label-share`` time a prefix of the units (whole regions or maps first, in the
stages' own order), so the benchmark stays in minutes on 2 cores; validate always checks the whole folder.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import pandas as pd

from e2e_scale.errors import UserError
from e2e_scale.markdown import markdown_table
from e2e_scale.stages import generate, label, registry, validate
from e2e_scale.stages._shards import Plan, run_span
from e2e_scale.stages.registry import artifact_for
from e2e_scale.study import compose
from e2e_scale.training.hardware import facts_line, machine_facts


def composed(stage: str, overrides: list[str]):
    return compose(overrides, stage)


def make_plan(stage: str, cfg) -> Plan:
    artifact = artifact_for(stage, cfg)
    if stage == "generate":
        return generate.plan(cfg, artifact)
    if stage == "validate":
        return validate.plan(cfg, artifact, artifact_for("generate", cfg).require())
    validated = registry.read("validate", cfg)
    return label.plan(cfg, artifact, validated, validated.usable_source())


def sessions_in(stage: str, plan: Plan, span: range) -> int:
    """Sessions a span covers: units are sessions (generate), (map, session) pairs (label), or maps and
    sessions (validate: its progress sizes count maps too, so count its session units)."""
    if stage == "validate":
        return sum(1 for i in span if plan.units.keys[i] == "sessions" and plan.units.sizes[i])
    return len(span)


def time_stage(stage: str, overrides: list[str], workers: int, share: float, scratch: Path) -> dict:
    cfg = composed(stage, [*overrides, f"{stage}.workers={workers}"])
    plan = make_plan(stage, cfg)
    n = len(plan.units)
    span = range(0, max(1, round(n * share)) if n else 0)
    out = Path(tempfile.mkdtemp(prefix=f"{stage}-w{workers}-", dir=scratch))
    load = os.getloadavg()[0]
    started = time.perf_counter()
    results = run_span(plan, span, out)
    parallel = time.perf_counter() - started
    plan.finish(results, out)
    seconds = time.perf_counter() - started
    shutil.rmtree(out, ignore_errors=True)
    sessions = sessions_in(stage, plan, span)
    return {
        "sessions": sessions,
        "seconds": seconds,
        "parallel_s": parallel,
        "sessions_per_s": sessions / seconds,
        "load_before": load,
        "load_after": os.getloadavg()[0],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--root", default="outputs", help="paths.root holding (or getting) the inputs")
    ap.add_argument("--stages", default="generate,validate,label")
    ap.add_argument("--generate-share", type=float, default=0.35, help="share of the sessions generated")
    ap.add_argument("--label-share", type=float, default=0.5, help="share of the (map, session) units")
    ap.add_argument("--scratch", default=None, help="where outputs go (a temporary folder by default)")
    ap.add_argument("overrides", nargs="*", help="Hydra overrides, e.g. world.hours=18")
    args = ap.parse_args()
    print(f"machine: {facts_line(machine_facts(threads=1))}; load average (1 min) {os.getloadavg()[0]:.1f}")
    overrides = ["profile=demo", f"paths.root={args.root}", *args.overrides]
    scratch = Path(tempfile.mkdtemp(prefix="data-stages-", dir=args.scratch))
    shares = {"generate": args.generate_share, "validate": 1.0, "label": args.label_share}
    print(f"cores: {os.cpu_count()}, load average before: {', '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print(f"config: {' '.join(overrides)}")
    rows = []
    try:
        stages = args.stages.split(",")
        if "validate" in stages or "label" in stages:  # the inputs, untimed: a no-op when finished
            generate.STAGE.run(composed("generate", overrides))
        if "label" in stages:
            validate.STAGE.run(composed("validate", overrides))
        for stage in stages:
            one = time_stage(stage, overrides, 1, shares[stage], scratch)
            two = time_stage(stage, overrides, 2, shares[stage], scratch)
            rows.append(
                {
                    "stage": stage,
                    "sessions": one["sessions"],
                    "1 worker [s]": round(one["seconds"], 1),
                    "1 worker [sessions/s]": round(one["sessions_per_s"], 3),
                    "2 workers [s]": round(two["seconds"], 1),
                    "2 workers [sessions/s]": round(two["sessions_per_s"], 3),
                    "ratio 2/1": round(two["sessions_per_s"] / one["sessions_per_s"], 2),
                    "serial finish [s] (1 / 2)": (
                        f"{one['seconds'] - one['parallel_s']:.1f} / {two['seconds'] - two['parallel_s']:.1f}"
                    ),
                    "load 1 min (before 1 / before 2 / after)": (
                        f"{one['load_before']:.2f} / {two['load_before']:.2f} / {two['load_after']:.2f}"
                    ),
                }
            )
            print(markdown_table(pd.DataFrame(rows[-1:])), flush=True)
    except UserError as err:
        sys.exit(f"data_stages: {err}")
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    print("\n" + markdown_table(pd.DataFrame(rows)))
    print(f"load average after: {', '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
