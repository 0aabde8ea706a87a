"""The pinhole camera model of the synthetic rig: intrinsics, mounting, projection and per-pixel rays.

Kept apart from the scene and the rasteriser so that anything that only needs a camera (the generator's
rig, the contact sheet's trajectory overlay, the closed loop) does not pull in the renderer.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

NEAR_M = 0.3  # near plane of every camera [m]


@dataclass(frozen=True)
class Camera:
    """A rectified pinhole camera mounted on the ego (ego frame: x forward, y left, z up).

    ``yaw_rad`` > 0 looks left, ``pitch_rad`` > 0 looks down, ``roll_rad`` > 0 rolls the camera clockwise as
    seen from behind (its left side up), so the scene turns counter-clockwise in the image.
    """

    name: str
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    x_m: float
    y_m: float
    z_m: float
    yaw_rad: float
    pitch_rad: float = 0.0
    roll_rad: float = 0.0


def camera_rig(
    names: Sequence[str],
    width: int,
    height: int,
    hfov_deg: float,
    side_yaw_deg: float,
    mount_height_m: float,
    mount_forward_m: float,
) -> list[Camera]:
    """The synthetic rig: ``front`` looks ahead, ``left``/``right`` are yawed by ±side_yaw_deg."""
    f = (width / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
    yaws = {"front": 0.0, "left": math.radians(side_yaw_deg), "right": -math.radians(side_yaw_deg)}
    cams = []
    for name in names:
        if name not in yaws:
            raise ValueError(f"unknown camera {name!r}: expected one of {sorted(yaws)}")
        cams.append(
            Camera(
                name=name,
                width=int(width),
                height=int(height),
                fx=f,
                fy=f,
                cx=width / 2.0,
                cy=height / 2.0,
                x_m=float(mount_forward_m),
                y_m=0.0,
                z_m=float(mount_height_m),
                yaw_rad=yaws[name],
            )
        )
    return cams


# ----------------------------------------------------------------------------------------------------------
# Camera geometry


def rig_from_config(
    cam, names: Sequence[str], width: int | None = None, height: int | None = None
) -> list[Camera]:
    """The rig of the ``camera`` config section for ``names``, at its size or one given."""
    return camera_rig(
        list(names),
        int(cam.width if width is None else width),
        int(cam.height if height is None else height),
        float(cam.hfov_deg),
        float(cam.side_yaw_deg),
        float(cam.mount_height_m),
        float(cam.mount_forward_m),
    )


@lru_cache(maxsize=256)
def _ego_from_cam(camera: Camera) -> np.ndarray:
    """Rotation taking camera-frame (OpenCV) vectors to the ego frame."""
    cy_, sy_ = math.cos(camera.yaw_rad), math.sin(camera.yaw_rad)
    cp, sp = math.cos(camera.pitch_rad), math.sin(camera.pitch_rad)
    cr, sr = math.cos(camera.roll_rad), math.sin(camera.roll_rad)
    rz = np.array([[cy_, -sy_, 0.0], [sy_, cy_, 0.0], [0.0, 0.0, 1.0]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])  # +pitch tilts forward to down
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    base = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # cam x right, y down, z fwd
    return rz @ ry @ rx @ base


def _world_to_cam(camera: Camera, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(R, t) with p_cam = R @ p_map + t for the ego at pose (x, y, heading)."""
    x, y, h = float(pose[0]), float(pose[1]), float(pose[2])
    c, s = math.cos(h), math.sin(h)
    ego_from_map = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
    cam_from_ego = _ego_from_cam(camera).T
    rot = cam_from_ego @ ego_from_map
    t = -cam_from_ego @ (
        ego_from_map @ np.array([x, y, 0.0]) + np.array([camera.x_m, camera.y_m, camera.z_m])
    )
    return rot, t


def project_points(camera: Camera, pose: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates (u right, v down) of map-frame points and a mask of those in front of the camera.

    ``points`` is (N, 2) or (N, 3) in the map frame (z up, 0 where absent). Masked-out points get NaN.
    """
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] not in (2, 3):
        raise ValueError(f"points must be (N, 2) or (N, 3), got {pts.shape}")
    if pts.shape[1] == 2:
        pts = np.concatenate([pts, np.zeros((len(pts), 1))], axis=1)
    rot, t = _world_to_cam(camera, np.asarray(pose, dtype=np.float64))
    pc = pts @ rot.T + t
    front = pc[:, 2] > NEAR_M
    uv = np.full((len(pts), 2), np.nan)
    z = pc[front, 2:3]
    uv[front] = pc[front, :2] / z * (camera.fx, camera.fy) + (camera.cx, camera.cy)
    return uv, front


@lru_cache(maxsize=256)
def _pixel_rays(camera: Camera) -> np.ndarray:
    """(H, W, 3) ego-frame direction of every pixel centre's ray (not normalised)."""
    u = np.arange(camera.width, dtype=np.float64)
    v = np.arange(camera.height, dtype=np.float64)
    uu, vv = np.meshgrid(u, v)
    d = np.stack([(uu - camera.cx) / camera.fx, (vv - camera.cy) / camera.fy, np.ones_like(uu)], axis=-1)
    return d @ _ego_from_cam(camera).T


@lru_cache(maxsize=256)
def _ground_hits(camera: Camera) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per pixel: does its ray hit the ground, the ego-frame hit point (x, y) and the ray's elevation sine."""
    d = _pixel_rays(camera)
    norm = np.linalg.norm(d, axis=-1)
    sin_el = d[..., 2] / norm
    hits = d[..., 2] < -1e-9
    t = np.where(hits, camera.z_m / np.maximum(-d[..., 2], 1e-9), 0.0)
    gx = np.where(hits, camera.x_m + t * d[..., 0], np.inf)
    gy = np.where(hits, camera.y_m + t * d[..., 1], 0.0)
    return hits, np.stack([gx, gy], axis=-1), sin_el
