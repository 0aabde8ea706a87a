"""Checks that start from the paper's printed numbers and arrive at other numbers the paper prints.

Every constant below is copied from the paper (Naumann et al., CVPRW 2025): Table 1 (targets, hours),
Table 3 (M2 on normalised FDE), appendix Table 4 (M2 on 5-8 points, extrapolation loss), §5.1 (m = 2,
ℓ = 13) and the appendix's 24 h on 8 A100 for the 8192-h run. Nothing here is fitted to our own output.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from e2e_scale.laws import get
from e2e_scale.laws.analyses import ProtocolSettings, run_protocol
from e2e_scale.laws.analyses.points import rmse
from e2e_scale.laws.bootstrap import BootstrapSpec
from e2e_scale.laws.data import build_curves, validate_points
from e2e_scale.training import schedule

LADDER = 16.0 * 2.0 ** np.arange(10)  # the paper's 16 ... 8192 h
#: Table 1, all actions [M2]: target FDE at 4096 and 8192 h, and the hours the paper's law predicts
TABLE1_TARGETS = np.array([0.936, 0.912])
TABLE1_PRED_HOURS = (2593.0, 4793.0)
#: appendix Table 4: (beta, c, eps_inf) of M2 on the first k points, and its extrapolation loss
TABLE4 = {
    5: ((2.1837, -0.1274, 0.0000), 0.2002),
    6: ((1.9010, -0.3319, 0.7917), 0.0244),
    7: ((1.8594, -0.3133, 0.7663), 0.0338),
    8: ((1.9488, -0.3486, 0.8103), 0.0179),
}
#: Table 3: M2 on FDE divided by its maximum, all ten rungs
TABLE3_FDE = {"beta": 1.358, "c": -0.396, "eps_inf": 0.543}
#: §6.2.1: extra hours over 8192 h for a 1 / 3 / 5 % lower FDE ("approximately", "around", "273,000")
EXTRA_HOURS = {1.0: 4000.0, 3.0: 29000.0, 5.0: 273000.0}
#: the measured deviation of Table 3's printed parameters from those hours: +5.56 %, +2.77 %, +5.95 %
EXTRA_HOURS_DEVIATION = {1.0: 0.0556, 3.0: 0.0277, 5.0: 0.0595}


def _m2(params: tuple[float, float, float]) -> np.ndarray:
    beta, c, eps_inf = params
    return get("M2").theta({"beta": beta, "c": c, "eps_inf": eps_inf})


def test_table1_hours_from_the_papers_8_point_law():
    """Table 1 was predicted by the law fitted on 16-2048 h: Table 4's 8-point row."""
    hours = get("M2").invert(_m2(TABLE4[8][0]), TABLE1_TARGETS)
    # the printed parameters (4 decimals) give 2,600 h and 4,774 h: within 0.5 % of the paper's
    for got, paper in zip(hours, TABLE1_PRED_HOURS, strict=True):
        assert got == pytest.approx(paper, rel=0.005)
    assert np.all(hours < [4096.0, 8192.0])  # the paper's ↓: optimistic


@pytest.mark.parametrize("k", sorted(TABLE4))
def test_table4_loss_column_is_the_rmse_at_the_table1_targets(k):
    """Every row of the loss column is the RMSE of that row's law at 4096 and 8192 h, not the MSE."""
    params, loss = TABLE4[k]
    pred = get("M2").predict(_m2(params), np.array([4096.0, 8192.0]))
    assert float(rmse(pred, TABLE1_TARGETS)) == pytest.approx(loss, abs=6e-5)  # 4 printed decimals
    if k == 8:  # the arithmetic: MSE 0.00032, RMSE 0.0179
        mse = float(np.mean((pred - TABLE1_TARGETS) ** 2))
        assert mse == pytest.approx(0.00032, abs=5e-6) and mse != pytest.approx(loss, abs=1e-3)


def test_points_step_reports_the_papers_8_point_loss():
    """The protocol's points step, on a curve through the paper's 8-point law and Table 1's targets."""
    fde = np.concatenate([get("M2").predict(_m2(TABLE4[8][0]), LADDER[:8]), TABLE1_TARGETS])
    curves, _ = build_curves(validate_points(pd.DataFrame({"hours": LADDER, "value": fde})))
    settings = ProtocolSettings(bootstrap=BootstrapSpec(replicates=0))
    pts = run_protocol(curves, settings, progress=False).tables["points"].set_index("n_points")
    row = pts.loc[8]
    assert row["test_hours"] == "4096/8192"  # every k is scored on the paper's two held-out rungs
    assert row["beta"] == pytest.approx(1.9488, rel=2e-3) and row["eps_inf"] == pytest.approx(
        0.8103, rel=2e-3
    )
    assert row["extrapolation_rmse"] == pytest.approx(0.0179, abs=1e-4)
    assert set(pts["test_hours"]) == {"4096/8192"}


def test_extrapolation_hours_from_table3():
    """§6.2.1's extra hours from Table 3's FDE law, improvements relative to its value at 8192 h.

    The printed parameters give 4,222 h, 29,802 h and 289,252 h; the paper prints ~4,000, ~29,000 and
    273,000 h (its unrounded parameters are not published; 3 decimals move the 5 % figure by several %).
    The test states that deviation: each figure is the paper's times (1 + the measured deviation), to
    0.05 percentage points, so a change in the law's inversion shows even where it stays near the paper.
    """
    m2 = get("M2")
    theta = m2.theta(TABLE3_FDE)
    base = m2.predict(theta, np.array([8192.0]))[0]
    pct = np.array(sorted(EXTRA_HOURS))
    extra = m2.invert(theta, base * (1.0 - pct / 100.0)) - 8192.0
    for p, got in zip(pct, extra, strict=True):
        # the measured deviation against the paper's printed hours, not a tolerance that swallows it
        assert got / EXTRA_HOURS[p] - 1.0 == pytest.approx(EXTRA_HOURS_DEVIATION[p], abs=5e-4), p
    assert extra[2] == pytest.approx(289_252, rel=1e-3)  # what the printed parameters give for 5 %


def test_figure3_gpu_hours_between_schedules_from_the_papers_epoch_formula():
    """Figure 3 compares the three schedules; from m = 2, ℓ = 13 and the 16-8192 h ladder alone.

    The paper prints no GPU-hours figure for the sweep and no throughput, so its 24 h on 8 A100 for the
    8192-h run cannot be derived here without assuming it (a wall-time check would be circular); the
    checks are the ones its formula decides whatever the throughput: the 16-h run's m (1 + ℓ - k) = 20
    epochs and the 8192-h run's 2, the sweep's Σ m (1 + ℓ - k) 2^k = 65,152 epoch-hours under the linear
    schedule against 20 × 16,368 = 327,360 under constant epochs (5.02×) and 10 × 2 × 8192 = 163,840 under
    constant compute (2.51×), and the linear sweep costing 65,152 / 16,384 = 3.98 times its largest run
    (with the paper's 24 h × 8 A100: about 764 GPU-hours).
    """
    m, ell, gpus = 2, 13, 8
    sizes = [2.0**k for k in range(4, ell + 1)]
    linear = sum(m * (1 + ell - k) * 2.0**k for k in range(4, ell + 1))
    assert linear == 65_152
    for samples_per_s in (500.0, 3_000.0):  # any: the ratios do not depend on it
        plan = schedule.compute_plan(sizes, 36000.0, m, samples_per_s, gpus)
        sweep = plan.groupby("schedule")["gpu_hours"].sum()
        assert sweep["constant_epochs"] / sweep["linear_decreasing"] == pytest.approx(20 * 16368 / linear)
        assert sweep["constant_compute"] / sweep["linear_decreasing"] == pytest.approx(10 * 2 * 8192 / linear)
        runs = plan[plan.schedule == "linear_decreasing"].set_index("hours")
        assert runs.loc[16.0, "epochs"] == m * (1 + ell - 4) == 20 and runs.loc[8192.0, "epochs"] == 2
        top = runs.loc[8192.0, "gpu_hours"]
        assert sweep["linear_decreasing"] / top == pytest.approx(linear / (2 * 8192))
