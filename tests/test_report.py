"""The study API, the report stage and the notebook, on a tiny study built by every stage (_study_helpers)."""

from __future__ import annotations

import json
import re
import shlex
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from _study_helpers import RUNGS, tiny_study_once
from e2e_scale import study, study_figures
from e2e_scale.cli import main
from e2e_scale.laws.report import SECTIONS as FIT_SECTIONS
from e2e_scale.markdown import Doc, markdown_table
from e2e_scale.report.fit import FIT_ORDER, NOTES_KEY, WARNINGS_KEY, from_csv, summary_lines, table_view

REPO_NOTEBOOK = Path(__file__).resolve().parents[1] / "notebooks" / "scaling_report.ipynb"

#: headings of the report, in the paper's order
SECTIONS = (
    "## Protocol",
    "## 1. Dataset and ODD",
    "### 1.2 ODD per split",
    "### 1.3 Action labels",
    "## 2. Training schedules (Figure 3)",
    "### FDE per rung vs constant-velocity baseline",
    "## 4. Scaling curves per action type and backbone (Figure 1)",
    "### 5.1 The rungs fitted",
    "### 5.2 Estimator selection",
    "### 5.4 Table 1",
    "### 5.5 Table 2",
    "### 5.6 Table 3",
    "### 5.7 Extrapolation",
    "### 5.8 Number of points",
    "### 5.9 Model size",
    "### 5.10 Cameras",
    "## 6. Closed loop: MDBF against training hours",
    "## 7. Hardware and wall time",
)


# ---- pure pieces -------------------------------------------------------------------------------------------
def test_markdown_tables_escape_cells_and_html_inlines_images(tmp_path):
    df = pd.DataFrame({"a b": ["x|y", "`z`"], "n": ["1", "2"]})
    assert markdown_table(df).splitlines() == [
        "| a b  | n |",
        "| ---- | - |",
        "| x\\|y | 1 |",
        "| `z`  | 2 |",
    ]
    assert markdown_table(df.iloc[:0]) == "_(no rows)_\n"
    (tmp_path / "figures").mkdir()
    (tmp_path / "figures" / "f.png").write_bytes(b"\x89PNG fake")
    doc = Doc()
    doc.h(2, "Title with `code`")
    doc.table(df)
    doc.image("figures/f.png", "a **caption**")
    page = doc.html(tmp_path, "t")
    assert 'src="data:image/png;base64,' in page and "figures/f.png" not in page
    assert "<code>code</code>" in page and "<strong>caption</strong>" in page and "x|y" in page
    assert "![a **caption**](figures/f.png)" in doc.markdown()


def test_fit_tables_come_back_from_csv_with_infinite_hours_and_empty_text():
    csv = pd.DataFrame(
        {"pred_hours": ["12.5", "unreachable", None], "note": ["a", None, "b"], "n": [1, 2, 3]}
    )
    back = from_csv(csv)
    assert back["pred_hours"].iloc[0] == 12.5 and np.isinf(back["pred_hours"].iloc[1])
    assert np.isnan(back["pred_hours"].iloc[2]) and back["note"].tolist() == ["a", "", "b"]
    assert back["n"].tolist() == [1, 2, 3]
    assert sorted(FIT_ORDER) == sorted(name for name, _ in FIT_SECTIONS)  # every section of fit-laws, once
    assert FIT_ORDER[:3] == ("rungs", "selection", "comparison")
    # warnings and interval notes only where fit-laws' summary lists them ("warnings" today is a count)
    assert summary_lines({"warnings": 2}, WARNINGS_KEY) == [] and summary_lines({}, NOTES_KEY) == []
    assert summary_lines({NOTES_KEY: ["rn18-1cam/all: 18 of 20 refits"]}, NOTES_KEY) == [
        "rn18-1cam/all: 18 of 20 refits"
    ]


def test_fitted_law_evaluates_the_table_row():
    row = {"estimator": "M2", "beta": 2.0, "c": -0.5, "eps_inf": 1.0, "normaliser": 10.0}
    hours = np.array([1.0, 4.0, 16.0])
    assert study.fitted_law(row, hours) == pytest.approx(10.0 * (1.0 + 2.0 * hours**-0.5))
    assert study.split_group("rn50-3cam") == ("rn50", 3)


def test_closed_vs_open_loop_figure_draws_intervals_and_lower_bounds(tmp_path):
    fde = pd.DataFrame(
        {"hours": [1.0, 2.0, 4.0] * 2, "value": [5, 4, 3, 5.2, 4.1, 3.1], "backbone": "rn18", "cameras": 1}
    ).assign(seed=[0, 0, 0, 1, 1, 1])
    mdbf = pd.DataFrame(
        {
            "hours": [1.0, 2.0, 4.0],
            "backbone": "rn18",
            "cameras": 1,
            "seed": 0,
            "estimate": [0.5, 1.2, np.nan],  # the largest rung never failed: a lower bound only
            "lower": [0.3, 0.8, 2.0],
            "upper": [0.9, 2.0, np.nan],
            "confidence": 0.95,
        }
    )
    path = study_figures.closed_vs_open_loop(fde, mdbf, tmp_path / "f.png", fde.assign(value=6.0))
    assert path.stat().st_size > 10_000
    assert study_figures.closed_vs_open_loop(fde, mdbf.iloc[:0], tmp_path / "g.png") is None


def test_scaling_figure_draws_each_rungs_interval_at_its_achieved_hours(tmp_path, monkeypatch):
    from matplotlib.axes import Axes

    calls: list[tuple] = []
    original = Axes.errorbar

    def spy(self, x, y, *args, **kw):
        calls.append((np.asarray(x, float), np.asarray(y, float), kw.get("yerr")))
        return original(self, x, y, *args, **kw)

    monkeypatch.setattr(Axes, "errorbar", spy)
    points = pd.DataFrame(
        {
            "hours": [1.0, 2.0, 4.0],
            "achieved_hours": [1.0, 2.0, 3.5],  # the 4 h rung holds 3.5 h
            "value": [3.0, 2.0, 1.5],
            "lo": [2.5, 1.8, 1.2],
            "hi": [3.6, 2.3, 1.9],
            "scenario": "all",
            "backbone": "rn18",
            "cameras": 1,
            "seed": 0,
            "metric": "fde",
        }
    )
    path = study_figures.scaling_by_action(points, {}, tmp_path / "s.png")
    assert path is not None and path.stat().st_size > 5_000
    ((x, _y, yerr),) = calls
    assert list(x) == [1.0, 2.0, 3.5] and np.allclose(yerr, [[0.5, 0.2, 0.3], [0.6, 0.3, 0.4]])
    # with fit-laws' rungs table (seeds and samples resampled) its interval wins
    table = pd.DataFrame(
        {"group": "rn18-1cam", "metric": "fde", "scenario": "all", "rung_hours": [1.0, 2.0, 4.0]}
    ).assign(lo=[2.0, 1.0, 1.0], hi=[4.0, 3.0, 2.0])
    calls.clear()
    study_figures.scaling_by_action(points, {}, tmp_path / "t.png", intervals=table)
    assert np.allclose(calls[0][2], [[1.0, 1.0, 0.5], [1.0, 1.0, 0.5]])


def test_rises_are_judged_against_the_interval_and_the_training_figures():
    from e2e_scale.report.results import diagnose_rises

    nan = float("nan")
    ladder = pd.DataFrame(
        {  # the demo ladder of 2026-12-16 (test FDE, train steps/epochs, mean loss of the last 10 % of steps)
            "hours": [1.0, 2.0, 4.0, 8.0],
            "value": [1.942, 1.685, 1.309, 1.795],
            "lo": [1.685, 1.448, 1.140, 1.656],
            "hi": [2.217, 1.928, 1.503, 1.936],
            "seeds": 1,
            "steps": [360, 546, 724, 716],
            "epochs": [8.0, 6.0, 4.0, 2.0],
            "tail_loss": [0.148, 0.143, 0.169, 0.308],
            "tail_se": [0.0054, 0.0052, 0.0071, 0.0125],
            "tail_steps": [36, 55, 72, 72],
        }
    )
    (eight,) = diagnose_rises(ladder)
    assert eight.startswith("4 h → 8 h") and "not sample noise" in eight
    # a higher training loss after fewer passes is a suspect, never a verdict: only more steps tell
    assert "optimisation is a suspect" in eight and "does not show under-training" in eight
    assert "716 steps, 2 epochs" in eight and "0.308 ± 0.013" in eight and "last 72 steps" in eight
    assert "train.min_epochs" in eight and "i.e. it is under-trained" not in eight
    # the same loss as the smaller rung (within two standard errors of the difference): not under-training
    level = ladder.assign(tail_loss=[0.148, 0.143, 0.169, 0.185])
    assert "not under-training by its training loss" in diagnose_rises(level)[0]
    # more steps than the smaller rung: the training figures make no claim
    longer = ladder.assign(steps=[360, 546, 724, 1432])
    assert "training loss" not in diagnose_rises(longer)[0].split("; one seed")[0].split("sample noise")[1]
    seedless = ladder.assign(steps=nan, tail_loss=nan)
    assert "run `seeds=[0,1,2]`" in diagnose_rises(seedless)[0]
    assert "training loss" not in diagnose_rises(seedless)[0]
    two = ladder.assign(value=[1.5, 1.6, 1.12, 1.095])  # a rise inside the 2 h rung's interval
    (rise,) = diagnose_rises(two)
    assert rise.startswith("1 h → 2 h") and "noise" in rise and "not sample noise" not in rise
    assert diagnose_rises(ladder.assign(value=[4.0, 3.0, 2.0, 1.0])) == []


def test_tail_loss_is_the_mean_of_the_last_steps_not_the_last_batch():
    from e2e_scale.report.results import tail_loss

    rng = np.random.default_rng(0)
    losses = np.r_[np.linspace(0.6, 0.2, 600), 0.2 + 0.02 * rng.standard_normal(100), [0.9]]
    mean, se, n = tail_loss(losses)
    assert n == 70  # a tenth of 701 steps
    assert abs(mean - 0.21) < 0.015 and 0.001 < se < 0.02  # one odd last batch (0.9) barely moves it
    assert tail_loss(losses[:50])[2] == 20  # at least 20 steps
    assert tail_loss([0.3, 0.4])[2] == 2 and np.isnan(tail_loss([])[0])


# ---- on the tiny study -------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def tiny_study(tmp_path_factory):
    """(root, overrides, seconds per step): built once per session, shared with other modules' tests."""
    return tiny_study_once(tmp_path_factory)


def test_study_api_finds_and_loads_every_artifact(tiny_study):
    _root, args, _seconds = tiny_study
    s = study.load(args)
    assert s.missing_required() == [] and [r.rung for r in s.runs] == list(RUNGS)
    m = s.metrics()
    assert set(study.METRIC_COLUMNS) <= set(m.columns)
    assert sorted(m["hours"].unique()) == [0.0625, 0.125, 0.25] and set(m["split"]) == {"val", "test"}
    base = s.baseline()
    assert len(base) and (base.loc[base.metric == "fde", "value"] > 0).all()
    mdbf = s.mdbf()
    assert set(mdbf["scenario"]) == {"motorway", "all"} and (mdbf["hours"] == 0.0625).all()
    assert (mdbf["distance_km"] > 0).all()
    tables = s.fit_tables()
    row = tables["table2"].iloc[0]
    assert np.isfinite(study.fitted_law(row, np.array([0.1, 1.0]))).all()
    man = s.manifests()
    assert {"generate", "train", "evaluate", "fit-laws", "closed-loop"} <= set(man["stage"])
    assert (man["build_seconds"] >= 0).all() and man["hostname"].notna().all()  # publish records the host


def test_report_has_every_section_in_order_and_every_figure(tiny_study):
    root, args, _ = tiny_study
    assert main(["report", *args]) == 0
    md = (root / "report" / "report.md").read_text()
    positions = [md.find(title) for title in SECTIONS]
    assert -1 not in positions, [t for t, p in zip(SECTIONS, positions, strict=True) if p < 0]
    assert positions == sorted(positions)
    images = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", md)
    assert all((root / "report" / rel).is_file() for rel in images)
    names = " ".join(images)
    for fig in (
        "generate-contact_sheet.png",
        "split-odd_report.png",
        "label-speed_distribution.png",
        "label-action_distance_distribution.png",
        "plan-schedules.png",
        "fit-laws-table2_rn18-1cam.png",
        "study-scaling_by_action.png",
        "study-closed_vs_open_loop.png",
    ):
        assert fig in names, fig
    page = (root / "report" / "report.html").read_text()
    assert page.count("<img ") == len(images) and not re.search(r'<img src="(?!data:)', page)
    assert "needs 8 rungs" in md  # a step fit-laws skipped, with its reason
    assert "| CV FDE [m]" in md and "beats CV" in md
    assert "MDBF [km]" in md and "run(s) not driven yet; the first: `e2e-scale closed-loop" in md
    assert "Profile **test**" in md and "synthetic world" in md and "cores" in md
    assert "Frames: the decoded frame cache where it fits" in md and re.search(r"\| cache +\| ", md)
    (art,) = (root / "report").glob("test-study-*")
    manifest = json.loads((art / "manifest.json").read_text())
    assert manifest["host"]["cores"] and manifest["counts"]["figures"] == len(images)
    stamp = (art / "COMPLETE").stat().st_mtime_ns
    assert main(["report", *args]) == 0 and (art / "COMPLETE").stat().st_mtime_ns == stamp  # a no-op


def test_report_opens_with_the_protocol_table(tiny_study):
    root, args, _ = tiny_study
    assert main(["report", *args]) == 0
    md = (root / "report" / "report.md").read_text()
    protocol = md[md.index("## Protocol") : md.index("## 1. Dataset and ODD")]
    assert md.index("## Protocol") < md.index("## 1. Dataset and ODD")
    head = next(line for line in protocol.splitlines() if line.startswith("| setting"))
    assert [c.strip() for c in head.strip("| ").split("|")] == [
        "setting",
        "paper",
        "this run",
        "paper section",
    ]
    rows = {line.split("|")[1].strip(): line for line in protocol.splitlines() if line.startswith("| ")}
    # the tiny study's own overrides (train.batch_size=8, train.max_steps=3) and profile=test's ladder
    assert "| not stated " in rows["effective batch [samples] (`train.batch_size`)"]  # the paper prints none
    assert "| 8 " in rows["effective batch [samples] (`train.batch_size`)"]
    assert (
        "| none " in rows["step cap (`train.max_steps`)"] and "| 3 " in rows["step cap (`train.max_steps`)"]
    )
    assert "0.0625 … 0.25" in rows["training ladder [h] (`ladder.min_hours`, `ladder.max_hours`)"]
    assert "§5.1" in rows["step cap (`train.max_steps`)"]
    assert not any("train.precision" in r or "model.prior" in r for r in rows)  # test keeps fp32, no prior


def test_fit_laws_tables_from_csv_match_its_own_markdown(tiny_study):
    _root, args, _ = tiny_study
    s = study.load(args)
    tables = s.fit_tables()
    assert {"selection", "table1", "table2", "extrapolation"} <= set(tables)
    for name, df in tables.items():
        own = (s.fit_laws.path / "tables" / f"{name}.md").read_text()
        assert markdown_table(table_view(name, df)) == own, name


def test_report_reads_fit_laws_as_data_not_markdown(tiny_study, tmp_path):
    """A copy of the study without any of fit-laws' Markdown gives the same tables; its warnings and interval
    notes come from its manifest summary."""
    root, args, _ = tiny_study
    assert main(["report", *args]) == 0
    original = (root / "report" / "report.md").read_text()
    copy = tmp_path / "root"
    shutil.copytree(root, copy, symlinks=True)
    (fit,) = (copy / "fit-laws").glob("*-*")
    for md in fit.rglob("*.md"):
        md.unlink()
    manifest = json.loads((fit / "manifest.json").read_text())
    manifest["summary"][WARNINGS_KEY] = ["a warning fit-laws lists"]
    manifest["summary"][NOTES_KEY] = ["an interval note"]
    (fit / "manifest.json").write_text(json.dumps(manifest))
    other = [a for a in args if not a.startswith("paths.root=")]
    assert main(["report", *other, f"paths.root={copy}", "force=true"]) == 0
    md = (copy / "report" / "report.md").read_text()
    section = md[md.index("## 5. Scaling laws") : md.index("## 6. Closed loop")]
    before = original[original.index("## 5. Scaling laws") : original.index("## 6. Closed loop")]
    tables = [line for line in section.splitlines() if line.startswith("|")]
    assert tables and tables == [line for line in before.splitlines() if line.startswith("|")]
    assert "Warnings of the fit:\n\n- a warning fit-laws lists" in section
    assert "### Interval notes\n\n- an interval note" in section


def test_report_without_closed_loop_names_the_command(tiny_study):
    root, args, _ = tiny_study
    other = [*args, "closed_loop.max_time_factor=2.5"]  # no closed-loop run has this config
    assert main(["report", *other]) == 0
    md = (root / "report" / "report.md").read_text()
    assert "Closed-loop not run (0 of 3 runs driven): build one with `e2e-scale closed-loop" in md
    assert "closed_loop.max_time_factor=2.5" in md


@pytest.mark.parametrize(
    ("extra", "stage"),
    [(["fit_laws.tie_tolerance=0.2"], "fit-laws"), (["split.seed=1"], "split")],
)
def test_missing_required_input_is_one_line_with_the_command(tiny_study, capsys, extra, stage):
    _root, args, _ = tiny_study
    assert main(["report", *args, *extra]) == 3  # not built yet
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert f"needs a finished '{stage}' artifact" in err and f"build it with: e2e-scale {stage} " in err
    assert extra[0] in err and "e2e-scale pipeline" in err


def test_notebook_runs_on_the_study(tiny_study, monkeypatch, tmp_path):
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    root, args, _ = tiny_study
    monkeypatch.setenv("E2E_SCALE_ROOT", str(root))
    monkeypatch.setenv("E2E_SCALE_PROFILE", "test")
    extra = [a for a in args if not a.startswith(("profile=", "paths.root="))]
    monkeypatch.setenv("E2E_SCALE_OVERRIDES", " ".join(shlex.quote(a) for a in extra))
    nb = nbformat.read(REPO_NOTEBOOK, as_version=4)
    nbclient.NotebookClient(
        nb, timeout=300, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}
    ).execute()
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs]
    assert not [o for o in outputs if o.output_type == "error"]
    pngs = [o for o in outputs if "image/png" in o.get("data", {})]
    assert len(pngs) >= 3  # FDE with its law, per action type, MDBF against hours
    text = " ".join(o.get("text", "") for o in outputs)
    assert "3 of 3 runs evaluated, 1 driven closed-loop" in text
