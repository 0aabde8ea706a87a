"""The demo's sizing rule: predicted stage times from two probes, and what it shrinks in which order."""

from __future__ import annotations

import pytest

from e2e_scale.training import budget

SETTINGS = {
    "closed_loop.length_km": 1.0,
    "train.base_epochs": 2.0,
    "train.min_steps": 200,
    "world.hours": 10.0,
    "ladder.max_hours": 8.0,
}
REF = budget.Reference("ref", 100.0, 1.0, {"generate": 100.0, "train": 400.0, "closed-loop": 200.0})


def test_prediction_scales_model_and_scalar_stages_by_their_own_probe():
    # issue #17's slower machine: ~2.2x slower training (77 vs 173 samples/s), ~3x slower scalar code
    p = budget.predict(REF, train_samples_per_s=50.0, scalar_cpu_s=3.0)
    assert p == pytest.approx({"generate": 300.0, "train": 800.0, "closed-loop": 500.0})
    assert budget.predict(REF, 100.0, 1.0) == REF.stage_s  # the reference machine predicts itself


def test_within_budget_nothing_changes():
    s = budget.shrink(REF.stage_s, 700.0, SETTINGS)
    assert s.overrides == {} and s.holds and s.after_s == pytest.approx(700.0)


def test_a_little_over_shortens_the_closed_loop_only_and_exactly():
    s = budget.shrink(REF.stage_s, 600.0, SETTINGS)  # 100 s over, closed-loop 200 s
    assert s.overrides == {"closed_loop.length_km": 0.5} and s.after_s == pytest.approx(600.0) and s.holds


def test_then_steps_down_to_half_then_a_smaller_world_and_says_when_it_cannot_hold():
    p = budget.predict(REF, 50.0, 3.0)  # 1600 s predicted
    s = budget.shrink(p, 1000.0, SETTINGS)
    # closed-loop to its floor (0.25 km: 500 -> 125 s, 225 s still over), then steps x (1 - 225/800)
    assert s.overrides["closed_loop.length_km"] == budget.MIN_KM
    assert s.overrides["train.base_epochs"] == pytest.approx(2.0 * (1 - 225 / 800), abs=1e-3)
    assert "world.hours" not in s.overrides and s.after_s == pytest.approx(1000.0) and s.holds
    assert "train.min_epochs" not in s.overrides  # no epoch floor set: none invented
    floored = budget.shrink(p, 1000.0, {**SETTINGS, "train.min_epochs": 4.0})  # the demo's floor shrinks too
    assert floored.overrides["train.min_epochs"] == pytest.approx(4.0 * (1 - 225 / 800), abs=1e-3)
    tight = budget.shrink(p, 500.0, SETTINGS)
    assert tight.overrides["train.base_epochs"] == 2.0 * budget.MIN_STEP_SHARE
    assert tight.overrides["world.hours"] == 5.0 and tight.overrides["ladder.max_hours"] == 4.0
    # 125 (closed loop) + 800 * 0.5 * 0.5 (steps halved, top rung dropped) + 300 * 0.5 (scalar halved)
    assert tight.after_s == pytest.approx(125 + 200 + 150)
    assert tight.holds
    hopeless = budget.shrink(p, 100.0, SETTINGS)
    assert not hopeless.holds and len(hopeless.steps) == 3  # over at every floor: said, not hidden


def test_scalar_probe_measures_cpu_time():
    t = budget.scalar_probe(repeat=1)
    assert 0 < t < 30


def test_pipeline_applies_the_sizing_to_the_study_and_records_it(tmp_path, monkeypatch):
    import json

    from e2e_scale import study
    from e2e_scale.stages import pipeline
    from e2e_scale.stages.dag import study_steps

    cfg = study.compose(["profile=test", f"paths.root={tmp_path}"], "pipeline")
    p = budget.predict(REF, 50.0, 3.0)
    monkeypatch.setattr(budget, "size_for", lambda c, b: budget.shrink(p, b, SETTINGS))
    applied = pipeline.size_to_budget(cfg, 1000.0, ["profile=test"])
    assert "closed_loop.length_km=0.25" in applied
    closed = [s for s in study_steps(cfg, applied) if s.stage == "closed-loop"]
    assert closed and all(float(s.cfg.closed_loop.length_km) == 0.25 for s in closed)  # every run of the grid
    doc = json.loads((tmp_path / ".sizing" / "pipeline.json").read_text())
    assert doc["budget_s"] == 1000.0 and doc["holds"] and doc["overrides"]["closed_loop.length_km"] == 0.25


def test_a_sized_root_keeps_its_decision_for_the_same_command(tmp_path, monkeypatch):
    """A resumed pipeline must find the artifacts it built: the same budget and command reuse the root's
    sizing without probing; another command is sized anew."""
    from e2e_scale import study
    from e2e_scale.stages import pipeline

    calls = []
    p = budget.predict(REF, 50.0, 3.0)

    def size_for(c, b):
        calls.append(b)
        return budget.shrink(p, b, SETTINGS)

    monkeypatch.setattr(budget, "size_for", size_for)
    command = ["profile=test", f"paths.root={tmp_path}"]
    first = pipeline.size_to_budget(study.compose(command, "pipeline"), 1000.0, command)
    p = budget.predict(REF, 500.0, 0.3)  # a quiet machine now: it would shrink nothing
    cfg = study.compose(command, "pipeline")
    assert pipeline.size_to_budget(cfg, 1000.0, command) == first and len(calls) == 1
    assert float(cfg.closed_loop.length_km) == 0.25
    assert (
        pipeline.size_to_budget(study.compose(command, "pipeline"), 1000.0, [*command, "seeds=[0,1]"]) == []
    )
    assert len(calls) == 2


def test_seeds_come_first_grown_where_they_fit_and_dropped_first_where_they_do_not():
    """A second seed repeats train, evaluate and closed-loop (600 of REF's 700 s): 1300 s for two."""
    two = {**SETTINGS, "seeds": [0], "budget_seeds": 2}
    fits = budget.shrink(REF.stage_s, 1300.0, two)
    assert fits.overrides == {"seeds": [0, 1]} and fits.holds and fits.after_s == pytest.approx(1300.0)
    assert "2 seeds a rung" in fits.steps[0]
    over = budget.shrink(REF.stage_s, 1299.0, two)  # one second short: one seed, the rest untouched
    assert over.overrides == {} and over.after_s == pytest.approx(700.0)
    assert over.steps == ["2 seeds a rung dropped to 1: 2 seeds predicted 1300 s, over the budget"]
    assert sum(over.predicted_s.values()) == pytest.approx(1300.0)  # the report's prediction: what was asked
    three = budget.shrink(REF.stage_s, 1500.0, {**two, "seeds": [4], "budget_seeds": 3})
    assert three.overrides["seeds"] == [4, 5] and "3 seeds a rung dropped to 2" in three.steps[1]
    # the study's own seeds are never cut: three given, a budget for one, the other steps shrink instead
    own = budget.shrink(REF.stage_s, 1300.0, {**two, "seeds": [0, 1, 2]})
    assert "seeds" not in own.overrides and own.overrides["closed_loop.length_km"] < 1.0


def test_the_budgets_seeds_reach_every_run_of_the_grid(tmp_path, monkeypatch):
    from e2e_scale import study
    from e2e_scale.stages import pipeline
    from e2e_scale.stages.dag import study_steps

    cfg = study.compose(["profile=test", f"paths.root={tmp_path}"], "pipeline")
    monkeypatch.setattr(
        budget, "size_for", lambda c, b: budget.shrink(REF.stage_s, b, {**SETTINGS, "budget_seeds": 2})
    )
    applied = pipeline.size_to_budget(cfg, 1300.0, ["profile=test"])
    assert any(a.replace(" ", "") == "seeds=[0,1]" for a in applied)
    trained = {int(s.cfg.train.seed) for s in study_steps(cfg, applied) if s.stage == "train"}
    assert trained == {0, 1}
    fit = [s for s in study_steps(cfg, applied) if s.stage == "fit-laws"]
    assert fit and list(fit[0].cfg.fit_laws.seeds) == [0, 1]
