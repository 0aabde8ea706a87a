"""The store's own cost: `e2e-scale status` and a no-op `e2e-scale pipeline` on a finished study, and the
source fingerprint of a log folder with many frame files, for this checkout and (optionally) another one.

    .venv/bin/python benchmarks/plumbing.py --root /tmp/demo-root               # a finished `make demo` root
    .venv/bin/python benchmarks/plumbing.py --root /tmp/demo-root --baseline-src ../old/src \
        --baseline-root /tmp/old-demo-root --frames 100000 --profile test --overrides "train.max_steps=3"

Each command runs as a subprocess, as a user types it, ``--repeat`` times (the best is reported). With
``--baseline-src`` (another checkout's ``src``) the same commands run on that code too, on
``--baseline-root`` (a root that code finished; default ``--root``), and the table gives baseline / this.
``--frames N`` builds a log folder with N frame files (the world's tables and N tiny files under
``frames/``) and times ``status source=<it>``: every lookup of validate's key fingerprints that folder,
so this is what a real fleet folder costs the plumbing.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from e2e_scale.training.hardware import facts_line, machine_facts

REPO = Path(__file__).resolve().parents[1]


def timed(cmd: list[str], src: Path, repeat: int) -> tuple[float, str]:
    """Best wall time of ``cmd`` over ``repeat`` runs with ``src`` first on the path; its last output."""
    env = {**os.environ, "PYTHONPATH": str(src)}
    best, out = float("inf"), ""
    for _ in range(repeat):
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=REPO)
        best = min(best, time.perf_counter() - t0)
        out = proc.stdout + proc.stderr
        if proc.returncode != 0:
            raise SystemExit(f"{' '.join(cmd)} failed with {src}:\n{out[-2000:]}")
    return best, out


def fleet_folder(world: Path, frames: int, scratch: Path) -> Path:
    """A log folder: the world's tables and maps, plus ``frames`` tiny files in 1,000-file folders."""
    logs = scratch / "fleet-logs"
    shutil.copytree(world, logs, ignore=shutil.ignore_patterns("frames", "manifest.json", "COMPLETE"))
    for i in range(frames):
        folder = logs / "frames" / f"{i // 1000:05d}"
        if i % 1000 == 0:
            folder.mkdir(parents=True, exist_ok=True)
        (folder / f"{i:08d}.jpg").write_bytes(b"\xff\xd8\xff")
    return logs


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--root", type=Path, required=True, help="a finished study root (make demo's outputs)")
    ap.add_argument("--profile", default="demo")
    ap.add_argument("--baseline-src", type=Path, help="another checkout's src/ to compare with")
    ap.add_argument("--baseline-root", type=Path, help="the study root the baseline code finished")
    ap.add_argument("--frames", type=int, default=0, help="also time a log folder of this many frame files")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--overrides", default="", help="more overrides of the study, space-separated")
    args = ap.parse_args()
    print(f"machine: {facts_line(machine_facts(threads=1))}; load average (1 min) {os.getloadavg()[0]:.1f}")
    cli = [sys.executable, "-m", "e2e_scale.cli"]
    extra = args.overrides.split() if args.overrides else []

    def study(root: Path) -> list[str]:
        return [f"profile={args.profile}", f"paths.root={root}", *extra]

    base_root = args.baseline_root or args.root
    cases = {  # name -> (this code's command, the baseline's)
        "status": ([*cli, "status", *study(args.root)], [*cli, "status", *study(base_root)]),
        "pipeline (no-op)": ([*cli, "pipeline", *study(args.root)], [*cli, "pipeline", *study(base_root)]),
        "--help": ([*cli, "--help"], [*cli, "--help"]),
    }
    scratch = Path(tempfile.mkdtemp(prefix="plumbing-"))
    try:
        if args.frames:
            worlds = sorted(args.root.glob(f"generate/{args.profile}-*"))
            if not worlds:
                raise SystemExit(f"no generate artifact under {args.root}/generate to copy tables from")
            t0 = time.perf_counter()
            logs = fleet_folder(worlds[0], args.frames, scratch)
            print(f"built a log folder with {args.frames:,} frame files in {time.perf_counter() - t0:.1f} s")
            cmd = [*cli, "status", *study(scratch / "root"), f"source={logs}"]
            cases[f"status source=<{args.frames:,} frames>"] = (cmd, cmd)
        sources = {"this": REPO / "src"}
        if args.baseline_src:
            sources["baseline"] = args.baseline_src.resolve()
        print(f"machine: {_cpu()}; best of {args.repeat}")
        header = "| command | this [s] |" + (" baseline [s] | baseline / this |" if args.baseline_src else "")
        print(header)
        print("|---" * (header.count("|") - 1) + "|")
        for name, (cmd, base_cmd) in cases.items():
            this, out = timed(cmd, sources["this"], args.repeat)
            if name == "pipeline (no-op)" and "nothing to do" not in out:
                print(f"  note: the no-op pipeline built something with this code:\n{out[-1500:]}")
            row = f"| {name} | {this:.2f} |"
            if args.baseline_src:
                base, _ = timed(base_cmd, sources["baseline"], args.repeat)
                row += f" {base:.2f} | {base / this:.2f}x |"
            print(row)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


def _cpu() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                amx = "amx_tile" in Path("/proc/cpuinfo").read_text()
                return (
                    f"{line.split(':', 1)[1].strip()}, {os.cpu_count()} cores, AMX {'yes' if amx else 'no'}"
                )
    except OSError:
        pass
    return "unknown CPU"


if __name__ == "__main__":
    main()
