"""A four-arm urban junction of two lanes each way, as lane records that the dataset fixtures write in their
own documented layouts (tests/_av2_fixture.py: lane segments, the junction's flagged ``is_intersection``;
tests/_nuscenes_fixture.py: lanes and lane connectors with arcline paths and shared dividers;
tests/_commonroad_scenario.py: lanelets with same- and opposite-direction adjacency).

Each arm has an inner (left) and an outer (right) lane each way, cut into ``pieces`` lanes along the arm; from
the inner lane a left turn and a straight way cross the junction box, from the outer lane a right turn and a
straight way (the movements of the urban intersections of those datasets: turn connectors overlapping in the
box, neighbours on the arms, the inner lanes' oncoming lane across the centre divider). Turns are quarter
circles from the stop line to the exit lane.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

LANE_W = 3.5  # [m]


@dataclass
class JunctionLane:
    """One lane or connector of the junction, in the junction's frame [m]."""

    id: str
    p0: np.ndarray  # start
    h0: float  # heading at the start [rad]
    p1: np.ndarray  # end
    h1: float  # heading at the end [rad]
    center: np.ndarray  # (N, 2)
    connector: bool = False
    turn: str = ""  # connectors: "L", "R" or "S"
    next: list[str] = field(default_factory=list)
    prev: list[str] = field(default_factory=list)
    left: str | None = None  # same-direction neighbour on the left
    right: str | None = None
    oncoming: str | None = None  # the opposite-direction lane across the centre divider (inner lanes)


def _line(p0: np.ndarray, p1: np.ndarray, n: int) -> np.ndarray:
    u = np.linspace(0.0, 1.0, n)[:, None]
    return (1 - u) * p0 + u * p1


def quarter_circle(p0: np.ndarray, h0: float, p1: np.ndarray, n: int = 20) -> tuple[np.ndarray, float, int]:
    """The quarter circle from ``p0`` (heading ``h0``) to ``p1``: (points, radius, +1 left / -1 right)."""
    left = np.array([-np.sin(h0), np.cos(h0)])
    side = 1 if float(np.dot(p1 - p0, left)) > 0 else -1
    radius = float(np.linalg.norm(p1 - p0)) / np.sqrt(2.0)
    centre = p0 + side * radius * left
    a0 = np.arctan2(*(p0 - centre)[::-1])
    a = a0 + side * np.linspace(0.0, np.pi / 2, n)
    return centre + radius * np.column_stack([np.cos(a), np.sin(a)]), radius, side


def four_arm(
    origin: tuple[float, float] = (0.0, 0.0), box_m: float = 12.0, arm_m: float = 90.0, pieces: int = 1
) -> list[JunctionLane]:
    """The junction's lanes around ``origin``: arms ``arm_m`` long from the box's edge ``box_m`` off the
    centre, each lane cut into ``pieces``; ids ``i<arm><k>p<j>`` (towards the centre), ``o<arm><k>p<j>``
    (away from it; arm 0 east, 1 north, 2 west, 3 south; k 1 inner, 2 outer; j along the driving
    direction) and ``c<arm><k><L|R|S>`` (connectors)."""
    o = np.asarray(origin, float)
    lanes: dict[str, JunctionLane] = {}
    cuts = np.linspace(box_m, box_m + arm_m, pieces + 1)
    last = pieces - 1
    for arm in range(4):
        h_out = arm * np.pi / 2
        u = np.array([np.cos(h_out), np.sin(h_out)])
        r = np.array([np.sin(h_out), -np.cos(h_out)])  # to the right, driving away
        for k in (1, 2):
            off = (k - 0.5) * LANE_W
            for j in range(pieces):
                a, b = o + cuts[j] * u + off * r, o + cuts[j + 1] * u + off * r
                lanes[f"o{arm}{k}p{j}"] = JunctionLane(f"o{arm}{k}p{j}", a, h_out, b, h_out, _line(a, b, 12))
                far, near = cuts[pieces - j], cuts[pieces - j - 1]
                a, b = o + far * u - off * r, o + near * u - off * r
                h_in = h_out + np.pi
                lanes[f"i{arm}{k}p{j}"] = JunctionLane(f"i{arm}{k}p{j}", a, h_in, b, h_in, _line(a, b, 12))
        for j in range(pieces):
            for d in "io":
                inner, outer = lanes[f"{d}{arm}1p{j}"], lanes[f"{d}{arm}2p{j}"]
                inner.right, outer.left = outer.id, inner.id
                if j + 1 < pieces:
                    for k in (1, 2):
                        lanes[f"{d}{arm}{k}p{j}"].next.append(f"{d}{arm}{k}p{j + 1}")
                        lanes[f"{d}{arm}{k}p{j + 1}"].prev.append(f"{d}{arm}{k}p{j}")
            lanes[f"i{arm}1p{j}"].oncoming = f"o{arm}1p{last - j}"
            lanes[f"o{arm}1p{last - j}"].oncoming = f"i{arm}1p{j}"
    for arm in range(4):
        for k, moves in (
            (1, (("L", (arm + 3) % 4), ("S", (arm + 2) % 4))),
            (2, (("R", (arm + 1) % 4), ("S", (arm + 2) % 4))),
        ):
            src = lanes[f"i{arm}{k}p{last}"]
            for name, to in moves:
                dst = lanes[f"o{to}{k}p0"]
                if name == "S":
                    center = _line(src.p1, dst.p0, 12)
                else:
                    center = quarter_circle(src.p1, src.h1, dst.p0)[0]
                cid = f"c{arm}{k}{name}"
                lanes[cid] = JunctionLane(
                    cid, src.p1, src.h1, dst.p0, dst.h0, center, True, name, [dst.id], [src.id]
                )
                src.next.append(cid)
                dst.prev.append(cid)
    return list(lanes.values())


def bounds(center: np.ndarray, half: float = 0.5 * LANE_W) -> tuple[np.ndarray, np.ndarray]:
    """Left and right edges ``half`` off a centre line."""
    d = np.gradient(center, axis=0)
    normal = np.column_stack([-d[:, 1], d[:, 0]]) / np.hypot(d[:, 0], d[:, 1])[:, None]
    return center + half * normal, center - half * normal
