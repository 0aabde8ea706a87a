"""The ``train.precision=auto`` probe without its cache: fp32 and bf16 samples/s of the loop's step for a
model, input size, batch and thread count, each with the encoder contiguous and channels-last
(``train.memory_format=auto``), the decisions it gives, and the machine it ran on; then, as a ratio in the
same run, the step in the mixed layout (frames decoded H x W x 3 and permuted, into a contiguous encoder
without the loop's layout conversion) against the layout chosen.

    .venv/bin/python benchmarks/precision_probe.py             # the demo's: RN18, 64x24, batch 16
    .venv/bin/python benchmarks/precision_probe.py --size 128x48 --batch 32 --threads 2
"""

from __future__ import annotations

import argparse
import json
from dataclasses import asdict

from e2e_scale.config import ModelConfig
from e2e_scale.training import hardware, precision


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--backbone", default="rn18", choices=["rn18", "rn50"])
    ap.add_argument("--cameras", type=int, default=1, choices=[1, 3])
    ap.add_argument("--size", default="64x24", help="model input WxH [px] (demo: 64x24)")
    ap.add_argument("--batch", type=int, default=16, help="samples per step (demo: 16)")
    ap.add_argument("--threads", type=int, default=None, help="torch threads (default: all usable cores)")
    ap.add_argument("--seconds", type=float, default=precision.PROBE_SECONDS, help="timed per precision [s]")
    ap.add_argument("--device", default="cpu")
    args = ap.parse_args()
    threads = hardware.resolve_threads(args.threads)
    setup = {
        "backbone": args.backbone,
        "cameras": ["front", "left", "right"][: args.cameras],
        "model": asdict(ModelConfig()),
        "size": [int(v) for v in args.size.split("x")],
        "batch": args.batch,
        "threads": threads,
    }
    print(hardware.facts_line(hardware.machine_facts(threads, args.device)))
    figures = precision.run_probe(setup, args.device, args.seconds)
    rates = figures["samples_per_s"]
    chosen = precision.decide(rates)
    print(
        f"{args.backbone} {args.cameras} camera(s) {args.size} batch {args.batch}: fp32 {rates['fp32']:.1f}, "
        f"bf16 {rates['bf16']:.1f} samples/s (bf16 {rates['bf16'] / rates['fp32']:.2f}x) -> auto picks "
        f"{chosen}, {figures['memory_format'][chosen]}"
    )
    for variant, rate in figures["variants_samples_per_s"].items():
        print(f"  {variant}: {rate:.1f} samples/s")
    mixed, now = mixed_layout_step(setup, chosen, figures["memory_format"][chosen], args.seconds)
    print(
        f"{chosen} step, the former mixed layout {mixed * 1e3:.1f} ms against {now * 1e3:.1f} ms now: "
        f"{mixed / now:.2f}x"
    )
    print(json.dumps(figures))


def mixed_layout_step(setup: dict, precision_name: str, layout: str, seconds: float) -> tuple[float, float]:
    """Median step [s] with the loader's permuted batch fed to a contiguous encoder as it was (no layout
    conversion), and with the model's own conversion to ``layout``; one step of each in turn."""
    import statistics
    import time

    import torch

    from e2e_scale.model.network import ModelSpec, TrajectoryModel
    from e2e_scale.training import loop

    torch.set_num_threads(int(setup["threads"]))
    (w, h), b = setup["size"], int(setup["batch"])
    spec = ModelSpec(backbone=setup["backbone"], cameras=tuple(setup["cameras"]))
    batch = {
        "images": torch.randint(0, 256, (b, len(spec.cameras), h, w, 3), dtype=torch.uint8).permute(
            0, 1, 4, 2, 3
        ),
        "action": torch.zeros(b, spec.action_dim),
        "kin": torch.rand(b, 3),
        "target": torch.rand(b, spec.waypoints, 2),
    }
    steps = {}
    for name in ("mixed", "now"):
        model = TrajectoryModel(spec).set_memory_format(layout).train()
        if name == "mixed":  # the former features(): the batch reaches the encoder in its loader strides
            p = model.perception
            p.features = lambda x, p=p: p.project(p.encoder(x.flatten(0, 1))).view(*x.shape[:2], -1)
        opt, sched = loop.make_optimizer(model, 1e-5, 10**6)
        settings = loop.FitSettings(batch_size=b, total_steps=10**6, lr=1e-5, precision=precision_name)
        steps[name] = loop.make_step(model, opt, sched, settings, torch.device("cpu"))
        for i in range(2):
            steps[name](batch, i)
    times: dict[str, list[float]] = {k: [] for k in steps}
    while min(sum(t) for t in times.values()) < seconds or min(len(t) for t in times.values()) < 5:
        for name, step in steps.items():
            t0 = time.perf_counter()
            step(batch, 2 + len(times[name]))
            times[name].append(time.perf_counter() - t0)
    return statistics.median(times["mixed"]), statistics.median(times["now"])


if __name__ == "__main__":
    main()
