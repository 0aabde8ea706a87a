"""The synthetic world's plan from its config, and chosen sessions of it driven and rendered again.

generate draws every session of the world from ``world``/``camera``/``generate`` settings alone (seeded), so
any session can be driven again, state for state, long after generate ran. That is how the held-out
sessions get denser frames once the split (which needs the whole world's logs) has chosen them:
:func:`render_sessions` rebuilds their regions, drives them again, checks the drive against the log's own
ego states and renders every n-th state with generate's own renderer.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pandas as pd
from omegaconf import DictConfig

from e2e_scale.errors import UserError
from e2e_scale.fields import pick
from e2e_scale.logs import framestore
from e2e_scale.world.sessions import SessionPlan

log = logging.getLogger(__name__)

#: largest position difference [m] between a session driven again and its logged ego states
REPLAY_TOL_M = 1e-3


@dataclass
class WorldPlan:
    """Every session of the world (recovery clips after the rest), the hub regions and the cameras."""

    plans: list[SessionPlan]
    hubs: Sequence[int]
    cameras: list
    sheet_camera: object
    sheet_ids: frozenset[str]
    recovery: list | None  # (clip plan, perturbation) pairs, None when generate.recovery is off


def recovery_clips(cfg: DictConfig, plans: list) -> list | None:
    """The recovery clips' plans and perturbations (``generate.recovery``), or None when off."""
    from e2e_scale.world.driving import plan_recovery_clips

    g, w = cfg.generate, cfg.world
    if not g.recovery:
        return None
    if not 0 < g.recovery_share < 1 or g.recovery_clip_s <= g.recovery_settle_s or g.recovery_stride < 1:
        raise UserError(
            "generate.recovery: need 0 < recovery_share < 1, recovery_clip_s > recovery_settle_s and "
            "recovery_stride >= 1"
        )
    states_per_clip = int(g.recovery_clip_s * w.state_rate_hz)
    normal = sum(int(np.ceil(p.duration_s * w.state_rate_hz / cfg.camera.stride)) for p in plans)
    return plan_recovery_clips(
        plans,
        int(np.ceil(states_per_clip / g.recovery_stride)),
        normal,
        float(g.recovery_share),
        float(g.recovery_clip_s),
        float(g.recovery_offset_m),
        float(g.recovery_heading_deg),
        float(g.recovery_settle_s),
        int(w.seed),
    )


def plan_world(cfg: DictConfig) -> WorldPlan:
    """The world's sessions, hubs, camera rig and contact-sheet choice: a pure function of the config."""
    from e2e_scale.world.camera import rig_from_config
    from e2e_scale.world.sessions import plan_sessions

    w, cam = cfg.world, cfg.camera
    plans, hubs = plan_sessions(
        seed=w.seed,
        hours=w.hours,
        n_regions=w.regions,
        hub_regions=w.hub_regions,
        hub_share=w.hub_share,
        session_minutes=(w.session_min_minutes, w.session_max_minutes),
        road_type_mix=dict(w.road_type_mix),
        daylight_mix=dict(w.daylight_mix),
        surface_mix=dict(w.surface_mix),
        year=w.year,
    )
    cameras = rig_from_config(cam, cam.names)
    sheet_width = cfg.generate.contact_sheet_width
    sheet_camera = rig_from_config(cam, ["front"], sheet_width, round(sheet_width * 270 / 734))[0]
    rng = np.random.default_rng([w.seed, 3])
    n_sheet = min(cfg.generate.contact_sheet_frames, len(plans))
    sheet_ids = frozenset(plans[i].session_id for i in rng.choice(len(plans), n_sheet, replace=False))
    recovery = recovery_clips(cfg, plans)
    plans = plans + [plan for plan, _p in recovery] if recovery is not None else plans
    return WorldPlan(plans, hubs, cameras, sheet_camera, sheet_ids, recovery)


def region_task(cfg: DictConfig, world: WorldPlan, region: int, sessions: list, out: Path):
    """The task that drives ``sessions`` (all of region ``region``) into ``out``: generate's unit of work."""
    from e2e_scale.world.synth import RegionTask

    w, cam = cfg.world, cfg.camera
    return RegionTask(
        region_index=region,
        is_hub=region in world.hubs,
        sessions=sessions,
        out_dir=out,
        cameras=world.cameras,
        rate_hz=w.state_rate_hz,
        **pick(w, "seed", "turn_probability", "lane_changes_per_km", "lateral_noise_m", "speed_noise"),
        **pick(w, "ring_scale", "hub_grid_nodes"),
        **pick(cam, "stride", "jpeg_quality"),
        sheet_camera=world.sheet_camera,
        sheet_sessions=world.sheet_ids,
        recovery=(
            None
            if world.recovery is None
            else {plan.session_id: p for plan, p in world.recovery if plan.region_index == region}
        ),
        recovery_stride=cfg.generate.recovery_stride,
        frames_layout=framestore.check_layout(cfg.frames.layout),
        shard_bytes=framestore.shard_bytes_of(cfg.frames.shard_mb),
    )


@dataclass
class ReplayTask:
    """Sessions of one region to drive again and render every n-th state of (one worker's job)."""

    task: object  # world.synth.RegionTask with the sessions to render
    strides: dict[str, int]  # session id -> render every n-th state [states]
    logged: dict[str, np.ndarray]  # session id -> the log's (x, y) per state, to check the drive against


def replay_tasks(cfg: DictConfig, strides: dict[str, int], ego: pd.DataFrame, out: Path) -> list[ReplayTask]:
    """One task per region holding any session of ``strides`` (session id -> every n-th state);
    ``ego``: their logged states (x, y), to check each drive against."""
    world = plan_world(cfg)
    wanted = set(strides)
    by_id = {p.session_id: p for p in world.plans}
    missing = sorted(wanted - set(by_id))
    if missing:
        raise UserError(
            f"held-out-frames: session(s) {missing[:3]} are not in the world this config generates; "
            "rebuild generate and split with the same world/camera settings"
        )
    ego = ego.sort_values(["session_id", "state_index"], kind="stable")
    logged = {sid: g[["x", "y"]].to_numpy(float) for sid, g in ego.groupby("session_id", sort=False)}
    tasks = []
    for r in sorted({by_id[s].region_index for s in wanted}):
        plans = [p for p in world.plans if p.region_index == r and p.session_id in wanted]
        task = region_task(cfg, world, r, plans, out)
        mine = {p.session_id: int(strides[p.session_id]) for p in plans}
        tasks.append(ReplayTask(task, mine, {p.session_id: logged.get(p.session_id) for p in plans}))
    return tasks


def render_sessions(job: ReplayTask) -> pd.DataFrame:
    """Drive a region's sessions again and write every n-th state's frames (the task's cameras) into
    the task's folder; the ``frames.parquet`` rows. A drive that differs from the log's
    states (another world, another version of the driver) is refused: its frames would show other places."""
    import cv2

    from e2e_scale.geo.frames import local_to_wgs84
    from e2e_scale.world import synth

    cv2.setNumThreads(1)
    task = job.task
    world = synth.build_region_world(task)
    frame_out = framestore.frame_writer(task.out_dir, layout=task.frames_layout, shard_bytes=task.shard_bytes)
    parts = []
    for plan in task.sessions:
        drive, _district, perturbation, _rng = synth.drive_session(task, world, plan)
        logged = job.logged.get(plan.session_id)
        driven = np.stack([drive.x, drive.y], axis=1)
        if logged is None or logged.shape != driven.shape or np.abs(logged - driven).max() > REPLAY_TOL_M:
            raise UserError(
                f"held-out-frames: session {plan.session_id} driven again differs from its logged ego "
                "states; the log was not generated by this version with this config: rebuild generate"
            )
        lat, lon = local_to_wgs84(drive.x, drive.y, world.region.lat, world.region.lon)
        stride = job.strides[plan.session_id]
        stride = min(stride, task.recovery_stride) if perturbation else stride
        states = np.arange(0, len(drive.x), stride)
        parts.append(synth.render_frames(task, world, plan, drive, lat, lon, states, frame_out))
    frame_out.close()
    return pd.concat(parts, ignore_index=True) if parts else pd.DataFrame()


def with_cameras(job: ReplayTask, names: Sequence[str]) -> ReplayTask:
    """The same job rendering only the cameras ``names`` (in the rig's order)."""
    cams = [c for c in job.task.cameras if c.name in set(names)]
    return replace(job, task=replace(job.task, cameras=cams))
