"""Is import ever the slowest data stage? Each importer's fixture, imported and taken on
through validate, split and label, every stage's states per CPU-second side by side.

Each stage runs as a user runs it (``e2e-scale <stage> format=... source=...`` in this process, one
worker, ``profile=test``'s split ratios so a small fixture splits), on the fixtures of
``benchmarks/import.py`` at two sizes (``--repeat`` chains each, the least CPU s of each stage), after one
untimed chain on the smallest (the process's imports).
A CLI call has a fixed cost (composing the config, fingerprinting
the source, the manifest: ~0.1-0.5 s, whatever the data), which at fixture size is most of every stage;
so the figure compared is the **marginal** rate, the states added between the two sizes over the CPU s
they added: what 10 -> 100 -> 1,000 h costs per state. CPU s are this process's and its children's
(``stages._runner.cpu_seconds``: robust to other load, not to a slower core). The last columns: the
slowest of validate, split and label, and import's speed over it (>= 1: import is not the slowest);
below, for nuscenes, trajdata and commonroad, the share of import's CPU s inside the dataset's own reader
(the devkit's ``NuScenes()`` loading its tables, trajdata's ``UnifiedDataset`` filling its cache on this
first read, commonroad-io's ``CommonRoadFileReader.open``) and the marginal rate of the rest;
"fast": the stage's added CPU s were within the noise of a call (0.15 s), too fast to rate at that size.

    .venv/bin/python benchmarks/import_stages.py [--formats av2,nuscenes-dense,...] [--scales 4,16] [--fresh]

``--fresh`` runs each stage in its own process instead, as a shell runs them (each call's imports add
~2-3 s, which the marginal rate cancels): a long-lived process that wrote the fixtures and ran the stages
before is not a user's, and on a machine with dear page faults the two differ.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))
sys.path.insert(0, str(REPO / "tests"))

from e2e_scale import cli  # noqa: E402
from e2e_scale.stages._runner import cpu_seconds  # noqa: E402
from e2e_scale.training.hardware import facts_line, machine_facts  # noqa: E402

bench = importlib.import_module("import")  # benchmarks/import.py: the fixtures' writers
STAGES = ("import", "validate", "split", "label")
NOISE_S = 0.15  # a CLI call's CPU s vary by about this much between runs of the same size [s]
ONE_WORKER = ["importer.workers=1", "validate.workers=1", "split.workers=1", "label.workers=1"]


#: the dataset's own reader inside an import, timed apart: (module, class, method) per format
VENDOR_READERS = {
    "nuscenes": ("nuscenes.nuscenes", "NuScenes", "__init__"),  # the devkit loading every table
    "trajdata": ("trajdata", "UnifiedDataset", "__init__"),  # trajdata parsing the raw files into its cache
    "commonroad": ("commonroad.common.file_reader", "CommonRoadFileReader", "open"),  # commonroad-io's XML
}
VENDOR_CPU = [0.0]  # CPU s inside the vendor's reader during the current stage
_VENDOR_DEPTH = [0]  # readers calling readers (trajdata's nuScenes reader builds a NuScenes): timed once


def time_vendor_readers() -> None:
    """Wrap each installed vendor reader so its CPU s add up in ``VENDOR_CPU`` (nested calls once)."""
    for module_name, cls_name, method in VENDOR_READERS.values():
        try:
            cls = getattr(importlib.import_module(module_name), cls_name)
        except (ImportError, AttributeError):
            continue
        original = getattr(cls, method)

        def timed(*args, _original=original, **kwargs):
            _VENDOR_DEPTH[0] += 1
            c0 = time.process_time()
            try:
                return _original(*args, **kwargs)
            finally:
                _VENDOR_DEPTH[0] -= 1
                if _VENDOR_DEPTH[0] == 0:
                    VENDOR_CPU[0] += time.process_time() - c0

        setattr(cls, method, timed)


def format_args(name: str, fmt: object, source: Path) -> list[str]:
    """The command line that imports ``source`` as the fixture's format object ``fmt`` says."""
    args = [f"format={fmt.name}", f"source={source}"]
    if getattr(fmt, "cameras", None) is False:  # the benchmark's pose-only imports
        args.append("format.cameras=false")
    if fmt.name == "trajdata":
        args += [f"format.dataset={fmt.dataset}", f"format.cache_dir={fmt.cache_dir}"]
        args += [f"format.origin_lat={fmt.origin_lat}", f"format.origin_lon={fmt.origin_lon}"]
    return args


FRESH = [False]  # --fresh: each stage in its own process, as a user's shell runs it


def run_stage(stage: str, common: list[str]) -> None:
    """``e2e-scale <stage> <common>``: in this process, or with ``--fresh`` in a new one (its CPU s count
    as a child's; the dataset's reader is then not timed apart)."""
    if FRESH[0]:
        cmd = [sys.executable, "-m", "e2e_scale.cli", stage, *common]
        status = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL).returncode
    else:
        try:
            status = cli.main([stage, *common])
        except SystemExit as exc:
            status = exc.code
    if status not in (0, None):
        raise RuntimeError(f"e2e-scale {stage} {' '.join(common)} exited {status}")


def run_chain(name: str, scale: int, tmp: Path) -> tuple[int, dict[str, float]]:
    """Ego states imported and the CPU s of each stage, for the fixture ``name`` at ``scale``."""
    import pandas as pd

    from _import_helpers import artifact

    fmt, source = bench.SOURCES[name](tmp / f"{name}-{scale}" / "src", scale)
    root = tmp / f"{name}-{scale}" / "root"
    common = [*format_args(name, fmt, source), f"paths.root={root}", "profile=test", *ONE_WORKER]
    cpu: dict[str, float] = {}
    for stage in STAGES:
        VENDOR_CPU[0] = 0.0
        c0 = cpu_seconds()
        run_stage(stage, common)
        cpu[stage] = cpu_seconds() - c0
        if stage == "import":
            cpu["vendor"] = VENDOR_CPU[0]
    log_dir = artifact(root, "import")  # the import artifact is a log folder
    states = len(pd.read_parquet(log_dir / "ego_states.parquet", columns=["session_id"]))
    return states, cpu


def best_chain(name: str, scale: int, tmp: Path, repeat: int) -> tuple[int, dict[str, float]]:
    """``run_chain`` ``repeat`` times (each in its own folder): each stage's least CPU s (the reader's CPU
    s: of the import with the least)."""
    runs = [run_chain(name, scale, tmp / f"run{k}") for k in range(repeat)]
    best = {s: min(r[1][s] for r in runs) for s in STAGES}
    quickest_import = min(runs, key=lambda r: r[1]["import"])[1]
    best["vendor"] = quickest_import["vendor"]  # the reader's share within that one import
    return runs[0][0], best


def fmt_name(fixture: str) -> str:
    """The format a fixture imports as (nuscenes-dense -> nuscenes)."""
    return fixture.split("-")[0]


def _rate(rate: float) -> str:
    return "fast" if rate == float("inf") else f"{rate:,.0f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--formats", default=",".join(bench.SOURCES))
    parser.add_argument("--scales", default="4,16", help="two fixture sizes (multiples)")
    parser.add_argument("--repeat", type=int, default=2, help="chains per size; each stage's least CPU s")
    parser.add_argument(
        "--fresh", action="store_true", help="each stage in its own process (its imports counted, ~2-3 s)"
    )
    args = parser.parse_args()
    FRESH[0] = args.fresh
    logging.basicConfig(level=logging.WARNING)
    logging.getLogger("e2e_scale").setLevel(logging.WARNING)
    small, large = (int(s) for s in args.scales.split(","))
    time_vendor_readers()
    print(facts_line(machine_facts()))
    head = f"{'importer':<16}{'states':>16}" + "".join(f"{s + ' CPU s':>17}" for s in STAGES)
    print(head + f"{'slowest other':>15}{'import / it':>13}")
    with tempfile.TemporaryDirectory(prefix="e2e-import-stages-") as tmp:
        for name in args.formats.split(","):
            try:
                run_chain(name, 1, Path(tmp) / "warm-up")  # untimed: the process's imports, first loads
                (s0, c0), (s1, c1) = (best_chain(name, k, Path(tmp), args.repeat) for k in (small, large))
            except Exception as err:  # an optional package missing: say so, go on
                print(f"{name:<16}  skipped: {type(err).__name__}: {err}")
                continue
            cells = "".join(f"{c0[s]:>8.2f} ->{c1[s]:>6.2f}" for s in STAGES)
            print(f"{name:<16}{s0:>7} ->{s1:>7}{cells}")
            added = {s: c1[s] - c0[s] for s in STAGES}
            # a stage whose added CPU s is within the calls' noise is fast beyond measuring here: "fast"
            rate = {s: (s1 - s0) / added[s] if added[s] > NOISE_S else float("inf") for s in STAGES}
            slowest = min(("validate", "split", "label"), key=rate.get)
            marginal = "".join(f"{_rate(rate[s]):>17}" for s in STAGES)
            ratio = rate["import"] / rate[slowest] if rate[slowest] < float("inf") else float("nan")
            print(f"{'  marginal/s':<16}{s1 - s0:>16}{marginal}{slowest:>15}{ratio:>12.1f}x")
            if c1["vendor"] > 0:
                rest = c1["import"] - c1["vendor"] - c0["import"] + c0["vendor"]
                own = (s1 - s0) / rest if rest > NOISE_S else float("inf")
                print(
                    f"{'':<16}  the dataset's reader ({'.'.join(VENDOR_READERS[fmt_name(name)][1:])}): "
                    f"{c1['vendor'] / c1['import']:.0%} of import's CPU s at {s1} states; the rest of the "
                    f"import {_rate(own)} states/s/core (marginal)"
                )


if __name__ == "__main__":
    main()
