"""training/assess.py: a split's metrics with intervals, the model beside constant velocity, without disk."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from e2e_scale.training import assess, samples


def _table(n: int) -> pd.DataFrame:
    return pd.DataFrame(
        {
            "session_id": np.repeat(["a", "b", "c", "d"], n // 4),
            "state_index": np.arange(n),
            "timestamp_s": np.tile(np.arange(n // 4) * 2.0, 4),
            "action": "lane_keep",
            "speed_mps": np.full(n, 10.0),
            "road_type": "urban",
            "daylight": "day",
            "surface": "dry",
        }
    )


def test_a_perfect_prediction_beats_constant_velocity_on_a_turn_with_a_zero_interval():
    n = 40
    table = _table(n)
    t = samples.waypoint_times()
    # the true paths curve left; constant velocity goes straight at 10 m/s
    truth = np.stack([np.stack([10.0 * t, 0.3 * t**2], axis=1)] * n)
    spec = assess.IntervalSpec(level=0.9, replicates=50, block_s=4.0, seed=0)
    got = assess.assess_split("test", truth.copy(), truth, table, 2.0, spec)
    a, b = got.metrics["all"], got.baseline["all"]
    assert a["fde"] == pytest.approx(0.0) and a["fde_lo"] == pytest.approx(0.0) == a["fde_hi"]
    assert b["fde"] == pytest.approx(0.3 * t[-1] ** 2) and b["mr"] == 1.0
    assert got.blocks == 4 * 5 and len(got.errors) == n and set(got.errors["split"]) == {"test"}
    assert "FDE 0.000" in got.describe() and "constant velocity" in got.describe()
    head = assess.headline({"test": got.metrics}, {"test": got.baseline}, spec.level)
    assert head["test_fde"] == 0.0 and head["test_cv_mr"] == 1.0 and head["interval_level"] == 0.9


def test_the_interval_widens_with_the_spread_between_sessions():
    n = 40
    table = _table(n)
    t = samples.waypoint_times()
    truth = np.stack([np.stack([10.0 * t, 0.0 * t], axis=1)] * n)
    offset = np.repeat([0.0, 0.5, 1.0, 4.0], n // 4)[:, None, None] * np.array([0.0, 1.0])
    spec = assess.IntervalSpec(level=0.9, replicates=200, block_s=0.0, seed=1)
    got = assess.assess_split("val", truth + offset, truth, table, 2.0, spec)
    a = got.metrics["all"]
    assert a["fde_lo"] < a["fde"] < a["fde_hi"] and a["fde"] == pytest.approx(np.mean([0, 0.5, 1, 4]))
    assert spec.unit.startswith("single samples")
