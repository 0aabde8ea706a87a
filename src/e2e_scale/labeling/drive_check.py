"""The labeler against the ground truth of driver-model drives (:mod:`e2e_scale.labeling.drivers`).

Per action: the share of true turns and lane changes found (a voted action of the same type within
``position_tol_m`` of the true place, a turn within ``angle_tol_deg`` of the true angle, a lane change
to the same side) and the share of voted actions that are true; of the true turns given a voted turn in
place, the share turning to the right side and the share within ``angle_tol_deg``; the share of straight
drives given a turn anywhere; and the labelled share of the states that have the horizon's future.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from e2e_scale.labeling.actions import label_session
from e2e_scale.labeling.drivers import Drive
from e2e_scale.labeling.graph import LaneGraph
from e2e_scale.labeling.params import LEFT, RIGHT, TURN, LabelParams

CHECKED = (TURN, LEFT, RIGHT)


def check_drive(
    g: LaneGraph, drive: Drive, p: LabelParams, position_tol_m: float = 15.0, angle_tol_deg: float = 10.0
) -> dict:
    """One drive labelled at every state: found and false actions, labelled states with future."""
    frames = np.arange(len(drive.t))
    table, voted, _ = label_session(g, drive.t, drive.x, drive.y, drive.heading, frames, p)
    d = table["driven_m"].to_numpy(float)
    row: dict = {"kind": drive.kind, "behaviours": ",".join(drive.behaviours)}
    used = np.zeros(len(voted), bool)
    for a in CHECKED:
        row[f"true_{a}"] = row[f"found_{a}"] = 0
    row["placed_turn"] = row["side_turn"] = 0
    for ev in drive.events:
        a = ev["action"]
        row[f"true_{a}"] += 1
        ok = (voted["action"].to_numpy() == a) & (
            np.abs(voted["position_m"].to_numpy() - d[ev["state"]]) <= position_tol_m
        )
        if a == TURN:
            angle = voted["angle_deg"].to_numpy(float)
            row["placed_turn"] += int(ok.any())
            row["side_turn"] += int((ok & (np.sign(angle) == np.sign(ev["angle_deg"]))).any())
            ok &= np.abs(angle - ev["angle_deg"]) <= angle_tol_deg
        ok &= ~used
        if ok.any():
            used[int(np.flatnonzero(ok)[0])] = True
            row[f"found_{a}"] += 1
    for a in CHECKED:
        row[f"voted_{a}"] = int((voted["action"].to_numpy() == a).sum()) if len(voted) else 0
        row[f"false_{a}"] = int(((voted["action"].to_numpy() == a) & ~used).sum()) if len(voted) else 0
    future = drive.t + p.horizon_s <= drive.t[-1] + 1e-6
    row["states_future"] = int(future.sum())
    row["labelled_future"] = int((future & (table["status"].to_numpy() == "labelled")).sum())
    reasons = table.loc[future & (table["status"].to_numpy() == "unlabelled"), "reason"]
    row["reasons"] = "; ".join(f"{r} x{n}" for r, n in reasons.value_counts().items())
    return row


def check_drives(g: LaneGraph, drives: list[Drive], p: LabelParams) -> pd.DataFrame:
    """:func:`check_drive` of every drive."""
    return pd.DataFrame([check_drive(g, dr, p) for dr in drives])


def summary(rows: pd.DataFrame) -> dict:
    """Recall and precision per action, the turns placed right with the right side and angle, the
    false-turn rate on straight drives, the labelled share."""
    out: dict = {}
    for a in CHECKED:
        true, found = rows[f"true_{a}"].sum(), rows[f"found_{a}"].sum()
        voted, false = rows[f"voted_{a}"].sum(), rows[f"false_{a}"].sum()
        out[f"recall_{a}"] = float(found / true) if true else float("nan")
        out[f"precision_{a}"] = float((voted - false) / voted) if voted else float("nan")
        out[f"true_{a}"] = int(true)
    placed = rows["placed_turn"].sum()
    out["turns_placed"] = int(placed)
    out["turn_side_ok"] = float(rows["side_turn"].sum() / placed) if placed else float("nan")
    out["turn_angle_ok"] = float(rows["found_turn"].sum() / placed) if placed else float("nan")
    straight = rows[rows["kind"] == "straight"]
    out["straight_drives"] = len(straight)
    out["false_turn_rate"] = float((straight["voted_turn"] > 0).mean()) if len(straight) else float("nan")
    n = rows["states_future"].sum()
    out["labelled_share"] = float(rows["labelled_future"].sum() / n) if n else float("nan")
    return out
