"""Rule-based tracking of a predicted trajectory: pure pursuit for steering, PID on the implied speed.

The model predicts waypoints in the ego frame (x forward, y left) at fixed future times; the controller
turns them into a steering angle and an acceleration for the bicycle model, batched over instances.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from e2e_scale.fields import setting


@dataclass
class ControllerGains:
    lookahead_s: float = setting(1.0, "s", "look-ahead distance = this x speed")
    min_lookahead_m: float = setting(4.0, "m", "shortest look-ahead distance")
    speed_horizon_s: float = setting(1.0, "s", "target speed = the path's mean speed up to this time")
    kp: float = setting(1.0, "1/s", "proportional gain")
    ki: float = setting(0.1, "1/s^2", "integral gain")
    kd: float = setting(0.0, "-", "derivative gain")
    integral_limit: float = setting(5.0, "m", "anti-windup bound of the integrated speed error")


def _arc_point(path: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """(N, 2) point at arc length ``dist`` along each (N, T, 2) path starting at the ego (0, 0).

    Beyond the path's end the last segment is extended, so a short prediction still gives a direction.
    """
    n = len(path)
    pts = np.concatenate([np.zeros((n, 1, 2)), path], axis=1)
    seg = np.linalg.norm(np.diff(pts, axis=1), axis=2)
    cum = np.concatenate([np.zeros((n, 1)), np.cumsum(seg, axis=1)], axis=1)
    k = np.clip((cum < dist[:, None]).sum(axis=1) - 1, 0, seg.shape[1] - 1)
    rows = np.arange(n)
    a, b = pts[rows, k], pts[rows, k + 1]
    length = np.maximum(seg[rows, k], 1e-6)
    frac = (dist - cum[rows, k]) / length
    return a + (b - a) * frac[:, None]


def pure_pursuit(path: np.ndarray, speed: np.ndarray, wheelbase_m: float, g: ControllerGains) -> np.ndarray:
    """(N,) steering angle [rad] that puts the rear axle on a circle through the look-ahead point."""
    ld = np.maximum(g.min_lookahead_m, g.lookahead_s * np.asarray(speed, dtype=float))
    target = _arc_point(np.asarray(path, dtype=float), ld)
    dist = np.maximum(np.linalg.norm(target, axis=1), 1e-3)
    alpha = np.arctan2(target[:, 1], target[:, 0])
    return np.arctan2(2.0 * wheelbase_m * np.sin(alpha), dist)


def implied_speed(path: np.ndarray, times_s: np.ndarray, horizon_s: float) -> np.ndarray:
    """(N,) mean speed [m/s] along the path up to the waypoint nearest ``horizon_s``."""
    k = int(np.argmin(np.abs(np.asarray(times_s) - horizon_s)))
    pts = np.concatenate([np.zeros((len(path), 1, 2)), np.asarray(path, dtype=float)], axis=1)
    arc = np.linalg.norm(np.diff(pts[:, : k + 2], axis=1), axis=2).sum(axis=1)
    return arc / float(times_s[k])


class SpeedPID:
    """PID on the speed error, one integrator per instance; ``reset`` clears instances after a failure."""

    def __init__(self, n: int, g: ControllerGains) -> None:
        self.g = g
        self.integral = np.zeros(n)
        self.previous = np.full(n, np.nan)

    def __call__(
        self, target: np.ndarray, speed: np.ndarray, dt: float, idx: np.ndarray | None = None
    ) -> np.ndarray:
        """Acceleration command [m/s^2] for the instances ``idx`` (all when None)."""
        idx = np.arange(len(self.integral)) if idx is None else np.asarray(idx)
        err = np.asarray(target, dtype=float) - np.asarray(speed, dtype=float)
        g = self.g
        integral = np.clip(self.integral[idx] + err * dt, -g.integral_limit, g.integral_limit)
        prev = self.previous[idx]
        deriv = np.where(np.isfinite(prev), (err - prev) / dt, 0.0)
        self.integral[idx], self.previous[idx] = integral, err
        return g.kp * err + g.ki * integral + g.kd * deriv

    def reset(self, mask: np.ndarray) -> None:
        self.integral[mask] = 0.0
        self.previous[mask] = np.nan
