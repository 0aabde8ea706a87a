"""Planners the loop can drive: oracle and broken baselines for sanity checks, and a trained model.

The oracle returns the route's lane centre ahead at the cruise speed (it should never fail on a default
scenario); the straight-line planner ignores the road (it fails on every curve); the veering planner
bends off to one side (it leaves the road and is reset, again and again).
"""

from __future__ import annotations

import numpy as np

from e2e_scale.sim.loop import Observation
from e2e_scale.training.samples import waypoint_times


def to_ego(points: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """(N, T, 2) map-frame points into the ego frame (x forward, y left) of (N, 3) poses."""
    d = points - poses[:, None, :2]
    c, s = np.cos(poses[:, 2])[:, None], np.sin(poses[:, 2])[:, None]
    return np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], axis=-1)


class OraclePolicy:
    """The lane centre ahead along the route, at the cruise speed or the route's speed cap in turns."""

    needs_images = False

    def __init__(self, substep_s: float = 0.05) -> None:
        self.times = waypoint_times()
        self.substep = substep_s

    def __call__(self, obs: Observation) -> np.ndarray:
        out = np.empty((len(obs.poses), len(self.times), 2))
        n_sub = round(float(self.times[-1]) / self.substep)
        pick = np.round(self.times / self.substep).astype(int) - 1
        for k, route in enumerate(obs.routes):
            if route.speed_cap is None:
                s = obs.progress_s[k] + obs.target_speed[k] * self.times
            else:  # integrate the speed profile in time
                s_sub = np.empty(n_sub)
                cur = float(obs.progress_s[k])
                for j in range(n_sub):
                    cur += float(route.speed_at(cur, obs.target_speed[k])) * self.substep
                    s_sub[j] = cur
                s = s_sub[pick]
            out[k] = route.xy_at(s)
        return to_ego(out, obs.poses)


class StraightPolicy:
    """Straight ahead at the cruise speed, whatever the road does."""

    needs_images = False

    def __init__(self) -> None:
        self.times = waypoint_times()

    def __call__(self, obs: Observation) -> np.ndarray:
        x = obs.target_speed[:, None] * self.times[None, :]
        return np.stack([x, np.zeros_like(x)], axis=-1)


class VeerPolicy:
    """A circle of radius ``radius_m`` to the left (> 0) or right (< 0): it drives off the road."""

    needs_images = False

    def __init__(self, radius_m: float = 60.0) -> None:
        self.times = waypoint_times()
        self.radius = float(radius_m)

    def __call__(self, obs: Observation) -> np.ndarray:
        arc = obs.target_speed[:, None] * self.times[None, :]
        phi = arc / self.radius
        return np.stack([self.radius * np.sin(phi), self.radius * (1 - np.cos(phi))], axis=-1)


class ModelPolicy:
    """A trained TrajectoryModel: images (N, C, H, W, 3) uint8 RGB -> float [0, 1], as in training.

    ``precision="bf16"`` runs the forward pass under bf16 autocast, as the run was trained (the model is
    most of a control step's time)."""

    needs_images = True

    def __init__(self, model, device="cpu", precision: str = "fp32") -> None:
        import torch

        self.torch = torch
        self.model = model.eval().to(device)
        self.device = torch.device(device)
        self.bf16 = precision == "bf16"

    def __call__(self, obs: Observation) -> np.ndarray:
        torch = self.torch
        autocast = torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=self.bf16)
        with torch.inference_mode(), autocast:
            img = torch.from_numpy(obs.images).to(self.device).permute(0, 1, 4, 2, 3).float().div_(255.0)
            action = torch.from_numpy(obs.action).to(self.device)
            kin = torch.from_numpy(obs.kin).to(self.device)
            return self.model(img, action, kin).float().cpu().numpy().astype(float)
