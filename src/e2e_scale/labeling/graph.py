"""The lane graph a labeler walks: lanes of a trajdata VectorMap as a networkx DiGraph plus geometry.

Edges are ``next`` (successor), ``left`` and ``right`` (same-direction neighbours, the only lateral moves a
lane change can make). A neighbour whose heading opposes the lane's (oncoming traffic) is dropped and
counted. A reference to a lane id the map does not hold (a map crop's lanes outside the crop) is dropped and
counted, and the lane is marked ``cut``: where a rule needs the missing topology the labeler says it cannot
decide (see :mod:`e2e_scale.labeling.topology`). Lateral links the map lacks between same-direction lanes
running side by side are imputed (the paper's pipeline does so) and counted.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import networkx as nx
import numpy as np
import shapely
from scipy.spatial import cKDTree

from e2e_scale.labeling.angles import wrap
from e2e_scale.labeling.topology import impute_lateral
from e2e_scale.passes import in_passes

__all__ = ["LaneGraph", "build_lane_graph", "densify", "densify_many", "headings", "row_gradients", "wrap"]

MAX_VERTEX_SPACING_M = 1.0  # trajdata's look-ups use centre-line vertices only
DEFAULT_HALF_WIDTH_M = 1.75  # lane half-width where a lane has no edges
HALF_WIDTH_RANGE_M = (1.0, 2.5)  # a lane's half-width from its polygon, clipped to this [m]
OPPOSING_HEADING_RAD = np.pi / 2  # a "neighbour" turned further than this runs against the lane


def densify(points: np.ndarray, spacing: float = MAX_VERTEX_SPACING_M) -> np.ndarray:
    """A polyline with vertices no more than ``spacing`` apart (original vertices kept)."""
    pts = np.asarray(points, dtype=float)[:, :2]
    if len(pts) < 2:
        return pts
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    keep = np.concatenate([[True], seg > 1e-9])
    pts, seg = pts[keep], seg[keep[1:]]
    if len(pts) < 2 or seg.max() <= spacing:
        return pts
    # every segment cut into n = ceil(length / spacing) equal steps, all segments at once (importers densify
    # every lane of every map: a loop per segment was most of a small map's cost)
    n = np.ceil(seg / spacing).astype(np.int64)
    which = np.repeat(np.arange(len(seg)), n)
    k = np.arange(len(which)) - np.repeat(np.cumsum(n) - n, n) + 1  # 1..n within each segment
    t = (k / n[which])[:, None]
    a, b = pts[:-1][which], pts[1:][which]
    return np.concatenate([pts[:1], a + (b - a) * t])


#: points per pass of the whole-map functions below (:mod:`e2e_scale.passes`: whole-map temporaries of a
#: city's millions of points cost more in first-touch page faults than the per-lane calls they save)
PASS_POINTS = 1 << 15


def densify_many(polylines: list[np.ndarray], spacing: float = MAX_VERTEX_SPACING_M) -> list[np.ndarray]:
    """``[densify(p, spacing) for p in polylines]``, the same points, a few hundred lanes a numpy pass:
    a map's thousands of lanes each paid ~10 small-array calls (tests/test_import_fastpaths.py)."""
    return in_passes(lambda group: _densify_pass(group, spacing), list(polylines), limit=PASS_POINTS)


def _densify_pass(polylines: list[np.ndarray], spacing: float) -> list[np.ndarray]:
    pts = [np.asarray(p, dtype=float)[:, :2] for p in polylines]
    if not pts:
        return []
    counts = np.array([len(p) for p in pts])
    flat = np.concatenate(pts) if counts.sum() else np.zeros((0, 2))
    owner = np.repeat(np.arange(len(pts)), counts)
    seg = np.linalg.norm(np.diff(flat, axis=0), axis=1)  # between consecutive points (of one line or two)
    inner = owner[1:] == owner[:-1]
    keep = np.ones(len(flat), dtype=bool)
    keep[1:] = ~inner | (seg > 1e-9)  # a line's first point, and every point not on its predecessor
    seg_in = np.flatnonzero(inner & keep[1:])  # the kept segments: ending at a kept point of the same line
    kept = np.bincount(owner[keep], minlength=len(pts))
    seg_owner = owner[seg_in + 1]
    longest = np.zeros(len(pts))
    np.maximum.at(longest, seg_owner, seg[seg_in])
    dense = (kept >= 2) & (longest > spacing) & (counts >= 2)
    # every segment of a line that needs it cut into n = ceil(length / spacing) equal steps (as densify)
    cut = dense[seg_owner]
    lengths = seg[seg_in[cut]]
    n = np.ceil(lengths / spacing).astype(np.int64)
    which = np.repeat(np.arange(len(n)), n)
    k = np.arange(len(which)) - np.repeat(np.cumsum(n) - n, n) + 1  # 1..n within each segment
    t = (k / n[which])[:, None]
    ends_at = seg_in[cut] + 1  # index in ``flat`` of each cut segment's end point
    starts_at = np.concatenate([[0], ends_at[:-1]])
    # a segment's start is the previous kept point of its line: the previous cut segment's end, or the line's
    # first point for its first segment
    first_of_line = np.concatenate([[True], seg_owner[cut][1:] != seg_owner[cut][:-1]]) if len(n) else n > 0
    line_first = np.cumsum(counts) - counts
    starts_at = np.where(first_of_line, line_first[seg_owner[cut]], starts_at)
    a, b = flat[starts_at][which], flat[ends_at][which]
    steps = a + (b - a) * t
    per_line = np.bincount(seg_owner[cut], weights=n, minlength=len(pts)).astype(np.int64)
    pieces = np.split(steps, np.cumsum(per_line)[:-1])
    kept_points = np.split(flat[keep], np.cumsum(kept)[:-1])
    out = []
    for i, p in enumerate(pts):
        if counts[i] < 2:
            out.append(p)
        elif dense[i]:
            out.append(np.concatenate([kept_points[i][:1], pieces[i]]))
        else:
            out.append(kept_points[i])
    return out


def row_gradients(polylines: list[np.ndarray]) -> list[np.ndarray]:
    """``np.gradient(p, axis=0)`` of each float64 polyline of two or more points (central differences
    inside, one-sided at the ends; the same floats), a few hundred lines a numpy pass."""
    return in_passes(_gradient_pass, list(polylines), limit=PASS_POINTS)


def _gradient_pass(polylines: list[np.ndarray]) -> list[np.ndarray]:
    if not polylines:
        return []
    counts = np.array([len(p) for p in polylines])
    flat = np.concatenate(polylines).astype(float, copy=False)
    ends = np.cumsum(counts)
    out = np.empty_like(flat)
    out[1:-1] = (flat[2:] - flat[:-2]) / 2.0
    firsts, lasts = (ends - counts)[counts >= 2], (ends - 1)[counts >= 2]
    out[firsts] = (flat[firsts + 1] - flat[firsts]) / 1.0
    out[lasts] = (flat[lasts] - flat[lasts - 1]) / 1.0
    return np.split(out, ends[:-1])


def headings(points: np.ndarray) -> np.ndarray:
    """Heading of a polyline at each vertex [rad]."""
    if len(points) < 2:
        return np.zeros(len(points))
    d = np.gradient(points, axis=0)
    return np.arctan2(d[:, 1], d[:, 0])


@dataclass
class LaneGraph:
    """A map's lanes, indexed 0..n-1, with the graph, geometry and a vertex KD-tree."""

    ids: list[str]
    centers: list[np.ndarray]  # (N, 2) densified centre lines [m]
    arcs: list[np.ndarray]  # cumulative arc length at each vertex [m]
    polygons: list[shapely.Polygon]
    graph: nx.DiGraph  # nodes: lane index; edge attribute "kind": next | left | right
    successors: list[list[int]]
    left: list[int | None]
    right: list[int | None]
    problems: list[dict] = field(default_factory=list)  # lane_id, problem (a degenerate centre line)
    bad: set[int] = field(default_factory=set)  # lanes no path may use (degenerate centre lines)
    dropped_oncoming: int = 0  # neighbour links dropped because they point at oncoming traffic
    dropped_references: int = 0  # references to lanes the map does not hold (a crop), dropped
    cut: set[int] = field(default_factory=set)  # lanes that lost a reference that way
    cut_next: dict[int, int] = field(default_factory=dict)  # lane -> successors it lost that way
    imputed_lateral: int = 0  # lateral links (one per lane side) imputed where the map had none
    predecessors: list[list[int]] = field(init=False)
    lines: list[shapely.LineString] = field(init=False)
    lengths: np.ndarray = field(init=False)
    polygon_array: np.ndarray = field(init=False)  # the polygons, prepared, for vectorised containment
    tree: cKDTree | None = field(init=False)
    vertex_lane: np.ndarray = field(init=False)
    vertex_index: np.ndarray = field(init=False)
    vertex_heading: np.ndarray = field(init=False)
    vertex_direction: np.ndarray = field(init=False)  # unit tangent at each vertex
    vertex_arc: np.ndarray = field(init=False)  # arc length of each vertex along its lane [m]
    vertex_offset: np.ndarray = field(init=False)  # (lanes + 1,) where each lane's vertices start
    half_width: np.ndarray = field(init=False)  # each lane's mean half-width: area / length / 2 [m]
    edge_kind: dict[tuple[int, int], str] = field(init=False)  # (from, to) -> next | left | right
    cache: dict = field(init=False)  # per-lane figures computed once (turn angles)

    def __post_init__(self) -> None:
        self.index = {lid: i for i, lid in enumerate(self.ids)}
        self.predecessors = [[] for _ in self.ids]
        for i, succ in enumerate(self.successors):
            for j in succ:
                self.predecessors[j].append(i)
        self.lines = [shapely.LineString(c) if len(c) > 1 else shapely.LineString() for c in self.centers]
        self.polygon_array = np.array(self.polygons, dtype=object)
        shapely.prepare(self.polygon_array)
        self.lengths = np.array([a[-1] if len(a) else 0.0 for a in self.arcs])
        area = np.array([p.area for p in self.polygons], float)
        width = np.where(
            self.lengths > 1.0, area / np.maximum(self.lengths, 1e-9) / 2.0, DEFAULT_HALF_WIDTH_M
        )
        self.half_width = np.clip(np.nan_to_num(width, nan=DEFAULT_HALF_WIDTH_M), *HALF_WIDTH_RANGE_M)
        self.vertex_offset = np.concatenate([[0], np.cumsum([len(c) for c in self.centers])]).astype(int)
        if self.centers and self.vertex_offset[-1]:
            self.vertex_lane = np.concatenate([np.full(len(c), i) for i, c in enumerate(self.centers)])
            self.vertex_index = np.concatenate([np.arange(len(c)) for c in self.centers])
            self.vertex_heading = np.concatenate([headings(c) for c in self.centers])
            h = self.vertex_heading
            self.vertex_direction = np.column_stack([np.cos(h), np.sin(h)])
            self.vertex_arc = np.concatenate(self.arcs)
            self.tree = cKDTree(np.concatenate(self.centers))
        else:
            self.vertex_lane = self.vertex_index = np.zeros(0, int)
            self.vertex_heading = self.vertex_arc = np.zeros(0)
            self.vertex_direction = np.zeros((0, 2))
            self.tree = None
        # a lateral edge never doubles a successor edge in the maps seen; if it did, "next" wins
        self.cache = {}
        self.edge_kind = {}
        for i in range(len(self.ids)):
            for side, j in (("left", self.left[i]), ("right", self.right[i])):
                if j is not None:
                    self.edge_kind[(i, j)] = side
            for j in self.successors[i]:
                self.edge_kind[(i, j)] = "next"

    def __len__(self) -> int:
        return len(self.ids)

    def __setstate__(self, state: dict) -> None:
        """Unpickled (the lane-graph cache): shapely's prepared state is not pickled, so prepare again."""
        self.__dict__.update(state)
        shapely.prepare(self.polygon_array)

    def near(self, xy: np.ndarray, heading: float, radius: float, max_heading_rad: float) -> list[tuple]:
        """(lane, arc, distance) of every lane with a vertex within ``radius`` heading roughly like the ego.

        Every such lane, not only the closest: at forks the closest lane flickers between branches.
        """
        if self.tree is None:
            return []
        hits = self.tree.query_ball_point(xy, radius)
        if not hits:
            return []
        hits = np.asarray(hits)
        ok = np.abs(wrap(self.vertex_heading[hits] - heading)) <= max_heading_rad
        hits = hits[ok]
        if not len(hits):
            return []
        dist = np.linalg.norm(self.tree.data[hits] - xy, axis=1)
        best: dict[int, tuple[float, int]] = {}
        for v, d in zip(hits.tolist(), dist.tolist(), strict=True):
            lane = int(self.vertex_lane[v])
            if lane not in best or d < best[lane][0]:
                best[lane] = (d, int(self.vertex_index[v]))
        return sorted(
            ((lane, float(self.arcs[lane][k]), d) for lane, (d, k) in best.items()), key=lambda t: t[2]
        )

    def nearest_distance(self, xy: np.ndarray) -> np.ndarray:
        """Distance from each point to the closest centre-line vertex of any lane [m] (inf: no lanes)."""
        if self.tree is None:
            return np.full(len(xy), np.inf)
        return self.tree.query(xy)[0]


def _lane_polygon(center: np.ndarray, left: np.ndarray | None, right: np.ndarray | None) -> shapely.Polygon:
    """The lane's surface: left edge forward, right edge back (a centre-line buffer without edges)."""
    if left is not None and right is not None and len(left) > 1 and len(right) > 1:
        poly = shapely.Polygon(np.concatenate([left[:, :2], right[::-1, :2]]))
        if not poly.is_valid:
            poly = shapely.make_valid(poly)
            if not isinstance(poly, shapely.Polygon | shapely.MultiPolygon):
                poly = shapely.LineString(center).buffer(DEFAULT_HALF_WIDTH_M, cap_style="flat")
        return poly
    if len(center) < 2:
        return shapely.Polygon()
    return shapely.LineString(center).buffer(DEFAULT_HALF_WIDTH_M, cap_style="flat")


def build_lane_graph(lanes: list[dict], impute: bool = True) -> LaneGraph:
    """The graph of plain lane records: id, center (N,2+), left, right, next, prev, left_adj, right_adj
    (sets; ``prev`` optional, read only to count references a crop dropped).

    Kept free of trajdata so tests can build broken graphs (dangling references) directly. ``impute``:
    add the lateral links the map lacks (see :func:`e2e_scale.labeling.topology.impute_lateral`).
    """
    ids = [str(lane["id"]) for lane in lanes]
    index = {lid: i for i, lid in enumerate(ids)}
    centers = [densify(np.asarray(lane["center"], float)) for lane in lanes]
    arcs = [
        np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(c, axis=0), axis=1))]) if len(c) else c
        for c in centers
    ]
    polygons = [
        _lane_polygon(c, lane.get("left"), lane.get("right")) for c, lane in zip(centers, lanes, strict=True)
    ]
    g = nx.DiGraph()
    g.add_nodes_from(range(len(ids)))
    problems: list[dict] = []
    bad: set[int] = set()
    successors: list[list[int]] = [[] for _ in ids]
    left: list[int | None] = [None] * len(ids)
    right: list[int | None] = [None] * len(ids)
    oncoming = dropped = 0
    cut: set[int] = set()
    cut_next: dict[int, int] = {}
    for i, lane in enumerate(lanes):
        for ref in sorted(lane.get("next", ())):
            j = index.get(str(ref))
            if j is None:
                dropped += 1
                cut.add(i)
                cut_next[i] = cut_next.get(i, 0) + 1
                continue
            if j not in successors[i]:
                g.add_edge(i, j, kind="next")
                successors[i].append(j)
        missing_prev = [ref for ref in lane.get("prev", ()) if str(ref) not in index]
        if missing_prev:
            dropped += len(missing_prev)
            cut.add(i)
        for side, refs in (("left", lane.get("left_adj", ())), ("right", lane.get("right_adj", ()))):
            for ref in sorted(refs):
                j = index.get(str(ref))
                if j is None:
                    dropped += 1
                    cut.add(i)
                    continue
                if not _same_direction(centers[i], centers[j]):
                    oncoming += 1
                    continue
                g.add_edge(i, j, kind=side)
                (left if side == "left" else right)[i] = j
    for i, c in enumerate(centers):
        if len(c) < 2:
            problems.append({"lane_id": ids[i], "problem": "centre line has fewer than 2 distinct points"})
            bad.add(i)
    imputed = 0
    if impute:
        linked = [set(s) for s in successors]
        for i, succ in enumerate(successors):
            for j in succ:
                linked[j].add(i)
        for i, j, side in impute_lateral(
            centers,
            [None if lane.get("left") is None else np.asarray(lane["left"], float)[:, :2] for lane in lanes],
            [
                None if lane.get("right") is None else np.asarray(lane["right"], float)[:, :2]
                for lane in lanes
            ],
            linked,
            left,
            right,
            2 * DEFAULT_HALF_WIDTH_M,
        ):
            g.add_edge(i, j, kind=side)
            (left if side == "left" else right)[i] = j
            imputed += 1
    return LaneGraph(
        ids,
        centers,
        arcs,
        polygons,
        g,
        successors,
        left,
        right,
        problems,
        bad,
        oncoming,
        dropped,
        cut,
        cut_next,
        imputed,
    )


def _same_direction(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether lane ``b`` runs the way ``a`` does where they are closest."""
    if len(a) < 2 or len(b) < 2:
        return False
    mid = a[len(a) // 2]
    k = int(np.argmin(np.linalg.norm(b - mid, axis=1)))
    ha, hb = headings(a)[len(a) // 2], headings(b)[k]
    return bool(abs(wrap(ha - hb)) < OPPOSING_HEADING_RAD)


#: RoadLane attribute -> lane record key, for references the map reader dropped
_RECORD_KEY = {
    "next_lanes": "next",
    "prev_lanes": "prev",
    "adj_lanes_left": "left_adj",
    "adj_lanes_right": "right_adj",
}


def lane_graph_from_vector_map(vec_map, dropped=()) -> LaneGraph:
    """The lane graph of a trajdata VectorMap (its ``lanes``: RoadLane elements).

    ``dropped``: the references ``logs.maps.read_vector_map`` removed (a map crop); they are handed back to
    the graph builder, which counts them and marks their lanes cut, so the labeler knows where the map's
    topology is incomplete rather than taking the crop's edge for the road's.
    """
    records = []
    for lane in vec_map.lanes:
        records.append(
            {
                "id": lane.id,
                "center": lane.center.points[:, :2],
                "left": None if lane.left_edge is None else lane.left_edge.points[:, :2],
                "right": None if lane.right_edge is None else lane.right_edge.points[:, :2],
                "next": set(lane.next_lanes),
                "prev": set(lane.prev_lanes),
                "left_adj": set(lane.adj_lanes_left),
                "right_adj": set(lane.adj_lanes_right),
            }
        )
    by_id = {r["id"]: r for r in records}
    for ref in dropped:
        by_id[ref.lane_id][_RECORD_KEY[ref.attr]].add(ref.ref)
    return build_lane_graph(records)
