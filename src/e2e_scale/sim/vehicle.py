"""Kinematic bicycle model of the ego, batched over scenario instances, with steering and acceleration limits.

The reference point is the rear axle centre (the pose the renderer and the footprint check use), so the
heading rate is ``v / wheelbase * tan(steer)`` without slip terms: good enough at the lateral accelerations
lane keeping needs, and cheap enough to step many instances at once.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from e2e_scale.fields import setting


@dataclass
class VehicleParams:
    wheelbase_m: float = setting(2.8, "m", "rear to front axle")
    length_m: float = setting(4.7, "m", "footprint length")
    width_m: float = setting(1.9, "m", "footprint width")
    rear_overhang_m: float = setting(0.95, "m", "rear axle to rear bumper")
    max_steer_rad: float = setting(0.55, "rad", "steering angle limit")
    max_steer_rate_radps: float = setting(0.8, "rad/s", "steering rate limit")
    max_accel_mps2: float = setting(3.0, "m/s^2", "acceleration limit")
    max_decel_mps2: float = setting(6.0, "m/s^2", "braking limit")
    max_speed_mps: float = setting(45.0, "m/s", "top speed")


@dataclass
class VehicleState:
    """(N,) arrays: position [m], heading [rad], speed [m/s], steering angle [rad]."""

    x: np.ndarray
    y: np.ndarray
    heading: np.ndarray
    speed: np.ndarray
    steer: np.ndarray

    @classmethod
    def at(cls, poses: np.ndarray, speeds: np.ndarray) -> VehicleState:
        poses = np.asarray(poses, dtype=float).reshape(-1, 3)
        n = len(poses)
        return cls(
            poses[:, 0].copy(),
            poses[:, 1].copy(),
            poses[:, 2].copy(),
            np.broadcast_to(np.asarray(speeds, dtype=float), (n,)).copy(),
            np.zeros(n),
        )

    @property
    def poses(self) -> np.ndarray:
        """(N, 3) x, y, heading."""
        return np.stack([self.x, self.y, self.heading], axis=1)

    def finite(self) -> np.ndarray:
        """(N,) bool: no NaN or inf anywhere in the instance's state (a diverged controller shows here)."""
        return np.isfinite(np.stack([self.x, self.y, self.heading, self.speed, self.steer])).all(axis=0)


def step(
    state: VehicleState,
    steer_cmd: np.ndarray,
    accel_cmd: np.ndarray,
    dt: float,
    p: VehicleParams,
    substeps: int = 2,
) -> np.ndarray:
    """Advance every instance by ``dt`` in place; returns the (N,) distance each one travelled [m].

    The commands are clipped to the limits: steering angle and rate, acceleration and braking, speed in
    [0, max_speed]. Substeps integrate the curvature more accurately than one Euler step at 10 Hz.
    """
    target = np.clip(np.asarray(steer_cmd, dtype=float), -p.max_steer_rad, p.max_steer_rad)
    max_delta = p.max_steer_rate_radps * dt
    state.steer = state.steer + np.clip(target - state.steer, -max_delta, max_delta)
    accel = np.clip(np.asarray(accel_cmd, dtype=float), -p.max_decel_mps2, p.max_accel_mps2)
    h = dt / substeps
    travelled = np.zeros_like(state.x)
    curvature = np.tan(state.steer) / p.wheelbase_m
    for _ in range(substeps):
        v0 = state.speed
        v1 = np.clip(v0 + accel * h, 0.0, p.max_speed_mps)
        ds = 0.5 * (v0 + v1) * h
        mid = state.heading + 0.5 * ds * curvature
        state.x = state.x + ds * np.cos(mid)
        state.y = state.y + ds * np.sin(mid)
        state.heading = state.heading + ds * curvature
        state.speed = v1
        travelled += ds
    state.heading = (state.heading + np.pi) % (2 * np.pi) - np.pi
    return travelled


def footprint_corners(poses: np.ndarray, p: VehicleParams) -> np.ndarray:
    """(N, 4, 2) corners of each vehicle's rectangle in the map frame (rear-left, rear-right, front-...)."""
    poses = np.asarray(poses, dtype=float).reshape(-1, 3)
    rear, front, half = -p.rear_overhang_m, p.length_m - p.rear_overhang_m, p.width_m / 2
    local = np.array([[rear, half], [rear, -half], [front, -half], [front, half]])
    c, s = np.cos(poses[:, 2])[:, None], np.sin(poses[:, 2])[:, None]
    x = poses[:, 0:1] + c * local[None, :, 0] - s * local[None, :, 1]
    y = poses[:, 1:2] + s * local[None, :, 0] + c * local[None, :, 1]
    return np.stack([x, y], axis=-1)
