"""A tiny nuScenes dataset in the devkit's documented layout, loadable by ``NuScenes`` and ``NuScenesMap``.

``write_dataset(root)`` writes ``v1.0-mini/*.json`` (the 13 tables), ``samples/`` and ``sweeps/`` JPEGs of
CAM_FRONT, CAM_FRONT_LEFT, CAM_FRONT_RIGHT at 12 Hz (key frames at 2 Hz in ``samples/``), LIDAR_TOP
sample_data at 20 Hz (its poses; no point-cloud blobs, which the importer never opens), ``maps/<token>.png``
and ``maps/expansion/boston-seaport.json`` (map expansion v1.3). Scenes ``scene-0001`` .. drive straight
east on their own road of the Boston map, 300 m apart, so a split puts them in separate clusters.

The map holds the awkward parts real expansions have: on road 0 a turn-only lane connector with a single
successor, an oncoming lane sharing a divider with the driven lane, and a lane whose successor is a
connector that the expansion's layers lack (a dangling
connectivity link); on road 1 two parallel lanes that share no divider nodes
(no lateral link); on the other roads a same-direction neighbour sharing the divider. ``singapore=True``
adds a scene in singapore-onenorth whose map expansion is missing. Used by tests/test_import_nuscenes.py and
benchmarks/import.py.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

VERSION = "v1.0-mini"
T0_US = 1_533_151_603_512_404  # 2018-08-01 19:26:43 UTC (15:26 in Boston)
DATE = "2018-08-01"
SPEED = 7.0  # m/s, east
SECONDS = 20.0  # a nuScenes scene's length [s]
LIDAR_HZ, CAMERA_HZ, SAMPLE_HZ = 20.0, 12.0, 2.0
ROAD_Y = 500.0  # road k lies at y = ROAD_Y + ROAD_GAP * k in the global frame [m]
ROAD_GAP = 300.0
START_X = 310.0
IMAGE = (64, 36)  # width, height [px]: 1600 x 900 scaled by 0.04
K = [[50.6, 0.0, 32.0], [0.0, 50.6, 18.0], [0.0, 0.0, 1.0]]  # CAM_FRONT's 1266 px focal length, scaled
#: channel -> (yaw [rad] in the ego frame, lateral position [m], clock offset from the lidar [us])
CAMERAS = {
    "CAM_FRONT": (0.0, 0.0, 12_000),
    "CAM_FRONT_LEFT": (np.radians(55.0), 0.5, 4_000),
    "CAM_FRONT_RIGHT": (np.radians(-55.0), -0.5, 20_000),
}
#: the rest of nuScenes' rig (``full_rig=True``): channel -> (modality, rate [Hz]); rows only, no blobs
RADARS = ("FRONT", "FRONT_LEFT", "FRONT_RIGHT", "BACK_LEFT", "BACK_RIGHT")
REST_OF_RIG = {
    **{c: ("camera", CAMERA_HZ) for c in ("CAM_BACK", "CAM_BACK_LEFT", "CAM_BACK_RIGHT")},
    **{f"RADAR_{c}": ("radar", 13.0) for c in RADARS},
}
CAM_AXES = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # OpenCV axes in ego axes


def _wxyz(m: np.ndarray) -> list[float]:
    x, y, z, w = Rotation.from_matrix(m).as_quat()
    return [float(w), float(x), float(y), float(z)]


class _Map:
    """Builder of a map expansion: nodes, polygons, lanes, connectors, arcline paths, connectivity."""

    def __init__(self) -> None:
        self.layers: dict = {
            k: []
            for k in (
                "polygon",
                "line",
                "node",
                "drivable_area",
                "road_segment",
                "road_block",
                "lane",
                "ped_crossing",
                "walkway",
                "stop_line",
                "carpark_area",
                "road_divider",
                "lane_divider",
                "traffic_light",
                "lane_connector",
            )
        }
        self.arcline: dict[str, list[dict]] = {}
        self.connectivity: dict[str, dict] = {}
        self.n = 0

    def node(self, x: float, y: float) -> str:
        self.n += 1
        token = f"node-{self.n:05d}"
        self.layers["node"].append({"token": token, "x": float(x), "y": float(y)})
        return token

    def polygon(self, token: str, pts: np.ndarray) -> str:
        nodes = [self.node(x, y) for x, y in pts]
        self.layers["polygon"].append({"token": f"poly-{token}", "exterior_node_tokens": nodes, "holes": []})
        return f"poly-{token}"

    def straight(self, token: str, p0, p1, connector=False, left=None, right=None, **links) -> None:
        """A straight lane (or connector) from p0 to p1, 3.5 m wide; ``left``/``right``: divider node
        tokens (shared with a neighbour) or None for fresh ones."""
        p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
        d = (p1 - p0) / np.linalg.norm(p1 - p0)
        n = np.array([-d[1], d[0]]) * 1.75
        poly = np.array([p0 - n, p1 - n, p1 + n, p0 + n])
        yaw = float(np.arctan2(d[1], d[0]))
        path = {
            "start_pose": [*p0.tolist(), yaw],
            "end_pose": [*p1.tolist(), yaw],
            "shape": "LSL",
            "radius": 999.0,
            "segment_length": [0.0, float(np.linalg.norm(p1 - p0)), 0.0],
        }
        self._add(token, poly, [path], connector, left, right, links)

    def right_turn(self, token: str, p0, radius: float, **links) -> None:
        """A connector turning right by 90 degrees from p0 (heading east) on one arc."""
        p0 = np.asarray(p0, float)
        a = np.linspace(np.pi / 2, 0, 9)
        c = np.column_stack([p0[0] + radius * np.cos(a), p0[1] - radius + radius * np.sin(a)])
        poly = np.vstack([c[0] + [0, 1.75], c[-1] + [1.75, 0], c[-1] - [1.75, 0], c[0] - [0, 1.75]])
        path = {
            "start_pose": [*p0.tolist(), 0.0],
            "end_pose": [p0[0] + radius, p0[1] - radius, -np.pi / 2],
            "shape": "RSR",
            "radius": radius,
            "segment_length": [np.pi / 2 * radius, 0.0, 0.0],
        }
        self._add(token, poly, [path], True, None, None, links)

    def turn(self, token: str, p0, h0: float, p1, **links) -> None:
        """A connector turning 90 degrees from p0 (heading h0) to p1 as nuScenes draws them: an arc of 45
        degrees, a straight piece, an arc of 45 degrees (shape LSL or RSR, one radius)."""
        p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
        left = float(np.dot(p1 - p0, [-np.sin(h0), np.cos(h0)])) > 0
        reach = float(np.linalg.norm(p1 - p0)) / np.sqrt(2.0)  # along and across the approach [m]
        radius, straight = 0.6 * reach, 0.4 * reach * np.sqrt(2.0)
        h1 = h0 + (np.pi / 2 if left else -np.pi / 2)
        path = {
            "start_pose": [*p0.tolist(), float(h0)],
            "end_pose": [*p1.tolist(), float(np.arctan2(np.sin(h1), np.cos(h1)))],
            "shape": "LSL" if left else "RSR",
            "radius": radius,
            "segment_length": [np.pi / 4 * radius, straight, np.pi / 4 * radius],
        }
        from e2e_scale.importers.nuscenes_map import discretize_lane

        c = discretize_lane([path], 1.0)[:, :2]
        d = np.gradient(c, axis=0)
        n = np.column_stack([-d[:, 1], d[:, 0]]) / np.hypot(d[:, 0], d[:, 1])[:, None] * 1.75
        self._add(token, np.vstack([c + n, (c - n)[::-1]]), [path], True, None, None, links)

    def _add(self, token, poly, paths, connector, left, right, links) -> None:
        rec = {"token": token, "polygon_token": self.polygon(token, poly)}
        if not connector:
            p0, p1 = np.asarray(paths[0]["start_pose"][:2]), np.asarray(paths[-1]["end_pose"][:2])
            d = (p1 - p0) / np.linalg.norm(p1 - p0)
            n = np.array([-d[1], d[0]]) * 1.75
            sides = {}
            for side, given, sign in (("left", left, 1), ("right", right, -1)):
                nodes = given or [self.node(*(p0 + sign * n)), self.node(*(p1 + sign * n))]
                sides[side] = [{"node_token": t, "segment_type": "DOUBLE_DASHED_WHITE"} for t in nodes]
            rec.update(
                lane_type="CAR",
                from_edge_line_token=f"edge-{token}-from",
                to_edge_line_token=f"edge-{token}-to",
                left_lane_divider_segments=sides["left"],
                right_lane_divider_segments=sides["right"],
            )
        self.layers["lane_connector" if connector else "lane"].append(rec)
        self.arcline[token] = paths
        self.connectivity[token] = {
            "incoming": links.get("incoming", []),
            "outgoing": links.get("outgoing", []),
        }

    def divider(self, token: str, side: str) -> list[str]:
        rec = next(r for r in self.layers["lane"] if r["token"] == token)
        return [s["node_token"] for s in rec[f"{side}_lane_divider_segments"]]

    def json(self) -> dict:
        return {
            "version": "1.3",
            "canvas_edge": [2979.5, 2118.1],
            **self.layers,
            "arcline_path_3": self.arcline,
            "connectivity": self.connectivity,
        }


def road_y(k: int) -> float:
    return ROAD_Y + ROAD_GAP * k


JUNCTION_AT = (1200.0, 1400.0)  # the junction's centre in Boston's global frame [m]
JUNCTION_BOX_M = 14.0  # the junction box's half-width: Boston Seaport's wide crossings [m]


def junction(m: _Map) -> None:
    """A four-arm junction of two lanes each way (tests/_junction_geometry.py) as the expansion draws one:
    the arms' lanes with their dividers shared between the two lanes of a direction and, reversed, with
    the oncoming inner lane; the turns and straight ways across the box as lane connectors (arcline
    paths), linked in the connectivity layer."""
    from _junction_geometry import four_arm

    lanes = {lane.id: lane for lane in four_arm(JUNCTION_AT, JUNCTION_BOX_M, 90.0)}
    tok = {lid: f"junction-{lid}" for lid in lanes}

    def links(lane) -> dict:
        return {"incoming": [tok[p] for p in lane.prev], "outgoing": [tok[n] for n in lane.next]}

    for arm in range(4):  # inner lanes first: the outer ones and the oncoming one share their dividers
        i1, o1, i2, o2 = (lanes[f"{d}{arm}{k}p0"] for d, k in (("i", 1), ("o", 1), ("i", 2), ("o", 2)))
        m.straight(tok[i1.id], i1.p0, i1.p1, **links(i1))
        m.straight(tok[o1.id], o1.p0, o1.p1, left=m.divider(tok[i1.id], "left")[::-1], **links(o1))
        m.straight(tok[i2.id], i2.p0, i2.p1, left=m.divider(tok[i1.id], "right"), **links(i2))
        m.straight(tok[o2.id], o2.p0, o2.p1, left=m.divider(tok[o1.id], "right"), **links(o2))
    for lane in lanes.values():
        if lane.turn == "S":
            m.straight(tok[lane.id], lane.p0, lane.p1, connector=True, **links(lane))
        elif lane.turn:
            m.turn(tok[lane.id], lane.p0, lane.h0, lane.p1, **links(lane))


def write_map(path: Path, roads: int, extra_lanes: int = 0, with_junction: bool = False) -> None:
    """Boston's map expansion: ``roads`` roads east, 300 m apart, each lane a / connector c / lane b, and
    ``extra_lanes`` more of those triples north of each road (a real crop's density, for the benchmark);
    ``with_junction``: a four-arm junction too (:func:`junction`)."""
    m = _Map()
    if with_junction:
        junction(m)
    for k in range(roads):
        y = road_y(k)
        for j in range(extra_lanes):
            ye, e = y + 7.0 + 3.5 * j, f"extra-{k}-{j}"
            m.straight(f"{e}a", (300, ye), (400, ye), outgoing=[f"{e}c"])
            m.straight(f"{e}c", (400, ye), (410, ye), connector=True, incoming=[f"{e}a"], outgoing=[f"{e}b"])
            m.straight(f"{e}b", (410, ye), (600, ye), incoming=[f"{e}c"])
        a, c, b = f"lane-{k}a", f"conn-{k}c", f"lane-{k}b"
        a_out = [c, "conn-0t"] if k == 0 else [c]
        m.straight(a, (300, y), (400, y), outgoing=a_out)
        m.straight(c, (400, y), (410, y), connector=True, incoming=[a], outgoing=[b])
        b_out = ["conn-far"] if k == 0 else []  # a connector no layer holds: a dangling link
        m.straight(b, (410, y), (600, y), incoming=[c], outgoing=b_out)
        if k == 0:  # turn-only connector, one successor; the oncoming lane shares a's right divider
            m.right_turn("conn-0t", (400, y), 10.0, incoming=[a], outgoing=["lane-0r"])
            m.straight("lane-0r", (410, y - 10), (410, y - 100), incoming=["conn-0t"])
            m.straight("lane-0o", (400, y - 3.5), (300, y - 3.5), right=m.divider(a, "right")[::-1])
        elif k == 1:  # parallel, same direction, separate divider nodes: no lateral link
            m.straight("lane-1p", (300, y + 3.5), (400, y + 3.5))
        else:  # a same-direction neighbour: its right divider is a's left one
            m.straight(f"lane-{k}n", (300, y + 3.5), (400, y + 3.5), right=m.divider(a, "left"))
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(m.json()))


def _times(hz: float, offset_us: int, seconds: float) -> np.ndarray:
    return T0_US + offset_us + np.round(np.arange(0, seconds + 1e-9, 1 / hz) * 1e6).astype(np.int64)


def write_dataset(
    root: Path,
    scenes: int = 4,
    singapore: bool = False,
    seconds: float = SECONDS,
    extra_lanes: int = 0,
    roads: int | None = None,
    annotations: int = 0,
    full_rig: bool = False,
    junction: bool = False,
) -> Path:
    """The dataset under ``root`` (the dataroot): ``scenes`` Boston scenes, plus one in singapore-onenorth
    (no map expansion) with ``singapore``; ``extra_lanes``: see :func:`write_map`; ``roads``: scene k drives
    road k % roads (default: a road per scene), as a city's scenes cross the same streets; ``annotations``
    objects tracked through each scene, a box in every sample (nuScenes: ~35 a key frame, 1.4 M boxes over
    40 k key frames), which an import never reads; ``full_rig``: sample_data and ego poses of the rest of the
    rig too (three rear cameras, five radars: a real scene's ~3,100 rows against 1,120), without their
    blobs, which an import never opens; ``junction``: Boston's map holds a four-arm junction too."""
    roads = roads or scenes
    t: dict[str, list] = {
        k: []
        for k in (
            "category",
            "attribute",
            "visibility",
            "instance",
            "sample_annotation",
            "sensor",
            "calibrated_sensor",
            "ego_pose",
            "log",
            "scene",
            "sample",
            "sample_data",
            "map",
        )
    }
    rest = REST_OF_RIG if full_rig else {}
    channels = {"LIDAR_TOP": "lidar", **{c: "camera" for c in CAMERAS}}
    channels.update({c: modality for c, (modality, _) in rest.items()})
    for ch, modality in channels.items():
        t["sensor"].append({"token": f"sensor-{ch}", "channel": ch, "modality": modality})
    jpg = cv2.imencode(".jpg", np.full((IMAGE[1], IMAGE[0], 3), 128, np.uint8))[1].tobytes()
    places = [("boston-seaport", k % max(roads, 1)) for k in range(scenes)] + (
        [("singapore-onenorth", 0)] if singapore else []
    )
    for location in dict.fromkeys(p[0] for p in places):
        log_token = f"log-{location}"
        t["log"].append(
            {
                "token": log_token,
                "logfile": f"n008-{DATE}-15-16-36-0400" if location.startswith("boston") else f"n015-{DATE}",
                "vehicle": "n008",
                "date_captured": DATE,
                "location": location,
            }
        )
        t["map"].append(
            {
                "token": f"map-{location}",
                "log_tokens": [log_token],
                "category": "semantic_prior",
                "filename": f"maps/map-{location}.png",
            }
        )
        (root / "maps").mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(root / "maps" / f"map-{location}.png"), np.zeros((8, 8), np.uint8))
        t["calibrated_sensor"].append(
            {
                "token": f"calib-{location}-LIDAR_TOP",
                "sensor_token": "sensor-LIDAR_TOP",
                "translation": [0.94, 0.0, 1.84],
                "rotation": _wxyz(Rotation.from_euler("z", -np.pi / 2).as_matrix()),
                "camera_intrinsic": [],
            }
        )
        for ch, (yaw, lateral, _off) in CAMERAS.items():
            t["calibrated_sensor"].append(
                {
                    "token": f"calib-{location}-{ch}",
                    "sensor_token": f"sensor-{ch}",
                    "translation": [1.70, lateral, 1.51],
                    "rotation": _wxyz(Rotation.from_euler("z", yaw).as_matrix() @ CAM_AXES),
                    "camera_intrinsic": K,
                }
            )
        for ch, (modality, _hz) in rest.items():
            t["calibrated_sensor"].append(
                {
                    "token": f"calib-{location}-{ch}",
                    "sensor_token": f"sensor-{ch}",
                    "translation": [0.0, 0.0, 1.5],
                    "rotation": [1.0, 0.0, 0.0, 0.0],
                    "camera_intrinsic": K if modality == "camera" else [],
                }
            )
    if scenes:
        write_map(root / "maps" / "expansion" / "boston-seaport.json", roads, extra_lanes, junction)
    if annotations:
        t["category"].append({"token": "category-car", "name": "vehicle.car", "description": "a car"})
    for n, (location, k) in enumerate(places):
        _scene(root, t, f"scene-{n + 1:04d}", location, k, n, jpg, seconds, rest)
        _annotations(t, f"scene-{n + 1:04d}", annotations, road_y(k))
    table_dir = root / VERSION
    table_dir.mkdir(parents=True, exist_ok=True)
    for name, rows in t.items():
        (table_dir / f"{name}.json").write_text(json.dumps(rows))
    return root


def _annotations(t: dict, scene: str, objects: int, y: float) -> None:
    """``objects`` cars beside the road, each an instance with a box in every sample of ``scene``."""
    samples = [r["token"] for r in t["sample"] if r["scene_token"] == f"{scene}-token"]
    for j in range(objects):
        instance = f"{scene}-instance-{j:03d}"
        toks = [f"{scene}-ann-{j:03d}-{i:03d}" for i in range(len(samples))]
        t["instance"].append(
            {
                "token": instance,
                "category_token": "category-car",
                "nbr_annotations": len(toks),
                "first_annotation_token": toks[0],
                "last_annotation_token": toks[-1],
            }
        )
        for i, tok in enumerate(toks):
            t["sample_annotation"].append(
                {
                    "token": tok,
                    "sample_token": samples[i],
                    "instance_token": instance,
                    "visibility_token": "4",
                    "attribute_tokens": [],
                    "translation": [START_X + 6.0 * j, y + 5.0, 0.9],
                    "size": [1.9, 4.6, 1.7],
                    "rotation": [1.0, 0.0, 0.0, 0.0],
                    "prev": toks[i - 1] if i else "",
                    "next": toks[i + 1] if i + 1 < len(toks) else "",
                    "num_lidar_pts": 40,
                    "num_radar_pts": 3,
                }
            )


def _scene(
    root: Path, t: dict, name: str, location: str, road: int, n: int, jpg: bytes, seconds: float, rest: dict
):
    """One scene: its samples (2 Hz), lidar sample_data with ego poses (20 Hz), camera images (12 Hz), the
    ``rest`` of the rig's rows (no blobs)."""
    shift = int(n * 60 * 1e6)  # scenes a minute apart
    lidar = _times(LIDAR_HZ, 0, seconds) + shift
    samples = lidar[:: int(LIDAR_HZ / SAMPLE_HZ)]
    s_tok = [f"{name}-sample-{i:03d}" for i in range(len(samples))]
    for i, ts in enumerate(samples):
        t["sample"].append(
            {
                "token": s_tok[i],
                "timestamp": int(ts),
                "prev": s_tok[i - 1] if i else "",
                "next": s_tok[i + 1] if i + 1 < len(s_tok) else "",
                "scene_token": f"{name}-token",
            }
        )
    t["scene"].append(
        {
            "token": f"{name}-token",
            "log_token": f"log-{location}",
            "nbr_samples": len(samples),
            "first_sample_token": s_tok[0],
            "last_sample_token": s_tok[-1],
            "name": name,
            "description": "fixture: straight east",
        }
    )
    y = road_y(road)
    logfile = next(r["logfile"] for r in t["log"] if r["location"] == location)
    streams = {
        "LIDAR_TOP": lidar,
        **{c: _times(CAMERA_HZ, off, seconds) + shift for c, (_, _, off) in CAMERAS.items()},
        **{c: _times(hz, 7_000, seconds) + shift for c, (_, hz) in rest.items()},
    }
    for ch, stamps in streams.items():
        key = {int(np.abs(stamps - s).argmin()): i for i, s in enumerate(samples)}  # nearest to each sample
        toks = [f"{name}-{ch}-{i:04d}" for i in range(len(stamps))]
        for i, ts in enumerate(stamps):
            is_key = i in key
            x = START_X + SPEED * (ts - lidar[0]) / 1e6
            t["ego_pose"].append(
                {
                    "token": toks[i],
                    "timestamp": int(ts),
                    "rotation": [1.0, 0.0, 0.0, 0.0],
                    "translation": [x, y, 0.0],
                }
            )
            camera = ch.startswith("CAM_")
            folder = "samples" if is_key else "sweeps"
            ext = "jpg" if camera else "pcd.bin" if ch == "LIDAR_TOP" else "pcd"
            filename = f"{folder}/{ch}/{logfile}__{ch}__{int(ts)}.{ext}"
            if ch in CAMERAS:
                (root / folder / ch).mkdir(parents=True, exist_ok=True)
                (root / filename).write_bytes(jpg)
            sample = (
                s_tok[key[i]] if is_key else s_tok[min(int(np.searchsorted(samples, ts)), len(s_tok) - 1)]
            )
            t["sample_data"].append(
                {
                    "token": toks[i],
                    "sample_token": sample,
                    "ego_pose_token": toks[i],
                    "calibrated_sensor_token": f"calib-{location}-{ch}",
                    "timestamp": int(ts),
                    "fileformat": ext.split(".")[0],
                    "is_key_frame": is_key,
                    "height": IMAGE[1] if camera else 0,
                    "width": IMAGE[0] if camera else 0,
                    "filename": filename,
                    "prev": toks[i - 1] if i else "",
                    "next": toks[i + 1] if i + 1 < len(toks) else "",
                }
            )
