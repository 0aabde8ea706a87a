"""`e2e-scale fit-laws` end to end on the shipped example CSV, and its one-line errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from e2e_scale.cli import main
from e2e_scale.store import COMPLETE_MARKER

REPO = Path(__file__).resolve().parents[1]
EXAMPLE = REPO / "examples" / "fit_laws_ladder.csv"


@pytest.fixture(scope="module")
def artifact(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("out")
    assert (
        main(
            [
                "fit-laws",
                f"fit_laws.input={EXAMPLE}",
                f"paths.root={root}",
                "fit_laws.bootstrap.replicates=40",
            ]
        )
        == 0
    )
    (path,) = (root / "fit-laws").glob("fit_laws_ladder-*")
    return path


def test_publishes_report_tables_figures_and_headlines(artifact):
    assert (artifact / COMPLETE_MARKER).is_file()
    report = (artifact / "report.md").read_text()
    for title in (
        "Table 1",
        "Table 2",
        "Table 3",
        "Extrapolation",
        "Number of points",
        "Model size",
        "Cameras",
        "Estimator comparison",
        "Skipped steps",
    ):
        assert title in report, title
    assert "rn18-3cam/all): needs 8 rungs" in report  # the 3-camera ladder stops at 1024 h
    for name in (
        "selection",
        "table1",
        "table2",
        "table3",
        "extrapolation",
        "points",
        "model_size",
        "cameras",
        "comparison",
    ):
        assert (artifact / "tables" / f"{name}.csv").is_file() and (
            artifact / "tables" / f"{name}.md"
        ).is_file()
    pngs = {p.name for p in (artifact / "figures").glob("*.png")}
    assert {
        "table2_rn18-1cam.png",
        "table3_rn18-1cam.png",
        "points_rn18-1cam.png",
        "comparison_rn18-1cam.png",
        "model_size_1cam.png",
    } <= pngs
    summary = json.loads((artifact / "manifest.json").read_text())["summary"]
    chosen = summary["groups"]["rn18-1cam"]["chosen_estimator"]
    assert set(chosen) == {"all", "lane_keeping", "lane_change", "turning"}
    assert set(chosen.values()) <= {"M1", "M2", "M3", "M4"}
    one = summary["groups"]["rn18-1cam"]["extrapolation_extra_hours"]["all"]["1%"]
    assert isinstance(one["hours"], float) and len(one["ci"]) == 2
    t1 = pd.read_csv(artifact / "tables" / "table1.csv")
    assert set(t1["actual_hours"]) == {4096.0, 8192.0}
    assert "Selection rule: lowest validation MSE" in report and "Occam" in summary["selection_rule"]
    assert summary["objective"] == "log"
    pts = pd.read_csv(artifact / "tables" / "points.csv")
    assert "extrapolation_rmse" in pts.columns and "extrapolation_loss" not in pts.columns
    assert "extrapolation RMSE" in (artifact / "tables" / "points.md").read_text()


def test_rerun_is_a_no_op_and_short_input_override_gives_the_same_key(artifact):
    root = artifact.parents[1]
    assert (
        main(["fit-laws", f"input={EXAMPLE}", f"paths.root={root}", "fit_laws.bootstrap.replicates=40"]) == 0
    )
    assert len(list((root / "fit-laws").glob("fit_laws_ladder-*"))) == 1


def _run(args: list[str], tmp_path: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "e2e_scale.cli", "fit-laws", *args, f"paths.root={tmp_path}"],
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_without_input_it_says_evaluate_is_missing_and_how_to_pass_a_csv(tmp_path):
    proc = _run([], tmp_path)
    assert proc.returncode == 1 and "Traceback" not in proc.stderr
    (line,) = [ln for ln in proc.stderr.splitlines() if "error" in ln]
    assert "evaluate" in line and "input=" in line


def test_bad_csv_fails_with_one_line(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("hours,value\n16,1.0\n32,nan\n64,0.9\n")
    proc = _run([f"fit_laws.input={bad}"], tmp_path)
    assert proc.returncode == 1 and "Traceback" not in proc.stderr
    assert "bad.csv" in proc.stderr and "CSV line 3" in proc.stderr
    tiny = tmp_path / "tiny.csv"
    tiny.write_text("hours,value\n16,1.0\n32,0.9\n")
    proc = _run([f"input={tiny}"], tmp_path)
    assert proc.returncode == 1 and "at least 3" in proc.stderr and "Traceback" not in proc.stderr


def test_minimal_csv_runs_with_skips(tmp_path):
    csv = tmp_path / "mine.csv"
    pd.DataFrame({"hours": [16, 32, 64, 128, 256], "value": [1.6, 1.4, 1.25, 1.15, 1.08]}).to_csv(
        csv, index=False
    )
    args = [f"input={csv}", "fit_laws.bootstrap.replicates=20", "fit_laws.figures=false"]
    proc = _run([*args, "fit_laws.short_ladder=fallback"], tmp_path)  # the demo profile's is shrink
    assert proc.returncode == 0, proc.stderr
    (path,) = (tmp_path / "fit-laws").glob("mine-*")
    report = (path / "report.md").read_text()
    assert "**selection** (model-1cam/all): needs 8 rungs" in report
    assert not list(path.rglob("*.png"))
    assert (path / "tables" / "table2.csv").is_file()


def test_a_zero_metric_is_skipped_with_its_reason_and_the_reference_objective_runs(tmp_path):
    csv = tmp_path / "zeros.csv"
    hours = [16, 32, 64, 128, 256, 512]
    fde = [1.6, 1.4, 1.25, 1.15, 1.08, 1.04]
    mr = [0.3, 0.2, 0.12, 0.05, 0.01, 0.0]  # no miss at 512 h: the MR curve cannot be fitted in log space
    rows = [{"hours": h, "value": v, "metric": "fde"} for h, v in zip(hours, fde, strict=True)]
    rows += [{"hours": h, "value": v, "metric": "mr"} for h, v in zip(hours, mr, strict=True)]
    pd.DataFrame(rows).to_csv(csv, index=False)
    args = [f"input={csv}", "fit_laws.bootstrap.replicates=0", "fit_laws.figures=false"]
    proc = _run([*args, "fit_laws.objective=reference"], tmp_path)
    assert proc.returncode == 0, proc.stderr
    (path,) = (tmp_path / "fit-laws").glob("zeros-*")
    report = (path / "report.md").read_text()
    assert "**curve** (mr/all/model/1cam): value 0 at 512 h" in report
    assert "reference objective of Alabdulmohsin" in report
    t2 = pd.read_csv(path / "tables" / "table2.csv")
    assert list(t2["scenario"]) == ["all"]  # the FDE curve is fitted
    summary = json.loads((path / "manifest.json").read_text())["summary"]
    assert summary["objective"] == "reference" and any(
        s.startswith("curve (mr/all") for s in summary["skipped"]
    )


def test_without_input_it_fits_the_evaluate_artifacts_of_the_composed_config(tmp_path):
    """The study path: fit-laws finds every rung's evaluate artifact from its own config, not from a path."""
    from hydra import compose, initialize_config_dir

    from e2e_scale.config import CONFIG_DIR
    from e2e_scale.stages.fit_laws import evaluation_grid
    from e2e_scale.store import Artifact, BuildResult, publish

    overrides = [f"paths.root={tmp_path}", "ladder.min_hours=1", "ladder.max_hours=512", "dataset=16h"]
    with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3"):
        cfg = compose(config_name="fit-laws", overrides=overrides)
    grid = evaluation_grid(cfg)
    assert [a.name.split("-")[1] for a in grid] == [f"{2**k}h" for k in range(10)]
    for art in grid[:-1]:  # the largest rung is left unevaluated: it must be reported, not invented
        hours = float(art.name.split("-")[1].rstrip("h"))

        def write(tmp, hours=hours):
            rows = [
                {
                    "hours": hours,
                    "backbone": "rn18",
                    "cameras": 1,
                    "seed": 0,
                    "split": split,
                    "scenario": scenario,
                    "metric": metric,
                    "value": scale * (0.8 + 2.0 * hours**-0.35),
                }
                for split in ("val", "test")
                for scenario in ("all", "lane_keeping", "lane_change", "turning")
                for metric, scale in (("fde", 1.0), ("ade", 0.5), ("mr", 0.2))
            ]
            pd.DataFrame(rows).to_csv(tmp / "metrics.csv", index=False)
            return BuildResult()

        publish(Artifact("evaluate", art.name, art.key, art.root), "", write)
    assert main(["fit-laws", *overrides, "fit_laws.bootstrap.replicates=20"]) == 0
    (path,) = (tmp_path / "fit-laws").glob("demo-study-*")
    points = pd.read_csv(path / "points.csv")
    assert sorted(points["hours"].unique()) == [2.0**k for k in range(9)]
    assert set(points["split"]) == {"test"}
    summary = json.loads((path / "manifest.json").read_text())["summary"]
    assert summary["groups"]
    assert summary["ladder_hours"] == [2.0**k for k in range(10)]  # the configured rungs, 512 h included
    sel = pd.read_csv(path / "tables" / "selection.csv")
    assert set(sel["fit_hours"]) == {"1-32"} and set(sel["val_hours"]) == {"64-128"}
    pts = pd.read_csv(path / "tables" / "points.csv")
    assert set(pts["test_hours"].astype(str)) == {"256"}  # 512 h was never evaluated: not invented


def test_study_fit_uses_achieved_hours_and_resamples_the_evaluate_replicates(tmp_path, monkeypatch):
    """A rung that holds 6.5 h instead of its nominal 8 h is fitted at 6.5 h; evaluate's bootstrap
    replicates of each value give every rung an interval and widen the fits' intervals."""
    from hydra import compose, initialize_config_dir

    from e2e_scale.config import CONFIG_DIR
    from e2e_scale.stages.fit_laws import evaluation_grid
    from e2e_scale.store import Artifact, BuildResult, publish

    overrides = [f"paths.root={tmp_path}", "ladder.min_hours=1", "ladder.max_hours=64", "dataset=16h"]
    with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3"):
        cfg = compose(config_name="fit-laws", overrides=overrides)
    achieved = {8.0: 6.5}
    z = np.random.default_rng(0).normal(size=200)  # the same draw for every rung: paired, as evaluate's
    for art in evaluation_grid(cfg):
        hours = float(art.name.split("-")[1].rstrip("h"))
        held = achieved.get(hours, hours)
        value = 0.8 + 2.0 * held**-0.35  # an exact M2 curve at the hours the rung holds

        def write(tmp, hours=hours, held=held, value=value):
            meta = {"hours": hours, "achieved_hours": held, "backbone": "rn18", "cameras": 1, "seed": 0}
            rows = [
                {**meta, "split": "test", "scenario": "all", "metric": m, "value": value * k}
                for m, k in (("fde", 1.0), ("ade", 0.5), ("mr", 0.2))
            ]
            pd.DataFrame(rows).to_csv(tmp / "metrics.csv", index=False)
            reps = pd.DataFrame(
                [
                    {**r, "replicate": b, "value": r["value"] * (1 + 0.03 * z[b])}
                    for r in rows
                    for b in range(z.size)
                ]
            )
            reps.to_parquet(tmp / "replicates.parquet", index=False)
            return BuildResult()

        publish(Artifact("evaluate", art.name, art.key, art.root), "", write)
    from matplotlib.axes import Axes

    bars: list[np.ndarray] = []  # every error bar drawn: each figure's observed points carry their interval
    original = Axes.errorbar

    def spy(self, x, y, *args, **kw):
        if kw.get("yerr") is not None:
            bars.append(np.asarray(kw["yerr"]))
        return original(self, x, y, *args, **kw)

    monkeypatch.setattr(Axes, "errorbar", spy)
    assert main(["fit-laws", *overrides, "fit_laws.bootstrap.replicates=50"]) == 0
    (path,) = (tmp_path / "fit-laws").glob("demo-study-*")
    figures = sorted(p.name for p in (path / "figures").glob("*.png"))
    assert {"table2_rn18-1cam.png", "table3_rn18-1cam.png", "comparison_rn18-1cam.png"} <= set(figures)
    # one bar set per curve panel: table2 (1 curve), table3 (3 metrics), comparison and points (1 each)
    assert len(bars) >= 6 and all(b.shape == (2, 7) and (b > 0).all() for b in bars)
    rungs = pd.read_csv(path / "tables" / "rungs.csv")
    fde = rungs[(rungs.metric == "fde") & (rungs.scenario == "all")].set_index("rung_hours")
    assert fde.loc[8.0, "achieved_hours"] == 6.5 and fde.loc[4.0, "achieved_hours"] == 4.0
    assert (fde["lo"] < fde["value"]).all() and (fde["value"] < fde["hi"]).all()
    assert set(fde["interval"]) == {"evaluate's bootstrap over test samples"}
    half = (fde["hi"] - fde["lo"]) / 2 / fde["value"]  # ±1.96 * 3 % of the value
    assert half.between(0.04, 0.08).all()
    # the same draw moves every rung (paired): the change between rungs is known far better than either
    later = fde.iloc[1:]
    assert (later["change_lo"] < later["change"]).all() and (later["change"] < later["change_hi"]).all()
    assert (later["change_hi"] < 0).all()  # every fall is beyond the noise
    assert ((later["change_hi"] - later["change_lo"]) < 0.5 * (later["hi"] - later["lo"])).all()
    comp = pd.read_csv(path / "tables" / "comparison.csv")
    m2 = comp[(comp.estimator == "M2") & (comp.scenario == "all")].iloc[0]
    # exact at the achieved hours; at the nominal 8 h the same values would leave a log residual
    assert m2["rmsle"] < 1e-4 and m2["c"] == pytest.approx(-0.35, abs=1e-3)
    t2 = pd.read_csv(path / "tables" / "table2.csv").iloc[0]
    assert t2["c_lo"] < t2["c"] < t2["c_hi"]  # the values' noise reaches the law's parameters
    report = (path / "report.md").read_text()
    assert "achieved" in report and "evaluate's own bootstrap" in report
    assert (path / "replicates.parquet").is_file()


def test_selection_average_is_its_own_artifact_and_select_keeps_the_key(tmp_path):
    csv = tmp_path / "avg.csv"
    hours = 16.0 * 2.0 ** np.arange(10)
    fde = 0.81 + 1.95 * hours**-0.35
    pd.DataFrame({"hours": hours, "value": fde}).to_csv(csv, index=False)
    args = [
        f"input={csv}",
        "fit_laws.bootstrap.replicates=0",
        "fit_laws.figures=false",
        f"paths.root={tmp_path}",
    ]
    assert main(["fit-laws", *args]) == 0
    assert main(["fit-laws", *args, "fit_laws.selection=select"]) == 0  # the default: the same artifact
    assert len(list((tmp_path / "fit-laws").glob("avg-*"))) == 1
    assert main(["fit-laws", *args, "fit_laws.selection=average"]) == 0
    folders = list((tmp_path / "fit-laws").glob("avg-*"))
    (path,) = [p for p in folders if "averaged in log space" in (p / "report.md").read_text()]
    assert len(folders) == 2
    tables = {
        name: pd.read_csv(path / "tables" / f"{name}.csv") for name in ("selection", "table2", "table1")
    }
    assert tables["selection"]["weight"].sum() == pytest.approx(1.0)
    assert tables["table2"]["estimator"].tolist() == ["average"] and "w_M2" in tables["table2"]
    assert set(tables["table1"]["estimator"]) == {"average"}
    assert "averaged in log space" in (path / "report.md").read_text()
