"""``format=av2``: Argoverse 2 sensor logs, read with the av2 package.

Each log folder (one holding ``city_SE3_egovehicle.feather``, under ``train/``, ``val/``, ``test/`` or
anywhere below ``source=``) is a unit and becomes one session on its own map (``av2:<log id>``):

* poses: ``av2.utils.io.read_city_SE3_ego`` -> x, y and yaw in the city frame (the map frame: metres along
  UTM east/north from the city's origin), resampled to 10 Hz; speed, acceleration and jerk from the motion;
* lat/lon: ``av2.geometry.utm.convert_city_coords_to_wgs84`` with the city from the map file's name (as
  ``AV2SensorDataLoader.get_city_name`` reads it); maps.origin_* is the city's origin;
* map: ``ArgoverseStaticMap.from_json`` on ``map/log_map_archive_*.json``: vehicle and bus lane segments
  with their boundaries, centre lines (av2's own midpoint ladder), successors, predecessors and
  neighbours (oncoming ones dropped);
* cameras, when the log has them: ``ring_front_center/left/right`` as ``front/left/right``, intrinsics and
  extrinsics from ``calibration/`` (``PinholeCamera.from_feather``), the image nearest each kept state.

AV2's timestamps are not real dates (the sensor clock is shifted), so ``start_time_utc`` stays null.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from e2e_scale.errors import UserError, require_modules
from e2e_scale.importers.base import UNKNOWN, Converted, Format, Frame, MapOut, Session, Unit, UnitError
from e2e_scale.importers.maps import Lane, lane_graph_stats, tidy, vector_map
from e2e_scale.importers.tracks import NOMINAL_RATE_HZ, resample_track

POSES_FILE = "city_SE3_egovehicle.feather"
#: AV2's ring cameras that match the paper's rig -> the log format's names
CAMERAS = {"ring_front_center": "front", "ring_front_left": "left", "ring_front_right": "right"}
INSTALL = "pip install -e '.[av2]'"
#: OpenCV camera axes (x right, y down, z forward) in a forward camera's ego axes (x fwd, y left, z up)
_CAM_AXES = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


@dataclass
class Av2Format(Format):
    """Argoverse 2 sensor logs: ego poses, the log's vector map and the front/left/right ring cameras."""

    _target_: str = "e2e_scale.importers.av2.Av2Format"
    name: str = "av2"
    license: str = (
        "Argoverse 2: CC BY-NC-SA 4.0 (non-commercial; see the Argoverse terms of use) - the imported "
        "log folder is a derived work under the same terms"
    )
    rate_hz: float = NOMINAL_RATE_HZ  # rate the states are resampled to [Hz]
    cameras: bool = True  # import the ring cameras where the log has them (false: a pose-only log)
    frame_stride: int = 1  # a frame every n-th state [states]
    max_frame_offset_s: float = 0.05  # an image further than this from a state's time is not its frame [s]
    road_type: str = UNKNOWN  # road type of every state (AV2 says none; its logs are urban) [class]

    def reads(self, folder: str) -> bool:
        """A log's poses, map and calibration; of its ``sensors/``, the three ring cameras, with cameras on
        (never the lidar sweeps)."""
        parts = folder.split("/")
        if "sensors" not in parts:
            return True
        below = parts[len(parts) - parts[::-1].index("sensors") :]  # under the innermost "sensors"
        if not below or below[0] not in ("cameras", "lidar"):
            return True  # a folder of that name above the logs, or one whose contents decide
        return below[0] == "cameras" and self.cameras and (len(below) < 2 or below[1] in CAMERAS)

    def check(self) -> None:
        require_modules("format=av2 needs the av2 package", INSTALL, "av2")
        if self.rate_hz <= 0 or self.frame_stride < 1 or self.max_frame_offset_s <= 0:
            raise UserError("format (av2): need rate_hz > 0, frame_stride >= 1, max_frame_offset_s > 0")

    def units(self, source: Path) -> list[Unit]:
        logs = sorted(p.parent for p in source.rglob(POSES_FILE))
        if not logs:
            raise UserError(
                f"import format=av2: no log folder (one with {POSES_FILE}) under {source}; point source= "
                "at an Argoverse 2 sensor dataset folder or a split (train/val/test) of it"
            )
        ids = [p.name for p in logs]
        dup = {i for i in ids if ids.count(i) > 1}
        if dup:
            raise UserError(f"import format=av2: log {sorted(dup)[0]} occurs twice under {source}")
        return [
            Unit(
                id=p.name,
                path=str(p.relative_to(source)),
                weight=float((p / POSES_FILE).stat().st_size),
                key=p.name,
            )
            for p in logs
        ]

    def dataset_version(self, source: Path) -> str:
        from importlib.metadata import version

        splits = sorted({Path(u.path).parts[0] for u in self.units(source) if len(Path(u.path).parts) > 1})
        where = f"splits {', '.join(splits)}" if splits else "logs"
        return f"Argoverse 2 sensor dataset ({where}); read with av2 {version('av2')}"

    def convert(self, source: Path, unit: Unit) -> Converted:
        from av2.geometry.utm import CITY_ORIGIN_LATLONG_DICT, CityName

        log_dir = source / unit.path
        conv = Converted()
        map_json, city = log_map(log_dir)
        try:
            city_name = CityName(city)
        except ValueError:
            raise UnitError(f"import format=av2: {map_json}: unknown city {city!r}", "unusable") from None
        stamps, xy, yaw = city_poses(log_dir)
        if len(stamps) < 2:
            raise UnitError(f"import format=av2: {log_dir / POSES_FILE} has fewer than two poses", "unusable")
        t = (stamps - stamps[0]) / 1e9
        track = resample_track(t, xy[:, 0], xy[:, 1], yaw, None, self.rate_hz)
        latlon = city_to_wgs84(np.column_stack([track.x, track.y]), city_name)
        map_id = f"av2:{unit.id}"
        lanes = lane_segments(map_json, conv)
        if not lanes:
            raise UnitError(f"import format=av2: {map_json} has no vehicle lane segment", "unusable")
        conv.stats.update({k: v for k, v in lane_graph_stats(lanes).items() if v})
        for k, v in tidy(lanes).items():
            conv.count(k, v)
        lat0, lon0 = CITY_ORIGIN_LATLONG_DICT[city_name]
        conv.maps.append(MapOut(map_id, vector_map(map_id, lanes), lat0, lon0, region=city, country="US"))
        session = Session(
            session_id=unit.id,
            track=track,
            lat=latlon[:, 0],
            lon=latlon[:, 1],
            region=city,
            country="US",
            map_id=map_id,
            road_type=self.road_type,
        )
        if self.cameras:
            times_ns = stamps[0] + np.round(track.timestamp_s * 1e9).astype(np.int64)
            session.frames, conv.cameras = camera_frames(
                log_dir, times_ns, self.frame_stride, self.max_frame_offset_s, conv
            )
        conv.sessions.append(session)
        return conv


def city_poses(log_dir: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Timestamps [ns] in time order, x/y [m] and yaw [rad] of ``city_SE3_egovehicle.feather``.

    What ``av2.utils.io.read_city_SE3_ego`` reads (the feather's columns, av2's ``quat_to_mat`` on every
    row; a repeated timestamp keeps its last pose, as that function's dict does), as arrays: building one
    ``SE3`` object per pose and a DataFrame were most of a log's cost (``tests/test_import_av2.py`` checks
    they agree).
    """
    from av2.geometry.geometry import quat_to_mat

    cols = numeric_feather(log_dir / POSES_FILE, POSE_COLUMNS)
    stamps = cols["timestamp_ns"].astype(np.int64)
    values = np.column_stack([cols[n] for n in POSE_COLUMNS[1:]])
    rotation = quat_to_mat(values[:, :4])
    translation = values[:, 4:]
    _, last = np.unique(stamps[::-1], return_index=True)  # sorted unique stamps, last occurrence of each
    rows = len(stamps) - 1 - last
    yaw = np.arctan2(rotation[rows, 1, 0], rotation[rows, 0, 0])
    return stamps[rows].astype(np.int64), translation[rows, :2], yaw


#: the columns of city_SE3_egovehicle.feather the importer reads
POSE_COLUMNS = ("timestamp_ns", "qw", "qx", "qy", "qz", "tx_m", "ty_m", "tz_m")


#: the numeric columns of a log's calibration tables (``PinholeCamera.from_feather`` reads them)
CALIBRATION_COLUMNS = {
    "intrinsics.feather": ("fx_px", "fy_px", "cx_px", "cy_px", "height_px", "width_px"),
    "egovehicle_SE3_sensor.feather": ("qw", "qx", "qy", "qz", "tx_m", "ty_m", "tz_m"),
}


def numeric_feather(path: Path, columns: tuple[str, ...]) -> dict[str, np.ndarray]:
    """``columns`` of a Feather table as finite numbers; a UnitError naming the file when it is missing,
    empty, cut off, not Feather, lacks a column or holds something else than a finite number."""
    import pyarrow as pa
    import pyarrow.feather as feather

    if not path.is_file():
        raise UnitError(f"import format=av2: {path} is missing", "missing_columns")
    try:
        table = feather.read_table(path, memory_map=True, columns=None)
    except Exception as err:  # pyarrow's errors on an empty, cut-off or foreign file: name the file
        reason = "empty" if path.stat().st_size == 0 else "corrupt"
        raise UnitError(f"import format=av2: {path}: not a readable Feather table ({err})", reason) from None
    missing = [n for n in columns if n not in table.column_names]
    if missing:
        raise UnitError(
            f"import format=av2: {path} lacks column(s) {', '.join(missing)} "
            f"(has {', '.join(table.column_names)})",
            "missing_columns",
        )
    try:
        out = {n: table.column(n).to_numpy() for n in columns}
        values = [v.astype(float) for v in out.values()]
    except (ValueError, TypeError, pa.ArrowException) as err:
        raise UnitError(f"import format=av2: {path}: a column is not numbers ({err})", "bad_values") from None
    if not all(np.isfinite(v).all() for v in values):
        raise UnitError(f"import format=av2: {path}: a value is NaN or infinite", "bad_values")
    return out


def city_to_wgs84(points_city: np.ndarray, city_name) -> np.ndarray:
    """(lat, lon) of city-frame points: ``av2.geometry.utm.convert_city_coords_to_wgs84``'s projection
    (its city origins, UTM zones and ``Proj``) applied to the whole array at once, not point by point."""
    origin_utm, projector = _city_projection(city_name)
    utm = points_city.astype(float) + np.array(origin_utm, dtype=float)  # convert_city_coords_to_utm
    lon, lat = projector(utm[:, 0], utm[:, 1], inverse=True)
    return np.column_stack([lat, lon])


@functools.cache
def _city_projection(city_name) -> tuple[tuple[float, float], Any]:
    """The city origin's UTM easting/northing (av2's ``convert_gps_to_utm``) and the city's UTM ``Proj``,
    built once per city and process (building a ``Proj`` costs more than projecting a log)."""
    from av2.geometry.utm import CITY_ORIGIN_LATLONG_DICT, UTM_ZONE_MAP, convert_gps_to_utm
    from pyproj import Proj

    lat, lon = CITY_ORIGIN_LATLONG_DICT[city_name]
    origin = convert_gps_to_utm(latitude=lat, longitude=lon, city_name=city_name)
    return origin, Proj(proj="utm", zone=UTM_ZONE_MAP[city_name], ellps="WGS84", datum="WGS84", units="m")


def log_map(log_dir: Path) -> tuple[Path, str]:
    """The log's vector map file and its city code (``log_map_archive_<log>____<CITY>_city_<n>.json``)."""
    found = sorted((log_dir / "map").glob("log_map_archive_*.json"))
    if len(found) != 1:
        raise UnitError(
            f"import format=av2: {log_dir / 'map'} must hold one log_map_archive_*.json (found {len(found)})",
            "unusable",
        )
    parts = found[0].name.split("____")
    if len(parts) < 2:
        raise UnitError(
            f"import format=av2: {found[0]}: no city in the name (log_map_archive_<log>____<CITY>_...)",
            "unusable",
        )
    return found[0], parts[1].split("_")[0]


def lane_segments(map_json: Path, conv: Converted) -> list[Lane]:
    """The vector map's vehicle and bus lane segments as lanes (av2's centre lines)."""
    from av2.map.lane_segment import LaneType
    from av2.map.map_api import ArgoverseStaticMap

    try:
        avm = ArgoverseStaticMap.from_json(map_json)
    except (KeyError, ValueError, TypeError, AttributeError, IndexError) as err:
        raise UnitError(
            f"import format=av2: {map_json}: not an AV2 vector map ({err!r})", "corrupt"
        ) from None
    lanes = []
    for ls in avm.vector_lane_segments.values():
        if ls.lane_type not in (LaneType.VEHICLE, LaneType.BUS):
            conv.count("lane_segments_not_for_vehicles")
            continue
        lanes.append(
            Lane(
                id=str(ls.id),
                center=avm.get_lane_segment_centerline(ls.id)[:, :2],
                left=ls.left_lane_boundary.xyz[:, :2],
                right=ls.right_lane_boundary.xyz[:, :2],
                next={str(i) for i in ls.successors},
                prev={str(i) for i in ls.predecessors},
                left_adj=set() if ls.left_neighbor_id is None else {str(ls.left_neighbor_id)},
                right_adj=set() if ls.right_neighbor_id is None else {str(ls.right_neighbor_id)},
            )
        )
    skipped = {str(i) for i in avm.vector_lane_segments} - {lane.id for lane in lanes}
    for lane in lanes:  # bike lanes left out here take their links with them
        for attr in ("next", "prev", "left_adj", "right_adj"):
            setattr(lane, attr, getattr(lane, attr) - skipped)
    return lanes


def camera_row(name: str, camera) -> dict:
    """cameras.parquet's row of an av2 PinholeCamera: intrinsics, position and yaw/pitch/roll in the ego
    frame (the synthetic rig's convention, world/camera.py: R_ego_cam = Rz(yaw) Ry(pitch) Rx(roll) B)."""
    yaw, pitch, roll = euler_from_ego_cam(camera.ego_SE3_cam.rotation)
    k = camera.intrinsics
    t = camera.ego_SE3_cam.translation
    return {
        "camera": name,
        "width": int(k.width_px),
        "height": int(k.height_px),
        "fx": float(k.fx_px),
        "fy": float(k.fy_px),
        "cx": float(k.cx_px),
        "cy": float(k.cy_px),
        "x_m": float(t[0]),
        "y_m": float(t[1]),
        "z_m": float(t[2]),
        "yaw_rad": yaw,
        "pitch_rad": pitch,
        "roll_rad": roll,
        "source_camera": camera.cam_name,
    }


def euler_from_ego_cam(rotation: np.ndarray) -> tuple[float, float, float]:
    """(yaw, pitch, roll) of a camera whose OpenCV axes map to ego axes by ``rotation``."""
    from scipy.spatial.transform import Rotation

    m = np.asarray(rotation, float) @ _CAM_AXES.T
    yaw, pitch, roll = Rotation.from_matrix(m).as_euler("ZYX")
    return float(yaw), float(pitch), float(roll)


def camera_frames(
    log_dir: Path, times_ns: np.ndarray, stride: int, max_offset_s: float, conv: Converted
) -> tuple[list[Frame], list[dict]]:
    """Frames (the image nearest every ``stride``-th state) and calibration rows of the ring cameras the log
    has; none when it has none of them (a pose-only log)."""
    from av2.geometry.camera.pinhole_camera import PinholeCamera

    frames: list[Frame] = []
    rows: list[dict] = []
    kept = np.arange(0, len(times_ns), stride)
    ring = [n for n in CAMERAS if (log_dir / "sensors" / "cameras" / n).is_dir()]
    for name, columns in CALIBRATION_COLUMNS.items() if ring else ():  # named here, not in av2's traceback
        numeric_feather(log_dir / "calibration" / name, columns)
    for av2_name, name in CAMERAS.items():
        folder = log_dir / "sensors" / "cameras" / av2_name
        images = sorted(folder.glob("*.jpg")) if folder.is_dir() else []
        if not images:
            continue
        try:
            rows.append(camera_row(name, PinholeCamera.from_feather(log_dir, av2_name)))
        except (FileNotFoundError, KeyError) as err:
            raise UnitError(
                f"import format=av2: {log_dir / 'calibration'} lacks {av2_name}'s calibration ({err}); "
                "set format.cameras=false for a pose-only import",
                "missing_columns",
            ) from None
        except Exception as err:  # a cut-off or foreign calibration file
            raise UnitError(
                f"import format=av2: {log_dir / 'calibration'}: cannot read {av2_name}'s calibration ({err})",
                "corrupt",
            ) from None
        stamps = np.array([int(p.stem) for p in images], dtype=np.int64)
        pos = np.clip(np.searchsorted(stamps, times_ns[kept]), 1, len(stamps) - 1)
        nearer = np.where(
            np.abs(stamps[pos - 1] - times_ns[kept]) <= np.abs(stamps[pos] - times_ns[kept]), pos - 1, pos
        )
        if len(stamps) == 1:
            nearer = np.zeros(len(kept), dtype=np.int64)
        offset = np.abs(stamps[nearer] - times_ns[kept]) / 1e9
        conv.count("states_without_image", int((offset > max_offset_s).sum()))
        frames += [
            Frame(int(i), name, str(images[j]))
            for i, j, o in zip(kept, nearer, offset, strict=True)
            if o <= max_offset_s
        ]
    return frames, rows


FORMAT = Av2Format  # offered as format=av2 (importers.FORMATS)
