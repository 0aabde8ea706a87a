"""The closed loop: render, predict, control, integrate, check the footprint, reset on failure, repeat.

All instances of all scenarios step together, so the policy sees one batch per control step (the model's
forward pass is what batching pays for). The policy gets rendered camera images (RGB, as in training),
the navigation command for the route ahead encoded like the training labels, and speed, acceleration and
jerk from the simulated history; it returns waypoints in the ego frame at the training waypoint times.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import cv2
import numpy as np

from e2e_scale.errors import UserError
from e2e_scale.model.encoding import encode_actions
from e2e_scale.sim.controller import ControllerGains, SpeedPID, implied_speed, pure_pursuit
from e2e_scale.sim.road import Route
from e2e_scale.sim.scenarios import Instance, Scenario
from e2e_scale.sim.vehicle import VehicleParams, VehicleState, footprint_corners, step
from e2e_scale.training.samples import waypoint_times

log = logging.getLogger(__name__)

_BEHIND_M = 10.0  # progress is searched this far behind the last projection [m]
_AHEAD_M = 80.0  # ... and this far ahead of it [m]


@dataclass
class Observation:
    """The model's inputs for a batch of instances, plus what the oracle planners read."""

    images: np.ndarray | None  # (N, C, H, W, 3) uint8 RGB; None when the policy does not look
    action: np.ndarray  # (N, action_dim) float32, the navigation command
    kin: np.ndarray  # (N, 3) float32: speed [m/s], acceleration [m/s^2], jerk [m/s^3]
    poses: np.ndarray  # (N, 3) x, y, heading [m, m, rad]
    progress_s: np.ndarray  # (N,) arc length along each instance's route [m]
    routes: list[Route]
    target_speed: np.ndarray  # (N,) the scenario's cruise speed [m/s]


class Policy(Protocol):
    needs_images: bool

    def __call__(self, obs: Observation) -> np.ndarray:
        """(N, T, 2) waypoints in the ego frame [m] at ``waypoint_times()``."""
        ...


class Dynamics(Protocol):
    """What moves the egos (and any traffic): our bicycle, or highway-env (``sim.highway``).

    Poses are the rear-axle pose the renderer and the footprint check use; commands are the controller's
    steering angle (for ``VehicleParams.wheelbase_m``) and acceleration, before the vehicle's limits.
    """

    @property
    def poses(self) -> np.ndarray: ...  # (N, 3) x, y, heading [m, m, rad]

    @property
    def speed(self) -> np.ndarray: ...  # (N,) [m/s]

    def step(self, idx: np.ndarray, steer: np.ndarray, accel: np.ndarray, dt: float) -> np.ndarray:
        """Advance the instances ``idx`` by ``dt``; returns the distance each travelled [m]."""
        ...

    def reset(self, i: int, pose: np.ndarray) -> None:
        """Put ego ``i`` at ``pose`` with its wheels straight (after a failure)."""
        ...

    def finite(self) -> np.ndarray: ...  # (N,) no NaN or inf in the state


class BicycleDynamics:
    """The default: the batched kinematic bicycle of ``sim.vehicle``, no traffic."""

    def __init__(self, poses: np.ndarray, speeds: np.ndarray, vehicle: VehicleParams) -> None:
        self.state = VehicleState.at(poses, speeds)
        self.vehicle = vehicle

    @property
    def poses(self) -> np.ndarray:
        return self.state.poses

    @property
    def speed(self) -> np.ndarray:
        return self.state.speed

    def step(self, idx: np.ndarray, steer: np.ndarray, accel: np.ndarray, dt: float) -> np.ndarray:
        fields = ("x", "y", "heading", "speed", "steer")
        sub = VehicleState(*(getattr(self.state, f)[idx] for f in fields))
        ds = step(sub, steer, accel, dt, self.vehicle)
        for f in fields:
            getattr(self.state, f)[idx] = getattr(sub, f)
        return ds

    def reset(self, i: int, pose: np.ndarray) -> None:
        self.state.x[i], self.state.y[i], self.state.heading[i] = pose
        self.state.steer[i] = 0.0

    def finite(self) -> np.ndarray:
        return self.state.finite()


#: builds the dynamics from the start poses and speeds of every instance
DynamicsFactory = Callable[[np.ndarray, np.ndarray], Dynamics]


@dataclass(frozen=True)
class LoopSettings:
    rate_hz: float = 10.0  # control rate [Hz]
    reset_ahead_m: float = 20.0  # after a failure the ego restarts this far along the route [m]
    max_time_factor: float = 3.0  # an instance stops after this times the time its length takes [-]
    record_instance: int = 0  # the instance whose first frames are kept for the rollout figure
    record_steps: int = 0  # how many frames to keep [steps]
    batch: int = 64  # instances per policy call [count]


@dataclass
class Failure:
    instance: int
    scenario: str
    step: int
    x: float
    y: float
    heading: float
    distance_m: float  # distance the instance had driven when it failed [m]


@dataclass
class LoopResult:
    distance_m: np.ndarray  # (N,) distance driven by each instance [m]
    failures: list[Failure]
    paths: list[np.ndarray]  # per instance (steps, 3) poses
    steps: int  # control steps summed over instances
    seconds: dict[str, float]  # time spent rendering, in the policy and in the controller [s]
    frames: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = field(default_factory=list)  # image, pred, pose
    timeouts: int = 0  # instances stopped by the time limit before their length
    collisions: list = field(default_factory=list)  # contacts with traffic (highway-env), not failures
    frame_traffic: list[np.ndarray] = field(default_factory=list)  # per frame (M, 3) traffic poses

    def failures_of(self, instance: int) -> int:
        return sum(f.instance == instance for f in self.failures)


class Renderer:
    """The cameras of the training rig, drawn from the simulated pose at the training image size."""

    def __init__(self, cameras: Sequence, size: tuple[int, int] | None = None) -> None:
        from e2e_scale.world.raster import render

        self._render = render
        self.cameras = list(cameras)
        self.size = tuple(size) if size else None
        w, h = self.size or (self.cameras[0].width, self.cameras[0].height)
        self.shape = (len(self.cameras), h, w, 3)

    def __call__(self, scenarios: Sequence[Scenario], poses: np.ndarray) -> np.ndarray:
        out = np.empty((len(poses), *self.shape), dtype=np.uint8)
        for i, (sc, pose) in enumerate(zip(scenarios, poses, strict=True)):
            for c, cam in enumerate(self.cameras):
                bgr = self._render(sc.scene, cam, pose, sc.daylight, sc.surface)
                if self.size and (bgr.shape[1], bgr.shape[0]) != self.size:
                    bgr = cv2.resize(bgr, self.size, interpolation=cv2.INTER_AREA)
                cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB, dst=out[i, c])
        return out


def _progress(route: Route, xy: np.ndarray, s_prev: float) -> float:
    """Arc length of the route vertex nearest ``xy`` near the last progress (routes may overlap a ring)."""
    lo, hi = np.searchsorted(route.s, [s_prev - _BEHIND_M, s_prev + _AHEAD_M])
    hi = max(hi, lo + 1)
    d = np.sum((route.points[lo:hi] - xy) ** 2, axis=1)
    return float(route.s[lo + int(np.argmin(d))])


def route_commands(
    routes: Sequence[Route], progress_s: np.ndarray, speed: np.ndarray, distance_bins_m: Sequence[float]
) -> np.ndarray:
    """The navigation command of each route ahead, encoded like the training labels.

    A turn counts once it lies within what the ego drives over the model's horizon (as the labels do).
    """
    horizon = float(waypoint_times()[-1])
    cmds = [
        r.command(float(s), max(20.0, float(v) * horizon))
        for r, s, v in zip(routes, progress_s, speed, strict=True)
    ]
    return encode_actions(
        [c[0] for c in cmds], np.array([c[1] for c in cmds]), np.array([c[2] for c in cmds]), distance_bins_m
    )


def run_loop(
    scenarios: Sequence[Scenario],
    insts: Sequence[Instance],
    policy: Policy,
    vehicle: VehicleParams,
    gains: ControllerGains,
    settings: LoopSettings,
    renderer: Renderer | None = None,
    distance_bins_m: Sequence[float] = (0.0, 10.0, 20.0, 30.0, 50.0, 75.0, 100.0, 150.0),
    progress: bool = False,
    dynamics: DynamicsFactory | None = None,
) -> LoopResult:
    """Drive every instance its scenario's length (or to the time limit), counting and resetting failures.

    ``dynamics`` builds what moves the egos from their start poses and speeds (default: our bicycle).
    """
    n = len(insts)
    dt = 1.0 / settings.rate_hz
    times = waypoint_times()
    sc_of = [scenarios[i.scenario] for i in insts]
    routes = [i.route for i in insts]
    s_start = np.array([i.start_s for i in insts], dtype=float)
    start = np.stack([r.pose_at(s) for r, s in zip(routes, s_start, strict=True)])
    speed0 = np.array([sc.speed_mps for sc in sc_of], dtype=float)
    dyn = (dynamics or (lambda p, v: BicycleDynamics(p, v, vehicle)))(start, speed0)
    target_speed = np.array([sc.speed_mps for sc in sc_of])
    length = np.array([sc.length_m for sc in sc_of])
    end_s = np.array([r.length for r in routes]) - _AHEAD_M
    max_steps = np.ceil(settings.max_time_factor * length / np.maximum(target_speed, 1.0) / dt).astype(int)
    pid = SpeedPID(n, gains)
    accel = np.zeros(n)
    jerk = np.zeros(n)
    progress_s = s_start.copy()
    driven = np.zeros(n)
    steps_done = np.zeros(n, dtype=int)
    done = np.zeros(n, dtype=bool)
    paths: list[list[np.ndarray]] = [[p] for p in dyn.poses]
    failures: list[Failure] = []
    seconds = {"render": 0.0, "model": 0.0, "controller": 0.0}
    frames: list = []
    frame_traffic: list = []
    traffic_of = getattr(dyn, "traffic", None)
    if policy.needs_images and renderer is None:
        raise ValueError("the policy needs images: pass a renderer")
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(
            total=round(float(length.sum() / 1000.0), 2),
            unit="km",
            desc="closed loop",
            bar_format="{l_bar}{bar}| {n:.2f}/{total:.2f} km [{elapsed}<{remaining}]",
        )
    total_steps = 0
    while not done.all():
        active = np.flatnonzero(~done)
        poses = dyn.poses
        speed = dyn.speed
        pred = np.empty((len(active), len(times), 2))
        for b0 in range(0, len(active), settings.batch):
            idx = active[b0 : b0 + settings.batch]
            t0 = time.perf_counter()
            images = renderer([sc_of[i] for i in idx], poses[idx]) if policy.needs_images else None
            t1 = time.perf_counter()
            kin = np.stack([speed[idx], accel[idx], jerk[idx]], axis=1)
            obs = Observation(
                images,
                route_commands([routes[i] for i in idx], progress_s[idx], speed[idx], distance_bins_m),
                kin.astype(np.float32),
                poses[idx],
                progress_s[idx],
                [routes[i] for i in idx],
                target_speed[idx],
            )
            pred[b0 : b0 + len(idx)] = policy(obs)
            seconds["render"] += t1 - t0
            seconds["model"] += time.perf_counter() - t1
            recording = images is not None and len(frames) < settings.record_steps
            if recording and settings.record_instance in idx:
                k = int(np.flatnonzero(idx == settings.record_instance)[0])
                frames.append((images[k, 0].copy(), pred[b0 + k].copy(), poses[idx[k]].copy()))
                if traffic_of is not None:
                    frame_traffic.append(traffic_of(int(idx[k])))
        t2 = time.perf_counter()
        bad = ~np.isfinite(pred).all(axis=(1, 2))
        if bad.any():
            i = int(active[np.flatnonzero(bad)[0]])
            raise UserError(
                f"closed-loop scenario {sc_of[i].name} instance {i}: the policy returned NaN at step "
                f"{steps_done[i]}; check the checkpoint"
            )
        v_before = speed[active].copy()
        steer = pure_pursuit(pred, v_before, vehicle.wheelbase_m, gains)
        v_cmd = implied_speed(pred, times, gains.speed_horizon_s)
        a_cmd = pid(v_cmd, v_before, dt, active)
        ds = dyn.step(active, steer, a_cmd, dt)
        ok = dyn.finite()[active]
        if not ok.all():
            i = int(active[np.flatnonzero(~ok)[0]])
            raise UserError(
                f"closed-loop scenario {sc_of[i].name} instance {i}: the controller diverged (NaN state) at "
                f"step {steps_done[i]}; check closed_loop.controller and closed_loop.vehicle"
            )
        a_new = (dyn.speed[active] - v_before) / dt
        jerk[active] = (a_new - accel[active]) / dt
        accel[active] = a_new
        driven[active] += ds
        steps_done[active] += 1
        total_steps += len(active)
        poses = dyn.poses
        corners = footprint_corners(poses[active], vehicle)
        outside = np.zeros(len(active), dtype=bool)
        for sc_idx in {insts[i].scenario for i in active}:
            m = np.array([insts[i].scenario == sc_idx for i in active])
            outside[m] = ~scenarios[sc_idx].drivable.contains(corners[m]).all(axis=1)
        for k, i in enumerate(active):
            progress_s[i] = _progress(routes[i], poses[i, :2], progress_s[i])
            if outside[k]:
                failures.append(
                    Failure(
                        int(i), sc_of[i].name, int(steps_done[i]), *map(float, poses[i]), float(driven[i])
                    )
                )
                progress_s[i] = min(progress_s[i] + settings.reset_ahead_m, routes[i].length)
                dyn.reset(int(i), routes[i].pose_at(progress_s[i]))
                poses[i] = dyn.poses[i]
                accel[i] = 0.0
                jerk[i] = 0.0
                pid.reset(np.array([i]))
            paths[i].append(poses[i].copy())
        finished = (driven >= length) | (progress_s >= end_s) | (steps_done >= max_steps)
        newly = finished & ~done
        if bar is not None and newly.any():
            bar.update(float(np.minimum(driven, length)[newly].sum() / 1000.0))
        done |= finished
        seconds["controller"] += time.perf_counter() - t2
    if bar is not None:
        bar.close()
    timeouts = int(((steps_done >= max_steps) & (driven < length) & (progress_s < end_s)).sum())
    return LoopResult(
        driven,
        failures,
        [np.array(p) for p in paths],
        total_steps,
        seconds,
        frames,
        timeouts,
        list(getattr(dyn, "collisions", [])),
        frame_traffic,
    )
