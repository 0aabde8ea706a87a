"""Drive and render one region of the synthetic world into a log folder (one worker's job)."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pandas as pd

from e2e_scale.geo.frames import local_to_wgs84
from e2e_scale.geo.odd_classes import daylight_class, solar_elevation_deg
from e2e_scale.logs import framestore, io
from e2e_scale.world.camera import Camera, project_points
from e2e_scale.world.driving import Drive, Perturbation, plan_route, route_length_for, simulate_drive
from e2e_scale.world.geography import REGIONS, Region
from e2e_scale.world.network import District, Network, to_vector_map
from e2e_scale.world.raster import render
from e2e_scale.world.region import build_region_network
from e2e_scale.world.scene import Scene
from e2e_scale.world.sessions import SessionPlan

log = logging.getLogger(__name__)

FUTURE_HORIZON_S = 3.0  # the ground-truth trajectory drawn on contact-sheet frames [s]


@dataclass
class RegionTask:
    region_index: int
    is_hub: bool
    sessions: list[SessionPlan]
    seed: int
    out_dir: Path
    cameras: list[Camera]
    stride: int
    rate_hz: float
    turn_probability: float
    lane_changes_per_km: float
    lateral_noise_m: float
    speed_noise: float
    jpeg_quality: int
    ring_scale: float = 1.0
    hub_grid_nodes: int = 7
    sheet_camera: Camera | None = None
    sheet_sessions: frozenset[str] = frozenset()
    recovery: dict[str, Perturbation] | None = None  # recovery clips by session id; None: recovery off
    recovery_stride: int = 5  # a frame every n-th state in recovery clips [states]
    frames_layout: str = "files"  # files | shards (logs/framestore.py)
    shard_bytes: int = framestore.DEFAULT_SHARD_BYTES  # target size of a frame shard [bytes]


@dataclass
class RegionResult:
    region_index: int
    map_row: dict
    sessions: pd.DataFrame
    ego_states: pd.DataFrame
    frames: pd.DataFrame
    maneuvers: pd.DataFrame
    lane_attributes: pd.DataFrame
    sheet: list[tuple[str, np.ndarray]] = field(default_factory=list)  # (caption, BGR image)
    plot_lanes: list[np.ndarray] = field(default_factory=list)  # decimated centre lines
    plot_sessions: list[np.ndarray] = field(default_factory=list)  # decimated session paths


def map_id_for(region_name: str) -> str:
    return f"synthetic:{region_name}"


def pick_district(net: Network, plan: SessionPlan) -> str:
    """The district a session drives: the hub grid for hub sessions, else one of its road type."""
    if plan.hub and "center" in net.districts:
        return "center"
    names = [n for n, d in net.districts.items() if d.road_type == plan.road_type and n != "center"]
    return names[int(plan.district_draw * len(names))]


def _draw_future(image: np.ndarray, camera: Camera, pose: np.ndarray, future_xy: np.ndarray) -> None:
    """Overlay the ground-truth future path (paper Figure 2) on a front-camera frame."""
    uv, ok = project_points(camera, pose, future_xy)
    pts = np.round(uv[ok]).astype(np.int32)
    if len(pts) >= 2:
        cv2.polylines(image, [pts.reshape(-1, 1, 2)], False, (0, 0, 255), 2, cv2.LINE_AA)
        for p in pts[4::5]:
            cv2.circle(image, (int(p[0]), int(p[1])), 3, (0, 255, 255), -1, cv2.LINE_AA)


def _sheet_frame(
    task: RegionTask,
    scene: Scene,
    drive: Drive,
    plan: SessionPlan,
    region_name: str,
    road_type: np.ndarray,
    lat: np.ndarray,
    lon: np.ndarray,
    rng: np.random.Generator,
) -> tuple[str, np.ndarray]:
    """A larger front frame at a random state with its 3 s ground-truth future drawn on it."""
    horizon = round(FUTURE_HORIZON_S * task.rate_hz)
    state = int(rng.integers(0, len(drive.x) - horizon - 1))
    when = plan.start_time_utc + np.timedelta64(round(drive.timestamp_s[state] * 1e6), "us")
    light = str(daylight_class(solar_elevation_deg(np.array([when]), lat[state], lon[state]))[0])
    pose = np.array([drive.x[state], drive.y[state], drive.heading[state]])
    image = render(scene, task.sheet_camera, pose, light, plan.road_surface)
    future = np.stack([drive.x, drive.y], axis=1)[state + 1 : state + 1 + horizon]
    _draw_future(image, task.sheet_camera, pose, future)
    speed_kph = drive.speed_mps[state] * 3.6
    return f"{region_name} {road_type[state]} {plan.road_surface} {light} {speed_kph:.0f} km/h", image


def _recovery_columns(p: Perturbation | None) -> dict:
    """The sessions table's recovery label: whether a session is a recovery clip, and its start."""
    return {
        "recovery": p is not None,
        "recovery_offset_m": p.offset_m if p else 0.0,
        "recovery_heading_deg": float(np.degrees(p.heading_rad)) if p else 0.0,
    }


@dataclass
class RegionWorld:
    """A region's lane graph, its map and the scene the cameras see: built once per task."""

    region: Region
    net: Network
    map_id: str
    vec_map: Any  # trajdata VectorMap
    road_types: dict[str, str]
    scene: Scene


def build_region_world(task: RegionTask) -> RegionWorld:
    """The region's network, map and scene, as generate builds them (deterministic in the task's seed)."""
    region = REGIONS[task.region_index]
    net = build_region_network(
        region,
        task.is_hub,
        np.random.default_rng([task.seed, 1, task.region_index]),
        task.ring_scale,
        task.hub_grid_nodes,
    )
    map_id = map_id_for(region.name)
    vec_map = to_vector_map(net, map_id)
    road_types = {lid: lane.road_type for lid, lane in net.lanes.items()}
    scene = Scene.from_vector_map(vec_map, road_types, seed=task.seed + task.region_index)
    return RegionWorld(region, net, map_id, vec_map, road_types, scene)


def drive_session(
    task: RegionTask, world: RegionWorld, plan: SessionPlan
) -> tuple[Drive, District, Perturbation | None, np.random.Generator]:
    """(drive, district, recovery perturbation, the session's generator after driving) of one session:
    a pure function of the task's settings and the plan, so a later stage can drive it again."""
    rng = np.random.default_rng([task.seed, 2, plan.index])
    district = world.net.districts[pick_district(world.net, plan)]
    route = plan_route(
        world.net,
        district,
        route_length_for(plan.duration_s, world.net, district),
        task.turn_probability,
        task.lane_changes_per_km,
        rng,
    )
    perturbation = (task.recovery or {}).get(plan.session_id)
    drive = simulate_drive(
        world.net,
        route,
        plan.duration_s,
        task.rate_hz,
        task.lateral_noise_m,
        task.speed_noise,
        rng,
        perturbation,
    )
    return drive, district, perturbation, rng


def render_frames(
    task: RegionTask,
    world: RegionWorld,
    plan: SessionPlan,
    drive: Drive,
    lat: np.ndarray,
    lon: np.ndarray,
    frame_states: np.ndarray,
    frame_out: framestore.FrameWriter,
) -> pd.DataFrame:
    """Render and write every camera's frame of ``frame_states``: the session's ``frames.parquet`` rows."""
    encode = [int(cv2.IMWRITE_JPEG_QUALITY), int(task.jpeg_quality)]
    frame_times = plan.start_time_utc + (drive.timestamp_s[frame_states] * 1e6).astype("timedelta64[us]")
    daylight = daylight_class(solar_elevation_deg(frame_times, lat[frame_states], lon[frame_states]))
    poses = np.stack([drive.x, drive.y, drive.heading], axis=1)
    rows: list[dict[str, object]] = []
    # state by state (a sample's cameras together, as a shard keeps them); the table camera by camera
    for state, light in zip(frame_states, daylight, strict=True):
        for k, camera in enumerate(task.cameras):
            image = render(world.scene, camera, poses[state], str(light), plan.road_surface)
            ok, buf = cv2.imencode(".jpg", image, encode)
            if not ok:
                raise RuntimeError(f"JPEG encoding failed for {plan.session_id} {camera.name} {state}")
            row = frame_out.write(plan.session_id, camera.name, int(state), buf.tobytes())
            rows.append({"_cam": k, "camera": camera.name, "state_index": int(state), **row})
    part = pd.DataFrame(rows, columns=None if rows else ["_cam", "camera", "state_index", "path"])
    part = part.sort_values(["_cam", "state_index"], kind="stable").drop(columns="_cam")
    part.insert(0, "session_id", plan.session_id)
    part["state_index"] = part["state_index"].astype(np.int32)
    return part[["session_id", "state_index", "camera", *part.columns[3:]]].reset_index(drop=True)


def generate_region(task: RegionTask) -> RegionResult:
    """Build the region's map, drive its sessions, render and write their frames."""
    cv2.setNumThreads(1)
    world = build_region_world(task)
    region, net, map_id, road_types = world.region, world.net, world.map_id, world.road_types
    io.save_vector_map(world.vec_map, io.map_file(task.out_dir, map_id))
    lane_attributes = pd.DataFrame(
        {
            "map_id": map_id,
            "lane_id": list(net.lanes),
            "road_type": [lane.road_type for lane in net.lanes.values()],
            "speed_limit_mps": [lane.speed_limit_mps for lane in net.lanes.values()],
        }
    )
    session_rows, ego_parts, frame_parts, maneuver_rows = [], [], [], []
    sheet: list[tuple[str, np.ndarray]] = []
    plot_sessions = []
    frame_out = framestore.frame_writer(task.out_dir, layout=task.frames_layout, shard_bytes=task.shard_bytes)
    for plan in task.sessions:
        drive, district, perturbation, rng = drive_session(task, world, plan)
        n = len(drive.timestamp_s)
        lat, lon = local_to_wgs84(drive.x, drive.y, region.lat, region.lon)
        road_type = np.array([road_types[lid] for lid in drive.lane_id], dtype=object)
        ego_parts.append(
            pd.DataFrame(
                {
                    "session_id": plan.session_id,
                    "state_index": np.arange(n, dtype=np.int32),
                    "timestamp_s": drive.timestamp_s,
                    "lat": lat,
                    "lon": lon,
                    "x": drive.x,
                    "y": drive.y,
                    "heading": drive.heading,
                    "speed_mps": drive.speed_mps,
                    "accel_mps2": drive.accel_mps2,
                    "jerk_mps3": drive.jerk_mps3,
                    "road_type": road_type,
                    "map_id": map_id,
                    "lane_id": drive.lane_id,
                }
            )
        )
        session_rows.append(
            {
                "session_id": plan.session_id,
                "region": region.name,
                "country": region.country,
                "map_id": map_id,
                "start_time_utc": pd.Timestamp(plan.start_time_utc, tz="UTC"),
                "duration_s": float(drive.timestamp_s[-1] - drive.timestamp_s[0]),
                "distance_m": drive.distance_m,
                "road_surface": plan.road_surface,
                "district": district.name,
                **(_recovery_columns(perturbation) if task.recovery is not None else {}),
            }
        )
        for m in drive.maneuvers:
            maneuver_rows.append({"session_id": plan.session_id, **m})
        frame_states = np.arange(0, n, task.recovery_stride if perturbation else task.stride)
        frame_parts.append(render_frames(task, world, plan, drive, lat, lon, frame_states, frame_out))
        if plan.session_id in task.sheet_sessions and task.sheet_camera is not None and n > 40:
            sheet.append(_sheet_frame(task, world.scene, drive, plan, region.name, road_type, lat, lon, rng))
        plot_sessions.append(np.stack([drive.x, drive.y], axis=1)[::20])
    frame_out.close()
    return RegionResult(
        region_index=task.region_index,
        map_row={
            "map_id": map_id,
            "region": region.name,
            "country": region.country,
            "origin_lat": region.lat,
            "origin_lon": region.lon,
        },
        sessions=pd.DataFrame(session_rows),
        ego_states=pd.concat(ego_parts, ignore_index=True) if ego_parts else pd.DataFrame(),
        frames=pd.concat(frame_parts, ignore_index=True) if frame_parts else pd.DataFrame(),
        maneuvers=pd.DataFrame(maneuver_rows),
        lane_attributes=lane_attributes,
        sheet=sheet,
        plot_lanes=[lane.center[::10] for lane in net.lanes.values() if lane.turn is None],
        plot_sessions=plot_sessions,
    )
