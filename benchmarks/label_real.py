"""Labels where real drivers turn: recall and precision per action on driver-model drives.

Drives of :mod:`e2e_scale.labeling.drivers` on the Karlsruhe Lanelet2 map
(../shared/data/lanelet2/mapping_example.osm) and on the four-arm junction of two lanes each way: corner
cutting and wide turns 3-4 m off the connector at its apex, turns into the lane beside the mapped one,
2-4 s waits at the stop line, 4-8 s (15-40 m) tracks, straight drives through the junctions and lane
changes near them, each with its ground truth. Printed per map and seed: per action the share of true
actions found (turns within 10 deg of the true angle, lane changes to the right side) and the share of
voted actions that are true, the share of straight drives given a turn, the labelled share of the states
with the horizon's future, the unlabelled states' reason categories, and per behaviour the turns missed.
Targets: >= 95 % of turns and lane changes found, <= 1 % of straight drives with a turn, >= 90 % labelled.

    .venv/bin/python benchmarks/label_real.py [--drives N] [--seeds 1 2 3]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import pandas as pd

from e2e_scale.labeling import drive_check, drivers, lanelet2
from e2e_scale.labeling.graph import lane_graph_from_vector_map
from e2e_scale.labeling.params import LEFT, RIGHT, TURN, LabelParams

REPO = Path(__file__).resolve().parents[1]
OSM = REPO.parent / "shared" / "data" / "lanelet2" / "mapping_example.osm"


def report(name: str, rows: pd.DataFrame, seconds: float) -> dict:
    s = drive_check.summary(rows)
    found = sum(rows[f"found_{a}"].sum() for a in (TURN, LEFT, RIGHT))
    true = sum(rows[f"true_{a}"].sum() for a in (TURN, LEFT, RIGHT))
    s["recall_actions"] = found / max(true, 1)
    per = " | ".join(
        f"{a}: recall {s[f'recall_{a}']:.1%} precision {s[f'precision_{a}']:.1%} ({s[f'true_{a}']} true)"
        for a in (TURN, LEFT, RIGHT)
    )
    print(f"{name}: {len(rows)} drives in {seconds:.1f} s | {per}")
    print(
        f"    turns and lane changes found {s['recall_actions']:.1%}; straight drives with a turn "
        f"{s['false_turn_rate']:.1%} of {s['straight_drives']}; labelled share of states with 3 s of "
        f"future {s['labelled_share']:.1%}"
    )
    missed = rows[rows["true_turn"] > rows["found_turn"]]
    if len(missed):
        kinds = missed["behaviours"].str.replace(r"_[0-9.]+[ms]", "", regex=True).value_counts()
        print(f"    turns missed by behaviour: {dict(kinds)}")
    return s


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--drives", type=int, default=300, help="drives per map and seed")
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    args = ap.parse_args()
    p = LabelParams()
    maps = {"four-arm junction": drivers.urban_intersection()}
    if OSM.is_file():
        maps["lanelet2 Karlsruhe"] = lane_graph_from_vector_map(lanelet2.vector_map(OSM)[0])
    else:
        print(f"lanelet2: {OSM} absent, skipped")
    totals = []
    for name, g in maps.items():
        for seed in args.seeds:
            drives = drivers.drives(g, args.drives, seed=seed)
            t0 = time.perf_counter()
            rows = drive_check.check_drives(g, drives, p)
            totals.append(report(f"{name}, seed {seed}", rows, time.perf_counter() - t0))
    worst = {k: float(np.nanmin([t[k] for t in totals])) for k in ("recall_actions", "labelled_share")}
    worst["false_turn_rate"] = float(np.nanmax([t["false_turn_rate"] for t in totals]))
    print(
        f"worst over maps and seeds: found {worst['recall_actions']:.1%} (target >= 95 %), straight drives "
        f"with a turn {worst['false_turn_rate']:.1%} (<= 1 %), labelled {worst['labelled_share']:.1%} "
        "(>= 90 %)"
    )


if __name__ == "__main__":
    main()
