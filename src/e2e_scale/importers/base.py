"""What an importer is: a structured config node (``format=<name>``) that finds a dataset's units and
converts each into sessions, maps and cameras of the log format.

A format is a dataclass registered in Hydra's ConfigStore under the group ``format`` (as the closed-loop
simulators are under ``closed_loop/sim``): its fields are its settings, written once, and its methods are
the importer. The import stage asks it for the *units* of a source folder (a trace file, a scenario, a
log: what one task converts, with a cost weight), and converts units in any grouping over processes and
cluster jobs; :mod:`e2e_scale.importers.writer` turns the converted units into the log folder. Adding a
format is one module with such a dataclass and one ``FORMAT = <the dataclass>`` line (``importers.FORMATS``).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from e2e_scale.errors import UserError
from e2e_scale.importers.tracks import Track

#: road type / surface of states and sessions the source says nothing about (log contract v2, item 3)
UNKNOWN = "unknown"


#: why a unit could not be converted (the manifest counts quarantined units by these)
REASONS = ("empty", "truncated", "corrupt", "bad_values", "missing_columns", "unusable", "unreadable")


class UnitError(UserError):
    """One unit of the dataset cannot be converted: the message names its file and what is wrong, ``reason``
    is one of :data:`REASONS`. ``importer.on_error=skip`` quarantines such a unit and imports the rest; a
    plain :class:`UserError` (a setting, a missing package) always stops the import."""

    def __init__(self, message: str, reason: str = "unusable") -> None:
        super().__init__(message)
        self.reason = reason if reason in REASONS else "unusable"

    def __reduce__(self) -> tuple[type, tuple[str, str]]:  # the reason survives a worker's pickle
        return type(self), (str(self), self.reason)


@dataclass(frozen=True)
class Unit:
    """What one task converts: a trace file, a scenario file, a log folder."""

    id: str  # unique within the source; session ids start with it
    path: str  # relative to the source folder
    weight: float  # rough cost (bytes or states), to balance shards and workers
    key: str  # units with the same key share a set-up (a map) and stay in one task where they can


@dataclass
class Frame:
    """One camera image of a session: the source file, copied (or hard-linked) into ``frames/``."""

    state_index: int
    camera: str  # the log format's name: front | left | right
    source: str  # absolute path of the source JPEG


@dataclass
class LazyStates:
    """A session's states computed chunk by chunk as they are written, never held whole (a trace of
    millions of states): ``chunks(chunk_states)`` gives (track, lat, lon) of consecutive states, the same
    rows as one pass."""

    n: int  # how many states the chunks give [states]
    chunks: Callable[[int], Iterator[tuple[Track, np.ndarray, np.ndarray]]]


@dataclass
class Session:
    """One converted session: its 10 Hz track, positions and ODD as far as the source knows them. A
    session with ``lazy`` states has ``track``, ``lat`` and ``lon`` None: its states come in chunks."""

    session_id: str
    track: Track | None
    lat: np.ndarray | None
    lon: np.ndarray | None
    region: str = UNKNOWN
    country: str = ""
    map_id: str | None = None  # None: no map; x/y then lie in the tangent plane at the first state
    start_time_utc: Any = None  # pandas Timestamp (UTC) or None where the source is anonymised
    road_surface: str = UNKNOWN
    road_type: str = UNKNOWN
    frames: list[Frame] = field(default_factory=list)
    lazy: LazyStates | None = None

    @property
    def n_states(self) -> int:
        return self.lazy.n if self.lazy is not None else len(self.track)

    def states(self, chunk_states: int) -> Iterator[tuple[Track, np.ndarray, np.ndarray]]:
        """(track, lat, lon) of consecutive states, about ``chunk_states`` at a time (a session held whole
        comes in one piece)."""
        if self.lazy is not None:
            yield from self.lazy.chunks(chunk_states)
        else:
            yield self.track, self.lat, self.lon


def local_session(session_id: str, track: Track, origin: tuple[float, float], **odd: Any) -> Session:
    """A session whose track lies in a map's metric frame with its origin at ``origin`` (lat, lon) [deg]:
    the states' lat/lon come from that frame's tangent plane; ``odd`` are the remaining Session fields."""
    from e2e_scale.geo.frames import local_to_wgs84

    lat, lon = local_to_wgs84(track.x, track.y, *origin)
    return Session(session_id=session_id, track=track, lat=np.asarray(lat), lon=np.asarray(lon), **odd)


@dataclass
class MapOut:
    """One converted map: a trajdata VectorMap and where its frame lies on Earth."""

    map_id: str  # env:name
    vector_map: Any  # trajdata.maps.vec_map.VectorMap
    origin_lat: float
    origin_lon: float
    region: str = UNKNOWN
    country: str = ""
    #: what building the map dropped or repaired: counted once per map id in the artifact, however many
    #: units or tasks carry it (a location's map shared by its scenes)
    stats: dict[str, int] = field(default_factory=dict)


@dataclass
class Converted:
    """Everything one unit gave: sessions, maps, camera rows (cameras.parquet columns) and counts of what
    was dropped or repaired (they go in the manifest)."""

    sessions: list[Session] = field(default_factory=list)
    maps: list[MapOut] = field(default_factory=list)
    cameras: list[dict] = field(default_factory=list)
    stats: dict[str, int] = field(default_factory=dict)
    #: how the unit's source was sampled, where the format measures it (a GNSS trace's fix interval):
    #: :meth:`Format.review` sums it up for the manifest
    sampling: dict[str, float] = field(default_factory=dict)

    def count(self, what: str, n: int = 1) -> None:
        if n:
            self.stats[what] = self.stats.get(what, 0) + int(n)


@dataclass
class Format(ABC):
    """Base of every importing format node. Subclasses set ``_target_``, ``name`` and ``license`` defaults
    and implement :meth:`units` and :meth:`convert`."""

    _target_: str = ""
    name: str = ""
    license: str = ""  # what the dataset's terms allow, recorded in the manifest

    @abstractmethod
    def check(self) -> None:
        """One-line UserError for unusable settings (or a missing optional package)."""

    @abstractmethod
    def units(self, source: Path) -> list[Unit]:
        """The units of ``source`` in a canonical order (the same in every job); UserError when none."""

    @abstractmethod
    def convert(self, source: Path, unit: Unit) -> Converted:
        """One unit in the log format (maps in their own frame, sessions in the map's or their own)."""

    def reads(self, folder: str) -> bool:
        """Whether the import may read anything under ``folder`` (a sub-folder of ``source=``, relative, '/'
        separated). What it never reads stays out of the source's fingerprint: a pose-only import of a
        dataset of millions of sensor files then stats its tables, not every image and sweep."""
        return True

    def dataset_version(self, source: Path) -> str:
        """The dataset's own version where it states one (a release name, a file format version)."""
        return "unstated"

    def review(self, sampling: list[dict[str, Any]]) -> tuple[dict[str, Any], list[str]]:
        """The units' ``Converted.sampling`` (each with its ``unit``) summed up for the manifest, and the
        WARNING lines it calls for (input sampled too sparsely for the settings); none by default."""
        return {}, []

    def settings(self) -> dict[str, Any]:
        """The fields that change the output: they enter the import key (``_target_`` does not)."""
        from dataclasses import asdict

        return {k: v for k, v in asdict(self).items() if k != "_target_"}
