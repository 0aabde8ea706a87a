"""Why the trained models leave the road in closed loop: where failures leave it, the curvature their
predicted paths carry, and the oracle's controller sweep.

For each rung given, on the study's trained run (found through the artifact store, as closed-loop does):
- MDBF with its Poisson interval at each pure-pursuit look-ahead time (the controller's sensitivity on the
  model's own predicted paths), beside a straight-ahead planner and the oracle;
- where the failures left the road (outside / inside of the curve, straight road);
- the predicted path's curvature against the true path's on the same frames of the oracle's drive (slope,
  correlation) and the lateral error at 1 s and 3 s there;
- MDBF of the oracle's path with its lateral part scaled by 0.2 ... 1 (what a curvature slope buys);
- the return-to-centre probe: the planned lateral position at 3 s when the ego is rendered off the centre;
and once: the oracle's controller sweep (look-ahead x speed), and the curvature of the rings driven at the
configured ring size beside 0.4 (the former default).

    .venv/bin/python benchmarks/closed_loop_diagnosis.py --root /tmp/cl-demo --rungs 0.0625h,8h
    .venv/bin/python benchmarks/closed_loop_diagnosis.py --root R --rungs 8h --lookahead 1,2,3 \\
        --override closed_loop.ring_scale=0.4          # the rings of the former default

Prints figures only (no artifact is written); the header names the machine and its load.
"""

from __future__ import annotations

import argparse
import logging
import os
import time

import numpy as np
import pandas as pd
import torch

from e2e_scale.sim import diagnosis as dg
from e2e_scale.sim.mdbf import mdbf
from e2e_scale.sim.policies import ModelPolicy, OraclePolicy, StraightPolicy
from e2e_scale.study import compose
from e2e_scale.training.hardware import facts_line, machine_facts

log = logging.getLogger("closed_loop_diagnosis")


def _cfg(root: str, profile: str, rung: str, extra: list[str]):
    return compose([f"profile={profile}", f"paths.root={root}", f"dataset={rung}", *extra], "closed-loop")


def _ring_curvature(cfg, scales: list[float]) -> pd.DataFrame:
    """Median and 90th/99th percentile |curvature| of the routes driven, per scenario and ring size."""
    from e2e_scale.sim.scenarios import instances, world_scenario

    c = cfg.closed_loop
    rows = []
    for scale in scales:
        for name in c.scenarios:
            sc = world_scenario(name, int(c.region), int(c.map_seed), scale, float(c.length_km), None)
            k = np.concatenate(
                [np.abs(dg.route_curvature(i.route)) for i in instances(sc, 0, int(c.instances))]
            )
            q = np.quantile(k, [0.5, 0.9, 0.99]) * 1000
            rows.append({"ring_scale": scale, "scenario": name, "k50 [1/km]": q[0], "k90": q[1], "k99": q[2]})
    return pd.DataFrame(rows).round(3)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--root", required=True, help="the study's paths.root (trained runs)")
    ap.add_argument("--profile", default="demo")
    ap.add_argument("--rungs", default="0.0625h,8h", help="rungs to diagnose [names]")
    ap.add_argument("--lookahead", default="1,2,3", help="pure-pursuit look-ahead times on the model [s]")
    ap.add_argument("--override", action="append", default=[], help="extra config overrides")
    ap.add_argument("--threads", type=int, default=1, help="torch and OpenCV threads")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    torch.set_num_threads(args.threads)
    import cv2

    cv2.setNumThreads(args.threads)
    from e2e_scale.sim.loop import LoopSettings, Renderer, run_loop
    from e2e_scale.stages import closed_loop
    from e2e_scale.stages.registry import artifact_for
    from e2e_scale.training.checkpoint import load_trained
    from e2e_scale.training.inputs import train_image_size
    from e2e_scale.world.camera import rig_from_config

    with open("/proc/loadavg") as f:
        load = f.read().split()[:3]
    print(f"closed-loop diagnosis: root {args.root}, load {load}, {os.cpu_count()} CPUs")
    print(facts_line(machine_facts(torch.get_num_threads(), "cpu")))
    pd.set_option("display.width", 200)
    lookaheads = [float(x) for x in args.lookahead.split(",")]
    rungs = args.rungs.split(",")
    cfg0 = _cfg(args.root, args.profile, rungs[0], args.override)
    loop = closed_loop.loop_config(cfg0)
    print(f"\nrings driven: ring_scale {loop.ring_scale} (world {cfg0.world.ring_scale}); route |curvature|:")
    print(_ring_curvature(cfg0, sorted({float(loop.ring_scale), 0.4})).to_string(index=False))
    vehicle, gains, _ = closed_loop.settings_from_config(cfg0, record=False)
    settings = LoopSettings(batch=int(cfg0.closed_loop.batch))
    scs, insts, _dyn = closed_loop.scenarios_from_config(cfg0, vehicle)
    km = sum(sc.length_m for sc in scs) * int(cfg0.closed_loop.instances) / 1000
    print(f"{len(insts)} instances, {km:.1f} km per drive")
    base = dg.controller_sweep(scs, insts, StraightPolicy(), vehicle, gains, settings, [gains.lookahead_s])
    print(f"\nstraight-ahead planner: {_mdbf_text(base.iloc[0])}")
    slopes = dg.mdbf_by_slope(scs, insts, vehicle, gains, settings, [0.2, 0.4, 0.6, 0.8, 0.9, 1.0])
    print(
        "\nthe oracle's path with its lateral part scaled by a slope (what a model's curvature slope buys):"
    )
    for row in slopes.to_dict(orient="records"):
        print(f"  slope {row['slope']:.1f}: {_mdbf_text(row)}")
    d = cfg0.closed_loop.diagnosis
    t0 = time.perf_counter()
    sweep = dg.controller_sweep(
        scs, insts, OraclePolicy(), vehicle, gains, settings, list(d.lookahead_s), list(d.speed_factors)
    )
    print(f"oracle controller sweep ({time.perf_counter() - t0:.1f} s):")
    print(sweep.round(3).to_string(index=False))
    for rung in rungs:
        cfg = _cfg(args.root, args.profile, rung, args.override)
        train = artifact_for("train", cfg)
        if not train.complete:
            print(f"\n{rung}: not trained (build it with `{train.build_command}`)")
            continue
        model, meta = load_trained(train.path)
        rig = rig_from_config(cfg.camera, cfg.cameras.views)
        size = train_image_size(cfg)
        renderer = Renderer(rig, tuple(size) if size else None)
        policy = ModelPolicy(model)
        bins = model.spec.distance_bins_m
        t0 = time.perf_counter()
        la = dg.controller_sweep(
            scs, insts, policy, vehicle, gains, settings, lookaheads, renderer=renderer, distance_bins_m=bins
        )
        print(f"\n{rung} ({train.path.name}, {meta.get('total_steps', '?')} steps): MDBF by look-ahead")
        for row in la.itertuples(index=False):
            print(f"  look-ahead {row.lookahead_s:.1f} s: {_mdbf_text(row._asdict())}")
        result = run_loop(scs, insts, policy, vehicle, gains, settings, renderer, distance_bins_m=bins)
        oracle = run_loop(scs, insts, OraclePolicy(), vehicle, gains, settings)
        diag = dg.diagnose(
            scs, insts, policy, result, oracle, vehicle, gains, settings, renderer, bins,
            dg.DiagnosisSettings(lookahead_s=[gains.lookahead_s], speed_factors=[1.0]),
        )  # fmt: skip
        print(f"  failures by side: {diag.sides['side'].value_counts().to_dict()}")
        for k, a in diag.agreement.items():
            print(
                f"  curvature ({k}): slope {a['slope']:.3f}, corr {a['corr']:.3f}, mean |err| "
                f"{a['mean_abs_err'] * 1000:.3f} 1/km (mean |true| {a['mean_abs_true'] * 1000:.3f}) "
                f"over {a['frames']} frames"
            )
        sh = diag.shadow.abs().mean()
        print(
            f"  on the oracle's frames: |lateral error| {sh['lateral_err_1s_m']:.2f} m at 1 s, "
            f"{sh['lateral_err_3s_m']:.2f} m at 3 s; |longitudinal error| at 3 s "
            f"{sh['longitudinal_err_3s_m']:.2f} m"
        )
        print(
            f"  return-to-centre gain at 3 s: {dg.feedback_gain(diag.response):.3f} m/m (-1: back to centre)"
        )
        print(diag.response.round(3).to_string(index=False))
        print(diag.curves.round(3).to_string(index=False))
        print(f"  ({time.perf_counter() - t0:.0f} s)")


def _mdbf_text(row) -> str:
    m = mdbf(float(row["distance_km"]), int(row["failures"]))
    return m["text"]


if __name__ == "__main__":
    main()
