"""An Argoverse 2 sensor log in the dataset's documented on-disk layout (tests/test_import_av2.py describes
it): 20 s of 20 Hz poses in Pittsburgh's city frame, a vector map crop and the three front ring cameras."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
from scipy.spatial.transform import Rotation

CITY_START = np.array([1000.0, 2000.0])  # where the fixture's road lies in the PIT city frame [m]
SPEED = 7.0
POSE_HZ = 20.0
SECONDS = 20.0
T0_NS = 315_966_265_659_927_000  # AV2's shifted sensor clock (1980 if read as a date)
CAM_AXES = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
RING = {"ring_front_center": 0.0, "ring_front_left": np.pi / 4, "ring_front_right": -np.pi / 4}


def _pts(xy: np.ndarray) -> list[dict]:
    return [{"x": float(x), "y": float(y), "z": 0.0} for x, y in xy + CITY_START]


def _lane(
    lane_id: int, center: np.ndarray, kind: str = "VEHICLE", intersection: bool = False, **links
) -> dict:
    d = np.gradient(center, axis=0)
    normal = np.column_stack([-d[:, 1], d[:, 0]]) / np.hypot(d[:, 0], d[:, 1])[:, None]
    return {
        "id": lane_id,
        "is_intersection": intersection,
        "lane_type": kind,
        "left_lane_boundary": _pts(center + 1.75 * normal),
        "right_lane_boundary": _pts(center - 1.75 * normal),
        "left_lane_mark_type": "DASHED_WHITE",
        "right_lane_mark_type": "SOLID_WHITE",
        "successors": links.get("successors", []),
        "predecessors": links.get("predecessors", []),
        "left_neighbor_id": links.get("left"),
        "right_neighbor_id": links.get("right"),
    }


def _line(p0: tuple[float, float], p1: tuple[float, float], n: int = 12) -> np.ndarray:
    return np.column_stack([np.linspace(p0[0], p1[0], n), np.linspace(p0[1], p1[1], n)])


def write_map(folder: Path, log_id: str, junction: bool = False) -> None:
    """The log's vector map crop; with ``junction``, a four-arm junction beside it too
    (:func:`junction_segments`)."""
    arc = np.column_stack(
        [100 + 20 * np.cos(np.linspace(np.pi / 2, 0, 12)), -20 + 20 * np.sin(np.linspace(np.pi / 2, 0, 12))]
    )
    lanes = [
        _lane(100, _line((0, 0), (100, 0)), successors=[101, 102], left=200),  # 200 is oncoming
        _lane(101, _line((100, 0), (200, 0)), predecessors=[100]),
        _lane(102, arc, successors=[103]),  # right turn only: one successor; predecessor left out
        _lane(103, _line((120, -20), (120, -80)), predecessors=[102]),
        _lane(200, _line((100, 3.5), (0, 3.5)), right=100),
        _lane(300, _line((0, -3.5), (100, -3.5)), successors=[999]),  # parallel, unlinked; 999 not here
        _lane(400, _line((0, -6.5), (100, -6.5)), kind="BIKE"),
    ]
    areas = {"1": {"id": 1, "area_boundary": _pts(np.array([[-5, -9], [205, -9], [205, 6], [-5, 6]]))}}
    if junction:
        lanes += junction_segments()
        lo, hi = JUNCTION_AT - JUNCTION_REACH, JUNCTION_AT + JUNCTION_REACH
        square = np.array([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]])
        areas["2"] = {"id": 2, "area_boundary": _pts(square)}
    data = {
        "lane_segments": {str(lane["id"]): lane for lane in lanes},
        "drivable_areas": areas,
        "pedestrian_crossings": {},
    }
    folder.mkdir(parents=True, exist_ok=True)
    (folder / f"log_map_archive_{log_id}____PIT_city_77093.json").write_text(json.dumps(data))


JUNCTION_AT = np.array([400.0, 250.0])  # the junction's centre in the fixture's frame [m]
JUNCTION_BOX_M = 10.0  # the junction box's half-width: Pittsburgh's tight urban corners [m]
JUNCTION_REACH = JUNCTION_BOX_M + 90.0 + 5.0  # the drivable area's half-width [m]


def junction_segments(first_id: int = 5000) -> list[dict]:
    """A four-arm junction of two lanes each way (tests/_junction_geometry.py) as AV2 lane segments: the
    arms cut into 45 m segments, the turns and straight ways across the box flagged ``is_intersection``,
    neighbours by id, the inner lanes' left neighbour their oncoming lane (as AV2 links them)."""
    from _junction_geometry import four_arm

    lanes = four_arm(tuple(JUNCTION_AT), JUNCTION_BOX_M, 90.0, pieces=2)
    ids = {lane.id: first_id + i for i, lane in enumerate(lanes)}
    out = []
    for lane in lanes:
        left = lane.left or lane.oncoming
        out.append(
            _lane(
                ids[lane.id],
                lane.center,
                intersection=lane.connector,
                successors=[ids[n] for n in lane.next],
                predecessors=[ids[p] for p in lane.prev],
                left=None if left is None else ids[left],
                right=None if lane.right is None else ids[lane.right],
            )
        )
    return out


def _quat(m: np.ndarray) -> list[float]:
    x, y, z, w = Rotation.from_matrix(m).as_quat()
    return [w, x, y, z]


def write_log(split: Path, log_id: str, cameras: bool, junction: bool = False) -> Path:
    log = split / log_id
    log.mkdir(parents=True)
    t = np.arange(0, SECONDS + 1e-9, 1 / POSE_HZ)
    x = SPEED * t
    q = _quat(np.eye(3))
    pd.DataFrame(
        {
            "timestamp_ns": T0_NS + np.round(t * 1e9).astype(np.int64),
            "qw": q[0],
            "qx": q[1],
            "qy": q[2],
            "qz": q[3],
            "tx_m": CITY_START[0] + x,
            "ty_m": CITY_START[1],
            "tz_m": 0.0,
        }
    ).to_feather(log / "city_SE3_egovehicle.feather")
    write_map(log / "map", log_id, junction)
    if not cameras:
        return log
    (log / "calibration").mkdir()
    names = list(RING)
    pd.DataFrame(
        {
            "sensor_name": names,
            "fx_px": 1773.0,
            "fy_px": 1773.0,
            "cx_px": [775.0, 1024.0, 1024.0],
            "cy_px": [1024.0, 775.0, 775.0],
            "k1": -0.25,
            "k2": -0.05,
            "k3": 0.0,
            "height_px": [2048, 1550, 1550],
            "width_px": [1550, 2048, 2048],
        }
    ).to_feather(log / "calibration" / "intrinsics.feather")
    rot = {n: Rotation.from_euler("z", yaw).as_matrix() @ CAM_AXES for n, yaw in RING.items()}
    quats = np.array([_quat(rot[n]) for n in names])
    pd.DataFrame(
        {
            "sensor_name": names,
            "qw": quats[:, 0],
            "qx": quats[:, 1],
            "qy": quats[:, 2],
            "qz": quats[:, 3],
            "tx_m": 1.6,
            "ty_m": [0.0, 0.5, -0.5],
            "tz_m": 1.4,
        }
    ).to_feather(log / "calibration" / "egovehicle_SE3_sensor.feather")
    for n, height, width in zip(names, [2048, 1550, 1550], [1550, 2048, 2048], strict=True):
        # one flat image of the calibration's size (AV2's front camera is portrait), written for every stamp
        jpg = cv2.imencode(".jpg", np.full((height, width, 3), 128, np.uint8))[1].tobytes()
        folder = log / "sensors" / "cameras" / n
        folder.mkdir(parents=True)
        for k in range(int(SECONDS * POSE_HZ) + 1):  # 20 Hz images, 7 ms after the poses (as AV2's lag)
            (folder / f"{T0_NS + round(k / POSE_HZ * 1e9) + 7_000_000}.jpg").write_bytes(jpg)
    return log


LOG_A = "0c6e62d7-bdfa-3061-8d3d-03b13aa21f68"
LOG_B = "b2d9d8a5-847b-3c3b-aed1-c414319d20af"
