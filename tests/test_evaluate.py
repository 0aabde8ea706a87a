"""Open-loop metrics on hand-made predictions, and train -> evaluate end to end on a generated world."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from hydra import compose, initialize_config_dir

from _train_helpers import TINY_ARGS as TINY
from _train_helpers import tiny_world
from e2e_scale.cli import main
from e2e_scale.config import CONFIG_DIR
from e2e_scale.stages import registry
from e2e_scale.training import metrics


def test_ade_fde_mr_on_hand_made_predictions():
    true = np.zeros((3, 15, 2))
    pred = np.zeros((3, 15, 2))
    pred[0, :, 0] = 1.0  # 1 m off everywhere
    pred[1, :, 1] = np.linspace(0.2, 3.0, 15)  # growing to 3 m: a miss
    pred[2, -1] = [1.2, 1.6]  # only the endpoint, 2.0 m: not a miss (> 2 m counts)
    m = metrics.summarize(metrics.displacement(pred, true))
    assert m["n"] == 3
    assert m["ade"] == pytest.approx((15 * 1.0 + np.linspace(0.2, 3.0, 15).sum() + 2.0) / 45)
    assert m["fde"] == pytest.approx((1.0 + 3.0 + 2.0) / 3)
    assert m["mr"] == pytest.approx(1 / 3)
    table = pd.DataFrame(
        {"action": ["lane_keep", "lane_change_left", "turn"], "road_type": ["urban"] * 2 + ["rural"]}
    )
    g = metrics.grouped_metrics(pred, true, table)
    assert g["by_action"]["lane_keeping"]["fde"] == pytest.approx(1.0)
    assert g["by_action"]["lane_change"]["mr"] == 1.0 and g["by_action"]["lane_change_right"]["n"] == 0
    assert g["by_odd"]["road_type"]["rural"]["fde"] == pytest.approx(2.0)
    rows = metrics.long_rows({"test": g}, {"hours": 16.0, "backbone": "rn18", "cameras": 1, "seed": 0})
    fde_all = [r for r in rows if r["scenario"] == "all" and r["metric"] == "fde"]
    assert fde_all[0]["value"] == pytest.approx(2.0) and fde_all[0]["hours"] == 16.0


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    yield from tiny_world(tmp_path_factory)


def test_train_then_evaluate_writes_metrics_with_hours(world, capsys):
    root, common = world
    args = [*common, *TINY, "train.max_steps=5"]
    assert main(["evaluate", *args]) == 3  # not built yet
    assert "e2e-scale train" in capsys.readouterr().err  # names the command that builds the missing run
    assert main(["train", *args]) == 0
    (run,) = (root / "train").glob("test-0.0625h-rn18-front-s0-*")
    manifest = json.loads((run / "manifest.json").read_text())
    assert manifest["summary"]["total_steps"] == 5 and manifest["counts"]["excluded_unlabelled"] > 0
    assert manifest["summary"]["epochs"] == 6  # m (1 + l - k): 2 (1 + log2 0.25 - log2 0.0625)
    steps = pd.read_csv(run / "steps.csv")
    assert list(steps.step) == list(range(5)) and steps.lr.iloc[0] == pytest.approx(0.001 * 8 / 1024)
    assert not list((root / "train").glob(".work-*"))  # checkpoints folded into the published run
    assert list((root / "frame-cache").glob("test-front-*/frames.npy"))
    frames = manifest["summary"]["frames"]  # the cache fits the budget; the figures that decided it
    assert frames["source"] == "cache" and frames["cache_gb"] <= frames["budget_gb"] and frames["ram_gb"] > 0
    assert main(["evaluate", *args]) == 0
    (ev,) = (root / "evaluate").glob("test-0.0625h-rn18-front-s0-*")
    doc = json.loads((ev / "metrics.json").read_text())
    assert doc["hours"] == 0.0625 and doc["backbone"] == "rn18" and doc["cameras"] == 1
    for split in ("val", "test"):
        a = doc["splits"][split]["all"]
        assert a["n"] > 0 and 0 < a["ade"] < a["fde"] + 1e-9 and 0 <= a["mr"] <= 1
        assert set(doc["splits"][split]["by_odd"]) == {"road_type", "daylight", "surface"}
        assert doc["excluded"][split]["unlabelled"] > 0
        # val/test samples come from the held-out sessions' dense frames: several per frame of the log
        assert doc["frames"][split] == "held-out-frames"
        log_states = pd.read_parquet(next((root / "generate").glob("test-*")) / "frames.parquet")
        held = pd.read_parquet(next((root / "make-splits").glob("test-*")) / f"{split}.parquet")
        n_log = log_states[log_states.session_id.isin(held.session_id)].drop_duplicates(
            ["session_id", "state_index"]
        )
        assert a["n"] > 2 * len(n_log)
    csv = pd.read_csv(ev / "metrics.csv")
    assert {"hours", "value", "metric", "scenario", "backbone", "cameras", "seed"} <= set(csv.columns)
    # every value carries its bootstrap interval, and the run the hours the rung really holds
    assert (csv["lo"] <= csv["value"] + 1e-9).all() and (csv["value"] <= csv["hi"] + 1e-9).all()
    assert (csv["hi"] > csv["lo"]).any() and csv["achieved_hours"].iloc[0] == doc["rung_hours"]
    assert doc["interval"]["level"] == 0.95 and doc["excluded"]["test"]["blocks"] > 1
    reps = pd.read_parquet(ev / "replicates.parquet")
    assert set(reps["split"]) == {"val", "test"} and reps["replicate"].max() + 1 == 1000
    fde = reps[(reps.split == "test") & (reps.scenario == "all") & (reps.metric == "fde")]["value"]
    row = csv[(csv.split == "test") & (csv.scenario == "all") & (csv.metric == "fde")].iloc[0]
    assert np.quantile(fde, 0.025) == pytest.approx(row["lo"], rel=1e-3)
    assert (ev / "trajectories.png").stat().st_size > 0


def test_three_cameras_train(world):
    root, common = world
    assert main(["train", *common, *TINY, "cameras=three", "train.max_steps=2"]) == 0
    (run,) = (root / "train").glob("test-0.0625h-rn18-three-s0-*")
    assert json.loads((run / "manifest.json").read_text())["summary"]["parameters"]["camera_fusion"] > 0


@pytest.mark.parametrize(
    ("extra", "code", "message"),
    [
        (["backbone=rn34", "dataset=0.0625h"], 2, "unknown backbone=rn34; choose one of: rn18, rn50"),
        (["cameras=four", "dataset=0.0625h"], 2, "unknown cameras=four"),
        ([], 1, "add dataset=<name>"),
        (["dataset=16h"], 1, "dataset=16h is not a rung of this ladder"),
    ],
)
def test_bad_input_is_one_line(world, capsys, extra, code, message):
    _root, common = world
    assert main(["train", *common, *extra]) == code
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1


def test_auto_precision_run_records_the_probe_and_is_keyed_by_its_decision(world, monkeypatch):
    from e2e_scale.training import precision

    root, common = world
    rates = {"fp32": 10.0, "bf16": 30.0}  # as on an AMX CPU: bf16 wins
    monkeypatch.setattr(precision, "_memo", {})
    monkeypatch.setenv("E2E_SCALE_PROBE_CACHE", "")  # the fake figures stay out of the per-user cache
    figures = {
        "samples_per_s": rates,
        "memory_format": {"fp32": "contiguous", "bf16": "channels_last"},
        "variants_samples_per_s": {
            "fp32/contiguous": 10.0,
            "fp32/channels_last": 9.0,
            "bf16/contiguous": 25.0,
            "bf16/channels_last": 30.0,
        },
        "load_before": [0.0] * 3,
        "load_after": [0.0] * 3,
    }
    monkeypatch.setattr(precision, "run_probe", lambda setup, device="cpu", seconds=1.0: figures)
    args = [*common, *TINY, "train.max_steps=2", "train.seed=3"]
    assert main(["train", *args, "train.precision=auto"]) == 0
    (run,) = (root / "train").glob("test-0.0625h-rn18-front-s3-*")
    summary = json.loads((run / "manifest.json").read_text())["summary"]
    assert summary["precision"] == "bf16" and summary["precision_probe"]["samples_per_s"] == rates
    assert summary["memory_format"] == "contiguous"  # the default: only memory_format=auto takes the probe's
    assert summary["precision_probe"]["machine"]["cpu_capability"]
    with initialize_config_dir(str(CONFIG_DIR), version_base="1.3"):
        explicit = compose("train", overrides=[*args, "train.precision=bf16"])
    assert registry.artifact_for("train", explicit).path == run  # the same artifact as bf16 by hand


def test_interval_covers_a_known_mean_at_its_level_and_is_seeded():
    """Block bootstrap over iid normal errors: the 90 % interval covers the true mean ~90 % of the time."""
    from e2e_scale.training import intervals

    rng = np.random.default_rng(1)
    sims, n, covered = 300, 120, 0
    for k in range(sims):
        fde = rng.normal(2.0, 0.5, n)
        dist = np.stack([fde, fde], axis=1)  # (N, T=2): FDE is the last column
        boot = intervals.resampling(np.array(["s"] * n), np.arange(n) * 5.0, 0.0, 400, 0.90, seed=k)
        lo, hi = intervals.percentile(intervals.replicate_metrics(dist, boot, 2.0)["fde"], boot.level)
        covered += lo <= 2.0 <= hi
    assert 0.85 <= covered / sims <= 0.95  # binomial sd of the share: 1.7 %
    a = intervals.resampling(np.array(["a"] * 6 + ["b"] * 6), np.arange(12) * 10.0, 30.0, 50, 0.95, 3)
    b = intervals.resampling(np.array(["a"] * 6 + ["b"] * 6), np.arange(12) * 10.0, 30.0, 50, 0.95, 3)
    c = intervals.resampling(np.array(["a"] * 6 + ["b"] * 6), np.arange(12) * 10.0, 30.0, 50, 0.95, 4)
    assert np.array_equal(a.counts, b.counts) and not np.array_equal(a.counts, c.counts)
    # 30 s blocks of each session: frames 0-20 s of a, 30-50 s of a, 60-110 s of b in 30 s blocks
    assert list(a.codes) == [0, 0, 0, 1, 1, 1, 2, 2, 2, 3, 3, 3] and a.counts.shape == (50, 4)
    assert np.allclose(a.counts.sum(axis=1), 4)  # each replicate draws as many blocks as there are


def test_block_resampling_is_wider_than_frames_on_correlated_errors_and_rungs_stay_paired():
    from e2e_scale.training import intervals

    rng = np.random.default_rng(0)
    sessions = np.repeat([f"s{i}" for i in range(8)], 60)
    t = np.tile(np.arange(60) * 5.0, 8)
    level = rng.normal(0.0, 1.0, 8)[np.repeat(np.arange(8), 60)]  # each session's own offset
    fde = np.abs(2.0 + level + rng.normal(0, 0.1, sessions.size))
    dist = np.stack([fde, fde], axis=1)
    width = {}
    for block in (0.0, 300.0):
        boot = intervals.resampling(sessions, t, block, 500, 0.95, 0)
        lo, hi = intervals.percentile(intervals.replicate_metrics(dist, boot, 2.0)["fde"], 0.95)
        width[block] = hi - lo
    assert width[300.0] > 3 * width[0.0]  # frames of one session are not independent evidence
    # two rungs on the same samples draw the same blocks: their difference is far tighter than either
    boot = intervals.resampling(sessions, t, 300.0, 500, 0.95, 0)
    r1 = intervals.replicate_metrics(dist, boot, 2.0)["fde"]
    r2 = intervals.replicate_metrics(dist - 0.1, boot, 2.0)["fde"]
    assert np.allclose(r1 - r2, 0.1)
    table = pd.DataFrame({"action": ["lane_keep"] * (sessions.size - 1) + ["turn"]})
    reps = intervals.grouped_replicates(dist, table, boot, 2.0, metrics.SCENARIOS)
    assert set(reps) == {"all", "lane_keeping", "turning"}
    assert np.isnan(reps["turning"]["fde"]).any()  # replicates that drew no block with the one turn
    pred = np.stack([dist, np.zeros_like(dist)], axis=-1)  # displacement from the origin = dist
    g = metrics.grouped_metrics(pred, np.zeros_like(pred), table)
    g = intervals.attach_intervals(g, reps, 0.95)
    assert g["all"]["fde_lo"] < g["all"]["fde"] < g["all"]["fde_hi"]
    row = next(
        r
        for r in metrics.long_rows({"test": g}, {"hours": 1.0})
        if r["scenario"] == "all" and r["metric"] == "fde"
    )
    assert (row["lo"], row["hi"]) == (g["all"]["fde_lo"], g["all"]["fde_hi"])


def test_bad_interval_setting_is_one_line_before_any_work(tmp_path, capsys):
    args = ["profile=test", f"paths.root={tmp_path}", "dataset=0.0625h", "evaluate.interval.level=1.5"]
    assert main(["evaluate", *args]) == 1
    err = capsys.readouterr().err
    assert "evaluate.interval: level must be in (0, 1)" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "evaluate").exists()  # nothing built, nothing half-written
