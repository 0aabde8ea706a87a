"""``format=trajdata``: any dataset trajdata's ``UnifiedDataset`` reads, as a pose-only log with maps.

``format.dataset`` is trajdata's name of the data (``interaction_multi``, ``eupeds_eth``, ``nusc_mini``,
``nuplan_mini``, ``lyft_sample``, ``waymo_val``, ...); ``source=`` is the folder trajdata's ``data_dirs``
would name. trajdata reads the raw files into its own cache (``UnifiedDataset`` with ``desired_data`` and
``data_dirs``, built once per source in ``format.cache_dir``); the units are then its scenes, read back
through its scene cache (``EnvCache`` / ``DataFrameCache``), and one unit per map location, read through
its ``MapAPI`` as a trajdata ``VectorMap`` (the project's map type) and passed through the importers' lane
graph tidy-up (:mod:`e2e_scale.importers.maps`).

Sessions: the ego's trajectory where the scene has one (trajdata names it ``ego``: nuScenes, nuPlan, Lyft,
Waymo), else every agent of ``format.agent_types`` seen for ``format.min_duration_s`` (INTERACTION and
ETH/UCY are recorded from outside the traffic and have no ego); positions in the map frame, heading and
speed from trajdata's state, resampled to 10 Hz by :func:`e2e_scale.importers.tracks.resample_track`.
trajdata's frames are local metric frames without a geo-reference, so lat/lon need ``format.origin_lat/
lon`` (or ``format.origins.<location>``); its times are scene timesteps, so ``start_time_utc`` is null.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

from e2e_scale.errors import UserError
from e2e_scale.importers.base import UNKNOWN, Converted, Format, MapOut, Unit, local_session
from e2e_scale.importers.maps import lane_graph_stats, tidy, vector_map
from e2e_scale.importers.records import complete_text_table
from e2e_scale.importers.tracks import NOMINAL_RATE_HZ, resample_track, split_at_gaps
from e2e_scale.importers.trajdata_cache import (
    RASTER_PX_PER_M,
    agent_arrays,
    drop_reversed_links,
    has_map,
    scene_columns,
    trajdata_lanes,
)
from e2e_scale.importers.trajdata_compat import fast_scene_pickles, numpy2_compat

log = logging.getLogger(__name__)

#: trajdata 1.4.0's data names -> (the package its reader imports, the layout it expects under source=)
DATASETS: dict[str, tuple[str | None, str]] = {
    **{
        f"interaction_{m}": ("lanelet2", "maps/DR_<location>.osm and train|val/DR_<location>_<split>.csv")
        for m in ("multi", "single")
    },
    **{
        f"eupeds_{s}": (None, "<scene>.txt files (biwi_eth.txt, crowds_zara01.txt, students001.txt, ...)")
        for s in ("eth", "hotel", "univ", "zara1", "zara2")
    },
    "sdd": (None, "<scene>/video<i>/annotations.txt (Stanford Drone Dataset)"),
    **{
        f"nusc_{s}": ("nuscenes", "v1.0-<version>/ tables, maps/ and the map expansion (nuScenes devkit)")
        for s in ("mini", "trainval", "test")
    },
    **{
        f"lyft_{s}": ("l5kit", "the scene zarr itself (source= .../scenes/sample.zarr) beside aerial_map/")
        for s in ("sample", "train", "train_full", "val")
    },
    **{
        f"nuplan_{s}": ("nuplan", "nuplan-v1.1/splits/<split>/*.db and maps/ (nuplan-devkit, NUPLAN_* vars)")
        for s in ("mini", "train", "val", "test")
    },
    **{
        f"waymo_{s}": (
            "waymo_open_dataset",
            "<split> TFRecord scenario files (waymo-open-dataset, tensorflow)",
        )
        for s in ("train", "val", "test")
    },
}
#: the ETH/UCY scene files trajdata's reader opens for every eupeds_* name
EUPEDS_SCENES = ("biwi_eth", "biwi_hotel", "crowds_zara01", "crowds_zara02", "crowds_zara03")
EUPEDS_SCENES += ("students001", "students003", "uni_examples")
#: files a reader cannot do without (checked before trajdata reads, so the error names them), by prefix
REQUIRED = {
    "interaction_": ["**/*.csv"],
    "eupeds_": [f"{n}.txt" for n in EUPEDS_SCENES],
    "nusc_mini": ["v1.0-mini/scene.json"],
    "nusc_trainval": ["v1.0-trainval/scene.json"],
    "nusc_test": ["v1.0-test/scene.json"],
}
#: pip names of the readers' packages where they differ from the import name
PIP = {
    "nuscenes": "nuscenes-devkit",
    "nuplan": "nuplan-devkit",
    "waymo_open_dataset": "waymo-open-dataset-tf",
}
SESSIONS = ("auto", "ego", "agents")
EGO = "ego"  # trajdata's name of the recording vehicle
SCENES_FILE = "e2e_scale_scenes.json"  # what units() needs from the cache, written when it is complete
#: a gap between states longer than this many timesteps starts a new session (trajdata fills short ones)
MAX_GAP_STEPS = 1.5
_CACHES: dict[tuple, Path] = {}  # this process's caches, so a source is fingerprinted once per command


@dataclass
class TrajdataFormat(Format):
    """A trajdata dataset: the ego's (or each vehicle's) trajectory a pose-only session, maps VectorMaps."""

    _target_: str = "e2e_scale.importers.trajdata.TrajdataFormat"
    name: str = "trajdata"
    shorthand: ClassVar[str] = "dataset"  # format=trajdata:<dataset> sets this field (plugins.Group)
    license: str = "the dataset's own terms (trajdata is Apache-2.0; the data is not: see its licence)"
    dataset: str = ""  # trajdata's data name: interaction_multi, eupeds_eth, nusc_mini, ... [name]
    parts: list[str] = field(
        default_factory=list
    )  # trajdata scene tags to keep (train, mini_val, ...); []: all
    sessions: str = "auto"  # auto (ego if the scene has one, else agents) | ego | agents [-]
    agent_types: list[str] = field(default_factory=lambda: ["VEHICLE"])  # trajdata AgentType names [-]
    min_duration_s: float = 1.0  # an agent seen for less is left out [s]
    rate_hz: float = NOMINAL_RATE_HZ  # rate the states are resampled to [Hz]
    origin_lat: float | None = None  # where the dataset's metric frame lies on Earth: its origin [deg]
    origin_lon: float | None = None  # ... [deg]
    origins: dict[str, list[float]] = field(default_factory=dict)  # per map location: [lat, lon] [deg]
    region: str = UNKNOWN  # region of sessions and maps; unknown: trajdata's location name [name]
    cache_dir: str | None = None  # trajdata's cache (null: the system temp dir); not part of the key [path]

    def settings(self) -> dict[str, Any]:
        out = super().settings()
        out.pop("cache_dir")  # where trajdata caches does not change the output
        return out

    def check(self) -> None:
        if self.dataset not in DATASETS:
            raise UserError(
                f"format (trajdata): format.dataset={self.dataset or '<unset>'} is not a trajdata 1.4.0 data "
                f"name; choose one of: {', '.join(DATASETS)}"
            )
        package = DATASETS[self.dataset][0]
        if package is not None:
            try:
                __import__(package)
            except ImportError:
                extra = " (pip install -e '.[trajdata]')" if package == "lanelet2" else ""
                raise UserError(
                    f"format=trajdata format.dataset={self.dataset} needs trajdata's reader package "
                    f"{package}: pip install {PIP.get(package, package)}{extra}"
                ) from None
        if self.sessions not in SESSIONS:
            raise UserError(f"format (trajdata): format.sessions={self.sessions}; choose one of {SESSIONS}")
        from trajdata.data_structures.agent import AgentType

        bad = [t for t in self.agent_types if t not in AgentType.__members__]
        if bad:
            raise UserError(
                f"format (trajdata): format.agent_types has {bad[0]}; trajdata's types: "
                f"{', '.join(AgentType.__members__)}"
            )
        if self.rate_hz <= 0 or self.min_duration_s < 0:
            raise UserError("format (trajdata): need rate_hz > 0 and min_duration_s >= 0")
        for loc, ll in self.origins.items():
            if len(ll) != 2:
                raise UserError(f"format (trajdata): format.origins.{loc}={ll}; give [lat, lon] in degrees")
        if (self.origin_lat is None) != (self.origin_lon is None):
            raise UserError("format (trajdata): give format.origin_lat and format.origin_lon together")
        if self.origin_lat is None and not self.origins:
            self.origin("")  # the one line saying why an origin is needed, before trajdata reads anything

    # -- trajdata's cache ---------------------------------------------------------------------------------

    def cache(self, source: Path) -> Path:
        """trajdata's cache of ``source``, found (or built) once per process."""
        key = (self.dataset, tuple(self.parts), str(source), self.cache_dir)
        if key not in _CACHES:
            _CACHES[key] = self._cache(source)
        return _CACHES[key]

    def _cache(self, source: Path) -> Path:
        """trajdata's cache of ``source`` (built here once: its readers parse the raw files into it).

        Keyed by the dataset, the parts and the folder's fingerprint, so a changed folder is read again;
        built in a temporary folder and renamed into place, so concurrent jobs never read a half-built one.
        """
        from e2e_scale.logs.io import folder_fingerprint
        from e2e_scale.owned import trusted, user_temp_dir

        root = Path(self.cache_dir).expanduser() / "e2e-scale-trajdata" if self.cache_dir else None
        if root is None and (root := user_temp_dir("trajdata")) is None:
            raise UserError(
                f"import format=trajdata: the per-user folder under {tempfile.gettempdir()} is not this "
                "user's own; set format.cache_dir= to a folder of your own"
            )
        ident = json.dumps([self.dataset, sorted(self.parts), str(source), folder_fingerprint(source)])
        final = root / f"{self.dataset}-{hashlib.sha1(ident.encode()).hexdigest()[:16]}"
        if (final / SCENES_FILE).exists():
            # its scene and map files are pickles: read only when this user alone can have written them
            if trusted("trajdata cache", final, final.rglob("*")):
                return final
            shutil.rmtree(final, ignore_errors=True)
            if os.path.lexists(final):
                raise UserError(
                    f"import format=trajdata: the cache {final} is not this user's own and cannot be "
                    "removed; set format.cache_dir= to a folder of your own"
                )
        tmp = root / f".tmp-{final.name}-{os.getpid()}"
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir(parents=True)
        try:
            scenes = self._build_cache(source, tmp)
            (tmp / SCENES_FILE).write_text(json.dumps(scenes))
            for p in [tmp, *tmp.rglob("*")]:  # whatever the umask: only this user may change it (owned.py)
                if not p.is_symlink():
                    p.chmod(p.stat().st_mode & ~0o022)
            try:
                tmp.rename(final)
            except OSError:  # another job finished the same cache first: use that one
                if not (final / SCENES_FILE).exists():
                    raise
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
        return final

    def check_layout(self, source: Path) -> None:
        """One line naming a file the dataset's reader needs and ``source`` lacks."""
        for prefix, patterns in REQUIRED.items():
            if self.dataset.startswith(prefix):
                for pattern in patterns:
                    if not any(source.glob(pattern)):
                        raise UserError(
                            f"import format=trajdata format.dataset={self.dataset}: no {pattern} under "
                            f"{source}; trajdata's reader expects {DATASETS[self.dataset][1]}"
                        )
                    if pattern.endswith((".csv", ".txt")):
                        for path in sorted(source.glob(pattern)):
                            complete_text_table(path, f"import format=trajdata format.dataset={self.dataset}")

    def _build_cache(self, source: Path, cache: Path) -> list[dict]:
        """trajdata's ``UnifiedDataset`` over ``source``: it caches every scene and map; the scenes' list."""
        self.check_layout(source)
        numpy2_compat()
        from trajdata import UnifiedDataset
        from trajdata.caching import EnvCache

        desired = [f"{self.dataset}-{p}" for p in self.parts] or [self.dataset]
        log.info("trajdata: reading %s from %s into its cache %s", self.dataset, source, cache)
        try:
            with fast_scene_pickles():  # the same cache files, pickled by C (trajdata_compat)
                ds = UnifiedDataset(
                    desired_data=desired,
                    data_dirs={self.dataset: str(source)},
                    centric="scene",
                    cache_location=str(cache),
                    raster_map_params={"px_per_m": RASTER_PX_PER_M, "map_size_px": 2},
                    num_workers=0,
                    verbose=False,
                )
        except UserError:
            raise
        except Exception as err:  # trajdata's readers raise what they meet: name the dataset and folder
            raise UserError(
                f"import format=trajdata format.dataset={self.dataset}: trajdata cannot read {source} "
                f"({type(err).__name__}: {err}); it expects {DATASETS[self.dataset][1]}"
            ) from None
        scenes = []
        for scene in ds.scenes():
            path = EnvCache.scene_metadata_path(cache, scene.env_name, scene.name, scene.dt)
            scenes.append(
                {
                    "name": scene.name,
                    "env": scene.env_name,
                    "location": scene.location,
                    "path": str(path.relative_to(cache)),
                    "states": int(sum(a.last_timestep - a.first_timestep + 1 for a in scene.agents)),
                    "has_map": has_map(cache, scene),
                }
            )
        return sorted(scenes, key=lambda s: (s["location"] or "", s["name"]))

    # -- the importer -------------------------------------------------------------------------------------

    def units(self, source: Path) -> list[Unit]:
        self.check()
        scenes = json.loads((self.cache(source) / SCENES_FILE).read_text())
        if not scenes:
            raise UserError(
                f"import format=trajdata format.dataset={self.dataset}: trajdata found no scene in {source}"
                f"{' of parts ' + str(self.parts) if self.parts else ''}; it expects "
                f"{DATASETS[self.dataset][1]}"
            )
        units: list[Unit] = []
        seen_maps: set[str] = set()
        for s in scenes:
            loc = s["location"] or ""
            if s["has_map"] and loc not in seen_maps:  # the map first, in the task of its scenes
                seen_maps.add(loc)
                units.append(Unit(id=f"map-{loc}", path=f"map:{s['env']}:{loc}", weight=1000.0, key=loc))
            units.append(Unit(id=s["name"], path=s["path"], weight=float(max(s["states"], 1)), key=loc))
        return units

    def dataset_version(self, source: Path) -> str:
        import trajdata

        version = getattr(trajdata, "__version__", None)
        if version is None:
            from importlib.metadata import version as package_version

            version = package_version("trajdata")
        return f"{self.dataset} as trajdata {version} reads it"

    def convert(self, source: Path, unit: Unit) -> Converted:
        cache = self.cache(source)
        if unit.path.startswith("map:"):
            _, env, location = unit.path.split(":", 2)
            return self._convert_map(cache, env, location)
        return self._convert_scene(cache, unit)

    def origin(self, location: str) -> tuple[float, float]:
        """Where ``location``'s metric frame lies on Earth; one line when the config does not say."""
        if location in self.origins:
            lat, lon = self.origins[location]
            return float(lat), float(lon)
        if self.origin_lat is None or self.origin_lon is None:
            raise UserError(
                f"import format=trajdata: {self.dataset} ({location or 'all locations'}) is in a local "
                "metric frame with no geo-reference; set format.origin_lat= and format.origin_lon= (or "
                f"+format.origins.{location or '<location>'}=[lat,lon]) to where it was recorded: split "
                "geofences with these positions"
            )
        return float(self.origin_lat), float(self.origin_lon)

    def _region(self, location: str) -> str:
        return self.region if self.region != UNKNOWN else (location or UNKNOWN)

    def _convert_map(self, cache: Path, env: str, location: str) -> Converted:
        from trajdata.caching.df_cache import DataFrameCache

        from e2e_scale.logs.mapcodec import decode_vector_map

        conv = Converted()
        map_id = f"{env}:{location}"
        # the vector map trajdata's MapAPI.get_map reads (its cached VectorizedMap protobuf), decoded with
        # the project's numpy codec of that wire format, much faster than MapAPI's pure-Python protobuf 3.19
        # parse (tests/test_mapcodec.py and tests/test_import_trajdata.py check that both give the same)
        pb = DataFrameCache.get_map_paths(cache, env, location, RASTER_PX_PER_M)[1]
        vec = decode_vector_map(pb.read_bytes(), incl_road_lanes=True)
        lanes = trajdata_lanes(vec, conv)
        if not lanes:
            conv.count("maps_without_lanes")
            return conv
        conv.count("links_to_reversed_lanes_dropped", drop_reversed_links(lanes))
        conv.stats.update({k: v for k, v in lane_graph_stats(lanes).items() if v})
        for k, v in tidy(lanes).items():
            conv.count(k, v)
        lat0, lon0 = self.origin(location)
        conv.maps.append(MapOut(map_id, vector_map(map_id, lanes), lat0, lon0, region=self._region(location)))
        return conv

    def _convert_scene(self, cache: Path, unit: Unit) -> Converted:
        from trajdata.caching import EnvCache

        conv = Converted()
        scene = EnvCache.load(cache / unit.path)
        ego = [a for a in scene.agents if a.name == EGO]
        mode = self.sessions if self.sessions != "auto" else ("ego" if ego else "agents")
        if mode == "ego":
            chosen = ego
            if not ego:
                conv.count("scenes_without_ego")
        else:
            wanted = set(self.agent_types)
            chosen = [a for a in scene.agents if a.type.name in wanted]
            for a in scene.agents:
                if a.type.name not in wanted:
                    conv.count(f"agents_{a.type.name.lower()}_not_imported")
        if not chosen:
            return conv
        tracks = agent_arrays(scene_columns(cache, scene), {a.name for a in chosen})
        map_id = f"{scene.env_name}:{scene.location}" if has_map(cache, scene) else None
        origin = self.origin(scene.location)
        for agent in chosen:
            t_steps, x, y, heading, speed = tracks[agent.name]
            t = t_steps * float(scene.dt)
            pieces = split_at_gaps(t, MAX_GAP_STEPS * float(scene.dt))
            conv.count("tracks_split_at_gaps", len(pieces) - 1)
            for i, piece in enumerate(pieces):
                if len(t[piece]) < 2 or t[piece][-1] - t[piece][0] < self.min_duration_s:
                    conv.count("agents_too_short")
                    continue
                track = resample_track(
                    t[piece], x[piece], y[piece], heading[piece], speed[piece], self.rate_hz
                )
                suffix = f"-{i}" if len(pieces) > 1 else ""
                conv.sessions.append(
                    local_session(
                        f"{unit.id}-{agent.name}{suffix}",
                        track,
                        origin,
                        region=self._region(scene.location),
                        map_id=map_id,
                    )
                )
        return conv


FORMAT = TrajdataFormat  # offered as format=trajdata (importers.FORMATS)
