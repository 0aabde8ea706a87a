"""Closed-loop speed: control steps per second with RN18 at the demo resolution, 1 and 8 batched scenarios.

A control step is one instance advanced by 1/rate_hz: render its cameras, one model forward pass (batched
over instances), pure pursuit + PID, the bicycle model, the footprint check. Also prints the share of time
spent rendering, in the model and in the controller, and the oracle (no rendering, no model) as the
simulator's own ceiling. The header names the precision and the machine (CPU model, torch's kernel level,
AMX, threads), so figures from two machines are never compared blind. Target: >= 100 steps/s with 8
batched scenarios. ``--sim highway_env`` runs the same on highway-env's circuit and winding road (its
dynamics and IDM/MOBIL traffic, our renderer).

    .venv/bin/python benchmarks/closed_loop.py                       # 1 thread, front camera, 128x48
    .venv/bin/python benchmarks/closed_loop.py --sim both            # world, then highway-env
    .venv/bin/python benchmarks/closed_loop.py --threads 2 --cameras three --device cuda
    .venv/bin/python benchmarks/closed_loop.py --model-size 64x24 --precision bf16 --threads 2  # demo's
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
from e2e_scale.training.hardware import facts_line, machine_facts
from e2e_scale.world.camera import camera_rig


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
    ap.add_argument("--precision", default="fp32", choices=["fp32", "bf16"], help="model forward pass")
    ap.add_argument(
        "--model-size", default=None, help="WxH the renders are resized to for the model (demo: 64x24)"
    )
    ap.add_argument("--sim", default="world", choices=["world", "highway_env", "both"])
    ap.add_argument("--vehicles", type=int, default=6, help="highway-env traffic per instance [count]")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    import cv2

    cv2.setNumThreads(args.threads)
    torch.manual_seed(0)  # the same random model every run: the same paths, comparable step counts
    views = CAMERA_SETS[args.cameras]
    model = TrajectoryModel(ModelSpec(backbone=args.backbone, cameras=views)).eval()
    size = tuple(int(v) for v in args.model_size.split("x")) if args.model_size else None
    renderer = Renderer(camera_rig(list(views), args.width, args.height, 100.0, 70.0, 1.5, 1.0), size)
    veh, gains = VehicleParams(), ControllerGains()
    with open("/proc/loadavg") as f:
        load = f.read().split()[:3]
    print(
        f"closed loop: {args.backbone} {args.cameras} {args.width}x{args.height} rendered, model input "
        f"{args.model_size or 'the same'}, {args.precision}, {args.threads} thread(s), "
        f"{args.device}, load {load}, {os.cpu_count()} CPUs"
    )
    print(facts_line(machine_facts(torch.get_num_threads(), args.device)))  # the kernel path the figures used
    for sim in ("world", "highway_env") if args.sim == "both" else (args.sim,):
        scs, make_insts, dynamics = _sim(sim, args.length_m / 1000, args.vehicles, veh)
        for sc in scs:
            _ = sc.scene  # built once per map, outside the timing
        for b in [int(x) for x in args.batches.split(",")]:
            insts = make_insts(b)
            settings = LoopSettings(batch=b)
            short = [replace(sc, length_m=30.0) for sc in scs]  # warm-up: allocator, caches, first conv
            policy = ModelPolicy(model, args.device, args.precision)
            run_loop(short, insts, policy, veh, gains, settings, renderer, dynamics=dynamics(short, insts))
            t0 = time.perf_counter()
            res = run_loop(scs, insts, policy, veh, gains, settings, renderer, dynamics=dynamics(scs, insts))
            wall = time.perf_counter() - t0
            t0 = time.perf_counter()
            oracle = run_loop(scs, insts, OraclePolicy(), veh, gains, settings, dynamics=dynamics(scs, insts))
            wall_o = time.perf_counter() - t0
            tot = sum(res.seconds.values())
            share = "  ".join(f"{k} {v / tot:5.1%}" for k, v in res.seconds.items())
            print(
                f"{sim:11s} batch {b:2d}: {res.steps / wall:7.1f} control steps/s ({res.steps} steps, "
                f"{wall:.1f} s)  {share}  | oracle (no render, no model) {oracle.steps / wall_o:8.1f} steps/s"
            )


def _sim(sim: str, length_km: float, vehicles: int, veh: VehicleParams):
    """Scenarios, a function making b instances, and a function making the dynamics (None: our bicycle)."""
    if sim == "world":
        scs = [scn.world_scenario(n, 0, 0, 0.4, length_km, None) for n in ("motorway", "rural")]

        def make(b: int) -> list:
            return (scn.instances(scs[0], 0, (b + 1) // 2) + scn.instances(scs[1], 1, b // 2))[:b]

        return scs, make, lambda _scs, _insts: None
    from e2e_scale.sim import highway as hw

    s = hw.HighwayEnvSettings(vehicles=vehicles)
    scs = [hw.highway_env_scenario(n, s, length_km, 0, 8) for n in ("circuit", "winding")]

    def make_he(b: int) -> list:
        both = hw.highway_env_instances(scs[0], 0, (b + 1) // 2, s) + hw.highway_env_instances(
            scs[1], 1, b // 2, s
        )
        return both[:b]

    return scs, make_he, lambda these, insts: hw.highway_env_dynamics(these, insts, veh, s)


if __name__ == "__main__":
    main()
