"""JPEG decoding where it is cheapest: in the data-loading workers (cv2) or batched on the training device.

``train.decode=gpu`` (``auto`` on CUDA): workers only read each frame's encoded bytes through the frame
store; :func:`collate` packs a batch's bytes into one flat uint8 tensor (pinned by the DataLoader, so the
decoder's host-to-device copy is from page-locked memory) and :class:`BatchDecoder` decodes the whole
batch at once with ``torchvision.io.decode_jpeg(list, device=...)`` (nvJPEG on CUDA) and resizes it on the
device with the exact area weights of cv2's ``INTER_AREA`` (:func:`resize_area`). The same code runs on
CPU tensors (``device="cpu"``), which is how it is tested without a GPU. ``cpu`` keeps decoding in workers
with cv2 (:class:`e2e_scale.training.frames.JpegFrames`), the path of a machine without CUDA.
"""

from __future__ import annotations

import itertools
import logging
from collections.abc import Sequence
from functools import lru_cache
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import default_collate

from e2e_scale.errors import UserError
from e2e_scale.logs.framestore import decode_jpeg, open_frames

log = logging.getLogger(__name__)

DECODES = ("auto", "cpu", "gpu")
BYTES, OFFSETS = "jpeg_bytes", "jpeg_offsets"  # batch keys of the encoded frames


def resolve_decode(mode: str, device: torch.device | str, cuda_available: bool | None = None) -> str:
    """``cpu`` or ``gpu`` for ``train.decode`` on ``device``: auto is gpu exactly when training on CUDA."""
    mode = str(mode).lower()
    if mode not in DECODES:
        raise UserError(f"train.decode={mode}: choose {', '.join(DECODES)}")
    on_cuda = torch.device(device).type == "cuda"
    if cuda_available is None:
        cuda_available = torch.cuda.is_available()
    if mode == "gpu" and not (on_cuda and cuda_available):
        raise UserError("train.decode=gpu needs training on a CUDA device; use train.decode=cpu or auto")
    if mode == "auto":
        return "gpu" if on_cuda and cuda_available else "cpu"
    return mode


class EncodedImages:
    """One sample's camera frames as encoded bytes (a flat uint8 tensor and each frame's length);
    ``[k]`` decodes camera ``k`` on the CPU (H, W, 3), for the odd figure."""

    __slots__ = ("data", "lengths", "size")

    def __init__(self, frames: Sequence[bytes], size: tuple[int, int]) -> None:
        self.lengths = torch.tensor([len(f) for f in frames], dtype=torch.int64)
        self.data = torch.frombuffer(bytearray(b"".join(frames)), dtype=torch.uint8)
        self.size = tuple(size)

    def __len__(self) -> int:
        return len(self.lengths)

    def __getitem__(self, k: int) -> np.ndarray:
        lo = int(self.lengths[:k].sum())
        return decode_jpeg(self.data[lo : lo + int(self.lengths[k])].numpy().tobytes(), self.size)


class EncodedFrames:
    """Frames read as encoded bytes (no decoding in the worker): item ``i`` is an :class:`EncodedImages`."""

    def __init__(self, source: Path, paths: np.ndarray, size: tuple[int, int]) -> None:
        self.source, self.paths, self.size = Path(source), paths, tuple(size)
        self.store = open_frames(self.source)

    def __len__(self) -> int:
        return len(self.paths)

    def __getitem__(self, i: int) -> EncodedImages:
        return EncodedImages([self.store.read(p) for p in self.paths[i]], self.size)


def collate(items: list[dict]) -> dict:
    """torch's default collation, except encoded images: their bytes concatenated into ``jpeg_bytes``
    (one flat uint8 tensor) with ``jpeg_offsets`` (B, C + 1) into it, so a batch is one pinnable buffer."""
    if not items or not isinstance(items[0].get("images"), EncodedImages):
        return default_collate(items)
    enc = [it["images"] for it in items]
    rest = default_collate([{k: v for k, v in it.items() if k != "images"} for it in items])
    lengths = torch.stack([e.lengths for e in enc])  # (B, C)
    offsets = torch.zeros((lengths.shape[0], lengths.shape[1] + 1), dtype=torch.int64)
    offsets[:, 1:] = lengths.cumsum(1)
    base = torch.zeros(len(enc), dtype=torch.int64)
    base[1:] = lengths.sum(1).cumsum(0)[:-1]  # where each sample's bytes start
    rest[BYTES] = torch.cat([e.data for e in enc])
    rest[OFFSETS] = offsets + base[:, None]
    return rest


@lru_cache(maxsize=64)
def _area_weights_cpu(n_in: int, n_out: int) -> torch.Tensor:
    """(n_out, n_in) weights of cv2's INTER_AREA along one axis: each output pixel averages the input
    pixels its footprint [i s, (i + 1) s) covers, each weighted by the length it covers (s = n_in / n_out).
    On upscaling (s < 1) cv2 interpolates linearly between the two nearest inputs with a sharpened
    fraction (0 where an output pixel lies inside one input pixel)."""
    scale = n_in / n_out
    w = torch.zeros((n_out, n_in), dtype=torch.float64)
    if scale >= 1:
        for i in range(n_out):
            lo, hi = i * scale, (i + 1) * scale
            for j in range(int(np.floor(lo)), min(int(np.ceil(hi)), n_in)):
                w[i, j] = min(hi, j + 1) - max(lo, j)
        return (w / w.sum(1, keepdim=True)).float()
    for i in range(n_out):  # cv2's INTER_AREA upscaling: linear with a sharpened fraction
        j = int(np.floor(i * scale))
        f = (i + 1) - (j + 1) / scale
        f = 0.0 if f <= 0 else f - np.floor(f)
        if j >= n_in - 1:
            j, f = n_in - 1, 0.0
        w[i, j] += 1 - f
        if f:
            w[i, j + 1] += f
    return w.float()


def area_weights(n_in: int, n_out: int, device: torch.device | str = "cpu") -> torch.Tensor:
    return _area_weights_cpu(int(n_in), int(n_out)).to(device)


def resize_area(images: Sequence[torch.Tensor], size: tuple[int, int]) -> torch.Tensor:
    """(N, 3, H, W) uint8 from N (3, h, w) uint8 images of any sizes, on their device, ``size`` = (W, H):
    cv2's INTER_AREA as two matrix products per input size (height then width), rounded like cv2. The
    result is channels-last in memory, as collated cv2 frames are, so both paths run the same kernels."""
    w_out, h_out = int(size[0]), int(size[1])
    device = images[0].device
    out = torch.empty((len(images), h_out, w_out, 3), dtype=torch.uint8, device=device).permute(0, 3, 1, 2)
    groups: dict[tuple[int, int], list[int]] = {}
    for k, img in enumerate(images):
        groups.setdefault((int(img.shape[-2]), int(img.shape[-1])), []).append(k)
    for (h, w), idx in groups.items():
        x = torch.stack([images[k] for k in idx])
        if (h, w) != (h_out, w_out):
            x = x.float()
            x = torch.matmul(area_weights(h, h_out, device), x)  # (n, 3, H, w)
            x = torch.matmul(x, area_weights(w, w_out, device).T)  # (n, 3, H, W)
            # cv2's integer-factor path rounds (sum + n / 2) / n, its float path to nearest, ties to even
            x = x.add_(0.5).floor_() if h % h_out == 0 and w % w_out == 0 else x.round_()
            x = x.clamp_(0, 255).to(torch.uint8)
        out[torch.tensor(idx, device=device)] = x
    return out


def decode_frames(
    data: torch.Tensor, offsets: torch.Tensor, size: tuple[int, int], device: torch.device | str
) -> torch.Tensor:
    """(N, 3, H, W) uint8 on ``device`` from N JPEGs held back to back in ``data`` (CPU uint8; offsets
    (N + 1,)), decoded as one batch; RuntimeError names nothing (the caller knows the frames)."""
    from torchvision.io import ImageReadMode, decode_jpeg

    o = offsets.tolist()
    chunks = [data[a:b] for a, b in itertools.pairwise(o)]
    if any(len(c) == 0 for c in chunks):
        raise RuntimeError("empty frame")
    images = decode_jpeg(chunks, mode=ImageReadMode.RGB, device=torch.device(device))
    return resize_area(images, size)


class BatchDecoder:
    """Decodes a collated batch's encoded frames on ``device`` into ``images`` (B, C, 3, H, W) uint8; a
    batch of decoded images passes through unchanged."""

    def __init__(self, frames: EncodedFrames, device: torch.device | str) -> None:
        self.frames, self.device = frames, torch.device(device)

    def __call__(self, batch: dict) -> dict:
        if BYTES not in batch:
            return batch
        data, offsets = batch.pop(BYTES), batch.pop(OFFSETS)
        b, c = offsets.shape[0], offsets.shape[1] - 1
        flat = torch.cat([offsets[:, :-1].reshape(-1), offsets[-1:, -1]])
        try:
            images = decode_frames(data, flat, self.frames.size, self.device)
        except RuntimeError:
            self._raise_bad(data, offsets, batch["index"].tolist())
            raise
        batch["images"] = images.unflatten(0, (b, c))
        return batch

    def _raise_bad(self, data: torch.Tensor, offsets: torch.Tensor, index: list[int]) -> None:
        """A one-line UserError naming the first frame of the batch that does not decode."""
        for row, i in enumerate(index):
            for cam, path in enumerate(self.frames.paths[i]):
                one = offsets[row, cam : cam + 2]
                try:
                    decode_frames(data[int(one[0]) : int(one[1])], one - one[0], self.frames.size, "cpu")
                except RuntimeError:
                    raise UserError(
                        f"cannot decode frame {path}; re-run `e2e-scale validate` on the log folder"
                    ) from None


def batch_decoder(dataset, device: torch.device | str) -> BatchDecoder | None:
    """The decoder ``loop.fit``/``predict`` apply to each batch: one when the dataset's frames are
    encoded, else None (frames decoded in the workers or read from the cache)."""
    frames = getattr(dataset, "frames", None)
    return BatchDecoder(frames, device) if isinstance(frames, EncodedFrames) else None
