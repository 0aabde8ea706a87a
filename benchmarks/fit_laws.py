"""`fit-laws`: accuracy of the estimators and rules on many learning curves, and speed of the analysis.

Run with ``.venv/bin/python benchmarks/fit_laws.py [--part accuracy|speed|all]``.

Accuracy (:mod:`e2e_scale.laws.benchmark`): every family M1-M4 at a few parameter sets with log-normal
noise at 0.5, 1, 2 and 4 %, ``--draws`` draws each, plus the paper's all-actions FDE (Table 4's 8-point
law, Table 1's measured 4,096 and 8,192 h); each fitted on the first 8 rungs and scored by the RMSLE at
the last 2. Prints the mean per estimator and per rule (select, average, always-M4). Target: average at
least as good as the better of select and always-M4 over all curves.

Speed: 2 backbones x 4 scenarios x 3 metrics on a 10-rung ladder (16-8192 h) generated
from the paper's parameters, with 1,000 bootstrap replicates per fit; it covers every protocol step plus
the tables, figures and report on disk. Target: <= 60 s. Single-fit times are medians over repeated fits
of a 10-point curve.
"""

from __future__ import annotations

import argparse
import logging
import os

os.environ.setdefault("OMP_NUM_THREADS", "1")  # one fit is tiny: BLAS threads only contend
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from e2e_scale.laws import benchmark, fit, get
from e2e_scale.laws.analyses import ProtocolSettings, run_protocol
from e2e_scale.laws.bootstrap import BootstrapSpec
from e2e_scale.laws.data import build_curves, validate_points
from e2e_scale.laws.report import write_report
from e2e_scale.laws.synthetic import paper_like_points
from e2e_scale.training.hardware import facts_line, machine_facts

TARGET_S = 60.0
CURVES = {  # one 10-point curve per estimator, from the paper's parameters (M4: saturating both ends)
    "M1": {"beta": 2.0, "c": -0.2},
    "M2": {"beta": 1.9488, "c": -0.3486, "eps_inf": 0.8103},
    "M3": {"beta": 1.365, "c": 0.110, "gamma": 0.0004},
    "M4": {"beta": 50.0, "c": -1.0, "eps_inf": 0.5, "eps_0": 1.5, "alpha": 1.0},
}


def single_fits(repeats: int) -> dict[str, float]:
    hours = 16.0 * 2.0 ** np.arange(10)
    rng = np.random.default_rng(0)
    out = {}
    for name, params in CURVES.items():
        est = get(name)
        y = est.predict(est.theta(params), hours) * np.exp(rng.normal(0, 0.01, hours.size))
        fit(name, hours, y)  # warm-up
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            fit(name, hours, y)
            times.append(time.perf_counter() - t0)
        out[name] = statistics.median(times)
    return out


def accuracy(draws: int, seed: int, save: str | None) -> None:
    curves = benchmark.family_curves(draws=draws, seed=seed) + benchmark.paper_curves()
    t0 = time.perf_counter()
    table = benchmark.run(curves)
    means = benchmark.summary(table)
    print(f"held-out RMSLE (last 2 of 10 rungs), {len(curves)} curves, {time.perf_counter() - t0:.0f} s:")
    print(means.to_string(float_format=lambda v: f"{v:.4f}"))
    for by in ("family", "noise"):
        print(f"by {by} (nan: the paper's curve):")
        print(benchmark.summary(table, by).to_string(float_format=lambda v: f"{v:.4f}"))
    if save:
        table.to_csv(save, index=False)
    overall = means.loc["all curves"]
    better = min(overall["select"], overall["always-M4"])
    verdict = "met" if overall["average"] <= better else "MISSED"
    print(f"target average <= min(select, always-M4) = {better:.4f}: {overall['average']:.4f}, {verdict}")


def speed(args: argparse.Namespace) -> None:
    fits = single_fits(args.repeats)
    print("single fit (10 points, full grid of starts), median:")
    for name, s in fits.items():
        print(f"  {name}: {s * 1000:7.1f} ms  ({len(get(name).starts(np.ones(1) * 16, np.ones(1)))} starts)")

    points = paper_like_points(
        backbones=("rn18", "rn50"), metrics=("fde", "ade", "mr"), seeds=args.seeds, noise=0.01, seed=1
    )
    settings = ProtocolSettings(bootstrap=BootstrapSpec(replicates=args.replicates))
    t0 = time.perf_counter()
    curves, _ = build_curves(validate_points(points))
    analysis = run_protocol(curves, settings, progress=False)
    t_protocol = time.perf_counter() - t0
    with tempfile.TemporaryDirectory() as tmp:
        write_report(
            analysis, settings, Path(tmp), {"input": "benchmark", "rows": len(points), "curves": len(curves)}
        )
    t_total = time.perf_counter() - t0
    n_rows = sum(len(df) for df in analysis.tables.values())
    print(
        f"whole analysis: {len(curves)} curves, {args.replicates} replicates, {args.seeds} seed(s): "
        f"{t_total:.1f} s (protocol and bootstrap {t_protocol:.1f} s, tables/figures/report "
        f"{t_total - t_protocol:.1f} s); {n_rows} table rows"
    )
    print(f"target <= {TARGET_S:.0f} s: {'met' if t_total <= TARGET_S else 'MISSED'}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--part", choices=("accuracy", "speed", "all"), default="all", help="what to measure")
    ap.add_argument("--draws", type=int, default=3, help="accuracy: noise draws per parameter set and level")
    ap.add_argument("--seed", type=int, default=1, help="accuracy: seed of the noise")
    ap.add_argument("--save", default=None, help="accuracy: write the per-curve table to this CSV")
    ap.add_argument("--replicates", type=int, default=1000, help="speed: bootstrap replicates per fit")
    ap.add_argument("--seeds", type=int, default=1, help="speed: seeds per curve")
    ap.add_argument("--repeats", type=int, default=20, help="speed: repeats of each single fit")
    args = ap.parse_args()
    print(f"machine: {facts_line(machine_facts(threads=1))}; load average (1 min) {os.getloadavg()[0]:.1f}")
    logging.basicConfig(level=logging.ERROR)
    if args.part in ("accuracy", "all"):
        accuracy(args.draws, args.seed, args.save)
    if args.part in ("speed", "all"):
        speed(args)


if __name__ == "__main__":
    main()
