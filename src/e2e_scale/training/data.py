"""The torch side of the samples: a Dataset of uint8 frames + inputs + targets, a resumable batch order.

The batch order is a pure function of (seed, epoch): epoch ``e`` is a permutation drawn from
``default_rng([seed, e])``, padded by its own start to a whole number of global batches. Global batch
``b`` of an epoch is split into equal, contiguous per-rank shares, so N processes together see exactly
the batches one process sees, and a run restarted at any step sees the batches it would have seen.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence

import numpy as np
import torch
from torch.utils.data import Dataset, Sampler

from e2e_scale.model.encoding import encode_actions
from e2e_scale.training.decode import EncodedImages
from e2e_scale.training.samples import SampleSet


class TrajectoryDataset(Dataset):
    """Item i: dict(images uint8 (C, 3, H, W), action, kin (3,), target (T, 2), index); images stay
    :class:`EncodedImages` when the frames are read encoded (decoded per batch on the device)."""

    def __init__(self, samples: SampleSet, frames: Sequence, distance_bins_m: Sequence[float]) -> None:
        t = samples.table
        self.frames = frames
        self.action = encode_actions(
            t["action"].to_numpy(),
            t["action_distance_m"].to_numpy(float),
            t["action_angle_deg"].to_numpy(float),
            distance_bins_m,
        )
        self.kin = np.array(t[["speed_mps", "accel_mps2", "jerk_mps3"]].to_numpy(np.float32), copy=True)
        self.target = np.asarray(samples.waypoints, dtype=np.float32)  # a memmap stays one (no copy)

    def __len__(self) -> int:
        return len(self.target)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        img = self.frames[i]
        if not isinstance(img, EncodedImages):
            img = torch.from_numpy(np.ascontiguousarray(img)).permute(0, 3, 1, 2)
        return {
            "images": img,
            "action": torch.from_numpy(self.action[i]),
            "kin": torch.from_numpy(self.kin[i]),
            "target": torch.from_numpy(self.target[i]),
            "index": torch.tensor(i),
        }


def epoch_order(n: int, batch: int, seed: int, epoch: int) -> np.ndarray:
    """Sample indices of one epoch, a whole number of global batches long (padded from its start)."""
    perm = np.random.default_rng([seed, epoch]).permutation(n)
    steps = -(-n // batch)
    pad = steps * batch - n
    return np.concatenate([perm, np.resize(perm, pad)]) if pad else perm


class ResumableBatchSampler(Sampler[list[int]]):
    """This rank's share of global batches ``start .. stop-1`` (global step numbers, across epochs)."""

    def __init__(
        self, n: int, batch: int, seed: int, start: int, stop: int, rank: int = 0, world: int = 1
    ) -> None:
        if batch % world:
            raise ValueError(f"global batch {batch} must be divisible by the {world} processes")
        self.n, self.batch, self.seed, self.start, self.stop = n, batch, seed, start, stop
        self.rank, self.world = rank, world
        self.steps_per_epoch = -(-n // batch)

    def __len__(self) -> int:
        return max(0, self.stop - self.start)

    def __iter__(self) -> Iterator[list[int]]:
        share = self.batch // self.world
        order, order_epoch = None, -1
        for step in range(self.start, self.stop):
            epoch, b = divmod(step, self.steps_per_epoch)
            if epoch != order_epoch:
                order, order_epoch = epoch_order(self.n, self.batch, self.seed, epoch), epoch
            lo = b * self.batch + self.rank * share
            yield order[lo : lo + share].tolist()
