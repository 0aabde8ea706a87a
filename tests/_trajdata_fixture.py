"""The INTERACTION fixture for `format=trajdata` tests: the Lanelet2 project's Karlsruhe map re-projected to
INTERACTION's anonymised origin, and 4 s cases of cars driving its lanelet routes (test_import_trajdata.py's
module docstring describes the layout)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

REPO = Path(__file__).resolve().parents[1]
SHARED_MAP = REPO.parent / "shared" / "data" / "lanelet2" / "mapping_example.osm"
LOCATION = "DEU_Roundabout_OF"  # a location trajdata's INTERACTION reader knows (its map names are fixed)
DT = 0.1  # INTERACTION's 10 Hz
FRAMES = 40  # a train/val case: 4 s
ORIGIN = (49.005, 8.418)  # the place the map shows (Karlsruhe), given as format.origin_lat/lon
KARLSRUHE = (49.0, 8.42)  # the projection origin used to re-project the shared map


def _routes(lanelet_map, n: int, length_m: float) -> list[np.ndarray]:
    """Up to ``n`` centre-line routes of at least ``length_m`` through successors of the routing graph."""
    import lanelet2

    rules = lanelet2.traffic_rules.create(
        lanelet2.traffic_rules.Locations.Germany, lanelet2.traffic_rules.Participants.Vehicle
    )
    graph = lanelet2.routing.RoutingGraph(lanelet_map, rules)
    routes = []
    for ll in sorted(lanelet_map.laneletLayer, key=lambda lanelet: lanelet.id):
        pts, cur, seen = [], ll, set()
        while cur is not None and cur.id not in seen:
            seen.add(cur.id)
            pts += [(p.x, p.y) for p in cur.centerline][1 if pts else 0 :]
            path = np.asarray(pts)
            if len(path) > 1 and np.hypot(*np.diff(path, axis=0).T).sum() >= length_m:
                routes.append(path)
                break
            nxt = sorted(graph.following(cur), key=lambda lanelet: lanelet.id)
            cur = nxt[0] if nxt else None
        if len(routes) == n:
            break
    assert routes, f"the map has no route of {length_m} m"
    return routes


def _drive(path: np.ndarray, speed: float, frames: int) -> pd.DataFrame:
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(path, axis=0).T))])
    at = np.arange(frames) * DT * speed
    x, y = np.interp(at, s, path[:, 0]), np.interp(at, s, path[:, 1])
    vx, vy = np.gradient(x, DT), np.gradient(y, DT)
    return pd.DataFrame({"x": x, "y": y, "vx": vx, "vy": vy, "psi_rad": np.arctan2(vy, vx)})


def write_interaction(folder: Path, cases: dict[str, int] | None = None) -> Path:
    """INTERACTION-DR-multi in its layout: the map and ``cases`` 4 s cases per split (3 train, 1 val)."""
    import lanelet2
    from lanelet2.io import Origin
    from lanelet2.projection import UtmProjector

    cases = cases or {"train": 3, "val": 1}
    lanelet_map = lanelet2.io.load(str(SHARED_MAP), UtmProjector(Origin(*KARLSRUHE)))
    (folder / "maps").mkdir(parents=True, exist_ok=True)
    lanelet2.io.write(
        str(folder / "maps" / f"DR_{LOCATION}.osm"), lanelet_map, UtmProjector(Origin(0.0, 0.0))
    )
    routes = _routes(lanelet_map, 3 * sum(cases.values()), length_m=45.0)
    k = 0
    for split, n in cases.items():
        rows = []
        for case in range(1, n + 1):
            for track in range(1, 6):
                if track <= 3:
                    route = routes[k % len(routes)]  # the benchmark's larger fixtures reuse routes
                    drive, kind, frames = _drive(route, 8.0 + track, FRAMES), "car", FRAMES
                    k += 1
                elif track == 4:  # seen for 0.7 s only
                    drive, kind, frames = _drive(route, 5.0, 8), "car", 8
                else:  # beside the last car's route
                    drive, kind, frames = _drive(route + 3.0, 1.4, FRAMES), "pedestrian/bicycle", FRAMES
                drive.insert(0, "agent_type", kind)
                drive.insert(0, "timestamp_ms", (np.arange(frames) + 1) * 100)
                drive.insert(0, "frame_id", np.arange(frames) + 1)
                drive.insert(0, "track_id", track)
                drive.insert(0, "case_id", float(case))  # INTERACTION writes case ids as floats
                drive["length"], drive["width"] = (4.5, 1.8) if kind == "car" else (0.5, 0.5)
                rows.append(drive)
        (folder / split).mkdir(exist_ok=True)
        pd.concat(rows).to_csv(folder / split / f"DR_{LOCATION}_{split}.csv", index=False)
    return folder


ARGS = ["format=trajdata", "format.dataset=interaction_multi"]
GEO = [f"format.origin_lat={ORIGIN[0]}", f"format.origin_lon={ORIGIN[1]}"]
