"""The rules over M1-M4: ``fit("select" | "average", x, y)``, the averaged law's intervals, the benchmark."""

from __future__ import annotations

import numpy as np
import pytest

from e2e_scale.laws import benchmark, fit, get
from e2e_scale.laws.analyses import ProtocolSettings, run_protocol
from e2e_scale.laws.averaging import akaike_weights, choose
from e2e_scale.laws.bootstrap import BootstrapSpec, bootstrap_fit, interval
from e2e_scale.laws.data import build_curves, validate_points
from e2e_scale.laws.errors import LawInputError
from e2e_scale.laws.synthetic import paper_like_points

HOURS = 16.0 * 2.0 ** np.arange(8)


def _curve(name: str, params: dict[str, float], noise: float = 0.01, seed: int = 0) -> np.ndarray:
    est = get(name)
    clean = est.predict(est.theta(params), HOURS)
    return clean * np.exp(np.random.default_rng(seed).normal(0.0, noise, HOURS.size))


@pytest.fixture(scope="module")
def m2_average():
    y = _curve("M2", {"beta": 1.9488, "c": -0.3486, "eps_inf": 0.8103})
    return y, fit("average", HOURS, y)


def test_akaike_weights_follow_the_validation_error():
    w = akaike_weights(np.array([4e-4, 1e-4, np.nan, 1e-4]), 2)
    assert w.sum() == pytest.approx(1.0) and w[2] == 0.0  # a failed candidate weighs nothing
    assert w[1] == pytest.approx(w[3]) and w[0] == pytest.approx(w[1] / 4.0)  # msle^(-n/2), n = 2
    assert akaike_weights(np.array([1e-4, 4e-4]), 4)[1] == pytest.approx(1.0 / 17.0)  # (1/4)^2 = 1/16


def test_average_is_a_law_with_predict_and_invert(m2_average):
    y, avg = m2_average
    scores = {r["estimator"]: r for r in avg.selection["scores"]}
    assert avg.name == "average" and set(avg.params) == {"w_M1", "w_M2", "w_M3", "w_M4"}
    assert sum(avg.params.values()) == pytest.approx(1.0)
    assert [scores[k]["weight"] for k in scores] == pytest.approx([avg.params[f"w_{k}"] for k in scores])
    # the pure power law is M2 at eps_inf = 0 and M3 at gamma -> 0: scored, but left out of the average
    assert avg.params["w_M1"] == 0.0 and scores["M1"]["status"].startswith("not averaged: a special case")
    assert np.isfinite(scores["M1"]["mse_val"]) and "M1" not in avg.selection["fits"]
    # predict is the weighted log mean of the candidates refitted on every point
    fits = avg.selection["fits"]
    x = np.array([100.0, 4096.0])
    logmix = sum(avg.params[f"w_{k}"] * np.log(f.predict(x)) for k, f in fits.items())
    assert np.allclose(np.log(avg.predict(x)), logmix, rtol=0, atol=1e-12)
    assert avg.invert(float(avg.predict(3000.0))) == pytest.approx(3000.0, rel=1e-9)
    # the floor is the weighted geometric mean of the candidates' floors: below it, unreachable
    floors = {k: f.floor for k, f in fits.items()}
    assert avg.floor == pytest.approx(
        np.exp(sum(avg.params[f"w_{k}"] * np.log(v) for k, v in floors.items()))
    )
    assert np.isinf(avg.invert(0.99 * avg.floor)) and avg.invert(10.0 * y[0]) < HOURS[0]
    assert avg.diagnostics.rmsle < 0.02


def test_select_is_the_papers_rule_on_the_last_two_points(m2_average):
    y, avg = m2_average
    sel = fit("select", HOURS, y)
    scored = [r for r in sel.selection["scores"] if np.isfinite(r["mse_val"])]
    assert sel.name == choose(scored, 0.01)["estimator"] == sel.selection["chosen"]
    alone = fit(sel.name, HOURS, y)
    assert np.allclose(sel.theta, alone.theta)  # refitted on every point, as the single estimator
    # the paper's MSE scores are the average's first origin: fitted on 16-512 h, scored on 1024 and 2048 h
    avg_mse = {r["estimator"]: r["mse_val"] for r in avg.selection["scores"]}
    assert {r["estimator"]: r["mse_val"] for r in sel.selection["scores"]} == pytest.approx(avg_mse)
    with pytest.raises(LawInputError, match="needs 3 points to fit and 2 to score"):
        fit("average", HOURS[:4], y[:4])


def test_the_averages_bootstrap_refits_the_weights_too(m2_average):
    y, avg = m2_average
    bf = bootstrap_fit(avg, y[None], BootstrapSpec(replicates=40), np.random.default_rng(0))
    assert bf.n_ok >= 30
    w = np.stack([bf.params()[f"w_{k}"] for k in ("M1", "M2", "M3", "M4")], axis=1)
    assert np.allclose(w.sum(axis=1), 1.0) and np.ptp(w[:, 1]) > 0.05  # the choice itself varies
    hours = avg.estimator.invert(bf.good, np.array([float(avg.predict(4096.0))]))[:, 0]
    lo, hi = interval(hours, 0.9)
    assert lo < 4096.0 < hi


def test_the_protocol_runs_the_average_and_shows_the_weights():
    points = paper_like_points(backbones=("rn18",), metrics=("fde",), scenarios=("all",), seed=3)
    curves, _ = build_curves(validate_points(points))
    settings = ProtocolSettings(selection="average", bootstrap=BootstrapSpec(replicates=8))
    out = run_protocol(curves, settings, progress=False)
    sel = out.tables["selection"]
    assert sel["weight"].sum() == pytest.approx(1.0) and out.tables["table1"]["estimator"].eq("average").all()
    t2 = out.tables["table2"]
    assert t2["estimator"].tolist() == ["average"] and {"w_M2", "w_M2_lo", "w_M2_hi"} <= set(t2.columns)
    assert out.tables["extrapolation"]["extra_hours"].gt(0).all()
    assert "averaged in log space" in out.summary["selection_rule"]
    with pytest.raises(LawInputError, match="selection='best'"):
        ProtocolSettings(selection="best").check()


def test_the_benchmark_scores_each_rule_by_the_estimators_it_uses():
    """Two curves: select scores as the estimator it chose, always-M4 as M4, the average at most as its
    worst weighted candidate (RMSLE is convex in the log prediction); on the paper's curve, M2 recovers
    Table 4's 8-point law, whose log error at Table 1's measured FDE is computed here independently."""
    (m2,) = [
        c
        for c in benchmark.family_curves(noise=(0.01,), draws=1, seed=2, families=("M2",))
        if "#0 " in c.name
    ]
    (paper,) = benchmark.paper_curves()
    table = benchmark.run([m2, paper]).set_index("curve")
    for c in (m2, paper):
        row = table.loc[c.name]
        sel = fit("select", c.hours[:8], c.values[:8])
        avg = fit("average", c.hours[:8], c.values[:8])
        assert row["select"] == pytest.approx(row[sel.name]) and row["always-M4"] == row["M4"]
        used = [k for k, w in avg.params.items() if w > 0]
        assert row["average"] <= max(row[k.removeprefix("w_")] for k in used) + 1e-12
    law = get("M2").predict(get("M2").theta(benchmark.PAPER_M2_8), np.array([4096.0, 8192.0]))
    paper_m2 = float(np.sqrt(np.mean(np.log(law / np.array([0.936, 0.912])) ** 2)))
    assert table.loc[paper.name, "M2"] == pytest.approx(paper_m2, rel=1e-3) and paper_m2 == pytest.approx(
        0.0196, abs=1e-4
    )


@pytest.mark.slow
def test_on_a_benchmark_the_average_beats_select_and_always_m4():
    """Every family's parameter sets at the four noise levels, one draw each, and the paper's curve (37
    curves): the average's mean held-out RMSLE is at most the better of the paper's selection and
    always-M4. Fewer curves decide nothing: on 9 to 19 the winner varies with the draw
    (benchmarks/fit_laws.py measures 109 per seed)."""
    table = benchmark.run([*benchmark.family_curves(draws=1, seed=2), *benchmark.paper_curves()])
    assert len(table) == 37 and table[["select", "average", "always-M4"]].notna().all().all()
    mean = table[["select", "average", "always-M4"]].mean()
    assert mean["average"] <= min(mean["select"], mean["always-M4"]), mean.to_dict()
