"""Pinhole camera renderer of the synthetic world: what the ego's cameras see of a trajdata VectorMap.

The world is flat (z = 0 is the road) and drawn as polygons: ground rings (road surface, verges and
sidewalks, lane markings) and vertical clutter (facades, houses, trees, guard rails, noise barriers).
Everything is precomputed once per map in :meth:`Scene.from_vector_map` as fixed-size rings of 3D vertices
in big numpy arrays with a grid index, so that one frame costs a handful of vectorised numpy operations
(select the rings near the ego, transform, clip at the near plane, project) and one ``cv2.fillPoly`` call per
colour layer. The ODD (daylight, road surface) changes palettes and adds cached per-pixel images: a sky and
ground background, a wet-road sheen and a night headlight gain map.
"""

from __future__ import annotations

import logging
import math
from collections import defaultdict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np
import shapely
from scipy.spatial import cKDTree
from trajdata.maps.vec_map import VectorMap
from trajdata.maps.vec_map_elements import Polyline, RoadLane

log = logging.getLogger(__name__)

NEAR_M = 0.3  # near plane of every camera [m]
GROUND_RANGE_M = 110.0  # ground rings farther than this from the ego are not drawn [m]
CLUTTER_RANGE_M = 90.0  # clutter farther than this is not drawn [m]
CELL_M = 16.0  # grid cell of the ring index [m]
STEP_M = 2.0  # cross-section spacing of the resampled lanes [m]
SECTIONS = 8  # cross-sections per strip chunk
RING = 2 * SECTIONS  # vertices per ring (every polygon is padded to this)
SHIFT = 4  # fixed-point bits of the pixel coordinates handed to cv2.fillPoly
LOD_MIN_FX = 150.0  # cameras with fx at least this [px] also draw fine detail (windows)
DEFAULT_HALF_WIDTH_M = 1.75  # half lane width where a lane has no edges [m]
ROAD_TYPES = ("motorway", "urban", "residential", "rural")
DAYLIGHTS = ("day", "night", "twilight")
SURFACES = ("dry", "wet", "snow")
_MAX_CELLS = 8192  # cached grid cells per scene before the cache is dropped
_CULL_SLACK_M = 4.0  # back-face culling per grid cell holds for cameras this close to the ego's position [m]
_SENTINEL = (1, 2, 3)  # colour of the wet road before its sheen is composited in (used by nothing else)
_HEADLIGHT_X_M = 3.6  # headlights ahead of the ego reference point [m]
_NIGHT_AMBIENT = 0.12  # night brightness far from the headlights [fraction of day]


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


# ----------------------------------------------------------------------------------------------------------
# Palettes: colour classes (BGR, day and dry) and how the ODD changes them

# name: (day BGR, kind) — kind decides how wet/snow change the colour
_CLASSES: dict[str, tuple[tuple[int, int, int], str]] = {
    "road": ((84, 82, 80), "road"),
    "shoulder": ((98, 96, 94), "road"),
    "marking": ((232, 234, 236), "marking"),
    "kerb": ((172, 172, 176), "ground"),
    "sidewalk": ((148, 152, 158), "ground"),
    "grass": ((58, 122, 84), "ground"),
    "window": ((92, 74, 62), "vertical"),
    "trunk": ((42, 62, 88), "vertical"),
    "rail": ((176, 178, 182), "vertical"),
    "barrier": ((118, 134, 122), "vertical"),
    "roof0": ((48, 62, 150), "roof"),
    "roof1": ((72, 72, 78), "roof"),
    "roof2": ((46, 80, 120), "roof"),
    "crown0": ((40, 100, 50), "crown"),
    "crown1": ((34, 84, 42), "crown"),
    "crown2": ((48, 112, 72), "crown"),
}
_FACADES = [(160, 184, 204), (150, 150, 152), (62, 84, 158), (196, 204, 210), (120, 150, 180), (98, 110, 124)]
_HOUSES = [(200, 220, 232), (150, 176, 196), (178, 182, 170), (130, 160, 205)]
for _i, _c in enumerate(_FACADES):
    _CLASSES[f"facade{_i}"] = (_c, "vertical")
    _CLASSES[f"facade{_i}_side"] = (tuple(int(v * 0.72) for v in _c), "vertical")
for _i, _c in enumerate(_HOUSES):
    _CLASSES[f"house{_i}"] = (_c, "vertical")
    _CLASSES[f"house{_i}_side"] = (tuple(int(v * 0.75) for v in _c), "vertical")
CLASS_NAMES: tuple[str, ...] = tuple(_CLASSES)
_CID = {name: i for i, name in enumerate(CLASS_NAMES)}
_GROUND_ORDER = ("grass", "sidewalk", "kerb", "shoulder", "road", "marking")  # drawn in this order
_GROUND_RANK = {name: i for i, name in enumerate(_GROUND_ORDER)}
_MARKING_RANK = _GROUND_RANK["marking"]

_SKY = {  # (horizon, zenith) BGR per (daylight, surface) of a clear / overcast sky
    ("day", "dry"): ((236, 214, 188), (204, 142, 84)),
    ("day", "wet"): ((176, 172, 168), (142, 138, 134)),
    ("day", "snow"): ((222, 218, 214), (190, 186, 182)),
    ("twilight", "dry"): ((96, 154, 238), (118, 64, 54)),
    ("twilight", "wet"): ((104, 128, 170), (92, 70, 66)),
    ("twilight", "snow"): ((140, 162, 210), (124, 92, 90)),
    ("night", "dry"): ((40, 26, 20), (22, 12, 8)),
    ("night", "wet"): ((40, 34, 32), (22, 18, 16)),
    ("night", "snow"): ((50, 44, 42), (30, 26, 24)),
}
_GROUND_BG = {"grass": (60, 116, 82), "pavement": (128, 130, 134)}
_WHITE = np.array([242.0, 240.0, 236.0])


def _check_odd(daylight: str, surface: str) -> None:
    if daylight not in DAYLIGHTS:
        raise ValueError(f"daylight must be one of {DAYLIGHTS}, got {daylight!r}")
    if surface not in SURFACES:
        raise ValueError(f"surface must be one of {SURFACES}, got {surface!r}")


def _odd_colour(col: np.ndarray, kind: str, daylight: str, surface: str, road: np.ndarray) -> np.ndarray:
    """Day/dry colour -> the colour seen under the given ODD (before the night gain map)."""
    c = col.astype(np.float64)
    if surface == "wet":
        c = (
            c
            * {"road": 0.55, "marking": 0.85, "ground": 0.72, "vertical": 0.85, "roof": 0.8, "crown": 0.8}[
                kind
            ]
        )
    elif surface == "snow":
        if kind == "road":
            c = c + 0.45 * (_WHITE - c)
        elif kind == "marking":
            c = road + 0.3 * (c - road)  # faint: barely above the pale road
        elif kind == "ground":
            c = c + 0.9 * (_WHITE - c)
        elif kind == "roof":
            c = c + 0.85 * (_WHITE - c)
        elif kind == "crown":
            c = c + 0.5 * (_WHITE - c)
        else:
            c = c + 0.1 * (_WHITE - c)
    if daylight == "twilight":
        c = c * np.array([0.42, 0.52, 0.66])  # dim and warm (BGR)
    elif daylight == "night":
        c = c * 0.92
    return np.clip(c, 0, 255)


@lru_cache(maxsize=64)
def _palette(daylight: str, surface: str) -> tuple[tuple[int, int, int], ...]:
    """Colour of every class under the ODD; the wet road is the sentinel its sheen replaces."""
    road_day = np.array(_CLASSES["road"][0], dtype=np.float64)
    road = _odd_colour(road_day, "road", "day", surface, road_day)
    cols = []
    for name in CLASS_NAMES:
        col, kind = _CLASSES[name]
        c = _odd_colour(np.array(col), kind, daylight, surface, road)
        cols.append(tuple(round(v) for v in c))
    if surface == "wet":
        cols[_CID["road"]] = _SENTINEL
    return tuple(cols)


def class_colour(name: str, daylight: str, surface: str) -> tuple[int, int, int]:
    """BGR colour of a class (see CLASS_NAMES, or "sky" at the horizon) under an ODD, before the night gain
    map; for checks and figures."""
    _check_odd(daylight, surface)
    if name == "sky":
        b, g, r = (round(v) for v in _sky_colour(np.zeros(1), daylight, surface)[0])
        return (b, g, r)
    if name not in _CID:
        raise ValueError(f"unknown class {name!r}")
    if name == "road" and surface == "wet":
        road_day = np.array(_CLASSES["road"][0], dtype=np.float64)
        c = _odd_colour(road_day, "road", daylight, "wet", road_day)
        b, g, r = (round(v) for v in c)
        return (b, g, r)
    return _palette(daylight, surface)[_CID[name]]


def _night_gain(camera: Camera) -> np.ndarray:
    """(H, W) brightness factor at night: ambient everywhere, headlight beam on the ground ahead."""
    hits, g, _ = _ground_hits(camera)
    rx = g[..., 0] - _HEADLIGHT_X_M
    ry = g[..., 1]
    with np.errstate(invalid="ignore"):
        r = np.hypot(rx, ry)
        ang = np.arctan2(ry, rx)
        beam = np.exp(-((ang / 0.42) ** 2)) / (1.0 + (r / 20.0) ** 2) * (rx > 0)
        spill = 0.35 * np.exp(-((np.hypot(g[..., 0] - 1.5, ry) / 5.0) ** 2))
    gain = _NIGHT_AMBIENT + np.where(hits, 1.25 * beam + spill, 0.0)
    return np.nan_to_num(np.clip(gain, 0.0, 1.9), nan=_NIGHT_AMBIENT)


@lru_cache(maxsize=128)
def _night_gain_u8(camera: Camera) -> np.ndarray:
    """The night gain as (H, W, 3) uint8 for ``cv2.multiply(..., scale=1/128)``."""
    g = np.round(_night_gain(camera) * 128.0).astype(np.uint8)
    return np.ascontiguousarray(np.repeat(g[..., None], 3, axis=2))


def _sky_colour(sin_el: np.ndarray, daylight: str, surface: str) -> np.ndarray:
    hor, zen = (np.array(c, dtype=np.float64) for c in _SKY[(daylight, surface)])
    a = np.clip(sin_el, 0.0, 1.0)[..., None] ** 0.6
    return hor + a * (zen - hor)


@lru_cache(maxsize=256)
def _background(camera: Camera, daylight: str, surface: str, ground: str) -> np.ndarray:
    """(H, W, 3) uint8 sky above the horizon and bare ground (with distance haze) below it."""
    hits, g, sin_el = _ground_hits(camera)
    sky = _sky_colour(sin_el, daylight, surface)
    base = np.array(_GROUND_BG[ground], dtype=np.float64)
    kind = "road" if ground == "pavement" else "ground"
    road = np.array(_CLASSES["road"][0], dtype=np.float64)
    gcol = _odd_colour(base, kind, daylight, surface, road)
    if ground == "pavement" and surface == "snow":
        gcol = gcol + 0.7 * (_WHITE - gcol)
    dist = np.hypot(g[..., 0], g[..., 1])
    haze = np.where(hits, 1.0 - np.exp(-np.nan_to_num(dist, posinf=1e6) / 450.0), 1.0)
    horizon = _sky_colour(np.zeros(1), daylight, surface)[0]
    img = np.where(hits[..., None], gcol + haze[..., None] * 0.6 * (horizon - gcol), sky)
    if daylight == "night":  # the night gain darkens everything; the sky keeps its own colour
        img = np.where(hits[..., None], img, sky / _NIGHT_AMBIENT)
    return np.ascontiguousarray(np.clip(np.round(img), 0, 255).astype(np.uint8))


@lru_cache(maxsize=128)
def _wet_road(camera: Camera, daylight: str) -> np.ndarray:
    """(H, W, 3) uint8 appearance of a wet road: dark asphalt mirroring the sky at grazing angles."""
    _, _, sin_el = _ground_hits(camera)
    road_day = np.array(_CLASSES["road"][0], dtype=np.float64)
    base = _odd_colour(road_day, "road", daylight, "wet", road_day)
    dep = np.clip(-sin_el, 0.0, 1.0)
    fresnel = 0.04 + 0.96 * (1.0 - dep) ** 5
    sky = _sky_colour(dep, daylight, "wet")  # the mirrored sky at the same elevation
    if daylight == "night":
        sky = sky / _NIGHT_AMBIENT * 0.5
    rng = np.random.default_rng(12345)
    streak = cv2.GaussianBlur(rng.random((1, camera.width)), (0, 0), sigmaX=max(camera.width / 200.0, 0.6))
    streak = (streak - streak.mean()) / (streak.std() + 1e-9)
    sheen = np.clip(0.5 * fresnel * (1.0 + 0.35 * streak), 0.0, 0.85)[..., None]
    img = base * (1.0 - sheen) + sky * sheen
    return np.ascontiguousarray(np.clip(np.round(img), 0, 255).astype(np.uint8))


# ----------------------------------------------------------------------------------------------------------
# Map preprocessing


def _polyline_xy(poly: Polyline | None) -> np.ndarray | None:
    if poly is None:
        return None
    pts = np.asarray(poly.points, dtype=np.float64)
    return pts[:, :2] if len(pts) else None


def _left_normals(xy: np.ndarray) -> np.ndarray:
    """Unit normals pointing left of the direction of travel along a polyline."""
    d = np.gradient(xy, axis=0) if len(xy) > 1 else np.array([[1.0, 0.0]])
    n = np.stack([-d[:, 1], d[:, 0]], axis=1)
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-9)


def _resample_to(xy: np.ndarray, n: int) -> np.ndarray:
    """A polyline resampled to n vertices evenly spaced in arclength."""
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
    if s[-1] <= 0:
        return np.repeat(xy[:1], n, axis=0)
    t = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(t, s, xy[:, 0]), np.interp(t, s, xy[:, 1])], axis=1)


@dataclass
class _Lane:
    """A lane resampled every STEP_M: centre, edges, left normals, arclength."""

    idx: int
    lane_id: str
    road_type: str
    c: np.ndarray
    left: np.ndarray
    right: np.ndarray
    n: np.ndarray
    s: np.ndarray
    left_adj: bool
    right_adj: bool
    related: set[int]


def _prepare_lane(idx: int, lane: RoadLane, road_type: str) -> _Lane | None:
    c = _polyline_xy(lane.center)
    if c is None or len(c) < 2:
        return None
    left = _polyline_xy(getattr(lane, "left_edge", None))
    right = _polyline_xy(getattr(lane, "right_edge", None))
    n0 = _left_normals(c)
    left = c + n0 * DEFAULT_HALF_WIDTH_M if left is None else left
    right = c - n0 * DEFAULT_HALF_WIDTH_M if right is None else right
    if len(left) != len(c):
        left = _resample_to(left, len(c))
    if len(right) != len(c):
        right = _resample_to(right, len(c))
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(c, axis=0), axis=1))])
    keep = np.concatenate([[True], np.diff(s) > 1e-6])
    c, left, right, s = c[keep], left[keep], right[keep], s[keep]
    if len(c) < 2 or s[-1] < 0.05:
        return None
    m = max(2, math.ceil(s[-1] / STEP_M) + 1)
    t = np.linspace(0.0, s[-1], m)

    def interp(a: np.ndarray) -> np.ndarray:
        return np.stack([np.interp(t, s, a[:, 0]), np.interp(t, s, a[:, 1])], axis=1)

    cc = interp(c)
    return _Lane(
        idx=idx,
        lane_id=str(lane.id),
        road_type=road_type,
        c=cc,
        left=interp(left),
        right=interp(right),
        n=_left_normals(cc),
        s=t,
        left_adj=bool(getattr(lane, "adj_lanes_left", None)),
        right_adj=bool(getattr(lane, "adj_lanes_right", None)),
        related=set(),
    )


def _strip_rings(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(C, RING, 2) rings covering the strip between polylines a and b (same length) in chunks."""
    m = len(a)
    starts = np.arange(0, max(m - 1, 1), SECTIONS - 1)
    idx = np.minimum(starts[:, None] + np.arange(SECTIONS)[None, :], m - 1)
    return np.concatenate([a[idx], b[idx][:, ::-1]], axis=1)


# the vertices of a ground ring's coarse version: the corners of a strip chunk (ends of both sides)
_QUAD = np.array([0, SECTIONS - 1, SECTIONS, RING - 1])
# a quad (4 vertices) as a ring with its corners at _QUAD, each repeated: the same polygon
_DASH_IDX = np.repeat(np.arange(4), [1, SECTIONS - 1, 1, SECTIONS - 1])


def _quad_error(rings_xy: np.ndarray) -> np.ndarray:
    """(N,) how far [m] the vertices of each (N, RING, 2) ground ring lie from its coarse quad (_QUAD)."""
    if len(rings_xy) == 0:
        return np.zeros(0)
    err = np.zeros(len(rings_xy))
    for lo, hi in ((0, SECTIONS - 1), (SECTIONS, RING - 1)):  # each side against its chord
        a, b = rings_xy[:, lo : lo + 1], rings_xy[:, hi : hi + 1]
        p = rings_xy[:, lo : hi + 1]
        ab = b - a
        t = np.clip(((p - a) * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-18), 0.0, 1.0)
        d = np.linalg.norm(p - (a + t[..., None] * ab), axis=-1)
        err = np.maximum(err, d.max(axis=1))
    return err


def _pad_ring(pts: np.ndarray) -> np.ndarray:
    """A polygon (k <= RING vertices) padded to RING vertices by repeating its last vertex."""
    k = len(pts)
    if k > RING:
        raise ValueError(f"polygon has {k} > {RING} vertices")
    return np.concatenate([pts, np.repeat(pts[-1:], RING - k, axis=0)], axis=0)


def _interp_at(lane_s: np.ndarray, xy: np.ndarray, s: np.ndarray) -> np.ndarray:
    return np.stack([np.interp(s, lane_s, xy[:, 0]), np.interp(s, lane_s, xy[:, 1])], axis=-1)


_DASH = {"motorway": (6.0, 12.0), "urban": (3.0, 6.0), "residential": (3.0, 6.0), "rural": (4.0, 8.0)}
_LINE_W = {"motorway": 0.18, "urban": 0.14, "residential": 0.12, "rural": 0.14}
# strips outside a road edge: (class, from, to) distance from the edge outwards [m]
_VERGES = {
    "urban": (("kerb", 0.0, 0.25), ("sidewalk", 0.25, 3.5)),
    "residential": (("kerb", 0.0, 0.2), ("sidewalk", 0.2, 2.0), ("grass", 2.0, 4.5)),
    "rural": (("grass", 0.0, 4.0),),
    "motorway": (("shoulder", 0.0, 2.5), ("grass", 2.5, 7.0)),
}


# ----------------------------------------------------------------------------------------------------------
# The scene


class _Builder:
    """Accumulates ground rings and clutter parts while a Scene is built."""

    def __init__(self) -> None:
        self.g_rings: list[np.ndarray] = []  # (k, RING, 2) arrays
        self.g_cls: list[np.ndarray] = []
        self.c_rings: list[np.ndarray] = []  # (RING, 3)
        self.c_cls: list[int] = []
        self.c_anchor: list[np.ndarray] = []
        self.c_radius: list[float] = []
        self.c_bb: list[tuple[int, float, float]] = []  # (template, scale x, scale y)
        self.c_lod: list[int] = []
        self.c_cull: list[np.ndarray] = []  # (2, 3) back-face planes, see Scene.cull

    def ground(self, rings: np.ndarray, cls: str) -> None:
        if len(rings):
            self.g_rings.append(rings)
            self.g_cls.append(np.full(len(rings), _CID[cls], dtype=np.int32))

    def part(
        self,
        pts: np.ndarray,
        cls: str,
        anchor: np.ndarray,
        radius: float,
        lod: int = 0,
        bb: tuple[int, float, float] = (0, 0.0, 0.0),
        cull: np.ndarray | None = None,
    ) -> None:
        self.c_rings.append(_pad_ring(np.asarray(pts, dtype=np.float64)))
        self.c_cull.append(_NO_CULL if cull is None else np.asarray(cull, dtype=np.float64))
        self.c_cls.append(_CID[cls])
        self.c_anchor.append(np.asarray(anchor, dtype=np.float64))
        self.c_radius.append(float(radius))
        self.c_bb.append(bb)
        self.c_lod.append(lod)


_NO_CULL = np.array([[0.0, 0.0, -1.0], [0.0, 0.0, 0.0]])  # never culled (see Scene.cull)


def _wall_planes(at: np.ndarray, out: np.ndarray, front_at: np.ndarray, front_out: np.ndarray) -> np.ndarray:
    """Back-face planes of a side wall at ``at`` facing ``out`` of a building whose facade at ``front_at``
    faces ``front_out``: the wall is culled while the camera is behind it and in front of the facade."""
    fo = front_out
    return np.array([[out[0], out[1], float(out @ at)], [fo[0], fo[1], float(fo @ front_at)]])


def _bb_templates() -> np.ndarray:
    """Camera-frame offsets of billboards: 0 none, 1 a disc (tree crown), 2 a bar (tree trunk)."""
    t = np.zeros((3, RING, 3))
    ang = np.linspace(0.0, 2.0 * np.pi, RING, endpoint=False)
    t[1, :, 0] = np.cos(ang)
    t[1, :, 1] = np.sin(ang)
    t[2, :4, 0] = (-0.5, 0.5, 0.5, -0.5)
    t[2, 4:, 0] = -0.5
    return t


_BB = _bb_templates()


def _layers(polys: np.ndarray, min_area: float) -> np.ndarray:
    """Greedy colouring of polygons so that no two overlapping ones share a layer.

    ``cv2.fillPoly`` fills with the even-odd rule, so overlapping polygons in one call cancel out.
    """
    n = len(polys)
    layer = np.zeros(n, dtype=np.int32)
    if n < 2:
        return layer
    tree = shapely.STRtree(polys)
    i, j = tree.query(polys, predicate="intersects")
    m = i < j
    i, j = i[m], j[m]
    if len(i) == 0:
        return layer
    area = shapely.area(shapely.intersection(polys[i], polys[j]))
    m = area > min_area
    nbrs: dict[int, list[int]] = defaultdict(list)
    for a, b in zip(i[m].tolist(), j[m].tolist(), strict=True):
        nbrs[a].append(b)
        nbrs[b].append(a)
    for k in sorted(nbrs):
        used = {int(layer[o]) for o in nbrs[k] if o < k}
        lv = 0
        while lv in used:
            lv += 1
        layer[k] = lv
    return layer


def _valid_polys(rings_xy: np.ndarray | list[np.ndarray]) -> np.ndarray:
    """Shapely polygons of rings (repaired where self-intersecting) for overlap tests."""
    if isinstance(rings_xy, np.ndarray):
        polys = shapely.polygons(rings_xy)
    else:
        polys = np.array([shapely.Polygon(r) for r in rings_xy], dtype=object)
    bad = ~shapely.is_valid(polys)
    if bad.any():
        polys[bad] = shapely.make_valid(polys[bad])
    return polys


class Scene:
    """Everything the renderer needs of one map, precomputed: rings, their colour classes and an index."""

    def __init__(
        self,
        rings: np.ndarray,
        cls: np.ndarray,
        centres: np.ndarray,
        radii: np.ndarray,
        n_ground: int,
        group_starts: np.ndarray,
        group_cls: np.ndarray,
        group_rank: np.ndarray,
        bb: np.ndarray,
        lod: np.ndarray,
        lane_points: np.ndarray,
        lane_types: np.ndarray,
        quad_err: np.ndarray | None = None,
        cull: np.ndarray | None = None,
    ) -> None:
        self.rings = rings  # (N, RING, 3): ground rings (z = 0) first, then clutter parts
        self.cls = cls  # (N,) colour class
        self.centres = centres  # (N, 3): culling centre (ground) / anchor used for depth order (clutter)
        self.radii = radii  # (N,)
        self.n_ground = n_ground
        self.group_starts = group_starts  # (G + 1,) first ring of each ground draw group, then n_ground
        self.group_cls = group_cls  # (G,)
        self.group_rank = group_rank  # (G,) rank in _GROUND_ORDER
        # (N - n_ground, RING, 3): camera-frame billboard offsets of clutter parts (x right, y down) [m]
        self.bb_off = (
            _BB[bb[:, 0].astype(np.intp)] * np.stack([bb[:, 1], bb[:, 2], np.zeros(len(bb))], 1)[:, None]
        )
        self.lod = lod  # (N,)
        # (n_ground,) how far [m] a ground ring is from its coarse quad (drawn instead where sub-pixel)
        self.quad_err = np.full(n_ground, np.inf) if quad_err is None else quad_err
        # (N - n_ground, 2, 3) back-face planes (a, b, d) of clutter parts, s = a x + b y - d at the camera:
        # a part is not drawn while s < 0 for its first plane and s > 0 for its second one
        nc = len(rings) - n_ground
        self.cull = np.broadcast_to(_NO_CULL, (nc, 2, 3)) if cull is None else cull
        self.is_billboard = np.concatenate([np.zeros(n_ground, bool), bb[:, 0] > 0])  # (N,)
        # (n_ground, 4, 3) the coarse quads of the ground rings
        self.quads = np.ascontiguousarray(rings[:n_ground][:, _QUAD])
        # (N, 1, 4) (r, x, y, z) of every bounding sphere, as _draw's culling transform takes them
        self._spheres = np.ascontiguousarray(np.concatenate([radii[:, None], centres], axis=1)[:, None, :])
        self.group_rank_list = [int(v) for v in group_rank]
        self.group_cls_list = [int(v) for v in group_cls]
        self._lane_tree = cKDTree(lane_points) if len(lane_points) else None
        self._lane_types = lane_types
        self._max_radius = float(radii.max()) if len(radii) else 0.0
        self._xy = centres[:, 0] + 1j * centres[:, 1]
        # per LOD level: how far from a cell's centre a ring may lie to be listed for it (-1: never)
        far = radii + np.where(np.arange(len(radii)) < n_ground, GROUND_RANGE_M, CLUTTER_RANGE_M)
        far += CELL_M * math.sqrt(0.5)
        self._reach = np.stack([np.where(lod <= lv, far, -1.0) for lv in (0, 1)])
        # the back-face planes as (a, b, d, +-(|a| + |b|)): times (x, y, -1, h), the largest s of the first
        # and the smallest of the second plane over the square of half-side h around (x, y)
        spread = np.abs(self.cull[..., 0]) + np.abs(self.cull[..., 1])
        self._cull_box = np.concatenate([self.cull, (spread * [1.0, -1.0])[..., None]], axis=2)
        # the rings binned by grid cell of their centre, sorted by (row, column): a cell's neighbourhood
        # is one slice of this order per row of cells
        if len(centres):
            b = np.floor(centres[:, :2] / CELL_M).astype(np.int64)
            self._bin0 = b.min(axis=0)
            b -= self._bin0
            self._bin_shape = (int(b[:, 0].max()) + 1, int(b[:, 1].max()) + 1)
            keys = b[:, 1] * self._bin_shape[0] + b[:, 0]
            self._bin_order = np.argsort(keys, kind="stable")
            self._bin_keys = keys[self._bin_order]
        self._cells: dict[tuple, tuple] = {}

    @property
    def n_rings(self) -> int:
        return len(self.rings)

    @classmethod
    def from_vector_map(cls, vec_map: VectorMap, road_types: Mapping[str, str], seed: int = 0) -> Scene:
        """Precompute the drawable geometry of a map; lanes missing from road_types count as urban."""
        rng = np.random.default_rng(seed)
        raw = list(vec_map.lanes)
        missing = 0
        lanes: list[_Lane] = []
        for lane in raw:
            rt = road_types.get(str(lane.id))
            if rt is None:
                missing += 1
                rt = "urban"
            elif rt not in ROAD_TYPES:
                raise ValueError(f"lane {lane.id}: unknown road type {rt!r}")
            pl = _prepare_lane(len(lanes), lane, rt)
            if pl is not None:
                lanes.append(pl)
        if missing:
            log.debug("%d lanes without a road type, drawn as urban", missing)
        by_id = {ln.lane_id: ln.idx for ln in lanes}
        raw_by_id = {str(lane.id): lane for lane in raw}
        for ln in lanes:
            lane = raw_by_id[ln.lane_id]
            rel = set()
            for attr in ("next_lanes", "prev_lanes", "adj_lanes_left", "adj_lanes_right"):
                rel |= {by_id[x] for x in (getattr(lane, attr, None) or ()) if x in by_id}
            ln.related = rel
        b = _Builder()
        if lanes:
            _build(lanes, b, rng)
        return cls._assemble(b, lanes)

    @classmethod
    def _assemble(cls, b: _Builder, lanes: list[_Lane]) -> Scene:
        if b.g_rings:
            g_xy = np.concatenate(b.g_rings)
            g_cls = np.concatenate(b.g_cls)
        else:
            g_xy = np.zeros((0, RING, 2))
            g_cls = np.zeros(0, dtype=np.int32)
        # layer every ground class so that overlapping rings never share a fillPoly call
        rank = np.array([_GROUND_RANK[CLASS_NAMES[c]] for c in g_cls], dtype=np.int64)
        layer = np.zeros(len(g_cls), dtype=np.int64)
        for r in np.unique(rank):
            m = np.flatnonzero(rank == r)
            layer[m] = _layers(_valid_polys(g_xy[m]), min_area=0.05)
        key = rank * 1000 + layer
        order = np.argsort(key, kind="stable")
        g_xy, g_cls, key = g_xy[order], g_cls[order], key[order]
        starts = (
            np.flatnonzero(np.concatenate([[True], key[1:] != key[:-1]])) if len(key) else np.zeros(0, int)
        )
        group_cls = g_cls[starts] if len(starts) else np.zeros(0, dtype=np.int32)
        group_rank = (key[starts] // 1000) if len(starts) else np.zeros(0, dtype=np.int64)
        n_ground = len(g_xy)
        g_rings = np.concatenate([g_xy, np.zeros((n_ground, RING, 1))], axis=2)
        g_centre2 = (g_xy.min(axis=1) + g_xy.max(axis=1)) / 2.0 if n_ground else np.zeros((0, 2))
        g_radius = (
            np.linalg.norm(g_xy - g_centre2[:, None, :], axis=2).max(axis=1) if n_ground else np.zeros(0)
        )
        g_centres = np.concatenate([g_centre2, np.zeros((n_ground, 1))], axis=1)

        nc = len(b.c_rings)
        c_rings = np.stack(b.c_rings) if nc else np.zeros((0, RING, 3))
        c_cull = np.stack(b.c_cull) if nc else np.zeros((0, 2, 3))
        c_cls = np.array(b.c_cls, dtype=np.int32)
        c_centres = np.stack(b.c_anchor) if nc else np.zeros((0, 3))
        c_radius = np.array(b.c_radius, dtype=np.float64)
        bb = np.array(b.c_bb, dtype=np.float64).reshape(nc, 3)
        lod = np.concatenate([np.zeros(n_ground, dtype=np.int32), np.array(b.c_lod, dtype=np.int32)])
        lane_pts = np.concatenate([ln.c for ln in lanes]) if lanes else np.zeros((0, 2))
        lane_types = (
            np.concatenate([np.full(len(ln.c), ln.road_type) for ln in lanes]) if lanes else np.zeros(0)
        )
        scene = cls(
            rings=np.ascontiguousarray(np.concatenate([g_rings, c_rings])),
            cls=np.concatenate([g_cls, c_cls]).astype(np.int32),
            centres=np.concatenate([g_centres, c_centres]),
            radii=np.concatenate([g_radius, c_radius]),
            n_ground=n_ground,
            group_starts=np.concatenate([starts, [n_ground]]).astype(np.int64),
            group_cls=np.asarray(group_cls, dtype=np.int64),
            group_rank=np.asarray(group_rank, dtype=np.int64),
            bb=bb,
            lod=lod,
            lane_points=lane_pts,
            lane_types=lane_types,
            quad_err=_quad_error(g_xy),
            cull=c_cull,
        )
        log.debug(
            "scene: %d lanes, %d ground rings in %d groups, %d clutter parts",
            len(lanes),
            n_ground,
            len(starts),
            nc,
        )
        return scene

    def cell(self, x: float, y: float, lod: int) -> tuple[np.ndarray, str]:
        """Rings possibly in view from anywhere in the grid cell of (x, y), and the bare-ground kind there."""
        key = (math.floor(x / CELL_M), math.floor(y / CELL_M), lod)
        return self._build_cell(key)

    def _cell_data(self, x: float, y: float, lod: int, fx_lod: float, cull: bool) -> tuple:
        """What _draw needs of the rings possibly in view from a camera within _CULL_SLACK_M of the grid
        cell of (x, y) (``cull``; else from the cell): (their indices, the bare-ground kind, their
        _spheres, how many are ground rings, the depth beyond which those are drawn as their coarse quads
        on a camera with fx / GROUND_LOD_PX = ``fx_lod``, whether any is a billboard). Side walls that face
        away from every such camera position in front of their building (see Scene.cull) are left out."""
        key = (math.floor(x / CELL_M), math.floor(y / CELL_M), lod, fx_lod, cull)
        hit = self._cells.get(key)
        if hit is None:
            if len(self._cells) >= _MAX_CELLS:
                self._cells.clear()
            hit = self._cells[key] = self._draw_cell(key)
        return hit

    def _draw_cell(self, key: tuple) -> tuple:
        idx, ground = self._build_cell(key[:3])
        ng = int(np.searchsorted(idx, self.n_ground))
        if key[4] and ng < len(idx):
            half = CELL_M / 2.0 + _CULL_SLACK_M
            box = np.array([(key[0] + 0.5) * CELL_M, (key[1] + 0.5) * CELL_M, -1.0, half])
            s = self._cull_box[idx[ng:] - self.n_ground] @ box
            hidden = (s[:, 0] < 0.0) & (s[:, 1] > 0.0)
            idx = np.concatenate([idx[:ng], idx[ng:][~hidden]])
        g = idx[:ng]
        err = self.quad_err[g]
        # coarse where the ring lies beyond the near plane and its quad error is below GROUND_LOD_PX
        thr = self.radii[g] + NEAR_M + np.where(err > 0.0, err * key[3], 0.0)
        return idx, ground, self._spheres[idx], ng, thr, bool(self.is_billboard[idx].any())

    def clear_cache(self) -> None:
        """Forget the per-cell ring lists (they are rebuilt on demand)."""
        self._cells.clear()

    def _build_cell(self, key: tuple[int, int, int]) -> tuple[np.ndarray, str]:
        cx, cy = (key[0] + 0.5) * CELL_M, (key[1] + 0.5) * CELL_M
        ground = self._ground_kind(key[0], key[1])
        if len(self.centres) == 0:
            return np.zeros(0, dtype=np.int64), ground
        reach = GROUND_RANGE_M + CELL_M * math.sqrt(0.5) + self._max_radius
        nx, ny = self._bin_shape
        bx, by = int(self._bin0[0]), int(self._bin0[1])
        x0, x1 = (
            max(math.floor((cx - reach) / CELL_M) - bx, 0),
            min(math.floor((cx + reach) / CELL_M) - bx, nx - 1),
        )
        y0, y1 = (
            max(math.floor((cy - reach) / CELL_M) - by, 0),
            min(math.floor((cy + reach) / CELL_M) - by, ny - 1),
        )
        if x0 > x1 or y0 > y1:
            return np.zeros(0, dtype=np.int64), ground
        rows = np.arange(y0, y1 + 1) * nx
        lo = np.searchsorted(self._bin_keys, rows + x0)
        n = np.searchsorted(self._bin_keys, rows + x1, side="right") - lo
        total = int(n.sum())
        if total == 0:
            return np.zeros(0, dtype=np.int64), ground
        idx = self._bin_order[np.arange(total) + np.repeat(lo - (np.cumsum(n) - n), n)]
        keep = np.abs(self._xy[idx] - complex(cx, cy)) <= self._reach[min(key[2], 1)][idx]
        return np.sort(idx[keep]), ground

    def _ground_kind(self, ix: int, iy: int) -> str:
        """The bare ground of a grid cell: pavement where the lane nearest its centre is urban, else grass."""
        if self._lane_tree is None:
            return "grass"
        _, i = self._lane_tree.query(((ix + 0.5) * CELL_M, (iy + 0.5) * CELL_M))
        return "pavement" if self._lane_types[i] == "urban" else "grass"


# ----------------------------------------------------------------------------------------------------------
# Building the geometry


def _build(lanes: list[_Lane], b: _Builder, rng: np.random.Generator) -> None:
    """Road surface, markings, verges and clutter of all lanes."""
    lane_polys = _valid_polys([np.concatenate([ln.left, ln.right[::-1]]) for ln in lanes])
    junction = _junction_lanes(lanes, lane_polys)
    shared_left, shared_right = _shared_sides(lanes)
    for ln in lanes:
        b.ground(_strip_rings(ln.left, ln.right), "road")
    occupied = _Occupancy(lane_polys)
    for ln in lanes:
        if junction[ln.idx]:
            continue
        _markings(ln, b, shared_left[ln.idx], shared_right[ln.idx])
        for side, shared in (("right", shared_right[ln.idx]), ("left", shared_left[ln.idx])):
            has_adj = ln.right_adj if side == "right" else ln.left_adj
            if has_adj:
                continue
            if shared >= 0:
                if ln.road_type == "motorway" and side == "left" and ln.idx < shared:
                    _rail(b, ln.left, np.zeros(len(ln.c)), 0.45, 0.8, "rail")
                continue
            _roadside(ln, side, b, rng, occupied)


def _junction_lanes(lanes: list[_Lane], polys: np.ndarray) -> np.ndarray:
    """Short lanes overlapping unrelated lanes: junction connectors, drawn without markings or verges."""
    out = np.zeros(len(lanes), dtype=bool)
    if len(lanes) < 2:
        return out
    tree = shapely.STRtree(polys)
    i, j = tree.query(polys, predicate="intersects")
    m = i != j
    i, j = i[m], j[m]
    if len(i) == 0:
        return out
    area = shapely.area(shapely.intersection(polys[i], polys[j]))
    for a, bb, ar in zip(i.tolist(), j.tolist(), area.tolist(), strict=True):
        if ar > 0.5 and bb not in lanes[a].related and lanes[a].s[-1] < 60.0:
            out[a] = True
    return out


def _shared_sides(lanes: list[_Lane]) -> tuple[np.ndarray, np.ndarray]:
    """For each lane side: the index of an unrelated lane whose edge runs along it (e.g. the oncoming
    lane behind a centre line), or -1 where the side is a road edge."""
    pts = np.concatenate([np.concatenate([ln.left, ln.right]) for ln in lanes])
    owner = np.concatenate([np.full(2 * len(ln.c), ln.idx) for ln in lanes])
    tree = cKDTree(pts)
    out = []
    for side in ("left", "right"):
        res = np.full(len(lanes), -1, dtype=np.int64)
        q = np.concatenate([getattr(ln, side) for ln in lanes])
        q_owner = np.concatenate([np.full(len(ln.c), ln.idx) for ln in lanes])
        dist, nb = tree.query(q, k=8, distance_upper_bound=0.6 * STEP_M)
        valid = np.isfinite(dist)
        nb_owner = np.where(valid, owner[np.minimum(nb, len(owner) - 1)], -1)
        other = valid & (nb_owner != q_owner[:, None])
        first = np.where(other.any(axis=1), nb_owner[np.arange(len(q)), np.argmax(other, axis=1)], -1)
        start = 0
        for ln in lanes:
            f = first[start : start + len(ln.c)]
            start += len(ln.c)
            f = f[f >= 0]
            f = f[[x not in ln.related for x in f.tolist()]] if len(f) else f
            if len(f) > 0.5 * len(ln.c):
                vals, counts = np.unique(f, return_counts=True)
                res[ln.idx] = int(vals[np.argmax(counts)])
        out.append(res)
    return out[0], out[1]


def _markings(ln: _Lane, b: _Builder, shared_left: int, shared_right: int) -> None:
    """Dashed lines towards same-direction neighbours (drawn from the right side only, once per pair),
    solid lines inset on sides without one."""
    w = _LINE_W[ln.road_type]
    n = ln.n
    if ln.right_adj:
        dash, gap = _DASH[ln.road_type]
        period = dash + gap
        length = ln.s[-1]
        starts = np.arange(gap / 2.0, length, period)
        ends = np.minimum(starts + dash, length)
        ok = ends - starts > 0.3
        starts, ends = starts[ok], ends[ok]
        if len(starts):
            s2 = np.stack([starts, ends], axis=1)  # (D, 2)
            e = _interp_at(ln.s, ln.right, s2)  # (D, 2, 2)
            nn = _interp_at(ln.s, n, s2)
            nn = nn / np.maximum(np.linalg.norm(nn, axis=-1, keepdims=True), 1e-9)
            a = e + nn * (w / 2.0)
            bq = e - nn * (w / 2.0)
            quads = np.concatenate([a, bq[:, ::-1]], axis=1)  # (D, 4, 2)
            b.ground(quads[:, _DASH_IDX], "marking")
    else:
        inset = 0.3 if shared_right < 0 else 0.08
        b.ground(_strip_rings(ln.right + n * (inset + w), ln.right + n * inset), "marking")
    if not ln.left_adj:
        inset = 0.3 if shared_left < 0 else 0.08
        b.ground(_strip_rings(ln.left - n * inset, ln.left - n * (inset + w)), "marking")


class _Occupancy:
    """Footprints already taken by roads and clutter, so that clutter never stands on a road or overlaps."""

    def __init__(self, lane_polys: np.ndarray) -> None:
        self.roads = shapely.STRtree(shapely.buffer(lane_polys, 0.5))
        self.cells: dict[tuple[int, int], list[shapely.Geometry]] = defaultdict(list)

    def free(self, fp: shapely.Geometry) -> bool:
        if len(self.roads.query(fp, predicate="intersects")):
            return False
        x0, y0, x1, y1 = fp.bounds
        for cx in range(math.floor(x0 / 20.0), math.floor(x1 / 20.0) + 1):
            for cy in range(math.floor(y0 / 20.0), math.floor(y1 / 20.0) + 1):
                if any(fp.intersects(o) for o in self.cells[(cx, cy)]):
                    return False
        return True

    def take(self, fp: shapely.Geometry) -> None:
        x0, y0, x1, y1 = fp.bounds
        for cx in range(math.floor(x0 / 20.0), math.floor(x1 / 20.0) + 1):
            for cy in range(math.floor(y0 / 20.0), math.floor(y1 / 20.0) + 1):
                self.cells[(cx, cy)].append(fp)


def _rail(
    b: _Builder,
    edge: np.ndarray,
    offset: np.ndarray,
    z0: float,
    z1: float,
    cls: str,
    outward: np.ndarray | None = None,
) -> None:
    """A vertical ribbon (guard rail, noise barrier) along a polyline offset outwards, in chunks."""
    q = edge if outward is None else edge + outward * offset[:, None]
    for ring in _strip_rings(q, q):
        bottom, top = ring[:SECTIONS], ring[SECTIONS:]
        pts = np.concatenate(
            [np.c_[bottom, np.full(SECTIONS, z0)], np.c_[top, np.full(SECTIONS, z1)]], axis=0
        )
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        b.part(pts, cls, (lo + hi) / 2.0, float(np.linalg.norm(hi - lo) / 2.0))


def _roadside(ln: _Lane, side: str, b: _Builder, rng: np.random.Generator, occ: _Occupancy) -> None:
    """Verges along a road edge and the clutter of the lane's road type beyond them."""
    edge = ln.right if side == "right" else ln.left
    out_n = -ln.n if side == "right" else ln.n
    for cls, d0, d1 in _VERGES[ln.road_type]:
        b.ground(_strip_rings(edge + out_n * d0, edge + out_n * d1), cls)
    verge = _VERGES[ln.road_type][-1][2]
    rt = ln.road_type
    if rt == "motorway":
        off = _VERGES["motorway"][0][2] + 0.6
        _rail(b, edge, np.full(len(edge), off), 0.45, 0.8, "rail", out_n)
        if rng.random() < 0.4:
            _rail(
                b, edge, np.full(len(edge), verge - 1.0), 0.0, float(rng.uniform(3.0, 4.5)), "barrier", out_n
            )
        else:
            _trees(ln, edge, out_n, b, rng, occ, verge + 1.0, spacing=(10.0, 30.0))
    elif rt == "urban":
        _buildings(ln, edge, out_n, b, rng, occ, verge + 0.3, houses=False)
    elif rt == "residential":
        _buildings(ln, edge, out_n, b, rng, occ, verge + 1.5, houses=True)
        _trees(ln, edge, out_n, b, rng, occ, 0.6 * verge, spacing=(18.0, 45.0), small=True)
    else:
        _trees(ln, edge, out_n, b, rng, occ, verge + 1.0, spacing=(5.0, 18.0))


def _edge_frame(ln: _Lane, edge: np.ndarray, out_n: np.ndarray, s: float) -> tuple[np.ndarray, np.ndarray]:
    p = _interp_at(ln.s, edge, np.array(s))
    nn = _interp_at(ln.s, out_n, np.array(s))
    return p, nn / max(float(np.linalg.norm(nn)), 1e-9)


def _trees(
    ln: _Lane,
    edge: np.ndarray,
    out_n: np.ndarray,
    b: _Builder,
    rng: np.random.Generator,
    occ: _Occupancy,
    setback: float,
    spacing: tuple[float, float],
    small: bool = False,
) -> None:
    s = float(rng.uniform(0.0, spacing[1]))
    while s < ln.s[-1]:
        p, nn = _edge_frame(ln, edge, out_n, s)
        crown = float(rng.uniform(1.2, 2.2) if small else rng.uniform(1.6, 3.4))
        pos = p + nn * (setback + crown + float(rng.uniform(0.0, 4.0)))
        fp = shapely.Point(pos).buffer(crown * 0.8, quad_segs=2)
        if occ.free(fp):
            occ.take(fp)
            trunk_h = float(rng.uniform(1.2, 2.8))
            height = trunk_h + 1.6 * crown
            anchor = np.array([pos[0], pos[1], height / 2.0])
            rad = math.hypot(crown, height / 2.0)
            base = np.array([pos[0], pos[1], 0.0])
            top = np.array([pos[0], pos[1], trunk_h + 0.3 * crown])
            b.part(np.stack([base, base, top, top]), "trunk", anchor, rad, bb=(2, 0.35 + 0.05 * crown, 1.0))
            cc = np.array([pos[0], pos[1], trunk_h + crown])
            b.part(
                np.repeat(cc[None], RING, axis=0),
                f"crown{int(rng.integers(3))}",
                anchor,
                rad,
                bb=(1, crown, crown * 1.1),
            )
        s += float(rng.uniform(*spacing))


def _buildings(
    ln: _Lane,
    edge: np.ndarray,
    out_n: np.ndarray,
    b: _Builder,
    rng: np.random.Generator,
    occ: _Occupancy,
    setback: float,
    houses: bool,
) -> None:
    """Urban facades (tall, contiguous, windows by floor) or residential houses (small, gable roofs)."""
    s = float(rng.uniform(0.0, 6.0))
    while s < ln.s[-1] - 4.0:
        if houses:
            width, depth = float(rng.uniform(8.0, 13.0)), float(rng.uniform(8.0, 11.0))
            height, gap = float(rng.uniform(3.0, 6.0)), float(rng.uniform(5.0, 12.0))
            back = setback + float(rng.uniform(1.0, 5.0))
        else:
            width, depth = float(rng.uniform(12.0, 30.0)), float(rng.uniform(12.0, 18.0))
            height, gap = float(rng.uniform(9.0, 24.0)), float(rng.choice([0.5, 0.5, 2.0, 6.0]))
            back = setback + float(rng.uniform(0.0, 1.5))
        e = min(s + width, float(ln.s[-1]))
        if e - s < 5.0:
            break
        p0, n0 = _edge_frame(ln, edge, out_n, s)
        p1, n1 = _edge_frame(ln, edge, out_n, e)
        f0, f1 = p0 + n0 * back, p1 + n1 * back
        u = f1 - f0
        wlen = float(np.linalg.norm(u))
        if wlen < 4.0:
            s = e + gap
            continue
        u /= wlen
        nb = np.array([u[1], -u[0]])
        if np.dot(nb, n0 + n1) < 0:
            nb = -nb
        b0, b1 = f0 + nb * depth, f1 + nb * depth
        fp = shapely.Polygon([f0, f1, b1, b0])
        if occ.free(fp):
            occ.take(fp)
            _building_parts(b, rng, f0, f1, b0, b1, nb, height, houses)
        s = e + gap


def _building_parts(
    b: _Builder,
    rng: np.random.Generator,
    f0: np.ndarray,
    f1: np.ndarray,
    b0: np.ndarray,
    b1: np.ndarray,
    nb: np.ndarray,
    height: float,
    houses: bool,
) -> None:
    def v(p: np.ndarray, z: float) -> np.ndarray:
        return np.array([p[0], p[1], z])

    centre = (f0 + f1 + b0 + b1) / 4.0
    roof_h = float(rng.uniform(2.0, 3.5)) if houses else 0.0
    top = height + roof_h
    anchor = np.array([centre[0], centre[1], top / 2.0])
    rad = float(math.hypot(np.linalg.norm(b1 - f0) / 2.0, top / 2.0))
    k = int(rng.integers(len(_HOUSES) if houses else len(_FACADES)))
    wall = f"house{k}" if houses else f"facade{k}"
    depth = float(np.linalg.norm(b0 - f0))
    m0, m1 = f0 + nb * depth / 2.0, f1 + nb * depth / 2.0
    along = (f1 - f0) / max(float(np.linalg.norm(f1 - f0)), 1e-9)
    # side walls first: the facade hides the far one. Seen from the street, a side wall facing away is
    # hidden by the facade, the roof and the other side wall (same colour), so it is culled then.
    for fa, ba, ma, out in ((f0, b0, m0, -along), (f1, b1, m1, along)):
        pts = [v(fa, 0.0), v(ba, 0.0), v(ba, height)]
        if houses:
            pts.append(v(ma, top))
        pts.append(v(fa, height))
        b.part(np.stack(pts), f"{wall}_side", anchor, rad, cull=_wall_planes(fa, out, f0, -nb))
    b.part(np.stack([v(f0, 0.0), v(f1, 0.0), v(f1, height), v(f0, height)]), wall, anchor, rad)
    u = f1 - f0
    wlen = float(np.linalg.norm(u))
    a0, a1 = f0 + u * (0.8 / wlen), f1 - u * (0.8 / wlen)
    if houses:
        b.part(np.stack([v(a0, 1.0), v(a1, 1.0), v(a1, 2.2), v(a0, 2.2)]), "window", anchor, rad, lod=1)
        b.part(
            np.stack([v(f0, height), v(f1, height), v(m1, top), v(m0, top)]),
            f"roof{rng.integers(3)}",
            anchor,
            rad,
        )
    else:
        b.part(np.stack([v(a0, 0.4), v(a1, 0.4), v(a1, 2.6), v(a0, 2.6)]), "window", anchor, rad, lod=1)
        z = 4.0
        while z + 1.6 < height - 0.5:
            b.part(
                np.stack([v(a0, z), v(a1, z), v(a1, z + 1.4), v(a0, z + 1.4)]), "window", anchor, rad, lod=1
            )
            z += 3.2


# ----------------------------------------------------------------------------------------------------------
# Rendering


GROUND_LOD_PX = 0.25  # a ground ring is drawn as its coarse quad where that is off by less [px]


def _clip_indices(valid: np.ndarray) -> np.ndarray:
    """(M, 2 n) for (M, n) masks of the vertices in front: where each output vertex of _clip_rings comes
    from, as an index into the ring's vertices (0..n-1) followed by its edges' crossings (n..2n-1)."""
    m, n = valid.shape
    ar = np.arange(n)
    cand = np.where(np.concatenate([valid, valid], axis=1), np.arange(2 * n), 4 * n)
    nxt = np.minimum.accumulate(cand[:, ::-1], axis=1)[:, : n - 1 : -1]  # first valid index >= i
    run_end = n + (nxt - 1) % n  # the crossing where the run of hidden vertices from i ends
    prev = n + (ar - 1) % n  # the crossing on the edge from the predecessor
    first = np.where(valid, ar, np.where(valid[:, (ar - 1) % n], prev, run_end))
    second = np.where(valid, ar, run_end)
    return np.stack([first, second], axis=2).reshape(m, 2 * n)


@lru_cache(maxsize=4)
def _clip_table(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """For n-rings: the successor of every vertex, the bit weights of a mask of vertices, a (2^n, 2 n)
    table of the _clip_indices of every mask (filled in as masks turn up; -1: not yet) and the row
    offsets of a flat (S * 2 n) gather."""
    table = np.full((1 << n, 2 * n), -1, dtype=np.int32)
    rows = (np.arange(1 << 12) * (2 * n)).astype(np.int32)[:, None]
    return (np.arange(n) + 1) % n, (1 << np.arange(n)).astype(np.int64), table, rows


def _clip_rings(q: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Clip (S, n, 3) rings at the near plane (third coordinate = depth) exactly, as (S, 2 n, 3).

    Every vertex becomes two. A vertex in front stays (twice). A hidden one becomes the crossing on the edge
    from its predecessor if that is in front, else the crossing where its run of hidden vertices ends; its
    second copy is that run-end crossing. This is Sutherland-Hodgman with a fixed vertex count, so that all
    rings stay in one array; which vertex goes where depends only on the mask and is looked up. Every row
    must have at least one vertex in front.
    """
    s, n, _ = q.shape
    nxt, bits, table, rows = _clip_table(n)
    nq = q[:, nxt]
    z = q[..., 2]
    dz = nq[..., 2] - z
    dz[dz == 0.0] = 1e-12
    t = (NEAR_M - z) / dz
    aug = np.concatenate([q, q + t[..., None] * (nq - q)], axis=1)  # vertices, then edge crossings
    code = valid @ bits
    idx = table[code]
    if idx[:, 0].min() < 0:
        new = np.unique(code[idx[:, 0] < 0])
        table[new] = _clip_indices(((new[:, None] >> np.arange(n)) & 1).astype(bool))
        idx = table[code]
    idx += rows[:s] if s <= len(rows) else (np.arange(s) * (2 * n))[:, None]
    return aug.reshape(-1, 3)[idx]


_R_COL = np.array([[-1.0], [-1.0], [-1.0], [0.0]])  # the culling outputs minus r
_CULL_LIM = np.array([0.0, 0.0, 0.0, np.inf])
_ALL4 = np.frombuffer(b"\x01\x01\x01\x01", dtype=np.uint32)[0]  # four True bytes


@lru_cache(maxsize=256)
def _camera_consts(camera: Camera) -> tuple:
    """Per camera: K (fixed point) @ cam_from_ego as 3x4, the camera position, the fixed-point focal
    lengths (billboard scale), the LOD level, the ground LOD factor fx / GROUND_LOD_PX, whether the camera
    is close enough to the ego for per-cell back-face culling, the camera depth below which the ground is
    off screen and the culling transform of _draw as 4x5 on (ego-frame x, y, z, 1, r)."""
    one = float(1 << SHIFT)
    k = np.array(
        [[camera.fx * one, 0.0, camera.cx * one], [0.0, camera.fy * one, camera.cy * one], [0, 0, 1.0]]
    )
    kc = np.zeros((4, 4))
    kc[:3, :3] = k @ _ego_from_cam(camera).T
    kc[3, 3] = 1.0
    # a bounding sphere (r, centre) can be in view only where z > NEAR_M - r and |x / z| < tx + r sec / z
    # in camera terms (u' = fx' x + cx' z): three outputs below r, the fourth is z
    tx = max(camera.cx, camera.width - camera.cx) / camera.fx
    sx = math.sqrt(1.0 + tx * tx)
    ca, cb, cxk = 1.0 / (camera.fx * one * sx), tx / sx, camera.cx * one
    cull = np.array(
        [
            [ca, 0.0, -cxk * ca - cb, 0.0],
            [-ca, 0.0, cxk * ca - cb, 0.0],
            [0.0, 0.0, -1.0, NEAR_M],
            [0.0, 0.0, 1.0, 0.0],
        ]
    )
    # ground points this close (camera depth) are off screen (2 px margin): the depth of a ray through
    # (u, v) per unit of camera depth falls linearly in u and v, so its steepest descent is at a corner
    corners = np.array([[u, v] for u in (-2.0, camera.width + 2.0) for v in (-2.0, camera.height + 2.0)])
    rays = np.c_[(corners[:, 0] - camera.cx) / camera.fx, (corners[:, 1] - camera.cy) / camera.fy, np.ones(4)]
    steep = float(-(rays @ _ego_from_cam(camera).T)[:, 2].min())
    near_ground = (camera.z_m / steep if steep > 0.0 else np.inf) if camera.z_m > 0.0 else 0.0
    return (
        np.ascontiguousarray(kc[:3]),
        (camera.x_m, camera.y_m, camera.z_m),
        np.array([camera.fx * one, camera.fy * one, 0.0]),
        1 if camera.fx >= LOD_MIN_FX else 0,
        camera.fx / GROUND_LOD_PX,
        math.hypot(camera.x_m, camera.y_m) <= _CULL_SLACK_M,
        near_ground,
        np.concatenate([cull @ kc, _R_COL], axis=1),
    )


def _matrices(consts: tuple, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The pixel matrix (3x4: homogeneous map points to (u, v) * depth * 2^SHIFT and depth) and the
    culling transform (4x5, of (r, x, y, z, 1)) for the ego at pose."""
    x, y, h = float(pose[0]), float(pose[1]), float(pose[2])
    c, s = math.cos(h), math.sin(h)
    mx, my, mz = consts[1]
    # (r, x, y, z, 1) -> (camera position relative x, y, z in the ego frame, 1, r)
    tx, ty = -c * x - s * y - mx, s * x - c * y - my
    ego = np.array(
        [
            (0.0, c, s, 0.0, tx),
            (0.0, -s, c, 0.0, ty),
            (0.0, 0.0, 0.0, 1.0, -mz),
            (0.0, 0.0, 0.0, 0.0, 1.0),
            (1.0, 0.0, 0.0, 0.0, 0.0),
        ]
    )
    return consts[0] @ ego[:4, 1:], consts[7] @ ego


def render(
    scene: Scene,
    camera: Camera,
    pose: np.ndarray,
    daylight: str,
    surface: str,
    out: np.ndarray | None = None,
) -> np.ndarray:
    """The (height, width, 3) uint8 BGR image the camera sees with the ego at pose (x, y, heading)."""
    h, w = camera.height, camera.width
    if out is None:
        out = np.empty((h, w, 3), dtype=np.uint8)
    elif out.shape != (h, w, 3) or out.dtype != np.uint8:
        raise ValueError(f"out must be ({h}, {w}, 3) uint8, got {out.shape} {out.dtype}")
    key = (daylight, surface)
    pal = _PALETTES.get(key)
    if pal is None:
        _check_odd(daylight, surface)
        pal = _PALETTES[key] = _palette(daylight, surface)
    hit = _CAMERAS.get(id(camera))
    if hit is None or hit[0] is not camera:
        if len(_CAMERAS) > 256:
            _CAMERAS.clear()
        hit = _CAMERAS[id(camera)] = (camera, _camera_consts(camera))
    consts = hit[1]
    data = scene._cell_data(float(pose[0]), float(pose[1]), consts[3], consts[4], consts[5])
    np.copyto(out, _background(camera, daylight, surface, data[1]))
    if len(data[0]):
        _draw(scene, camera, consts, pose, data, pal, out, surface == "wet", daylight)
    if daylight == "night":
        cv2.multiply(out, _night_gain_u8(camera), dst=out, scale=1.0 / 128.0)
    return out


_PALETTES: dict[tuple[str, str], tuple[tuple[int, int, int], ...]] = {}
_CAMERAS: dict[int, tuple[Camera, tuple]] = {}  # _camera_consts by id (hashing a Camera costs)


def _to_pixels(q: np.ndarray) -> np.ndarray:
    """(S, n, 3) homogeneous fixed-point pixel coordinates -> (S, n, 2) int32 for cv2.fillPoly."""
    s, n, _ = q.shape
    return cv2.convertPointsFromHomogeneous(q.reshape(-1, 3)).astype(np.int32).reshape(s, n, 2)


def _draw(
    scene: Scene,
    camera: Camera,
    consts: tuple,
    pose: np.ndarray,
    data: tuple,
    pal: tuple,
    out: np.ndarray,
    wet: bool,
    daylight: str,
) -> None:
    """Cull, transform, clip and project the candidate rings, then fill them: ground, then clutter.

    Level of detail: a ground ring whose coarse quad (its four corners) is within GROUND_LOD_PX of it on
    screen is drawn as that quad (see Scene._cell_data, which also leaves out hidden side walls).
    """
    cand, _, spheres, ngc, thr, has_bb = data
    m, mc = _matrices(consts, pose)
    o = cv2.transform(spheres, mc).reshape(-1, 4)  # culling: the first three must be < 0, the last is z
    keep = (o < _CULL_LIM).view(np.uint32).ravel() == _ALL4
    sel = cand[keep]
    if len(sel) == 0:
        return
    depth = o[keep, 3]
    kg = keep[:ngc]
    ng = int(np.count_nonzero(kg))
    n_ground = scene.n_ground
    coarse = np.zeros(len(sel), dtype=bool)
    coarse[:ng] = depth[:ng] > thr[kg]
    sel_c = sel[coarse]
    if len(sel_c) < len(sel):
        rest = ~coarse
        sel, depth = sel[rest], depth[rest]
        ng -= len(sel_c)
    else:
        sel, depth = sel[:0], depth[:0]
    pts_c = _to_pixels(cv2.transform(scene.quads[sel_c].reshape(-1, 1, 3), m).reshape(-1, 4, 3))
    n = len(sel)
    q = cv2.transform(scene.rings[sel].reshape(-1, 1, 3), m).reshape(n, RING, 3)
    if has_bb and ng < n:
        off = scene.bb_off[sel[ng:] - n_ground]
        off *= consts[2]
        q[ng:] += off
    z = q[..., 2]
    zmin, zmax = z.min(axis=1), z.max(axis=1)
    full = zmin > NEAR_M
    part = ~full & (zmax > NEAR_M)
    if ng:  # ground rings all nearer than the ground seen at the image's edge are off screen
        off_screen = zmax[:ng] < consts[6]
        full[:ng] &= ~off_screen
        part[:ng] &= ~off_screen
    sel_f, d_f, pts_f = sel[full], depth[full], _to_pixels(q[full])
    sel_p, d_p = sel[part], depth[part]
    pts_p = _to_pixels(_clip_rings(q[part], z[part] > NEAR_M)) if len(sel_p) else pts_f[:0]
    ng_f = int(np.searchsorted(sel_f, n_ground))
    ng_p = int(np.searchsorted(sel_p, n_ground))
    if ng_f or ng_p or len(sel_c):  # ground: fillPoly per (class, layer) group and ring size, in draw order
        starts = scene.group_starts
        sets = [
            (pts, np.searchsorted(s_[:k], starts).tolist())
            for pts, s_, k in ((pts_c, sel_c, len(sel_c)), (pts_f, sel_f, ng_f), (pts_p, sel_p, ng_p))
            if k
        ]
        ranks = scene.group_rank_list
        gcls = scene.group_cls_list
        sheen_done = not wet
        fill = cv2.fillPoly
        for g in range(len(starts) - 1):
            col = None
            for pts, bd in sets:
                a, b = bd[g], bd[g + 1]
                if b > a:
                    if col is None:
                        if not sheen_done and ranks[g] >= _MARKING_RANK:
                            _apply_sheen(out, camera, daylight)
                            sheen_done = True
                        col = pal[gcls[g]]
                    fill(out, pts[a:b], col, cv2.LINE_8, SHIFT)
        if not sheen_done:
            _apply_sheen(out, camera, daylight)
    nc_f, nc_p = len(sel_f) - ng_f, len(sel_p) - ng_p
    if nc_f or nc_p:  # clutter: one convex polygon at a time, far to near (an object's parts share a depth)
        if nc_p:
            polys = [*pts_f[ng_f:], *pts_p[ng_p:]]
            dep = np.concatenate([d_f[ng_f:], d_p[ng_p:]])
            cls = np.concatenate([scene.cls[sel_f[ng_f:]], scene.cls[sel_p[ng_p:]]])
        else:
            polys = pts_f[ng_f:]
            dep = d_f[ng_f:]
            cls = scene.cls[sel_f[ng_f:]]
        # far to near; the parts of one object (same anchor, so the same depth up to rounding noise of
        # cv2.transform) in the order they were made
        idx = np.concatenate([sel_f[ng_f:], sel_p[ng_p:]]) if nc_p else sel_f[ng_f:]
        order = np.lexsort((idx, np.round(-dep, 6)))
        fill_convex = cv2.fillConvexPoly
        for i, c in zip(order.tolist(), cls[order].tolist(), strict=True):
            fill_convex(out, polys[i], pal[c], cv2.LINE_8, SHIFT)


def _apply_sheen(out: np.ndarray, camera: Camera, daylight: str) -> None:
    """Replace the sentinel-coloured wet road by its reflective appearance."""
    mask = cv2.inRange(out, _SENTINEL, _SENTINEL)
    cv2.copyTo(_wet_road(camera, daylight), mask, out)
