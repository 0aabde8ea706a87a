"""Scaling-law estimators, fitting, inversion and the paper's protocol, checked against the paper."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from scipy.optimize import brentq

from e2e_scale.laws import FitFailedError, LawInputError, fit, fitting, get
from e2e_scale.laws.analyses import ProtocolSettings, run_protocol
from e2e_scale.laws.bootstrap import BootstrapSpec, interval
from e2e_scale.laws.data import build_curves, validate_points
from e2e_scale.laws.estimators import solve_m4_u
from e2e_scale.laws.synthetic import paper_like_points
from e2e_scale.laws.tables import csv_ready, markdown

HOURS = 16.0 * 2.0 ** np.arange(10)  # 16 ... 8192 h
TABLE2 = {  # the paper's Table 2 (normalised FDE, all ten rungs)
    "lane_keeping": ("M2", {"beta": 1.422, "c": -0.413, "eps_inf": 0.5457}),
    "lane_change": ("M2", {"beta": 0.873, "c": -0.348, "eps_inf": 0.6444}),
    "turning": ("M3", {"beta": 1.365, "c": 0.110, "gamma": 0.0004}),
}
KNOWN = {  # one clear curve per estimator; M4 saturates at both ends within 16-8192 h
    "M1": {"beta": 2.0, "c": -0.2},
    "M2": {"beta": 1.9488, "c": -0.3486, "eps_inf": 0.8103},
    "M3": {"beta": 1.5, "c": 0.2, "gamma": 0.001},
    "M4": {"beta": 50.0, "c": -1.0, "eps_inf": 0.5, "eps_0": 1.5, "alpha": 1.0},
}


def _points(name: str, params: dict, noise: float, seed: int = 0) -> np.ndarray:
    est = get(name)
    rng = np.random.default_rng(seed)
    return est.predict(est.theta(params), HOURS) * np.exp(rng.normal(0.0, noise, HOURS.size))


@pytest.mark.parametrize("scenario", sorted(TABLE2))
def test_table2_parameters_are_recovered_by_the_matching_estimator(scenario):
    name, truth = TABLE2[scenario]
    law = fit(name, HOURS, _points(name, truth, noise=0.002))
    for k, v in truth.items():  # stated tolerance: 10 % on every parameter at 0.2 % noise
        assert law.params[k] == pytest.approx(v, rel=0.10), (k, law.params)
    assert law.diagnostics.rmsle < 0.004


@pytest.mark.parametrize("name", sorted(KNOWN))
def test_known_parameters_are_recovered(name):
    truth = KNOWN[name]
    law = fit(name, HOURS, _points(name, truth, noise=0.001, seed=1))
    tol = 0.15 if name == "M4" else 0.05  # M4's beta and alpha trade off; the rest are well identified
    for k, v in truth.items():
        assert law.params[k] == pytest.approx(v, rel=tol), (k, law.params)
    clean = get(name).predict(get(name).theta(truth), HOURS)
    assert np.max(np.abs(law.predict(HOURS) / clean - 1)) < 0.005  # the curve itself within 0.5 %
    assert law.diagnostics.n_converged >= 1 and law.diagnostics.n_starts >= law.diagnostics.n_polished


def test_inversion_reproduces_table1_from_the_table5_parameters():
    m2 = get("M2")
    theta = m2.theta({"beta": 1.9488, "c": -0.3486, "eps_inf": 0.8103})
    hours = m2.invert(theta, np.array([0.936, 0.912]))
    assert hours[0] == pytest.approx(2593, rel=0.02)  # paper: 2,593 h
    assert hours[1] == pytest.approx(4793, rel=0.02)  # paper: 4,793 h


def test_extra_hours_reproduce_the_papers_extrapolation_from_table3():
    m2 = get("M2")
    theta = m2.theta({"beta": 1.358, "c": -0.396, "eps_inf": 0.543})
    base = m2.predict(theta, np.array([8192.0]))[0]
    extra = m2.invert(theta, base * np.array([0.99, 0.97])) - 8192.0
    assert extra[0] == pytest.approx(4000, rel=0.10)  # paper: ~4,000 h for 1 %
    assert extra[1] == pytest.approx(29000, rel=0.05)  # paper: ~29,000 h for 3 %


def test_m4_prediction_matches_a_bracketed_scalar_root():
    p = KNOWN["M4"] | {"alpha": 2.5}
    est = get("M4")
    ours = est.predict(est.theta(p), np.array([1.0, 16.0, 300.0, 1e5]))
    for x, y in zip([1.0, 16.0, 300.0, 1e5], ours, strict=True):
        ref = brentq(
            lambda v, x=x: (v - p["eps_inf"]) / (p["eps_0"] - v) ** p["alpha"] - p["beta"] * x ** p["c"],
            p["eps_inf"] + 1e-14,
            p["eps_0"] - 1e-14,
            xtol=1e-14,
        )
        assert y == pytest.approx(ref, rel=1e-9)
    u = solve_m4_u(np.array([-500.0, 0.0, 3.0, 800.0]), np.array([0.01, 1.0, 7.0, 0.3]))
    g = u + (np.array([0.01, 1.0, 7.0, 0.3]) - 1) * np.logaddexp(0, u)
    assert np.allclose(g, [-500.0, 0.0, 3.0, 800.0], atol=1e-8)


@pytest.mark.parametrize("name", sorted(KNOWN))
def test_analytic_jacobian_matches_finite_differences(name):
    est = get(name)
    theta = est.theta(KNOWN[name])
    lx = np.log(HOURS)
    _, J = est.log_predict(theta, lx, jac=True)
    for i in range(theta.size):
        h = 1e-6 * max(1.0, abs(theta[i]))
        up, dn = theta.copy(), theta.copy()
        up[i] += h
        dn[i] -= h
        fd = (est.log_predict(up, lx)[0][0] - est.log_predict(dn, lx)[0][0]) / (2 * h)
        assert np.allclose(J[0, :, i], fd, atol=1e-6), (name, i)


def test_m4_beats_m1_on_a_curve_saturating_at_both_ends():
    y = _points("M4", KNOWN["M4"], noise=0.003, seed=2)
    assert fit("M4", HOURS, y).diagnostics.rmsle < 0.25 * fit("M1", HOURS, y).diagnostics.rmsle


def test_targets_below_the_floor_are_unreachable_not_numbers():
    law = fit("M2", HOURS, _points("M2", KNOWN["M2"], noise=0.002))
    assert not law.reachable(law.floor * 0.99) and math.isinf(law.invert(law.floor * 0.99))
    assert law.reachable(1.0) and law.invert(1.0) > 0
    m3 = get("M3")
    th = m3.theta(KNOWN["M3"])
    assert np.isinf(m3.invert(th, np.array([m3.floor(th) * 0.999]))[0])
    m4 = get("M4")
    th4 = m4.theta(KNOWN["M4"])
    assert m4.invert(th4, np.array([0.49, 1.6])).tolist() == [math.inf, 0.0]  # below eps_inf; above eps_0
    df = csv_ready(pd.DataFrame({"pred_hours": [1.0, math.inf]}))
    assert df["pred_hours"].tolist() == [1.0, "unreachable"]


def test_fit_roundtrip_predict_invert():
    law = fit("M3", HOURS, _points("M3", KNOWN["M3"], noise=0.002))
    assert law.invert(law.predict(1000.0)) == pytest.approx(1000.0, rel=1e-6)
    assert set(law.params) == {"beta", "c", "gamma"} and "M3" in repr(law)


@pytest.mark.parametrize(
    ("x", "y", "match"),
    [
        ([16, 32], [1.0, 0.9], "at least 3"),
        ([16, 32, 64], [1.0, np.nan, 0.8], "NaN"),
        ([16, 32, 64], [1.0, 0.0, 0.8], "<= 0"),
        ([16, 16, 32], [1.0, 1.1, 0.8], "at least 3"),
    ],
)
def test_bad_points_raise_one_clear_error(x, y, match):
    with pytest.raises(LawInputError, match=match):
        fit("M2", x, y)


def test_duplicate_hours_are_averaged_and_named():
    law = fit("M1", [16, 16, 32, 64], [1.0, 1.2, 0.9, 0.8])
    assert law.diagnostics.duplicates_averaged == [16.0]
    assert law.y[0] == pytest.approx(1.1)
    df = pd.DataFrame({"hours": [16, 16, 32, 64], "value": [1.0, 1.2, 0.9, 0.8]})
    curves, warnings = build_curves(validate_points(df))
    assert any("duplicate hours averaged" in w and "16 h (2 rows)" in w for w in warnings)
    assert curves[("fde", "all", "model", 1)].values[0] == pytest.approx(1.1)


def test_rising_curve_is_fitted_but_flagged():
    law = fit("M2", HOURS[:6], np.linspace(0.8, 1.0, 6))
    assert law.diagnostics.rising and math.isfinite(law.diagnostics.cost)


def test_validation_names_the_csv_lines():
    df = pd.DataFrame({"hours": [16, 32, 64], "value": [1.0, -1.0, 0.9]})
    with pytest.raises(LawInputError, match="CSV line 3"):
        validate_points(df, source="x.csv")
    with pytest.raises(LawInputError, match="missing column"):
        validate_points(pd.DataFrame({"hours": [1]}), source="x.csv")


def _curves(**kw):
    return build_curves(validate_points(paper_like_points(**kw)))[0]


def test_protocol_on_a_paper_like_ladder():
    curves = _curves(backbones=("rn18", "rn50"), metrics=("fde", "ade", "mr"), noise=0.003, seed=3)
    a = run_protocol(curves, ProtocolSettings(bootstrap=BootstrapSpec(replicates=40)), progress=False)
    sel = a.tables["selection"]
    assert set(sel["estimator"]) == {"M1", "M2", "M3", "M4"}
    assert sel.groupby(["group", "scenario"])["chosen"].sum().eq(1).all()  # one pick per scenario
    assert not sel[(sel["scenario"] == "all") & sel["chosen"]]["estimator"].eq("M1").any()
    t1 = a.tables["table1"]
    assert len(t1) == 2 * 4 * 2 and t1["actual_hours"].isin([4096.0, 8192.0]).all()
    assert t1["direction"].str.contains("optimistic|pessimistic|unreachable").all()
    t3 = a.tables["table3"]
    assert set(t3["metric"]) == {"fde", "ade", "mr"}
    fde = t3[(t3["group"] == "rn18-1cam") & (t3["metric"] == "fde")].iloc[0]
    assert fde["c"] == pytest.approx(-0.396, abs=0.08) and fde["eps_inf"] == pytest.approx(0.543, abs=0.05)
    ext = a.tables["extrapolation"]
    row = ext[(ext["group"] == "rn18-1cam") & (ext["scenario"] == "all")].set_index("improvement_pct")
    assert row.loc[1.0, "extra_hours"] < row.loc[3.0, "extra_hours"]  # more improvement costs more data
    assert row.loc[1.0, "lo"] <= row.loc[1.0, "extra_hours"] <= row.loc[1.0, "hi"]
    assert list(a.tables["points"].query("group == 'rn18-1cam' and scenario == 'all'")["n_points"]) == [
        5,
        6,
        7,
        8,
    ]
    ms = a.tables["model_size"].set_index("scenario")
    assert ms.loc["all", "reduction_pct"] == pytest.approx(63, abs=12)  # paper: ~3,000 h, a 63 % reduction
    assert ms.loc["lane_change", "reduction_pct"] == pytest.approx(78, abs=12)
    assert "rn18-1cam" in a.summary["groups"] and a.summary["groups"]["rn18-1cam"]["rungs"]["all"] == 10


def test_short_ladders_skip_steps_with_reasons_not_fake_numbers():
    curves = _curves(backbones=("rn18",), metrics=("fde",), hours=tuple(HOURS[:7]), noise=0.003)
    a = run_protocol(curves, ProtocolSettings(bootstrap=BootstrapSpec(replicates=0)), progress=False)
    steps = {s["step"] for s in a.skipped}
    assert {"selection", "table1", "points", "table3", "model_size", "cameras"} <= steps
    assert any("needs 8 rungs" in s["reason"] and "fallback" in s["reason"] for s in a.skipped)
    assert a.tables["table1"].empty and a.tables["selection"].empty
    assert set(a.tables["table2"]["estimator"]) == {"M2"}  # the fallback, stated in the skip reason
    assert sorted(set(a.tables["points"]["n_points"])) == [5, 6]


def test_an_estimator_failing_everywhere_is_reported_and_the_rest_run(monkeypatch):
    real = fitting.fit

    def failing(name, x, y, **kw):
        if name == "M4":
            raise FitFailedError("M4 did not converge from any of 27 starts (test)")
        return real(name, x, y, **kw)

    monkeypatch.setattr(fitting, "fit", failing)  # what fit() calls for one law
    curves = _curves(backbones=("rn18",), metrics=("fde",), scenarios=("all", "turning"), noise=0.003)
    a = run_protocol(curves, ProtocolSettings(bootstrap=BootstrapSpec(replicates=0)), progress=False)
    sel = a.tables["selection"]
    m4 = sel[sel["estimator"] == "M4"]
    assert len(m4) == 2 and m4["status"].str.startswith("failed").all() and not m4["chosen"].any()
    assert sel.groupby("scenario")["chosen"].sum().eq(1).all()
    assert any("M4 did not converge" in w for w in a.warnings)


def test_camera_comparison_with_seed_intervals():
    curves = _curves(backbones=("rn18",), metrics=("fde",), seeds=3, three_cameras=True, noise=0.002)
    a = run_protocol(curves, ProtocolSettings(bootstrap=BootstrapSpec(replicates=30)), progress=False)
    cams = a.tables["cameras"].set_index("scenario")
    assert cams.loc["lane_keeping", "improvement_pct"] == pytest.approx(0.0, abs=1.0)
    assert cams.loc["lane_change", "improvement_pct"] == pytest.approx(4.5, abs=1.0)
    assert cams.loc["turning", "lo"] < cams.loc["turning", "improvement_pct"] < cams.loc["turning", "hi"]


def test_interval_is_unbounded_when_replicates_find_targets_unreachable():
    lo, hi = interval(np.array([1.0, 2.0, 3.0] * 10 + [np.inf] * 5), 0.95)
    assert lo == 1.0 and math.isinf(hi)
    assert "| a |" in markdown(pd.DataFrame({"a": [1]}))
