"""The ``train.precision=auto`` probe without its cache: fp32 and bf16 samples/s of the loop's step for a
model, input size, batch and thread count, the decision it gives, and the machine it ran on.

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
    print(
        f"{args.backbone} {args.cameras} camera(s) {args.size} batch {args.batch}: fp32 {rates['fp32']:.1f}, "
        f"bf16 {rates['bf16']:.1f} samples/s (bf16 {rates['bf16'] / rates['fp32']:.2f}x) -> auto picks "
        f"{precision.decide(rates)}"
    )
    print(json.dumps(figures))


if __name__ == "__main__":
    main()
