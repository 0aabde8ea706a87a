"""``format=commonroad``: CommonRoad scenarios (XML, format 2020a) read with commonroad-io.

Each scenario file is a unit: its lanelet network becomes a VectorMap (``commonroad:<map name>@<digest>``,
one per distinct network, however many files repeat it; map frame = the scenario's metric frame, origin at
its ``location`` GPS position), and each dynamic obstacle of a vehicle type with a trajectory becomes a
pose-only session on that map (x, y, orientation, velocity at the scenario's time step, resampled to
10 Hz). Lanelets vehicles do not use (sidewalks, crosswalks, bicycle lanes) are left out; neighbours of the
opposite direction are not lane-change targets.
"""

from __future__ import annotations

import gc
import hashlib
import re
import xml.etree.ElementTree as ET
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from e2e_scale.errors import UserError, require_modules
from e2e_scale.importers.base import UNKNOWN, Converted, Format, MapOut, Unit, UnitError, local_session
from e2e_scale.importers.commonroad_compat import fast_states
from e2e_scale.importers.maps import Lane, lane_graph_stats, tidy, vector_map
from e2e_scale.importers.tracks import NOMINAL_RATE_HZ, resample_track

#: a CommonRoad benchmark id's country and scene, before its map, configuration and prediction ids
RECORDING = re.compile(r"^(?:C-)?([A-Z]{3}_[^-]+)-\d+_\d+")
LINKS = ("next", "prev", "left_adj", "right_adj")  # a Lane's links to other lanes
NOT_FOR_VEHICLES = {"sidewalk", "crosswalk", "bicycleLane"}
#: scenario tags -> road type of its sessions (a scenario with none or several says nothing)
TAG_ROAD_TYPES = {"highway": "motorway", "interstate": "motorway", "urban": "urban", "rural": "rural"}
INSTALL = (
    "pip install -e '.[commonroad]' && pip install --no-deps commonroad-io "
    "(commonroad-io pins protobuf 3.20, trajdata 3.19; its XML reader works with either)"
)


@dataclass
class CommonRoadFormat(Format):
    """CommonRoad scenarios: every vehicle's trajectory a pose-only session, the lanelets a VectorMap."""

    _target_: str = "e2e_scale.importers.commonroad.CommonRoadFormat"
    name: str = "commonroad"
    license: str = "as each scenario file states (the recording's own terms apply, e.g. NGSIM's)"
    obstacle_types: list[str] = field(
        default_factory=lambda: ["car", "truck", "bus", "taxi", "motorcycle", "priorityVehicle"]
    )  # CommonRoad obstacle types imported as sessions
    min_duration_s: float = 1.0  # shorter trajectories are left out [s]
    rate_hz: float = NOMINAL_RATE_HZ  # rate the states are resampled to [Hz]
    origin_lat: float | None = None  # map origin when a scenario states no GPS position [deg]
    origin_lon: float | None = None  # ... [deg]
    region: str = UNKNOWN  # region written to sessions.parquet and maps.parquet [name]

    def check(self) -> None:
        require_modules("format=commonroad needs commonroad-io", INSTALL, "commonroad")
        if self.rate_hz <= 0 or self.min_duration_s < 0:
            raise UserError("format (commonroad): need rate_hz > 0 and min_duration_s >= 0")

    def units(self, source: Path) -> list[Unit]:
        files = sorted(p for p in source.rglob("*.xml") if p.is_file())
        if not files:
            raise UserError(f"import format=commonroad: no *.xml scenario under {source}")
        return [
            Unit(
                id=_safe(p.relative_to(source).with_suffix("")),
                path=str(p.relative_to(source)),
                weight=float(p.stat().st_size),
                key=str(p.relative_to(source).parent / recording(p.stem)),
            )
            for p in files
        ]

    def dataset_version(self, source: Path) -> str:
        seen = set()
        for unit in self.units(source):
            root = _root_attributes(source / unit.path)
            seen.add(
                f"CommonRoad {root.get('commonRoadVersion', '?')} ({root.get('source', 'source unstated')})"
            )
        return "; ".join(sorted(seen))

    def convert(self, source: Path, unit: Unit) -> Converted:
        from commonroad.common.file_reader import CommonRoadFileReader

        path = source / unit.path
        try:
            # a Python object per source state: the collector's passes cost more than them; and the
            # reader's factory replays its own choice of state class instead of trying all twelve
            with gc_paused(), fast_states():
                scenario, _problems = CommonRoadFileReader(str(path)).open(lanelet_assignment=False)
        except Exception as err:  # a damaged or foreign file: name it
            reason = "empty" if path.stat().st_size == 0 else "corrupt"
            text = " ".join(str(err).split())
            raise UnitError(f"import format=commonroad: cannot read {path}: {text}", reason) from None
        conv = Converted()
        lat0, lon0 = self._origin(scenario, path)
        country = str(getattr(scenario.scenario_id, "country_id", "") or "")
        map_out = self._map(scenario, path, lat0, lon0, country)
        map_id = map_out.map_id
        conv.maps.append(map_out)
        road_types = {TAG_ROAD_TYPES[t.value] for t in scenario.tags or () if t.value in TAG_ROAD_TYPES}
        road_type = road_types.pop() if len(road_types) == 1 else UNKNOWN
        wanted = set(self.obstacle_types)
        for obstacle in scenario.dynamic_obstacles:
            if obstacle.obstacle_type.value not in wanted:
                conv.count("obstacles_not_vehicles")
                continue
            states = [obstacle.initial_state]
            trajectory = getattr(obstacle.prediction, "trajectory", None)
            states += list(trajectory.state_list) if trajectory is not None else []
            t = np.array([s.time_step for s in states], dtype=float) * float(scenario.dt)
            if len(states) < 2 or t[-1] - t[0] < self.min_duration_s:
                conv.count("obstacles_too_short")
                continue
            xy = _positions(states)
            heading = _attribute(states, "orientation")
            speed = _attribute(states, "velocity")
            track = resample_track(
                t, xy[:, 0], xy[:, 1], heading, None if speed is None else np.abs(speed), self.rate_hz
            )
            conv.sessions.append(
                local_session(
                    f"{unit.id}-{obstacle.obstacle_id}",
                    track,
                    (lat0, lon0),
                    region=self.region,
                    country=country,
                    map_id=map_id,
                    road_type=road_type,
                )
            )
        return conv

    def _map(self, scenario, path: Path, lat0: float, lon0: float, country: str) -> MapOut:
        """The scenario's lanelet network as a map, one per distinct network: a recording cut into many
        scenario files (CommonRoad's NGSIM and highD sets) repeats its network in every file, and the same
        lanes, origin and counts give the same map, written and labelled once. Its id is the scenario's map
        name and a digest of what the map is made of, so any file, task or shard names it alike."""
        counts = Converted()  # the map's own counts: once per map in the artifact, as a location's map
        lanes = lanelet_lanes(scenario.lanelet_network, counts)
        if not lanes:
            raise UnitError(f"import format=commonroad: {path} has no lanelet vehicles drive on", "unusable")
        counts.stats.update({k: v for k, v in lane_graph_stats(lanes).items() if v})
        for k, v in tidy(lanes).items():
            counts.count(k, v)
        digest = map_digest(lanes, (lat0, lon0, self.region, country, sorted(counts.stats.items())))
        map_id = f"commonroad:{map_name(scenario.scenario_id)}@{digest}"
        built = _MAPS.pop(map_id, None)  # the most recent last: files of one recording come in a row
        if built is None:
            built = MapOut(map_id, vector_map(map_id, lanes), lat0, lon0, self.region, country, counts.stats)
        _MAPS[map_id] = built
        while len(_MAPS) > MAPS_KEPT:
            _MAPS.pop(next(iter(_MAPS)))
        return built

    def _origin(self, scenario, path: Path) -> tuple[float, float]:
        loc = getattr(scenario.lanelet_network, "location", None)
        lat = getattr(loc, "gps_latitude", 999)
        lon = getattr(loc, "gps_longitude", 999)
        if lat is not None and lon is not None and abs(lat) <= 90 and abs(lon) <= 180:
            return float(lat), float(lon)
        if self.origin_lat is None or self.origin_lon is None:
            raise UserError(
                f"import format=commonroad: {path} states no GPS position (location gpsLatitude/"
                "gpsLongitude); set format.origin_lat= and format.origin_lon= to the scenario's origin"
            )
        return float(self.origin_lat), float(self.origin_lon)


#: the maps this process built last, by id (a digest of their lanes), so a recording's files build theirs
#: once; a few, so memory stays bounded on a set where every file has its own network (a map evicted is
#: built again under the same id, and each task writes a map id once: the cache only saves time)
_MAPS: dict[str, MapOut] = {}
MAPS_KEPT = 8  # maps kept built per process [count]
DIGEST_HEX = 12  # hex digits of a map's digest in its id [count]


def recording(stem: str) -> str:
    """What a benchmark id's files of one recording share (``USA_US101`` of ``USA_US101-22_1_T-1``), so they
    go in one task, which writes their map once; a name not in that form is its own."""
    match = RECORDING.match(stem)
    return match.group(1) if match else stem


def map_name(scenario_id) -> str:
    """The map part of a CommonRoad benchmark id (``USA_US101-1`` of ``USA_US101-1_1_T-1``), safe in a file
    name."""
    country = getattr(scenario_id, "country_id", "") or "ZAM"  # CommonRoad's code for no real country
    name = f"{country}_{getattr(scenario_id, 'map_name', '') or 'map'}-{getattr(scenario_id, 'map_id', 1)}"
    return re.sub(r"[^A-Za-z0-9_.-]", "_", name)


def map_digest(lanes: list[Lane], context: tuple) -> str:
    """A digest of everything a map is built from: every lane's id, lines and links, in order, and
    ``context`` (its origin, region, country and counts)."""
    h = hashlib.blake2b(repr(context).encode(), digest_size=16)
    for lane in lanes:
        h.update(repr((lane.id, *(sorted(getattr(lane, a)) for a in LINKS))).encode())
        for line in (lane.center, lane.left, lane.right):
            h.update(np.ascontiguousarray(line, dtype=float).tobytes())
            h.update(str(line.shape).encode())
    return h.hexdigest()[:DIGEST_HEX]


def _safe(rel: Path) -> str:
    return "_".join(rel.parts)


def _root_attributes(path: Path) -> dict[str, str]:
    """The root element's attributes, from the first bytes (``iterparse`` would parse 64 KB for them)."""
    parser = ET.XMLPullParser(events=("start",))
    with open(path, "rb") as fh:
        while chunk := fh.read(4096):
            try:
                parser.feed(chunk)
            except ET.ParseError:  # a damaged file (its import says so): no attributes
                return {}
            for _event, elem in parser.read_events():
                return dict(elem.attrib)
    return {}


@contextmanager
def gc_paused() -> Iterator[None]:
    """Python's cyclic garbage collector off while commonroad-io builds its objects: the XML tree's elements
    and a state object per source state trigger repeated passes over everything alive (a 59,000-state
    file: 4.1-4.6 CPU s with them, 2.4-2.6 without); on again after, as it was, to collect what is left."""
    was = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was:
            gc.enable()


def _positions(states: list) -> np.ndarray:
    """(N, 2) positions of the states: one array of the states' position arrays (exact positions, as
    recorded trajectories have), else each taken apart (``np.asarray`` of what the state holds)."""
    try:
        out = np.array([s.position for s in states], dtype=float)
        if out.ndim == 2 and out.shape[1] >= 2:
            return out[:, :2]
    except (TypeError, ValueError):
        pass
    return np.array([np.asarray(s.position, dtype=float)[:2] for s in states])


def _attribute(states: list, name: str) -> np.ndarray | None:
    """A state attribute over the trajectory, or None where any state lacks it."""
    values = [getattr(s, name, None) for s in states]
    if any(v is None for v in values):
        return None
    try:  # plain floats (a recorded trajectory): one conversion
        out = np.array(values, dtype=float)
        if out.ndim == 1:
            return out
    except (TypeError, ValueError):
        pass
    return np.array([float(np.asarray(v).ravel()[0]) for v in values])  # intervals, arrays: the first


def lanelet_lanes(network, conv: Converted) -> list[Lane]:
    """The network's vehicle lanelets as lanes; neighbours only where CommonRoad says same direction."""
    lanes = []
    for ll in network.lanelets:
        types = {t.value for t in ll.lanelet_type or ()}
        if types and types <= NOT_FOR_VEHICLES:
            conv.count("lanelets_not_for_vehicles")
            continue
        left_adj, right_adj = set(), set()
        if ll.adj_left is not None:
            if ll.adj_left_same_direction:
                left_adj.add(str(ll.adj_left))
            else:
                conv.count("oncoming_neighbours_dropped")
        if ll.adj_right is not None:
            if ll.adj_right_same_direction:
                right_adj.add(str(ll.adj_right))
            else:
                conv.count("oncoming_neighbours_dropped")
        lanes.append(
            Lane(
                id=str(ll.lanelet_id),
                center=np.asarray(ll.center_vertices, float)[:, :2],
                left=np.asarray(ll.left_vertices, float)[:, :2],
                right=np.asarray(ll.right_vertices, float)[:, :2],
                next={str(i) for i in ll.successor or ()},
                prev={str(i) for i in ll.predecessor or ()},
                left_adj=left_adj,
                right_adj=right_adj,
            )
        )
    kept = {lane.id for lane in lanes}
    skipped = {str(ll.lanelet_id) for ll in network.lanelets} - kept
    for lane in lanes:  # references to lanelets left out here (not to ones the file lacks) go with them
        for attr in LINKS:
            setattr(lane, attr, getattr(lane, attr) - skipped)
    return lanes


FORMAT = CommonRoadFormat  # offered as format=commonroad (importers.FORMATS)
