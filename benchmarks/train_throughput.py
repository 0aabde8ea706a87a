"""Training throughput: (a) the loop's own step on batches already in memory, (b) the full loop from
frames on disk (frame cache memory map and JPEG decoding), at the same batch size and resolution.

(a) is ``loop.StepFunction``, the step ``loop.fit`` runs (uint8 -> [0, 1], forward, L1 loss, backward,
fused Adam, cosine schedule), with the same model init, optimiser, precision, threads and warm-up as (b),
on batches the same dataset and batch sampler produced, collated before the clock starts. So (b)/(a) is
the share of the step that data loading leaves: it cannot exceed 1 beyond noise.

(a) must be the loop's own step: a hand-written one (plain per-tensor ``torch.optim.Adam``, no LR
schedule, float images instead of the loop's uint8 -> float conversion, one constant batch) is a different,
slower step, against which the loop would measure faster than its own baseline.

Target: (b)/(a) >= 0.95 for RN18 at 734x270 with 3 cameras (data loading hidden), on CPU and on a GPU;
each 3-camera line says whether it is met. ``--decode gpu`` (the default on CUDA) makes (b) jpeg the GPU
path of ``train.decode=gpu``: workers read bytes only, the loop decodes each batch on the device
(``training/decode.py``). Each (b) line gives the CPU seconds it took (this process and its workers), and
``decode`` the CPU cost of decoding one sample's frames with cv2 against the step's time per sample.
On a shared, loaded machine wall-clock rates swing with the other work; the CPU seconds of (a)'s steps over
those of the whole loop (same steps, workers included) is the ratio a CPU-bound loop would reach.
Frames come from ``--source`` (a log folder) or are synthesised as JPEGs at ``--width``x``--height``.
The header names the machine (CPU model, torch's kernel level, AMX, threads), so figures from two machines
are never compared blind.

    .venv/bin/python benchmarks/train_throughput.py --source /tmp/demo2/generate/demo-6782fc46b5
    .venv/bin/python benchmarks/train_throughput.py --width 734 --height 270 --steps 3 --modes a
    .venv/bin/python benchmarks/train_throughput.py --cameras 1 --threads 2   # docs/benchmarks.md's figures
    .venv/bin/python benchmarks/train_throughput.py --width 734 --height 270 --cameras 3 --decode gpu
"""

from __future__ import annotations

import argparse
import resource
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import torch
from torch.utils.data import DataLoader

from e2e_scale.logs.framestore import decode_jpeg, open_frames
from e2e_scale.logs.io import frame_path
from e2e_scale.model.network import ModelSpec, TrajectoryModel
from e2e_scale.training import decode as decode_io
from e2e_scale.training import frames as frame_io
from e2e_scale.training import loop
from e2e_scale.training.data import ResumableBatchSampler, TrajectoryDataset
from e2e_scale.training.hardware import facts_line, machine_facts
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


def settings_for(batch: int, steps: int, warmup: int, precision: str, workers: int = 0) -> loop.FitSettings:
    """The loop's settings for (a) and (b) alike."""
    return loop.FitSettings(
        batch_size=batch,
        total_steps=warmup + steps,
        lr=1e-4,
        checkpoint_every=10**9,
        workers=workers,
        precision=precision,
        progress=False,
    )


def memory_batches(ds: TrajectoryDataset, batch: int, n: int) -> list[dict]:
    """The first n batches the loop would draw from ``ds`` (its sampler, its collation), in memory."""
    sampler = ResumableBatchSampler(len(ds), batch, 0, 0, n)
    return list(DataLoader(ds, batch_sampler=sampler, num_workers=0))


def model_only(
    spec: ModelSpec, ds: TrajectoryDataset, batch: int, steps: int, warmup: int, device, precision
):
    """(a): samples/s of the loop's own step function on batches already in memory, after warm-up
    (over the timed steps, from the median step), and the CPU seconds of all its steps (warm-up too)."""
    batches = memory_batches(ds, batch, warmup + steps)
    torch.manual_seed(0)
    model = TrajectoryModel(spec).to(device).train()
    settings = settings_for(batch, steps, warmup, precision)
    opt, sched = loop.make_optimizer(model, settings.lr, settings.total_steps)
    step = loop.make_step(model, opt, sched, settings, device)
    stamps = []
    cpu0 = cpu_seconds()
    for i, b in enumerate(batches):
        if i >= warmup - 1:
            sync(device)
            stamps.append(time.perf_counter())
        step(b, i)
    sync(device)
    stamps.append(time.perf_counter())
    return (*rates(batch, np.array(stamps[-(steps + 1) :])), cpu_seconds() - cpu0)


def rates(batch: int, stamps: np.ndarray) -> tuple[float, float]:
    """(mean, median-step) samples/s from the time stamps before the first and after each timed step;
    the median step is the figure a burst of other work on a shared machine disturbs least."""
    return batch * (len(stamps) - 1) / (stamps[-1] - stamps[0]), batch / float(np.median(np.diff(stamps)))


def memory_dataset(spec: ModelSpec, n: int, size: tuple[int, int]) -> TrajectoryDataset:
    """n samples of random uint8 frames held in memory: (a) without a frame source."""
    rng = np.random.default_rng(0)
    keys = pd.DataFrame({"session_id": "s0", "state_index": np.arange(n)})
    shape = (len(spec.cameras), size[1], size[0], 3)
    frames = [rng.integers(0, 256, shape, dtype=np.uint8) for _ in range(n)]
    return TrajectoryDataset(samples_for(keys), frames, spec.distance_bins_m)


def full_loop(spec, ds, batch, steps, warmup, device, precision, workers, work):
    """(b): samples/s of loop.fit (DataLoader, uint8 -> float, forward, backward, step), after warm-up."""
    torch.manual_seed(0)
    model = TrajectoryModel(spec)
    loop.fit(model, ds, settings_for(batch, steps, warmup, precision, workers), work, device)
    t = pd.read_json(Path(work) / loop.STEP_LOG, lines=True)["time"].to_numpy()
    return rates(batch, t[warmup - 1 :])  # step-log stamps after each step: the loading is inside


def cpu_seconds() -> float:
    """CPU seconds of this process and its finished children (the DataLoader's workers)."""
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def decode_cost(source: Path, paths: np.ndarray, size: tuple[int, int], n: int = 20) -> float:
    """CPU seconds to read and decode one sample's frames with cv2 (the workers' job), median of n."""
    store = open_frames(source)
    times = []
    for row in paths[:n]:
        t0 = time.process_time()
        for p in row:
            decode_jpeg(store.read(p), size, where=p)
        times.append(time.process_time() - t0)
    return float(np.median(times))


def reduced_decode(source: Path, paths: np.ndarray, size: tuple[int, int], n: int = 30) -> list[str]:
    """What decoding at 1/2, 1/4, 1/8 scale (libjpeg's DCT scaling, cv2.IMREAD_REDUCED_COLOR_k) would save
    where the frames are at least k times the training size, and how far its pixels are from a full
    decode resized with INTER_AREA (the frame cache's and the workers' pixels)."""
    store = open_frames(source)
    data = [store.read(p) for p in paths[:n].ravel()]
    full = [cv2.imdecode(np.frombuffer(d, np.uint8), cv2.IMREAD_COLOR) for d in data]
    h, w = full[0].shape[:2]

    def timed(flag: int) -> tuple[float, list[np.ndarray]]:
        t0 = time.process_time()
        out = [cv2.resize(cv2.imdecode(np.frombuffer(d, np.uint8), flag), size, interpolation=cv2.INTER_AREA)
               for d in data]  # fmt: skip
        return (time.process_time() - t0) / len(data), out

    t_full, ref = timed(cv2.IMREAD_COLOR)
    lines = [f"full decode + INTER_AREA {w}x{h} -> {size[0]}x{size[1]}: {t_full * 1e3:.2f} ms CPU per frame"]
    flags = {2: cv2.IMREAD_REDUCED_COLOR_2, 4: cv2.IMREAD_REDUCED_COLOR_4, 8: cv2.IMREAD_REDUCED_COLOR_8}
    for k, flag in flags.items():
        if w < k * size[0] or h < k * size[1]:
            continue
        t_k, got = timed(flag)
        diff = np.abs(np.stack(got).astype(int) - np.stack(ref).astype(int))
        lines.append(
            f"reduced 1/{k} decode + INTER_AREA: {t_k * 1e3:.2f} ms ({t_full / t_k:.2f}x faster), pixels vs "
            f"full: max {diff.max()}, mean {diff.mean():.3f}, p99 {np.percentile(diff, 99):.0f} levels"
        )
    if len(lines) == 1:
        lines.append("reduced decode does not apply: the frames are less than 2x the training size")
    return lines


def sync(device):
    if device.type == "cuda":
        torch.cuda.synchronize()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--source", type=Path, help="log folder with frames.parquet (default: synthesised JPEGs)")
    ap.add_argument("--width", type=int, default=128, help="training width [px]")
    ap.add_argument("--height", type=int, default=48, help="training height [px]")
    ap.add_argument("--frame-width", type=int, default=None, help="synthesised JPEGs' width [px]")
    ap.add_argument("--frame-height", type=int, default=None, help="synthesised JPEGs' height [px]")
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--steps", type=int, default=8)
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--cameras", type=int, nargs="+", default=[1, 3])
    ap.add_argument("--backbone", default="rn18")
    ap.add_argument("--precision", default="fp32")
    ap.add_argument(
        "--modes",
        default="ab",
        help="a: loop step on batches in memory, b: full loop (cache, jpeg), d: decode cost only",
    )
    ap.add_argument("--workers", type=int, default=0, help="DataLoader workers of the JPEG loop")
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    ap.add_argument("--decode", default="auto", help="(b) jpeg: cpu (cv2 in workers) | gpu | auto")
    ap.add_argument("--target", type=float, default=0.95, help="(b)/(a) to reach with 3 cameras")
    args = ap.parse_args()
    device = torch.device(args.device)
    where = decode_io.resolve_decode(args.decode, device)
    if args.threads:
        torch.set_num_threads(args.threads)
    size = (args.width, args.height)
    n_states = args.batch * (args.steps + args.warmup)
    print(
        f"batch {args.batch}, {size[0]}x{size[1]}, {args.backbone}, precision {args.precision}, "
        f"JPEGs decoded on {where} ({args.workers} worker(s))"
    )
    print(facts_line(machine_facts(torch.get_num_threads(), str(device))))
    with open("/proc/loadavg") as fh:
        print("load before:", fh.read().strip())
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        if args.source:
            source, frames = args.source, pd.read_parquet(args.source / "frames.parquet")
        else:
            source, frames = tmp / "logs", None
            if "b" in args.modes or "d" in args.modes:
                frame_size = (args.frame_width or size[0], args.frame_height or size[1])
                frames = synth_source(source, n_states, *frame_size)
        if "d" in args.modes:
            keys = frames.drop_duplicates(["session_id", "state_index"])
            for line in reduced_decode(source, frame_io.frame_paths(frames, keys, CAMS[:1]), size):
                print("decode:", line, flush=True)
        for c in args.cameras if set(args.modes) & {"a", "b"} else ():
            spec = ModelSpec(backbone=args.backbone, cameras=CAMS[:c])
            line = f"{c} camera(s):"
            ds = None
            if "b" in args.modes:  # the frame cache first: (a) steps on the batches (b) reads from it
                cache = tmp / f"cache{c}"
                cache.mkdir()
                t0 = time.perf_counter()
                n = frame_io.build_cache(source, frames, CAMS[:c], size, cache, workers=2)
                build_s = time.perf_counter() - t0
                index = pd.read_parquet(cache / frame_io.CACHE_INDEX)
                keys = index[["session_id", "state_index"]].iloc[:n_states].reset_index(drop=True)
                s = samples_for(keys)
                ds = TrajectoryDataset(s, frame_io.CachedFrames(cache, s.table), spec.distance_bins_m)
            a = None
            if "a" in args.modes:
                mem = ds if ds is not None else memory_dataset(spec, n_states, size)
                a = model_only(spec, mem, args.batch, args.steps, args.warmup, device, args.precision)
                line += f"  (a) loop step in memory {a[0]:.4g} (median step {a[1]:.4g}) samples/s"
            if ds is not None:
                cpu0 = cpu_seconds()
                b = full_loop(
                    spec, ds, args.batch, args.steps, args.warmup, device, args.precision, 0, tmp / f"w{c}"
                )
                cpu_cache = cpu_seconds() - cpu0
                paths = frame_io.frame_paths(frames, s.table, CAMS[:c])
                kind = decode_io.EncodedFrames if where == "gpu" else frame_io.JpegFrames
                dsj = TrajectoryDataset(s, kind(source, paths, size), spec.distance_bins_m)
                cpu0 = cpu_seconds()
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
                cpu_jpeg = cpu_seconds() - cpu0
                if a is not None:  # again after (b): the ratio uses the mean, so drifting load cancels
                    a2 = model_only(spec, ds, args.batch, args.steps, args.warmup, device, args.precision)
                    line += f" then {a2[0]:.4g} ({a2[1]:.4g})"
                    a = tuple(0.5 * (x + y) for x, y in zip(a, a2, strict=True))
                    line += f" / mean {a[0]:.4g} ({a[1]:.4g}), {a[2]:.1f} CPU s"
                runs = ((" (b) cache", b, cpu_cache), (f" (b) jpeg {where} w={args.workers}", bj, cpu_jpeg))
                for label, r, cpu in runs:
                    line += f"\n   {label} {r[0]:.4g} (median step {r[1]:.4g}) samples/s"
                    if a:
                        line += f" = {r[0] / a[0]:.3f} x (a) (median steps: {r[1] / a[1]:.3f} x)"
                        if c == 3:
                            met = "met" if r[0] / a[0] >= args.target else "MISSED"
                            line += f" [target {args.target:g}: {met}]"
                    line += f", {cpu:.1f} CPU s"
                    if a:  # what the loader costs where the model keeps every core busy: load-proof
                        line += f" (CPU s of (a) / (b): {a[2] / cpu:.3f})"
                line += f"\n    [cache of {n} states built in {build_s:.1f} s]"
                dec = decode_cost(source, paths, size)
                line += f"\n    decode: {dec * 1e3:.2f} ms CPU per sample ({c} frame(s), cv2, one thread)"
                if a:
                    line += f" = {dec * a[0] * 100:.1f} % of (a)'s {1e3 / a[0]:.1f} ms per sample"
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
