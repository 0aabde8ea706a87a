"""The paper's protocol as data (e2e_scale.protocol) and the rows a profile's config departs from it by."""

from __future__ import annotations

import pytest

from e2e_scale import protocol, study


def _rows(overrides: list[str], trained_on: tuple[str, ...] = ()) -> dict[str, dict[str, str]]:
    """Protocol rows by the first config key of their setting."""
    table = protocol.differences(study.compose(overrides), trained_on=trained_on)
    assert list(table.columns) == list(protocol.COLUMNS)
    return {[*row["setting"].split("`"), row["setting"]][1]: row for _, row in table.iterrows()}


def test_the_reference_holds_the_papers_printed_settings():
    """From the paper's text: lr 0.001 at effective batch 1024, FP32 (appendix E); m = 2 (§5.1); 16-8192 h in
    powers of 2 and 734x270 images at 10 Hz (§3); 96/2/2 (§3.1); H3 resolution 11 (appendix A)."""
    paper = {(s.keys or (s.label,))[0]: s.paper for s in protocol.PAPER}
    assert paper["train.base_lr"][:2] == (0.001, 1024) and paper["train.batch_size"] == protocol.NOT_STATED
    assert paper["train.precision"] == "fp32" and paper["train.base_epochs"] == 2.0
    assert (
        paper["train.min_steps"] == 0 and paper["train.max_steps"] is None and paper["model.prior"] == "none"
    )
    assert paper["ladder.min_hours"] == (16.0, 8192.0)
    assert paper["camera.width"] == (734, 270) and paper["world.state_rate_hz"] == 10.0
    assert paper["split.ratios"] == {"train": 0.96, "val": 0.02, "test": 0.02}
    assert paper["split.resolution"] == 11 and paper["fit_laws.max_hours_by_cameras"] == 1024.0
    assert paper["fit_laws.backbones"] == ["rn18", "rn50"] and paper["fit_laws.camera_sets"] == [
        "front",
        "three",
    ]
    assert all(s.section.startswith(("§", "App.")) for s in protocol.PAPER)


def test_every_setting_reads_keys_the_config_has():
    cfg = study.compose(["profile=paper"])
    for s in protocol.PAPER:
        for key in s.keys:
            protocol.read(cfg, key)  # KeyError when a key was renamed
        s.of(cfg)
    with pytest.raises(KeyError, match="no key"):
        protocol.read(cfg, "train.no_such_key")


def test_the_demo_profile_says_how_it_departs_from_the_paper():
    rows = _rows(["profile=demo"])
    assert rows["train.min_steps"]["this run"] == "200 steps" and rows["train.min_steps"]["paper"] == "none"
    assert rows["train.precision"]["this run"] == "auto" and rows["train.precision"]["paper"] == "fp32"
    lr = rows["train.base_lr"]
    assert lr["paper"] == "0.001 at batch 1024, linear in the batch"
    assert lr["this run"] == "0.001 at batch 64, linear in the batch (lr 0.00025 at batch 16)"
    assert rows["train.batch_size"]["this run"] == "16" and rows["train.batch_size"]["paper"] == "not stated"
    assert rows["model.prior"]["this run"] == "constant_velocity" and rows["model.prior"]["paper"] == "none"
    assert (
        rows["ladder.min_hours"]["this run"] == "0.125 … 8"
        and rows["ladder.min_hours"]["paper"] == "16 … 8192"
    )
    # 7 rungs: the selection fits 5 and keeps the paper's 2 scored rungs, a departure with its reason
    selection = rows["fit_laws.selection_fit_rungs"]
    assert selection["this run"] == "5, 2" and selection["paper"] == "6, 2" and selection["why"]
    assert rows["train.image_width"]["this run"] == "64×24" and rows["camera.width"]["this run"] == "128×48"
    assert rows["source"]["this run"].startswith("synthetic world (10 h")
    assert rows["fit_laws.backbones"]["this run"] == "rn18"
    assert rows["train.min_steps"]["paper section"].startswith("§5.1")
    for same in ("train.base_epochs", "split.resolution", "evaluate.miss_threshold_m", "fit_laws.metric"):
        assert same not in rows, same  # the demo keeps these as the paper has them
    assert "fit_laws.max_hours_by_cameras" not in rows  # no 3-camera runs: the cap means nothing


def test_the_paper_profile_keeps_the_papers_settings_and_names_the_hardware():
    rows = _rows(["profile=paper"])
    for key in (
        "train.base_lr",
        "train.precision",
        "train.min_steps",
        "model.prior",
        "ladder.min_hours",
        "split.ratios",
        "camera.width",
        "world.state_rate_hz",
        "train.image_width",
        "fit_laws.backbones",
        "fit_laws.camera_sets",
        "fit_laws.max_hours_by_cameras",
        "label.min_turn_deg",  # every fork a turn, and only forks
        "fit_laws.backbones_by_cameras",  # ... and the grid's 27 runs
    ):
        assert key not in rows, (key, rows.get(key))
    # what the paper leaves open or this profile cannot follow is a row, each with its reason
    assert (
        rows["train.batch_size"]["paper"] == "not stated" and rows["train.batch_size"]["this run"] == "1024"
    )
    assert all(row["why"] for row in rows.values()), [k for k, r in rows.items() if not r["why"]]
    assert rows["source"]["this run"].startswith(
        "synthetic world (8600 h"
    )  # no source=: not the paper's data
    assert "training hardware" not in " ".join(_rows(["profile=paper"], ("GPU", "GPU")))
    cpu = protocol.differences(study.compose(["profile=paper"]), trained_on=["CPU", "GPU"])
    hardware = cpu[cpu["setting"].str.startswith("training hardware")]
    assert hardware["this run"].tolist() == ["CPU, GPU"]
    assert hardware["paper"].tolist() == ["GPU (8×A100, about 24 h for RN18 on 8192 h)"]
    assert "24 hours on 8×A-100 GPUs" in hardware["paper section"].iloc[0]


def test_overrides_show_up_and_real_logs_drop_the_generators_settings(tmp_path):
    rows = _rows(["profile=paper", "train.batch_size=512", "train.base_lr=0.0005", "train.base_batch=512"])
    assert rows["train.batch_size"]["this run"] == "512"
    assert "train.base_lr" not in rows  # 0.0005 at 512 is the paper's linear rule
    rows = _rows(["profile=paper", "seeds=[0,1,2]", "fit_laws.camera_sets=[three]", f"source={tmp_path}"])
    assert rows["fit_laws.seeds"]["this run"] == "3" and rows["fit_laws.seeds"]["paper"] == "1"
    assert "source" not in rows and "camera.width" not in rows and "world.state_rate_hz" not in rows
    assert "fit_laws.max_hours_by_cameras" not in rows  # capped at 1024 h as the paper
    rows = _rows(["profile=paper", "fit_laws.max_hours_by_cameras.three=4096"])
    assert rows["fit_laws.max_hours_by_cameras"]["this run"] == "4096"


def test_same_compares_numbers_as_settings():
    assert protocol.same(16, 16.0) and protocol.same([1, 2.0], (1.0, 2)) and not protocol.same(0.02, 0.05)
    assert protocol.same({"a": {"b": 0.1}}, {"a": {"b": 0.1 + 1e-15}}) and not protocol.same(
        {"a": 1}, {"b": 1}
    )
    assert not protocol.same(True, 1.5) and not protocol.same("16", 16) and protocol.same(None, None)


def test_a_profile_gives_its_reason_beside_a_departure():
    rows = _rows(
        ["profile=demo", "train.warmup_steps=100", "+report.protocol_why={train.warmup_steps: measured}"]
    )
    assert rows["train.warmup_steps"]["this run"] == "100" and rows["train.warmup_steps"]["why"] == "measured"
    assert rows["train.batch_size"]["why"] == ""  # no reason given: an empty cell, never an invented one
    assert "train.warmup_steps" not in _rows(["profile=paper"])  # the paper's: no warm-up, no row


def test_choices_the_paper_states_otherwise_or_not_at_all_are_rows():
    rows = _rows(["profile=demo"])
    code = {k.split(" (")[0]: r for k, r in rows.items() if k.endswith("(code)")}
    assert code["fusion of image, action and kinematic features"]["paper"] == (
        "F_fused = CrossAttn(F_img, [F_action, F_kin])"
    )
    assert "LayerNorm(F_img + CrossAttn" in code["fusion of image, action and kinematic features"]["this run"]
    assert code["training loss"]["paper"] == "not stated" and code["training loss"]["this run"].startswith(
        "L1"
    )
    assert code["initialisation"]["this run"].startswith("random")
    assert rows["fit_laws.objective"]["this run"].startswith("squared log residuals of y; bounds")
    assert rows["fit_laws.tie_tolerance"]["this run"] == "1 %"
    assert (
        "DRIVE Sim" in rows["closed_loop.sim"]["paper"]
        and "kinematic bicycle" in rows["closed_loop.sim"]["this run"]
    )
    assert rows["closed_loop.scenarios"]["this run"] == "motorway, rural"
    assert "two highway scenarios" in rows["closed_loop.scenarios"]["paper"]
    turn = rows["label.min_turn_deg"]
    assert (
        turn["paper"] == "every fork, and only forks"
        and "junction lanes and turn pockets" in turn["this run"]
    )
    assert "label.min_turn_deg" in _rows(["profile=demo", "label.min_turn_deg=0"])  # 0 still adds junctions
    assert "label.min_turn_deg" not in _rows(["profile=demo", "label.min_turn_deg=-1"])
    assert (
        _rows(["profile=demo", "fit_laws.selection=average"])["fit_laws.selection"]["this run"] == "average"
    )
    assert "fit_laws.selection" not in rows


def test_the_prediction_module_is_counted_from_the_network():
    """§6.1: 'The prediction module, containing 7.2 million parameters'; ours is counted, not copied."""
    from e2e_scale.model.network import Prediction, count_parameters
    from e2e_scale.training.runtime import model_spec

    cfg = study.compose(["profile=paper"])
    ours = count_parameters(Prediction(model_spec(cfg)))
    row = _rows(["profile=paper"])["model.planner_width"]
    assert row["paper"] == "7.2 M" and row["this run"].startswith(f"{ours:,}")
    assert 1.0 - ours / 7.2e6 == pytest.approx(0.045, abs=0.0005)  # 4.5 % smaller
    assert "(-4.5 % against 7.2 M)" in row["this run"]
    assert "model.planner_width" not in _rows(["profile=paper", "model.planner_width=1056"])  # within 0.5 %


def test_the_paper_profile_trains_the_papers_27_runs():
    """RN18 and RN50 on the 10 rungs of 16-8192 h, RN18 with 3 cameras on the 7 of 16-1024 h (§6.2)."""
    from e2e_scale.stages.grid import study_grid

    grid = study_grid(study.compose(["profile=paper"]))
    assert len(grid) == 27 and {(r.backbone, r.cameras) for r in grid if r.cameras == "three"} == {
        ("rn18", "three")
    }
    assert max(r.hours for r in grid if r.cameras == "three") == 1024.0
    rows = _rows(["profile=paper", "fit_laws.backbones_by_cameras.three=[rn18,rn50]"])
    runs = rows["fit_laws.backbones_by_cameras"]
    assert runs["this run"] == "34" and runs["paper"] == "27"
