"""``format=nuscenes``: nuScenes (v1.0-mini, -trainval, -test) read with nuscenes-devkit.

Each scene (``scene.json``; 20 s in the real dataset) is a unit and becomes one session named after it:

* poses: the ego poses of the scene's ``LIDAR_TOP`` sample_data chain (20 Hz, every sweep; the denser and
  more regular series: ``CAM_FRONT`` runs at 12 Hz), or ``CAM_FRONT``'s where a scene has no lidar, in the
  location's global frame (metres east/north of the map's south-western corner), resampled to 10 Hz;
* lat/lon: the devkit's own conversion (``nuscenes.scripts.export_poses``: the location's reference
  coordinate ``REFERENCE_COORDINATES`` and a great-circle destination on its 6,378,137 m sphere);
* map: one per location, ``nuscenes:<location>`` in its global frame, from the map expansion
  (``maps/expansion/<location>.json``, ``NuScenesMap``): every car lane and lane connector with its centre
  line discretised from its arcline paths (``arcline_path_utils.discretize_lane``), successors and
  predecessors from the connectivity layer, left/right neighbours where two lanes share lane-divider
  nodes (the expansion states no lateral links); built once per process, written once per task;
* cameras: ``CAM_FRONT``, ``CAM_FRONT_LEFT``, ``CAM_FRONT_RIGHT`` as ``front``, ``left``, ``right`` with
  intrinsics and extrinsics from ``calibrated_sensor``; the image (12 Hz, key frame or sweep) nearest each
  kept state within ``format.max_frame_offset_s``.

nuScenes timestamps are Unix microseconds (UTC), so ``start_time_utc`` is real (checked against the log's
``date_captured``). The tables are loaded once per process (the devkit's ``NuScenes``, without the
annotation tables, :data:`UNREAD_TABLES`, and without the sample_data of channels the import does not read),
the map once per location.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from e2e_scale.errors import UserError, require_modules
from e2e_scale.importers.base import UNKNOWN, Converted, Format, Frame, MapOut, Session, Unit, UnitError
from e2e_scale.importers.maps import vector_map
from e2e_scale.importers.nuscenes_map import location_lanes, location_map
from e2e_scale.importers.nuscenes_tables import (
    CAMERAS,
    POSE_CHANNELS,
    TABLES,
    UNREAD_TABLES,
    database,
    import_channels,
    read_table,
)
from e2e_scale.importers.tracks import NOMINAL_RATE_HZ, resample_track

log = logging.getLogger(__name__)

INSTALL = "pip install -e '.[nuscenes]' && pip install --no-deps nuscenes-devkit"
COUNTRY = {"boston-seaport": "US"}  # the three others are in Singapore
MAP_MODES = ("required", "where_present", "none")


@dataclass
class NuScenesFormat(Format):
    """nuScenes scenes: ego poses, the map expansion's lanes and connectivity, the three front cameras."""

    _target_: str = "e2e_scale.importers.nuscenes.NuScenesFormat"
    name: str = "nuscenes"
    license: str = (
        "nuScenes: CC BY-NC-SA 4.0 (non-commercial; see the nuScenes terms of use, commercial licences from "
        "Motional) - the imported log folder is a derived work under the same terms"
    )
    version: str = "v1.0-mini"  # the tables' folder under source= (v1.0-mini | v1.0-trainval | v1.0-test)
    rate_hz: float = NOMINAL_RATE_HZ  # rate the states are resampled to [Hz]
    cameras: bool = True  # import CAM_FRONT/_LEFT/_RIGHT where the scene has them (false: pose-only)
    frame_stride: int = 1  # a frame every n-th state [states]
    max_frame_offset_s: float = 0.05  # an image further than this from a state's time is not its frame [s]
    maps: str = "required"  # required | where_present (no map where the expansion is missing) | none
    lane_resolution_m: float = 1.0  # arcline paths discretised at this spacing (<= 1 cm off a 10 m arc) [m]
    road_type: str = UNKNOWN  # road type of every state (nuScenes says none; its scenes are urban) [class]

    def check(self) -> None:
        devkit = ("nuscenes.nuscenes", "nuscenes.map_expansion.map_api")
        require_modules("format=nuscenes needs nuscenes-devkit", INSTALL, *devkit)
        if self.rate_hz <= 0 or self.frame_stride < 1 or self.max_frame_offset_s <= 0:
            raise UserError("format (nuscenes): need rate_hz > 0, frame_stride >= 1, max_frame_offset_s > 0")
        if self.maps not in MAP_MODES:
            raise UserError(f"format.maps={self.maps}: choose one of {', '.join(MAP_MODES)}")
        if self.lane_resolution_m <= 0:
            raise UserError("format (nuscenes): need lane_resolution_m > 0")

    def reads(self, folder: str) -> bool:
        """The tables and maps; of ``samples/`` and ``sweeps/``, the three front cameras, with cameras on."""
        top, _, rest = folder.partition("/")
        if top not in ("samples", "sweeps"):
            return True
        return self.cameras and (not rest or rest.split("/")[0] in CAMERAS)

    def table_root(self, source: Path) -> Path:
        """``<source>/<version>/`` with every table; one line naming what is missing otherwise."""
        root = source / self.version
        if not root.is_dir():
            found = sorted(p.name for p in source.glob("v1.0-*") if p.is_dir())
            if not found and not (source / "samples").is_dir():
                raise UserError(
                    f"import format=nuscenes: {source} is not a nuScenes root (no v1.0-*/ tables folder, no "
                    "samples/); point source= at the folder holding v1.0-trainval/, samples/, sweeps/, maps/"
                )
            hint = f"set format.version={found[0]}" if found else "extract the metadata archive there"
            raise UserError(
                f"import format=nuscenes: {root} not found (version folders: {', '.join(found) or 'none'}); "
                f"{hint}"
            )
        for table in TABLES:
            if table not in UNREAD_TABLES and not (root / f"{table}.json").is_file():
                raise UserError(
                    f"import format=nuscenes: {root / (table + '.json')} is missing; the {self.version} "
                    "metadata is incomplete: extract the whole metadata archive"
                )
        return root

    def units(self, source: Path) -> list[Unit]:
        root = self.table_root(source)
        scenes = _read_json(root / "scene.json")
        logs = {rec["token"]: rec for rec in _read_json(root / "log.json")}
        if not scenes:
            raise UserError(f"import format=nuscenes: {root / 'scene.json'} lists no scene")
        names = [s["name"] for s in scenes]
        dup = {n for n in names if names.count(n) > 1}
        if dup:
            raise UserError(f"import format=nuscenes: scene {sorted(dup)[0]} occurs twice in {root}")
        units = []
        try:
            for s in sorted(scenes, key=lambda rec: rec["name"]):
                location = logs.get(s["log_token"], {}).get("location", "")
                weight = float(s["nbr_samples"])
                units.append(Unit(id=s["name"], path=self.version, weight=weight, key=location))
        except (KeyError, TypeError, ValueError, AttributeError) as err:  # a record of the wrong shape
            raise UserError(
                f"import format=nuscenes: {root / 'scene.json'} (or log.json): a record is not a nuScenes "
                f"scene ({type(err).__name__}: {err}); extract the metadata archive again"
            ) from None
        if self.maps == "required":
            for location in sorted({u.key for u in units}):
                expansion = source / "maps" / "expansion" / f"{location}.json"
                if not expansion.is_file():
                    raise UserError(
                        f"import format=nuscenes: {expansion} is missing; download the map expansion (v1.3) "
                        "into maps/expansion/, or set format.maps=where_present (sessions there get no map)"
                    )
        return units

    def dataset_version(self, source: Path) -> str:
        from importlib.metadata import version

        units = self.units(source)
        maps = []
        for location in sorted({u.key for u in units}):
            expansion = source / "maps" / "expansion" / f"{location}.json"
            if expansion.is_file() and self.maps != "none":
                maps.append(f"{location} {expansion_version(expansion)}")
        where = f"; map expansion {', '.join(maps)}" if maps else ""
        return (
            f"nuScenes {self.version} ({len(units)} scenes){where}; read with nuscenes-devkit "
            f"{version('nuscenes-devkit')}"
        )

    def convert(self, source: Path, unit: Unit) -> Converted:
        try:
            return self._convert(source, unit)
        except UserError:
            raise
        except (
            KeyError,
            TypeError,
            ValueError,
            IndexError,
            AttributeError,
        ) as err:  # records that do not fit
            root = source / self.version
            raise UnitError(
                f"import format=nuscenes: {root}: sample.json, sample_data.json or ego_pose.json: scene "
                f"{unit.id}'s records do not fit together ({type(err).__name__}: {err})",
                "bad_values",
            ) from None

    def _convert(self, source: Path, unit: Unit) -> Converted:
        channels = import_channels(self.cameras)
        nusc = database(source, self.version, channels)
        conv = Converted()
        scene = nusc.scene_by_name[unit.id]
        first = nusc.get("sample", scene["first_sample_token"])
        lidar, camera = POSE_CHANNELS
        if lidar not in first["data"] and camera not in channels:  # a scene without lidar: CAM_FRONT's poses
            nusc = database(source, self.version, channels | {camera})
            first = nusc.get("sample", scene["first_sample_token"])
        log_rec = nusc.get("log", scene["log_token"])
        location = log_rec["location"]
        channel = next((c for c in POSE_CHANNELS if c in first["data"]), None)
        if channel is None:
            raise UserError(
                f"import format=nuscenes: scene {unit.id} has neither {' nor '.join(POSE_CHANNELS)} data"
            )
        chain = sample_data_chain(nusc, first["data"][channel])
        poses = [nusc.get("ego_pose", sd["ego_pose_token"]) for sd in chain]
        stamps = np.array([p["timestamp"] for p in poses], dtype=np.int64)
        order = np.argsort(stamps, kind="stable")
        keep = order[np.concatenate([[True], np.diff(stamps[order]) > 0])]
        conv.count("repeated_pose_times", len(stamps) - len(keep))
        if len(keep) < 2:
            raise UserError(f"import format=nuscenes: scene {unit.id} has fewer than two {channel} poses")
        xy = np.array([poses[i]["translation"][:2] for i in keep], dtype=float)
        yaw = quaternion_yaw(np.array([poses[i]["rotation"] for i in keep], dtype=float))
        t_us = stamps[keep]
        track = resample_track((t_us - t_us[0]) / 1e6, xy[:, 0], xy[:, 1], yaw, None, self.rate_hz)
        lat, lon = global_to_wgs84(location, track.x, track.y)
        session = Session(
            session_id=unit.id,
            track=track,
            lat=lat,
            lon=lon,
            region=location,
            country=COUNTRY.get(location, "SG"),
            start_time_utc=start_time(int(t_us[0]), log_rec.get("date_captured"), conv),
            road_type=self.road_type,
        )
        expansion = source / "maps" / "expansion" / f"{location}.json"
        if self.maps != "none" and expansion.is_file():
            out = location_map_out(source, location, self.lane_resolution_m)
            if out is not None:
                conv.maps.append(out)
                session.map_id = out.map_id
            else:
                conv.count("scenes_at_locations_without_car_lanes")
        elif self.maps == "required":
            raise UserError(f"import format=nuscenes: {expansion} is missing; download the map expansion")
        elif self.maps == "where_present":
            conv.count("sessions_without_map_expansion")
        if session.map_id is None:
            session.track = session_frame(track, lat, lon)
        if self.cameras:
            times_us = t_us[0] + np.round(track.timestamp_s * 1e6).astype(np.int64)
            session.frames, conv.cameras = camera_frames(nusc, source, first, times_us, self, conv)
        conv.sessions.append(session)
        return conv


# ---------------------------------------------------------------------------------------------- tables


def expansion_version(path: Path) -> str:
    """The ``version`` an expansion file states, read from its first and last 4 KB (the files are tens of
    MB; the key sits at one end)."""
    import re

    with open(path, "rb") as fh:
        head = fh.read(4096)
        fh.seek(max(0, path.stat().st_size - 4096))
        tail = fh.read()
    found = re.search(rb'"version"\s*:\s*"([^"]+)"', head) or re.search(rb'"version"\s*:\s*"([^"]+)"', tail)
    return f"v{found.group(1).decode()}" if found else "(version unstated)"


def _read_json(path: Path) -> list[dict]:
    try:
        return read_table(path)
    except (OSError, ValueError) as err:
        raise UserError(f"import format=nuscenes: {path}: not a nuScenes table ({err})") from None


def location_map_out(source: Path, location: str, resolution_m: float) -> MapOut | None:
    """The location's map (``nuscenes:<location>``), built once per process and resolution; None where
    the location has no car lane. What building it dropped or repaired rides on the map (counted once per
    map, however many tasks write it)."""
    key = (str(source), location, resolution_m)
    if key not in _MAP_OUTS:
        lanes, stats = location_lanes(location_map(source, location), resolution_m)
        out = None
        if lanes:
            map_id = f"nuscenes:{location}"
            lat0, lon0 = reference_coordinate(location)
            country = COUNTRY.get(location, "SG")
            out = MapOut(map_id, vector_map(map_id, lanes), lat0, lon0, location, country, stats)
        _MAP_OUTS[key] = out
    return _MAP_OUTS[key]


_MAP_OUTS: dict[tuple[str, str, float], MapOut | None] = {}


def sample_data_chain(nusc, token: str) -> list[dict]:
    """A channel's sample_data records from ``token`` on (key frames and sweeps), in time order."""
    chain = []
    while token:
        sd = nusc.get("sample_data", token)
        chain.append(sd)
        token = sd["next"]
    return chain


def quaternion_yaw(wxyz: np.ndarray) -> np.ndarray:
    """Yaw [rad, ccw from +x] of (w, x, y, z) quaternions (pyquaternion's ``yaw_pitch_roll[0]``, for
    every pose at once)."""
    w, x, y, z = (wxyz / np.linalg.norm(wxyz, axis=1, keepdims=True)).T
    return np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def start_time(t0_us: int, date_captured: str | None, conv: Converted):
    """The first state's UTC time; None (counted) where it disagrees with the log's capture date by more
    than a day: a clock that is not a real date is never passed off as one."""
    import pandas as pd

    when = pd.Timestamp(t0_us, unit="us", tz="UTC")
    if date_captured:
        captured = pd.Timestamp(date_captured, tz="UTC")
        if abs((when.normalize() - captured).days) > 1:
            conv.count("start_times_not_matching_log_date")
            return None
    return when


# ----------------------------------------------------------------------------------- positions on Earth


def reference_coordinate(location: str) -> tuple[float, float]:
    """The published lat/lon of a location's map origin (its south-western corner)."""
    from nuscenes.scripts.export_poses import REFERENCE_COORDINATES

    if location not in REFERENCE_COORDINATES:
        raise UserError(
            f"import format=nuscenes: location {location!r} has no published map origin "
            f"(known: {', '.join(sorted(REFERENCE_COORDINATES))})"
        )
    lat, lon = REFERENCE_COORDINATES[location]
    return float(lat), float(lon)


def global_to_wgs84(location: str, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Global-frame positions [m] to lat/lon as the devkit derives them (``export_poses.get_coordinate``:
    the destination at the position's bearing and distance from the origin), vectorised, with the bearing
    taken by atan2 (the devkit's ``atan(x / y)`` is the same in the map's positive quadrant)."""
    from nuscenes.scripts.export_poses import EARTH_RADIUS_METERS

    lat0, lon0 = np.radians(reference_coordinate(location))
    x, y = np.asarray(x, float), np.asarray(y, float)
    bearing = np.arctan2(x, y)
    d = np.hypot(x, y) / EARTH_RADIUS_METERS
    lat = np.arcsin(np.sin(lat0) * np.cos(d) + np.cos(lat0) * np.sin(d) * np.cos(bearing))
    lon = lon0 + np.arctan2(
        np.sin(bearing) * np.sin(d) * np.cos(lat0), np.cos(d) - np.sin(lat0) * np.sin(lat)
    )
    return np.degrees(lat), np.degrees(lon)


def session_frame(track, lat: np.ndarray, lon: np.ndarray):
    """The track on the tangent plane at its first state (the contract's frame of a session without a map);
    the global frame is east/north aligned, so headings stay."""
    from e2e_scale.geo.frames import wgs84_to_local

    x, y = wgs84_to_local(lat, lon, float(lat[0]), float(lon[0]))
    return replace(track, x=np.asarray(x), y=np.asarray(y))


# --------------------------------------------------------------------------------------------- cameras


def assign_frames(image_us: np.ndarray, state_us: np.ndarray, max_offset_s: float) -> np.ndarray:
    """For each state the index of the nearest image within ``max_offset_s`` (-1: none that near). Two
    states never share an image at 12 Hz against 10 Hz, and an image nearest to no state is left out."""
    image_us = np.asarray(image_us, dtype=np.int64)
    state_us = np.asarray(state_us, dtype=np.int64)
    if len(image_us) == 0:
        return np.full(len(state_us), -1, dtype=np.int64)
    pos = np.clip(np.searchsorted(image_us, state_us), 1, max(len(image_us) - 1, 1))
    lo = np.clip(pos - 1, 0, len(image_us) - 1)
    hi = np.clip(pos, 0, len(image_us) - 1)
    nearer = np.where(np.abs(image_us[lo] - state_us) <= np.abs(image_us[hi] - state_us), lo, hi)
    offset = np.abs(image_us[nearer] - state_us) / 1e6
    return np.where(offset <= max_offset_s, nearer, -1)


def camera_row(name: str, channel: str, calib: dict, width: int, height: int) -> dict:
    """cameras.parquet's row of a calibrated_sensor record: intrinsics, position and yaw/pitch/roll in the
    ego frame (the synthetic rig's convention; nuScenes' camera axes are OpenCV's, as AV2's)."""
    from pyquaternion import Quaternion

    from e2e_scale.importers.av2 import euler_from_ego_cam

    k = np.asarray(calib["camera_intrinsic"], dtype=float)
    yaw, pitch, roll = euler_from_ego_cam(Quaternion(calib["rotation"]).rotation_matrix)
    t = calib["translation"]
    return {
        "camera": name,
        "width": int(width),
        "height": int(height),
        "fx": float(k[0, 0]),
        "fy": float(k[1, 1]),
        "cx": float(k[0, 2]),
        "cy": float(k[1, 2]),
        "x_m": float(t[0]),
        "y_m": float(t[1]),
        "z_m": float(t[2]),
        "yaw_rad": yaw,
        "pitch_rad": pitch,
        "roll_rad": roll,
        "source_camera": channel,
    }


def camera_frames(
    nusc, source: Path, first: dict, times_us: np.ndarray, fmt: NuScenesFormat, conv: Converted
) -> tuple[list[Frame], list[dict]]:
    """Frames (the image nearest every ``frame_stride``-th state) and calibration rows of the front cameras
    the scene has; none when it has none of them (a pose-only session)."""
    frames: list[Frame] = []
    rows: list[dict] = []
    kept = np.arange(0, len(times_us), fmt.frame_stride)
    for channel, name in CAMERAS.items():
        if channel not in first["data"]:
            continue
        chain = sample_data_chain(nusc, first["data"][channel])
        stamps = np.array([sd["timestamp"] for sd in chain], dtype=np.int64)
        calib = nusc.get("calibrated_sensor", chain[0]["calibrated_sensor_token"])
        rows.append(camera_row(name, channel, calib, chain[0]["width"], chain[0]["height"]))
        which = assign_frames(stamps, times_us[kept], fmt.max_frame_offset_s)
        conv.count("states_without_image", int((which < 0).sum()))
        conv.count("images_nearest_no_state", len(chain) - len(set(which[which >= 0].tolist())))
        for i, j in zip(kept, which, strict=True):
            if j < 0:
                continue
            path = source / chain[j]["filename"]
            if not path.is_file():
                raise UserError(
                    f"import format=nuscenes: {path} is missing (the {channel} blobs are not all there); "
                    "extract the samples/ and sweeps/ archives, or set format.cameras=false"
                )
            frames.append(Frame(int(i), name, str(path)))
    return frames, rows


FORMAT = NuScenesFormat  # offered as format=nuscenes (importers.FORMATS)
