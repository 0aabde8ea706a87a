"""The held-out test of plan-data's assumption: a curated rung against a natural-mix rung of equal hours.

Picks, from a finished study's train pool (read through the split, label, make-splits and plan-data
readers of the same overrides as the pipeline), the rung of ``--rung`` (the natural mix, the ladder's own)
and a curated rung of the same hours made of the clusters richest in ``--scenario``; writes the curated
rung's sessions to ``--out`` and prints, for both rungs, the action's hours and its FDE predicted by the
plan's model (the law at the action's own hours) and by the total-hours model. With ``--measured``
(the scenario's test FDE of each seed, e.g. ``--measured curated=1.61,1.58 natural=1.70,1.66``) it prints
each model's prediction error and whether it lies within the seeds' range.

Training the curated rung needs the train stage to read a rung table other than make-splits' own; that is
not wired, so the measurement is left to the user (train the sessions written to ``--out`` with more than
one seed, evaluate as the ladder is). Run:
    .venv/bin/python scripts/plan_data_check.py profile=demo paths.root=outputs pipeline.plan_data=true \
        --rung 4h --scenario turning --out outputs/curated_rung.csv
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np
import pandas as pd

from e2e_scale.laws.curate import curated_rung, prediction_error, rung_predictions
from e2e_scale.laws.plan import cluster_mix, laws_from_table
from e2e_scale.stages import registry
from e2e_scale.study import compose


def main(argv: list[str]) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rung", required=True, help="the natural rung's name, e.g. 4h")
    ap.add_argument("--scenario", default="turning")
    ap.add_argument("--out", default="curated_rung.csv")
    ap.add_argument("--measured", nargs="*", default=[], help="curated=v1,v2 natural=v1,v2 [m]")
    args, overrides = ap.parse_known_args(argv)
    cfg = compose(overrides, "plan-data")
    sc = args.scenario
    with registry.batch():
        split = registry.read("split", cfg, overrides)
        sessions = split.sessions()
        train_ids = sessions.loc[sessions["split"] == "train", "session_id"].tolist()
        labels = registry.read("label", cfg, overrides).labels(train_ids)
        natural = registry.read("make-splits", cfg, overrides).rung(args.rung)
        _, laws = laws_from_table(registry.read("plan-data", cfg, overrides).laws(), cfg.plan_data.group)
    pool = cluster_mix(labels, sessions, [sc])
    share = float(pool[sc].sum() / pool["hours"].sum())
    per_session = cluster_mix(labels, sessions.assign(cluster=sessions["session_id"]), [sc])
    session_share = (per_session.set_index("cluster")[sc] / per_session.set_index("cluster")["hours"]).fillna(
        0.0
    )
    nat_hours = float(natural["hours"].sum())
    nat_action = float((natural["hours"] * natural["session_id"].map(session_share).fillna(0.0)).sum())
    cur = curated_rung(sessions, labels, sc, nat_hours)
    cur.to_csv(args.out, index=False)
    law = laws[sc]
    rungs = {
        "natural": {"hours": nat_hours, "action_hours": nat_action},
        "curated": {"hours": float(cur["hours"].sum()), "action_hours": float(cur[sc].sum())},
    }
    for r in rungs.values():
        r["predicted"] = rung_predictions(law, r["hours"], r["action_hours"], share)
    measured = dict(m.split("=", 1) for m in args.measured)
    for name, values in measured.items():
        seeds = np.array([float(v) for v in values.split(",")])
        rungs[name]["measured"] = {k: prediction_error(seeds, v) for k, v in rungs[name]["predicted"].items()}
    doc = {"scenario": sc, "pool_share": share, "curated_rung": args.out, "rungs": rungs}
    if not measured:
        doc["measured"] = "not measured: train the curated rung's sessions with >1 seed and pass --measured"
    print(json.dumps(doc, indent=2))
    print(pd.DataFrame({k: {**v, **v["predicted"]} for k, v in rungs.items()}).T.drop(columns="predicted"))
    return doc


if __name__ == "__main__":
    main(sys.argv[1:])
