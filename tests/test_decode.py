"""Where frames come from: the frame cache's budget decision, and JPEGs decoded per batch on the device
(run here on CPU tensors through the same code; the CUDA test runs where a GPU is visible)."""

from __future__ import annotations

import json
import pickle
import sys
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest
import torch
from torch.utils.data import DataLoader

from e2e_scale.errors import UserError
from e2e_scale.logs.io import frame_path
from e2e_scale.training import decode, loop
from e2e_scale.training import frames as frame_io
from e2e_scale.training.data import ResumableBatchSampler, TrajectoryDataset
from e2e_scale.training.samples import SampleSet

sys.path.insert(0, str(Path(__file__).parent))
from _train_helpers import TINY

GB = 10**9
CAMS = ("front", "left", "right")


# ---- the frame cache's budget ------------------------------------------------------------------------


def test_auto_budget_is_half_the_free_disk_and_half_the_ram():
    d = frame_io.decide_cache("auto", "auto", 5 * GB, free_disk=100 * GB, ram=16 * GB)
    assert d["use_cache"] and d["budget_gb"] == 8.0 and d["cache_gb"] == 5.0
    assert d["free_disk_gb"] == 100.0 and d["ram_gb"] == 16.0 and not d["built"]
    # the page cache could not hold it: decode on the fly although the disk has room
    d = frame_io.decide_cache("auto", "auto", 9 * GB, free_disk=100 * GB, ram=16 * GB)
    assert not d["use_cache"] and "exceeds the budget 8 GB" in d["reason"]
    # plenty of RAM, little disk: half the free disk is the limit
    assert not frame_io.decide_cache("auto", "auto", 6 * GB, free_disk=10 * GB, ram=64 * GB)["use_cache"]
    assert frame_io.decide_cache("auto", "auto", 5 * GB, free_disk=10 * GB, ram=64 * GB)["use_cache"]


def test_a_built_cache_needs_no_free_disk():
    d = frame_io.decide_cache("auto", "auto", 6 * GB, free_disk=1 * GB, ram=64 * GB, built=True)
    assert d["use_cache"] and d["budget_gb"] == 32.0 and d["built"]
    assert frame_io.decide_cache("auto", 7, 6 * GB, free_disk=0, ram=1 * GB, built=True)["use_cache"]


def test_an_explicit_budget_replaces_auto_but_not_the_disk():
    d = frame_io.decide_cache("auto", "20", 12 * GB, free_disk=30 * GB, ram=8 * GB)  # RAM not checked
    assert d["use_cache"] and d["budget_gb"] == 20.0
    assert not frame_io.decide_cache("auto", 10.0, 12 * GB, free_disk=30 * GB, ram=64 * GB)["use_cache"]
    # within the budget but it cannot be written
    assert not frame_io.decide_cache("auto", 20, 12 * GB, free_disk=11 * GB, ram=64 * GB)["use_cache"]


def test_true_and_false_override_the_budget_and_true_refuses_a_full_disk():
    assert frame_io.decide_cache("true", "auto", 50 * GB, free_disk=60 * GB, ram=8 * GB)["use_cache"]
    assert not frame_io.decide_cache("false", "auto", 1, free_disk=60 * GB, ram=8 * GB)["use_cache"]
    with pytest.raises(UserError, match=r"frame_cache=true: the frame cache needs 50\.0 GB .* 4\.0 GB free"):
        frame_io.decide_cache("true", "auto", 50 * GB, free_disk=4 * GB, ram=8 * GB)
    with pytest.raises(UserError, match=r"train\.frame_cache=sometimes"):
        frame_io.decide_cache("sometimes", "auto", 1, 1, 1)
    with pytest.raises(UserError, match="frame_cache_budget_gb=lots: a size in GB or auto"):
        frame_io.decide_cache("auto", "lots", 1, 1, 1)


def test_machine_figures_are_measured():
    assert frame_io.ram_bytes() > 10**8
    below = frame_io.free_disk_bytes(Path("/nonexistent/below/root"))  # its nearest existing parent
    assert 0 < below == frame_io.free_disk_bytes(Path("/"))


# ---- where JPEGs are decoded --------------------------------------------------------------------------


def test_decode_mode_follows_the_device():
    assert decode.resolve_decode("auto", "cpu", cuda_available=True) == "cpu"
    assert decode.resolve_decode("auto", "cuda", cuda_available=True) == "gpu"
    assert decode.resolve_decode("cpu", "cuda", cuda_available=True) == "cpu"
    assert decode.resolve_decode("auto", "cuda", cuda_available=False) == "cpu"
    with pytest.raises(UserError, match=r"train\.decode=gpu needs training on a CUDA device"):
        decode.resolve_decode("gpu", "cpu", cuda_available=False)
    with pytest.raises(UserError, match=r"train\.decode=fast: choose auto, cpu, gpu"):
        decode.resolve_decode("fast", "cpu")


@pytest.mark.parametrize(
    "src,dst,mean",
    [
        ((734, 270), (367, 135), 0.0),  # cv2's integer-factor path: exact
        ((734, 270), (64, 24), 1e-3),
        ((97, 41), (30, 13), 1e-3),
        ((97, 41), (150, 60), 0.1),  # upscaling: cv2's fixed-point linear weights
    ],
)
def test_device_resize_is_cv2_inter_area(src, dst, mean):
    rng = np.random.default_rng(1)
    img = rng.integers(0, 256, (src[1], src[0], 3), dtype=np.uint8)
    img = cv2.GaussianBlur(img, (0, 0), 1.5)  # image-like, and every rounding case still occurs
    ref = cv2.resize(img, dst, interpolation=cv2.INTER_AREA)
    got = decode.resize_area([torch.from_numpy(img).permute(2, 0, 1)], dst)[0].permute(1, 2, 0).numpy()
    assert got.shape == ref.shape
    diff = np.abs(got.astype(int) - ref.astype(int))
    assert diff.max() <= 1 and diff.mean() <= mean  # float weights vs cv2's fixed-point rounding


def _write_log(folder: Path, n: int, size: tuple[int, int], corrupt: str | None = None, cams=CAMS):
    """n frame states x 3 cameras of JPEGs; camera k's red channel is 60 k + 20 (tells cameras apart)."""
    rng = np.random.default_rng(0)
    rows = []
    w, h = size
    yy, xx = np.mgrid[0:h, 0:w]
    for i in range(n):
        for k, cam in enumerate(cams):
            img = np.zeros((h, w, 3), np.uint8)
            img[..., 2] = 60 * k + 20  # BGR: red
            img[..., 1] = ((xx * 3 + yy * 5 + 17 * i) % 200).astype(np.uint8)
            img[..., 0] = np.clip(rng.normal(120, 8, (h, w)), 0, 255).astype(np.uint8)
            rel = frame_path(f"s{i % 2}", cam, i)
            (folder / rel).parent.mkdir(parents=True, exist_ok=True)
            cv2.imwrite(str(folder / rel), img, [cv2.IMWRITE_JPEG_QUALITY, 95])
            if corrupt == rel:
                (folder / rel).write_bytes(b"\xff\xd8 not a jpeg")
            rows.append({"session_id": f"s{i % 2}", "state_index": i, "camera": cam, "path": rel})
    return pd.DataFrame(rows)


def _datasets(folder: Path, n: int, size_src, size_dst, corrupt=None, cams=CAMS):
    frames = _write_log(folder, n, size_src, corrupt, cams)
    keys = frames.drop_duplicates(["session_id", "state_index"])[["session_id", "state_index"]]
    keys = keys.reset_index(drop=True)
    table = keys.assign(
        action="lane_keep", action_distance_m=np.nan, action_angle_deg=np.nan, speed_mps=10.0,
        accel_mps2=0.0, jerk_mps3=0.0,
    )  # fmt: skip
    s = SampleSet(table, np.zeros((n, 15, 2), np.float32), {})
    paths = frame_io.frame_paths(frames, keys, cams)
    jpeg = TrajectoryDataset(s, frame_io.JpegFrames(folder, paths, size_dst), TINY.distance_bins_m)
    enc = TrajectoryDataset(s, decode.EncodedFrames(folder, paths, size_dst), TINY.distance_bins_m)
    return jpeg, enc, paths


def _batches(ds, batch, steps, workers=0):
    sampler = ResumableBatchSampler(len(ds), batch, 0, 0, steps)
    return list(DataLoader(ds, batch_sampler=sampler, num_workers=workers, collate_fn=decode.collate))


def test_batched_decode_matches_the_workers_cv2_decode_with_cameras_in_order(tmp_path):
    jpeg, enc, paths = _datasets(tmp_path, 6, (96, 40), (40, 17))
    decoder = decode.batch_decoder(enc, "cpu")
    assert decode.batch_decoder(jpeg, "cpu") is None  # decoded in the workers already
    item = pickle.loads(pickle.dumps(enc[1]["images"]))  # as a worker sends it
    assert torch.equal(item.data, enc[1]["images"].data) and item.lengths.tolist() == [
        len((tmp_path / p).read_bytes()) for p in paths[1]
    ]
    for ref, raw in zip(_batches(jpeg, 4, 3), _batches(enc, 4, 3), strict=True):
        assert decode.BYTES in raw and raw[decode.OFFSETS].shape == (4, len(CAMS) + 1)
        got = decoder(raw)
        assert decode.BYTES not in got and got["images"].dtype == torch.uint8
        assert got["images"].shape == ref["images"].shape == (4, 3, 3, 17, 40)
        assert got["images"].stride() == ref["images"].stride()  # channels-last, as collated
        assert torch.equal(got["index"], ref["index"]) and torch.equal(got["kin"], ref["kin"])
        diff = (got["images"].int() - ref["images"].int()).abs()
        assert diff.max() <= 1, diff.max()  # the same libjpeg decode; resize rounding only
        red = got["images"][:, :, 0].float().mean(dim=(-2, -1))  # (B, C): camera k is 60 k + 20
        assert torch.allclose(red, torch.tensor([20.0, 80.0, 140.0]).expand_as(red), atol=3)
    # the odd figure decodes one camera of one sample on the CPU
    assert enc.frames[2][1].shape == (17, 40, 3) and abs(float(enc.frames[2][1][..., 0].mean()) - 80) < 3


def test_a_corrupt_jpeg_in_a_batch_is_one_line_naming_the_frame(tmp_path):
    bad = frame_path("s1", "left", 3)
    _, enc, _ = _datasets(tmp_path, 6, (48, 24), (24, 12), corrupt=bad)
    decoder = decode.batch_decoder(enc, "cpu")
    with pytest.raises(UserError) as err:
        for b in _batches(enc, 6, 1):
            decoder(b)
    msg = str(err.value)
    assert "\n" not in msg and msg.startswith(f"cannot decode frame {bad};") and "e2e-scale validate" in msg


def test_the_loop_trains_and_predicts_the_same_from_encoded_frames(tmp_path):
    torch.set_num_threads(1)
    jpeg, enc, _ = _datasets(tmp_path / "log", 4, (64, 32), (32, 16), cams=CAMS[:1])
    settings = loop.FitSettings(batch_size=4, total_steps=2, lr=1e-3, checkpoint_every=1000, progress=False)
    losses, preds = [], []
    for name, ds in (("jpeg", jpeg), ("enc", enc)):
        torch.manual_seed(0)
        from e2e_scale.model.network import TrajectoryModel

        model = TrajectoryModel(TINY)
        loop.fit(model, ds, settings, tmp_path / name)
        rows = (tmp_path / name / loop.STEP_LOG).read_text().splitlines()
        losses.append([json.loads(r)["loss"] for r in rows])
        preds.append(loop.predict(model, ds, 3))
    # the same pixels in the same memory layout: the same kernels, the same numbers
    assert len(losses[1]) == 2 and losses[1] == losses[0]
    assert preds[1].shape == (4, 15, 2) and np.array_equal(preds[1], preds[0])


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device (nvJPEG); none visible here")
def test_gpu_decode_matches_cv2_within_decoder_tolerance(tmp_path):
    jpeg, enc, _ = _datasets(tmp_path, 8, (734, 270), (367, 135))
    decoder = decode.batch_decoder(enc, "cuda")
    for ref, raw in zip(_batches(jpeg, 4, 2), _batches(enc, 4, 2), strict=True):
        raw = {k: v.pin_memory() if isinstance(v, torch.Tensor) else v for k, v in raw.items()}
        got = decoder(raw)
        assert got["images"].device.type == "cuda" and got["images"].shape == ref["images"].shape
        diff = (got["images"].cpu().int() - ref["images"].int()).abs().float()
        # nvJPEG's IDCT and chroma upsampling differ from libjpeg-turbo's by a few levels
        assert diff.max() <= 16 and diff.mean() < 1.5, (diff.max(), diff.mean())
