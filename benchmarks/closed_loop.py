"""Closed-loop speed: control steps per second with RN18 at the demo resolution, 1 and 8 batched scenarios.

A control step is one instance advanced by 1/rate_hz: render its cameras, one model forward pass (batched
over instances), pure pursuit + PID, the bicycle model, the footprint check. Also prints the share of time
spent rendering, in the model and in the controller, and the oracle (no rendering, no model) as the
simulator's own ceiling. Target: >= 100 steps/s with 8 batched scenarios.

    .venv/bin/python benchmarks/closed_loop.py                       # 1 thread, front camera, 128x48
    .venv/bin/python benchmarks/closed_loop.py --threads 2 --cameras three --device cuda
"""

from __future__ import annotations

import argparse
import os
import time
from dataclasses import replace

import torch

from e2e_scale.model.network import CAMERA_SETS, ModelSpec, TrajectoryModel
from e2e_scale.sim import scenarios as scn
from e2e_scale.sim.controller import ControllerGains
from e2e_scale.sim.loop import LoopSettings, Renderer, run_loop
from e2e_scale.sim.policies import ModelPolicy, OraclePolicy
from e2e_scale.sim.vehicle import VehicleParams
from e2e_scale.world.render import camera_rig


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--width", type=int, default=128, help="camera width [px] (demo: 128)")
    ap.add_argument("--height", type=int, default=48, help="camera height [px] (demo: 48)")
    ap.add_argument("--cameras", default="front", choices=sorted(CAMERA_SETS))
    ap.add_argument("--backbone", default="rn18", choices=["rn18", "rn50"])
    ap.add_argument("--batches", default="1,8", help="scenario instances stepped together [list]")
    ap.add_argument("--length-m", type=float, default=300.0, help="distance per instance [m]")
    ap.add_argument("--threads", type=int, default=1, help="torch and OpenCV threads")
    ap.add_argument("--device", default="cpu")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    import cv2

    cv2.setNumThreads(args.threads)
    torch.manual_seed(0)  # the same random model every run: the same paths, comparable step counts
    views = CAMERA_SETS[args.cameras]
    model = TrajectoryModel(ModelSpec(backbone=args.backbone, cameras=views)).eval()
    renderer = Renderer(camera_rig(list(views), args.width, args.height, 100.0, 70.0, 1.5, 1.0))
    scs = [scn.world_scenario(n, 0, 0, 0.4, args.length_m / 1000, None) for n in ("motorway", "rural")]
    for sc in scs:
        _ = sc.scene  # built once per map, outside the timing
    veh, gains = VehicleParams(), ControllerGains()
    with open("/proc/loadavg") as f:
        load = f.read().split()[:3]
    print(
        f"closed loop: {args.backbone} {args.cameras} {args.width}x{args.height}, {args.threads} thread(s), "
        f"{args.device}, load {load}, {os.cpu_count()} CPUs"
    )
    for b in [int(x) for x in args.batches.split(",")]:
        insts = (scn.instances(scs[0], 0, (b + 1) // 2) + scn.instances(scs[1], 1, b // 2))[:b]
        settings = LoopSettings(batch=b)
        short = [replace(sc, length_m=30.0) for sc in scs]  # warm-up: allocator, caches, first conv
        run_loop(short, insts, ModelPolicy(model, args.device), veh, gains, settings, renderer)
        t0 = time.perf_counter()
        res = run_loop(scs, insts, ModelPolicy(model, args.device), veh, gains, settings, renderer)
        wall = time.perf_counter() - t0
        t0 = time.perf_counter()
        oracle = run_loop(scs, insts, OraclePolicy(), veh, gains, settings)
        wall_o = time.perf_counter() - t0
        tot = sum(res.seconds.values())
        share = "  ".join(f"{k} {v / tot:5.1%}" for k, v in res.seconds.items())
        print(
            f"batch {b:2d}: {res.steps / wall:7.1f} control steps/s ({res.steps} steps, {wall:.1f} s)"
            f"  {share}"
            f"  | oracle (no render, no model) {oracle.steps / wall_o:8.1f} steps/s"
        )


if __name__ == "__main__":
    main()
