"""Labels where real drivers turn: recall and precision per action on driver-model drives.

Drives of :mod:`e2e_scale.labeling.drivers` on the Karlsruhe Lanelet2 map
(../shared/data/lanelet2/mapping_example.osm), on the four-arm junction of two lanes each way
(``drivers.urban_intersection``) and on the AV2, nuScenes and CommonRoad fixture maps with a four-arm
junction in each dataset's own layout (tests/_junction_maps.py: written by the tests' fixture writers,
imported with each format's ``convert``, read back by the labeler's map reader): corner cutting and wide
turns 3-4 m off the connector at its apex, turns into the lane beside the mapped one, 2-4 s waits at the
stop line, 4-8 s (15-40 m) tracks, straight drives through the junctions and lane changes near them, each
with its ground truth. Printed per map and seed, and per map over the seeds: per action the share of true
actions found (turns within 10 deg of the true angle, lane changes to the right side) and the share of
voted actions that are true; of the true turns given a voted turn in place, the share with the right side
and the share within 10 deg; the share of straight drives given a turn, the labelled share of the states
with the horizon's future, and per behaviour the turns missed.
Targets: >= 95 % of turns and lane changes found, <= 1 % of straight drives with a turn, >= 90 % labelled.

    .venv/bin/python benchmarks/label_real.py [--drives N] [--seeds 1 2 3] [--maps av2 nuscenes ...]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

from e2e_scale.labeling import drive_check, drivers, lanelet2
from e2e_scale.labeling.graph import lane_graph_from_vector_map
from e2e_scale.labeling.params import LEFT, RIGHT, TURN, LabelParams

REPO = Path(__file__).resolve().parents[1]
OSM = REPO.parent / "shared" / "data" / "lanelet2" / "mapping_example.osm"
sys.path.insert(0, str(REPO / "tests"))  # the fixtures' writers
MAPS = ("karlsruhe", "four-arm", "av2", "nuscenes", "commonroad")
BEHAVIOURS = ("cut", "wide", "adjacent_lane", "wait", "short")  # the driver models' behaviour tags


def report(name: str, rows: pd.DataFrame, seconds: float | None = None) -> dict:
    s = drive_check.summary(rows)
    found = sum(rows[f"found_{a}"].sum() for a in (TURN, LEFT, RIGHT))
    true = sum(rows[f"true_{a}"].sum() for a in (TURN, LEFT, RIGHT))
    s["recall_actions"] = found / max(true, 1)
    per = " | ".join(
        f"{a}: recall {s[f'recall_{a}']:.1%} precision {s[f'precision_{a}']:.1%} ({s[f'true_{a}']} true)"
        for a in (TURN, LEFT, RIGHT)
    )
    took = "" if seconds is None else f" in {seconds:.1f} s"
    print(f"{name}: {len(rows)} drives{took} | {per}")
    print(
        f"    turns and lane changes found {s['recall_actions']:.1%}; of {s['turns_placed']} turns given a "
        f"turn in place: right side {s['turn_side_ok']:.1%}, within 10 deg {s['turn_angle_ok']:.1%}; "
        f"straight drives with a turn {s['false_turn_rate']:.1%} of {s['straight_drives']}; labelled share "
        f"of states with 3 s of future {s['labelled_share']:.1%}"
    )
    tags = rows["behaviours"].str.replace(r"_[0-9.]+[ms]", "", regex=True).str.split(",")
    by = []
    for tag in BEHAVIOURS:
        has = tags.apply(lambda t, tag=tag: tag in t) & (rows["true_turn"] > 0)
        if has.any():
            by.append(f"{tag} {rows.loc[has, 'found_turn'].sum() / rows.loc[has, 'true_turn'].sum():.1%}")
    print(f"    turns found by behaviour: {', '.join(by)}")
    missed = rows[rows["true_turn"] > rows["found_turn"]]
    if len(missed):
        kinds = missed["behaviours"].str.replace(r"_[0-9.]+[ms]", "", regex=True).value_counts()
        kinds = {k: int(v) for k, v in kinds.items()}
        print(f"    turns missed by behaviour: {kinds}")
    return s


def lane_graphs(names: list[str], folder: Path) -> dict:
    """The maps' lane graphs (a fixture map imported under ``folder``)."""
    from _junction_maps import lane_graph

    out = {}
    for name in names:
        if name == "four-arm":
            out[name] = drivers.urban_intersection()
        elif name == "karlsruhe":
            if OSM.is_file():
                out[name] = lane_graph_from_vector_map(lanelet2.vector_map(OSM)[0])
            else:
                print(f"karlsruhe: {OSM} absent, skipped")
        else:
            out[name] = lane_graph(name, folder / name)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--drives", type=int, default=300, help="drives per map and seed")
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--maps", nargs="+", default=list(MAPS), choices=MAPS)
    args = ap.parse_args()
    p = LabelParams()
    with tempfile.TemporaryDirectory() as tmp:
        maps = lane_graphs(args.maps, Path(tmp))
    totals = {}
    for name, g in maps.items():
        pooled = []
        for seed in args.seeds:
            drives = drivers.drives(g, args.drives, seed=seed)
            t0 = time.perf_counter()
            rows = drive_check.check_drives(g, drives, p)
            report(f"{name}, seed {seed}", rows, time.perf_counter() - t0)
            pooled.append(rows)
        totals[name] = report(f"{name}, seeds {args.seeds[0]}-{args.seeds[-1]}", pd.concat(pooled))
    print(
        "per map over the seeds (targets: found >= 95 %, straight drives with a turn <= 1 %, "
        "labelled >= 90 %):"
    )
    for name, s in totals.items():
        misses = [
            f"{what} {s[key]:.1%} < 95 %"
            for what, key in (("turns", "recall_turn"), ("turns and lane changes", "recall_actions"))
            if s[key] < 0.95
        ]
        misses += (
            [f"straight drives with a turn {s['false_turn_rate']:.1%}"] if s["false_turn_rate"] > 0.01 else []
        )
        misses += [f"labelled {s['labelled_share']:.1%} < 90 %"] if s["labelled_share"] < 0.90 else []
        print(
            f"    {name:<11} found {s['recall_actions']:6.1%}  turns {s['recall_turn']:6.1%} (precision "
            f"{s['precision_turn']:6.1%}, side {s['turn_side_ok']:6.1%}, angle {s['turn_angle_ok']:6.1%})  "
            f"lane changes L {s['recall_lane_change_left']:6.1%} R {s['recall_lane_change_right']:6.1%}  "
            f"straight with a turn {s['false_turn_rate']:5.1%}  labelled {s['labelled_share']:6.1%}  "
            f"{'MISSES: ' + '; '.join(misses) if misses else 'meets the targets'}"
        )
    worst = {
        k: float(np.nanmin([t[k] for t in totals.values()])) for k in ("recall_actions", "labelled_share")
    }
    worst["false_turn_rate"] = float(np.nanmax([t["false_turn_rate"] for t in totals.values()]))
    print(
        f"worst over maps: found {worst['recall_actions']:.1%} (target >= 95 %), straight drives "
        f"with a turn {worst['false_turn_rate']:.1%} (<= 1 %), labelled {worst['labelled_share']:.1%} "
        "(>= 90 %)"
    )


if __name__ == "__main__":
    main()
