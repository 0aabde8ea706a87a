"""Action input of the prediction module (paper §4.2): ``[D; A; Θ]`` as one float vector per sample."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

#: action names of the label contract -> index into the type one-hot (lane_keep: all zero)
ACTION_INDEX = {"lane_change_left": 0, "lane_change_right": 1, "turn": 2}
ACTIONS = ("lane_keep", "lane_change_left", "lane_change_right", "turn")


def distance_bin(distance_m: np.ndarray, edges_m: Sequence[float]) -> np.ndarray:
    """Index of the distance interval [edges[i], edges[i+1]) (last bin open-ended); -1 for NaN."""
    d = np.asarray(distance_m, dtype=float)
    idx = np.searchsorted(np.asarray(edges_m, dtype=float), d, side="right") - 1
    idx = np.clip(idx, 0, len(edges_m) - 1)
    return np.where(np.isfinite(d), idx, -1)


def encode_actions(
    action: Sequence[str], distance_m: np.ndarray, angle_deg: np.ndarray, edges_m: Sequence[float]
) -> np.ndarray:
    """(N, len(edges) + 3 + 2) float32: distance one-hot, type one-hot, [sin θ, cos θ].

    Lane keeping has an all-zero type and distance and θ = 0; NaN angles (lane keeping) count as 0.
    """
    action = np.asarray(action, dtype=object)
    n, nd = len(action), len(edges_m)
    out = np.zeros((n, nd + 5), dtype=np.float32)
    kind = np.array([ACTION_INDEX.get(a, -1) for a in action], dtype=np.int64)
    unknown = [a for a in set(action.tolist()) if a not in ACTIONS]
    if unknown:
        raise ValueError(f"unknown action(s) {sorted(unknown)}; known: {', '.join(ACTIONS)}")
    act = kind >= 0
    dist = np.where(act, distance_bin(distance_m, edges_m), -1)
    rows = np.arange(n)
    has_d = dist >= 0
    out[rows[has_d], dist[has_d]] = 1.0
    out[rows[act], nd + kind[act]] = 1.0
    theta = np.deg2rad(np.nan_to_num(np.where(act, np.asarray(angle_deg, dtype=float), 0.0)))
    out[:, nd + 3] = np.sin(theta)
    out[:, nd + 4] = np.cos(theta)
    return out
