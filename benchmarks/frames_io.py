"""Reading camera frames from tar shards vs one file per frame (logs/framestore.py): frames/s per core, and
the files and bytes each layout keeps, measured on a log folder and projected to 1,000 h.

Run with ``.venv/bin/python benchmarks/frames_io.py`` (builds the demo world under ``--root`` unless
``--log-dir`` names a log folder in the files layout). It converts the folder's frames into shards with the
shard writer (timed), then reads ``--frames`` frames in a shuffled order (as a training epoch does) from
each layout in this one process and thread (so the rates are per core): bytes only, and bytes + JPEG
decode at the stored size. The page cache is warm for both layouts (the folder was just written), so the
read rates compare the per-frame cost of ``open``/``read``/``close`` of a file against one ``pread`` of a
shard; on a network or cluster file system, where a file open costs a metadata round trip, the gap is
larger. The per-1,000 h figures assume the paper's density (every 10 Hz state, 3 cameras) at the measured
mean JPEG size of this folder's resolution.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

from e2e_scale.logs import framestore, io, schema
from e2e_scale.training.hardware import facts_line, machine_facts

#: frames of 1,000 h at the paper's density: 10 Hz, 3 cameras
FRAMES_PER_1000H = 1000 * 3600 * 10 * 3


def demo_world(root: Path, overrides: list[str]) -> Path:
    """The demo world's log folder, generated with the CLI (a no-op when it is built already)."""
    cmd = [
        sys.executable,
        "-m",
        "e2e_scale.cli",
        "generate",
        "profile=demo",
        f"paths.root={root}",
        *overrides,
    ]
    subprocess.run(cmd, check=True)
    (folder,) = [p for p in (root / "generate").glob("demo-*") if (p / "COMPLETE").exists()]
    return folder


def disk_use(folder: Path) -> tuple[int, int, int]:
    """(files, apparent bytes, allocated bytes) under ``folder``."""
    n = size = alloc = 0
    for dirpath, _dirs, files in os.walk(folder):
        for name in files:
            st = os.stat(os.path.join(dirpath, name))
            n, size, alloc = n + 1, size + st.st_size, alloc + st.st_blocks * 512
    return n, size, alloc


def to_shards(log_dir: Path, out: Path, shard_bytes: int) -> tuple[pd.DataFrame, float]:
    """The frames of ``log_dir`` written into shards under ``out`` (one writer); CPU seconds taken."""
    frames = io.read_table(log_dir, schema.FRAMES_FILE)
    reader = framestore.open_frames(log_dir)
    started = time.process_time()
    writer = framestore.frame_writer(out, layout="shards", shard_bytes=shard_bytes)
    rows: list[dict] = [{}] * len(frames)
    sid, cam, st, path = (frames[c].to_numpy() for c in ("session_id", "camera", "state_index", "path"))
    for i in framestore.sample_order(frames):
        rows[i] = writer.write(sid[i], cam[i], int(st[i]), reader.read(path[i]))
    writer.close()
    seconds = time.process_time() - started
    table = frames.drop(columns="path").join(pd.DataFrame(rows, index=frames.index))
    io.write_table(table, out / schema.FRAMES_FILE, schema.FRAMES)
    return table, seconds


def open_seconds(log_dir: Path, first: str, repeats: int) -> float:
    """CPU seconds to open a reader and read its first frame (the shards' index load), best of repeats:
    what each DataLoader worker pays once."""
    best = float("inf")
    for _ in range(repeats):
        c0 = time.process_time()
        framestore.open_frames(log_dir).read(first)
        best = min(best, time.process_time() - c0)
    return best


def read_rate(log_dir: Path, paths: np.ndarray, decode: bool, repeats: int) -> tuple[float, float]:
    """(frames per CPU second, frames per wall second) of one thread reading ``paths`` (in that order)
    through an opened ``open_frames`` reader, best of ``repeats``; the CPU rate is the per-core figure on
    a shared machine (the wall rate counts the time other processes held the cores)."""
    cpu = wall = 0.0
    reader = framestore.open_frames(log_dir)
    reader.read(paths[0])  # the index load is measured by open_seconds
    for _ in range(repeats):
        c0, w0 = time.process_time(), time.perf_counter()
        for p in paths:
            data = reader.read(p)
            if decode:
                framestore.decode_jpeg(data)
        cpu = max(cpu, len(paths) / max(time.process_time() - c0, 1e-9))
        wall = max(wall, len(paths) / (time.perf_counter() - w0))
    return cpu, wall


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--log-dir", type=Path, help="a log folder in the files layout (default: the demo world)")
    ap.add_argument("--root", type=Path, default=Path("outputs-bench"), help="where the demo world is built")
    ap.add_argument("--frames", type=int, default=6000, help="frames read per measurement [frames]")
    ap.add_argument("--shard-mb", type=float, default=64.0, help="shard size of the conversion [MB]")
    ap.add_argument("--repeats", type=int, default=2, help="measurements per figure (best kept)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import cv2

    cv2.setNumThreads(1)
    log_dir = args.log_dir or demo_world(args.root, [])
    if framestore.layout_of(log_dir) != "files":
        raise SystemExit(f"{log_dir}: frames are not in the files layout")
    print(f"machine: {facts_line(machine_facts(threads=1))}")
    cams = pd.read_parquet(log_dir / schema.CAMERAS_FILE)
    sizes = ", ".join(f"{c} {w}x{h}" for c, w, h in cams[["camera", "width", "height"]].to_numpy())
    print(f"log folder: {log_dir} ({sizes})")
    with tempfile.TemporaryDirectory(prefix="frames-io-", dir=log_dir.parent) as tmp:
        out = Path(tmp)
        table, write_s = to_shards(log_dir, out, framestore.shard_bytes_of(args.shard_mb))
        files = io.read_table(log_dir, schema.FRAMES_FILE)
        n_frames = len(files)
        f_n, f_size, f_alloc = disk_use(log_dir / io.FRAMES_DIR)
        s_n, s_size, s_alloc = disk_use(out / io.FRAMES_DIR)
        print(
            f"\n{n_frames:,} frames; read from files and written into shards at {n_frames / write_s:,.0f} "
            f"frames per CPU second ({s_size / 1e6 / write_s:,.0f} MB/s), {args.shard_mb:g} MB shards"
        )
        print("\n| layout | files | bytes | allocated on disk | bytes / frame |")
        print("|---|---:|---:|---:|---:|")
        for name, n, size, alloc in (("files", f_n, f_size, f_alloc), ("shards", s_n, s_size, s_alloc)):
            print(
                f"| {name} | {n:,} | {size / 1e6:,.1f} MB | {alloc / 1e6:,.1f} MB | {size / n_frames:,.0f} |"
            )

        rng = np.random.default_rng(args.seed)
        pick = rng.permutation(n_frames)[: min(args.frames, n_frames)]
        by_key = table.set_index(["session_id", "state_index", "camera"])["path"]
        keys = pd.MultiIndex.from_frame(files[["session_id", "state_index", "camera"]].iloc[pick])
        file_paths = files["path"].to_numpy()[pick]
        shard_paths = by_key.reindex(keys).to_numpy()
        print(f"\nshuffled reads of {len(pick):,} frames, one thread, best of {args.repeats}:")
        print(
            "\n| read | files: frames/CPU s | shards: frames/CPU s | shards / files | (wall: files, shards) |"
        )
        print("|---|---:|---:|---:|---:|")
        for decode in (False, True):
            a, aw = read_rate(log_dir, file_paths, decode, args.repeats)
            b, bw = read_rate(out, shard_paths, decode, args.repeats)
            label = "bytes + JPEG decode" if decode else "bytes only"
            print(f"| {label} | {a:,.0f} | {b:,.0f} | {b / a:.2f}x | {aw:,.0f}, {bw:,.0f} |")
        fo = open_seconds(log_dir, file_paths[0], args.repeats)
        so = open_seconds(out, shard_paths[0], args.repeats)
        print(
            f"\nopening a reader + its first frame (once per worker): files {fo * 1e3:.2f} ms, shards "
            f"{so * 1e3:.2f} ms (index of {n_frames:,} frames: {so / n_frames * 1e9:,.0f} ns a frame)"
        )

        per_frame_files, per_frame_alloc = f_size / n_frames, f_alloc / n_frames
        per_frame_shards = s_size / n_frames
        shard_bytes = framestore.shard_bytes_of(args.shard_mb)
        print(
            f"\nper 1,000 h at 10 Hz x 3 cameras ({FRAMES_PER_1000H / 1e6:,.0f} M frames) at this "
            f"resolution's mean JPEG ({per_frame_files / 1e3:.2f} kB):"
        )
        for mb in (512, 1024, 2048):
            n_shards = FRAMES_PER_1000H * per_frame_shards / (mb * 1e6)
            print(
                f"  {mb:>4} MB shards: {n_shards:,.0f} shard files (+1 index) instead of "
                f"{FRAMES_PER_1000H:,} files ({FRAMES_PER_1000H / max(n_shards, 1):,.0f}x fewer)"
            )
        print(
            f"  bytes: files {FRAMES_PER_1000H * per_frame_files / 1e12:.2f} TB apparent, "
            f"{FRAMES_PER_1000H * per_frame_alloc / 1e12:.2f} TB allocated at this file system's block size; "
            f"shards {FRAMES_PER_1000H * per_frame_shards / 1e12:.2f} TB "
            f"(tar headers and padding: {per_frame_shards - per_frame_files:,.0f} B per frame) "
            f"-> {FRAMES_PER_1000H * (per_frame_alloc - per_frame_shards) / 1e12:.2f} TB less allocated"
        )
        print(f"(shard bytes here: {shard_bytes:,} per shard target)")


if __name__ == "__main__":
    main()
