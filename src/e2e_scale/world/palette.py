"""Palettes of the renderer: the colour classes (BGR, day and dry) and how the ODD changes them.

Also the per-pixel images the ODD adds that depend only on the camera: the sky and bare-ground background,
the wet-road sheen and the night headlight gain map (each cached per camera).
"""

from __future__ import annotations

from functools import lru_cache

import cv2
import numpy as np

from e2e_scale.geo.odd_classes import DAYLIGHT_CLASSES, ROAD_SURFACES
from e2e_scale.world.camera import Camera, _ground_hits

_SENTINEL = (1, 2, 3)  # colour of the wet road before its sheen is composited in (used by nothing else)
_HEADLIGHT_X_M = 3.6  # headlights ahead of the ego reference point [m]
_NIGHT_AMBIENT = 0.12  # night brightness far from the headlights [fraction of day]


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
    if daylight not in DAYLIGHT_CLASSES:
        raise ValueError(f"daylight must be one of {DAYLIGHT_CLASSES}, got {daylight!r}")
    if surface not in ROAD_SURFACES:
        raise ValueError(f"surface must be one of {ROAD_SURFACES}, got {surface!r}")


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
