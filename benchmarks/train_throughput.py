"""Training throughput: (a) model-only forward+backward+step on tensors in memory, (b) the full loop from
frames on disk (frame cache memory map and JPEG decoding), at the same batch size and resolution.

Target: (b)/(a) >= 0.95 for RN18 at the demo resolution with 1 and 3 cameras (data loading hidden).
Frames come from ``--source`` (a log folder) or are synthesised as JPEGs at ``--width``x``--height``.

    .venv/bin/python benchmarks/train_throughput.py --source /tmp/demo2/generate/demo-6782fc46b5
    .venv/bin/python benchmarks/train_throughput.py --width 734 --height 270 --steps 3 --modes a
"""

from __future__ import annotations

import argparse
import resource
import tempfile
import time
from contextlib import nullcontext
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import torch

from e2e_scale.logs.io import frame_path
from e2e_scale.model.network import ModelSpec, TrajectoryModel
from e2e_scale.training import frames as frame_io
from e2e_scale.training import loop
from e2e_scale.training.data import TrajectoryDataset
from e2e_scale.training.samples import SampleSet

CAMS = ("front", "left", "right")


def synth_source(folder: Path, n: int, width: int, height: int) -> pd.DataFrame:
    """n frame states x 3 cameras of smooth random JPEGs (road-like gradients plus noise)."""
    rng = np.random.default_rng(0)
    rows = []
    yy, xx = np.mgrid[0:height, 0:width]
    for i in range(n):
        for cam in CAMS:
            base = (np.sin(xx / (7 + i % 5)) * 40 + yy * 200 / height).astype(np.float32)
            img = np.clip(base[..., None] + rng.normal(0, 12, (height, width, 3)), 0, 255).astype(np.uint8)
            rel = frame_path("s0", cam, i)
            (folder / rel).parent.mkdir(parents=True, exist_ok=True)
            cv2.imwrite(str(folder / rel), img, [cv2.IMWRITE_JPEG_QUALITY, 90])
            rows.append({"session_id": "s0", "state_index": i, "camera": cam, "path": rel})
    return pd.DataFrame(rows)


def samples_for(keys: pd.DataFrame) -> SampleSet:
    n = len(keys)
    table = keys.assign(
        action="lane_keep",
        action_distance_m=np.nan,
        action_angle_deg=np.nan,
        speed_mps=10.0,
        accel_mps2=0.0,
        jerk_mps3=0.0,
    )
    return SampleSet(table, np.zeros((n, 15, 2), np.float32), {})


def model_only(
    spec: ModelSpec, batch: int, size: tuple[int, int], steps: int, warmup: int, device, precision
):
    """(a): samples/s of forward+backward+Adam step on a batch already in memory."""
    torch.manual_seed(0)
    model = TrajectoryModel(spec).to(device).train()
    opt = torch.optim.Adam(model.parameters(), lr=1e-4)
    c = len(spec.cameras)
    images = torch.rand(batch, c, 3, size[1], size[0], device=device)
    action = torch.zeros(batch, spec.action_dim, device=device)
    kin = torch.ones(batch, 3, device=device)
    target = torch.zeros(batch, 15, 2, device=device)
    ctx = torch.autocast(device.type, dtype=torch.bfloat16) if precision == "bf16" else nullcontext()
    for i in range(warmup + steps):
        if i == warmup:
            sync(device)
            t0 = time.perf_counter()
        opt.zero_grad(set_to_none=True)
        with ctx:
            loss = loop.loss_fn(model(images, action, kin).float(), target).mean()
        loss.backward()
        opt.step()
    sync(device)
    return batch * steps / (time.perf_counter() - t0)


def full_loop(spec, ds, batch, steps, warmup, device, precision, workers, work):
    """(b): samples/s of loop.fit (DataLoader, uint8 -> float, forward, backward, step), after warm-up."""
    torch.manual_seed(0)
    model = TrajectoryModel(spec)
    settings = loop.FitSettings(
        batch_size=batch,
        total_steps=warmup + steps,
        lr=1e-4,
        checkpoint_every=10**9,
        workers=workers,
        precision=precision,
        progress=False,
    )
    loop.fit(model, ds, settings, work, device)
    t = pd.read_json(Path(work) / loop.STEP_LOG, lines=True)["time"].to_numpy()
    return batch * steps / (t[-1] - t[warmup - 1])


def sync(device):
    if device.type == "cuda":
        torch.cuda.synchronize()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--source", type=Path, help="log folder with frames.parquet (default: synthesised JPEGs)")
    ap.add_argument("--width", type=int, default=128)
    ap.add_argument("--height", type=int, default=48)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--steps", type=int, default=8)
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--cameras", type=int, nargs="+", default=[1, 3])
    ap.add_argument("--backbone", default="rn18")
    ap.add_argument("--precision", default="fp32")
    ap.add_argument("--modes", default="ab", help="a: model only, b: full loop (cache and jpeg)")
    ap.add_argument("--workers", type=int, default=0, help="DataLoader workers of the JPEG loop")
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    args = ap.parse_args()
    device = torch.device(args.device)
    if args.threads:
        torch.set_num_threads(args.threads)
    size = (args.width, args.height)
    n_states = args.batch * (args.steps + args.warmup)
    print(
        f"device {device}, torch threads {torch.get_num_threads()}, batch {args.batch}, {size[0]}x{size[1]}, "
        f"{args.backbone}, {args.precision}"
    )
    with open("/proc/loadavg") as fh:
        print("load before:", fh.read().strip())
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        if args.source:
            source, frames = args.source, pd.read_parquet(args.source / "frames.parquet")
        else:
            source, frames = tmp / "logs", None
            if "b" in args.modes:
                frames = synth_source(source, n_states, *size)
        for c in args.cameras:
            spec = ModelSpec(backbone=args.backbone, cameras=CAMS[:c])
            line = f"{c} camera(s):"
            a = None
            if "a" in args.modes:
                a = model_only(spec, args.batch, size, args.steps, args.warmup, device, args.precision)
                line += f"  (a) model only {a:8.1f} samples/s"
            if "b" in args.modes:
                cache = tmp / f"cache{c}"
                cache.mkdir()
                t0 = time.perf_counter()
                sub = frames[frames["session_id"].isin(frames["session_id"].unique())]
                n = frame_io.build_cache(source, sub, CAMS[:c], size, cache, workers=2)
                build_s = time.perf_counter() - t0
                keys = pd.read_parquet(cache / frame_io.CACHE_INDEX)[["session_id", "state_index"]].iloc[
                    :n_states
                ]
                s = samples_for(keys.reset_index(drop=True))
                ds = TrajectoryDataset(s, frame_io.CachedFrames(cache, s.table), spec.distance_bins_m)
                b = full_loop(
                    spec, ds, args.batch, args.steps, args.warmup, device, args.precision, 0, tmp / f"w{c}"
                )
                paths = frame_io.frame_paths(frames, s.table, CAMS[:c])
                dsj = TrajectoryDataset(s, frame_io.JpegFrames(source, paths, size), spec.distance_bins_m)
                bj = full_loop(
                    spec,
                    dsj,
                    args.batch,
                    args.steps,
                    args.warmup,
                    device,
                    args.precision,
                    args.workers,
                    tmp / f"j{c}",
                )
                if "a" in args.modes:  # again after (b): the ratio uses the mean, so drifting load cancels
                    a = 0.5 * (
                        a
                        + model_only(spec, args.batch, size, args.steps, args.warmup, device, args.precision)
                    )
                    line += f" / mean {a:8.1f}"
                line += f"  (b) cache {b:8.1f} samples/s"
                if a:
                    line += f" = {b / a:.3f} x (a)"
                line += f"  (b) jpeg w={args.workers} {bj:8.1f} samples/s"
                if a:
                    line += f" = {bj / a:.3f} x (a)"
                line += f"  [cache of {n} states built in {build_s:.1f} s]"
            print(line, flush=True)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak RSS {peak:.0f} MiB", end="")
    if device.type == "cuda":
        print(f", peak GPU memory {torch.cuda.max_memory_allocated() / 2**20:.0f} MiB", end="")
    print()
    with open("/proc/loadavg") as fh:
        print("load after:", fh.read().strip())


if __name__ == "__main__":
    main()
