"""Reading a log folder's map: the one place every stage turns ``maps/<map_id>.pb`` into a VectorMap.

Real maps are crops of a larger map: a lane at the edge names successors, predecessors or neighbours that
lie outside the crop. Those references are dropped here (the same rule for validate and every stage that
reads maps) and counted, so each stage can put the count in its manifest; they quarantine nothing. A map
with no lanes at all is still a defect (validate reports it).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

#: the attributes of a trajdata RoadLane that name other lanes
LANE_REFS = ("next_lanes", "prev_lanes", "adj_lanes_left", "adj_lanes_right")


@dataclass(frozen=True)
class DroppedRef:
    """One reference to a lane the map does not hold: lane ``lane_id``'s ``attr`` named ``ref``."""

    lane_id: str
    attr: str
    ref: str


@dataclass
class MapRead:
    """A map as read: the VectorMap (references outside the map dropped) and what was dropped."""

    vec_map: Any  # trajdata.maps.vec_map.VectorMap
    dropped: list[DroppedRef] = field(default_factory=list)

    @property
    def lanes(self) -> list[Any]:
        """The map's RoadLanes in file order (empty when it has none)."""
        return list(self.vec_map.lanes or [])

    @property
    def dropped_count(self) -> int:
        return len(self.dropped)


def dangling_refs(lanes: Iterable[Any]) -> list[DroppedRef]:
    """Every reference of ``lanes`` (RoadLanes or anything with ``id`` and the four id sets) to a lane id
    that is not among them, in lane order then attribute order then id order."""
    lanes = list(lanes)
    ids = {lane.id for lane in lanes}
    return [
        DroppedRef(lane.id, attr, ref)
        for lane in lanes
        for attr in LANE_REFS
        for ref in sorted(set(getattr(lane, attr)) - ids)
    ]


def drop_dangling_refs(lanes: Iterable[Any]) -> list[DroppedRef]:
    """Remove, in place, every reference to a lane not among ``lanes``; what was removed."""
    lanes = list(lanes)
    dropped = dangling_refs(lanes)
    by_lane = {lane.id: lane for lane in lanes}
    for d in dropped:
        getattr(by_lane[d.lane_id], d.attr).discard(d.ref)
    return dropped


def read_vector_map(path: Path) -> MapRead:
    """The trajdata VectorMap in ``path`` with references to lanes outside the map dropped: what every
    stage that reads a map uses (``io.load_vector_map`` is the bare decoder underneath, whatever codec
    it uses).

    Raises what the decoder raises for a file that is not a map (validate reports it).
    """
    from e2e_scale.logs import io

    vec_map = io.load_vector_map(path)
    return MapRead(vec_map=vec_map, dropped=drop_dangling_refs(vec_map.lanes or []))
