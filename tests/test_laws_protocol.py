"""The protocol's fidelity fixes (#13): zero metrics, rungs by hours, the paper's tie rule, the reference
objective, and the settings that are the config schema."""

from __future__ import annotations

import dataclasses

import numpy as np
import pandas as pd
import pytest

from e2e_scale.config import FitLawsConfig
from e2e_scale.laws import fit, get
from e2e_scale.laws.analyses import ProtocolSettings, choose, run_protocol
from e2e_scale.laws.bootstrap import BootstrapSpec
from e2e_scale.laws.data import build_curves, validate_points
from e2e_scale.laws.reference import MARGIN
from e2e_scale.laws.synthetic import paper_like_points

HOURS = 16.0 * 2.0 ** np.arange(10)
NO_BOOT = ProtocolSettings(bootstrap=BootstrapSpec(replicates=0))


def _points(**kw) -> pd.DataFrame:
    kw = {"backbones": ("rn18",), "noise": 0.003, "seed": 5} | kw
    return validate_points(paper_like_points(**kw))


def test_a_zero_metric_skips_its_curve_and_the_others_are_fitted():
    pts = _points(metrics=("fde", "ade", "mr"), scenarios=("all", "lane_change"))
    zero = (pts["metric"] == "mr") & (pts["scenario"] == "lane_change") & (pts["hours"] == 4096)
    pts.loc[zero, "value"] = 0.0  # no miss at all in a small subset: real data, not an input error
    skipped: list[dict] = []
    curves, warnings = build_curves(pts, skipped)
    assert ("mr", "lane_change", "rn18", 1) not in curves and ("mr", "all", "rn18", 1) in curves
    (row,) = skipped
    assert row["step"] == "curve" and row["where"] == "mr/lane_change/rn18/1cam"
    assert "value 0 at 4096 h" in row["reason"] and any("value 0" in w for w in warnings)
    a = run_protocol(curves, NO_BOOT, progress=False)
    assert set(a.tables["table3"]["metric"]) == {"fde", "ade", "mr"}  # scenario 'all' still has MR
    assert set(a.tables["table2"]["scenario"]) == {"all", "lane_change"}
    with pytest.raises(ValueError, match="negative"):
        validate_points(pd.DataFrame({"hours": [16, 32, 64], "value": [1.0, -0.1, 0.9]}))


def test_a_missing_rung_is_named_and_never_shifts_the_selection():
    pts = _points(metrics=("fde",), scenarios=("all", "turning"))
    pts = pts[~((pts["scenario"] == "turning") & (pts["hours"] == 64.0))]  # one evaluate run missing
    curves, _ = build_curves(pts)
    a = run_protocol(curves, NO_BOOT, progress=False)
    sel = a.tables["selection"]
    assert set(sel["scenario"]) == {"all"}  # by position, turning would fit 16-1024 and score 2048-4096
    assert set(sel["fit_hours"]) == {"16-512"} and set(sel["val_hours"]) == {"1024-2048"}
    reasons = {(s["step"], s["where"]): s["reason"] for s in a.skipped}
    assert "no point at 64 h" in reasons[("selection", "rn18-1cam/turning")]
    assert "no point at 64 h" in reasons[("table1", "rn18-1cam/turning")]
    assert set(a.tables["table1"]["scenario"]) == {"all"}
    # the configured ladder counts even when no curve has a rung: fit on 16-512 needs 256 h
    short = dataclasses.replace(NO_BOOT, ladder_hours=tuple(HOURS))
    curves_all, _ = build_curves(pts[pts["hours"] != 256.0])
    b = run_protocol(curves_all, short, progress=False)
    assert b.tables["selection"].empty and "no point at 256 h" in b.skipped[0]["reason"]


def _rows(**mse: float) -> list[dict]:
    return [{"estimator": k, "n_params": get(k).n_params, "mse_val": v} for k, v in mse.items()]


def test_tie_rule_is_the_papers_lowest_mse_then_occam_only_among_ties():
    # the paper: M2 and M4 tie at the lowest MSE, Occam picks M2; M1 is clearly worse and is not chosen
    rows = _rows(M1=1.06e-3, M2=1.002e-3, M3=2.0e-3, M4=1.0e-3)
    assert choose(rows, ProtocolSettings().tie_tolerance)["estimator"] == "M2"
    assert choose(rows, 0.1)["estimator"] == "M1"  # the old 10 % "tie" took the pure power law
    assert choose(_rows(M1=2e-3, M2=1.05e-3, M3=2e-3, M4=1e-3), 0.01)["estimator"] == "M4"  # no tie
    assert choose(_rows(M1=1e-3, M2=1.2e-3, M3=2e-3, M4=1.3e-3), 0.01)["estimator"] == "M1"  # M1 best
    curves, _ = build_curves(_points(metrics=("fde",), scenarios=("all",)))
    a = run_protocol(curves, NO_BOOT, progress=False)
    assert "Occam" in a.summary["selection_rule"] and "1%" in a.summary["selection_rule"]


KNOWN = {
    "M2": {"beta": 1.9488, "c": -0.3486, "eps_inf": 0.8103},
    "M4": {"beta": 50.0, "c": -1.0, "eps_inf": 0.5, "eps_0": 1.5, "alpha": 1.0},
}


@pytest.mark.parametrize("name", sorted(KNOWN))
def test_both_objectives_recover_known_parameters(name):
    est = get(name)
    truth = KNOWN[name]
    y = est.predict(est.theta(truth), HOURS) * np.exp(np.random.default_rng(1).normal(0.0, 0.001, HOURS.size))
    tol = 0.15 if name == "M4" else 0.02  # M4's beta and alpha trade off; M2 is well identified
    fits = {obj: fit(name, HOURS, y, objective=obj) for obj in ("log", "reference")}
    for obj, law in fits.items():
        assert law.objective == obj
        for k, v in truth.items():
            assert law.params[k] == pytest.approx(v, rel=tol), (obj, k, law.params)
    ref = fits["reference"].params
    assert ref["eps_inf"] <= y.min() - MARGIN + 1e-12  # the reference's projection
    if name == "M4":
        assert ref["eps_0"] >= y.max() + MARGIN - 1e-12
    assert fits["reference"].params != fits["log"].params  # a different objective, a different optimum


def test_reference_objective_differs_where_a_point_sits_near_the_floor():
    """The reference weighs excess error: a low last point pulls eps_inf down far more than ours does."""
    m2 = get("M2")
    y = m2.predict(m2.theta(KNOWN["M2"]), HOURS)
    y[-1] = 0.8103 + 0.2 * (y[-1] - 0.8103)  # the largest rung falls to 20 % of its excess error
    log_fit, ref_fit = (fit("M2", HOURS, y, objective=o) for o in ("log", "reference"))
    assert ref_fit.params["eps_inf"] < log_fit.params["eps_inf"]
    assert ref_fit.diagnostics.rmsle > log_fit.diagnostics.rmsle  # ours minimises exactly this


def test_protocol_runs_with_the_reference_objective_and_bootstraps_it():
    curves, _ = build_curves(_points(metrics=("fde",), scenarios=("all",)))
    settings = ProtocolSettings(objective="reference", bootstrap=BootstrapSpec(replicates=20))
    a = run_protocol(curves, settings, progress=False)
    t2 = a.tables["table2"].iloc[0]
    assert t2["estimator"] in {"M2", "M4", "M3", "M1"} and t2["beta_lo"] <= t2["beta"] <= t2["beta_hi"]
    assert a.summary["objective"] == "reference"
    with pytest.raises(ValueError, match="objective"):
        run_protocol(curves, ProtocolSettings(objective="mse"), progress=False)


def test_protocol_settings_are_the_config_schema_with_the_yaml_defaults():
    from hydra import compose, initialize_config_dir

    from e2e_scale.config import CONFIG_DIR, to_container

    assert issubclass(FitLawsConfig, ProtocolSettings)
    types = {f.name: f.type for f in dataclasses.fields(FitLawsConfig)}
    assert types["bootstrap"] in ("BootstrapSpec", BootstrapSpec)
    with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3"):
        cfg = compose(config_name="fit-laws", overrides=["profile=paper"])  # the demo has 300 replicates
    from_yaml = ProtocolSettings.from_mapping(to_container(cfg.fit_laws))
    assert from_yaml == ProtocolSettings().canonical()  # the YAML repeats the schema's defaults, no drift


def test_a_short_ladder_keeps_its_two_scored_rungs_when_told_else_falls_back():
    pts = _points(metrics=("fde",), scenarios=("all",))
    pts = pts[pts["hours"] <= 1024.0]  # 7 rungs: fewer than the paper's 6 + 2
    curves, _ = build_curves(pts)
    shrink = dataclasses.replace(NO_BOOT, short_ladder="shrink")
    a = run_protocol(curves, shrink, progress=False)
    sel = a.tables["selection"]
    assert set(sel["fit_hours"]) == {"16-256"} and set(sel["val_hours"]) == {"512-1024"}
    assert any("first 5 rungs instead of 6" in n for n in a.notes)
    assert not any(s["step"] == "selection" for s in a.skipped)
    b = run_protocol(curves, NO_BOOT, progress=False)  # the default: the paper's 6 + 2 or the fallback
    assert b.tables["selection"].empty
    (reason,) = (s["reason"] for s in b.skipped if s["step"] == "selection")
    assert "using the fallback estimator M2" in reason
    # too short to keep 3 fitting rungs: the fallback whatever the rule
    c = run_protocol(build_curves(pts[pts["hours"] <= 64.0])[0], shrink, progress=False)
    assert c.tables["selection"].empty
