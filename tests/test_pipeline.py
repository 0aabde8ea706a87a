"""`e2e-scale pipeline`: the steps it plans, its one-line failure, and the whole tiny study with SIGKILLs."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hydra import compose, initialize_config_dir

from _study_helpers import TINY_STUDY
from e2e_scale.config import CONFIG_DIR
from e2e_scale.errors import UserError
from e2e_scale.stages import pipeline
from e2e_scale.stages.dag import study_steps

REPO = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-m", "e2e_scale.cli"]


def composed(overrides: list[str]):
    with initialize_config_dir(str(CONFIG_DIR), version_base="1.3"):
        return compose("pipeline", overrides)


def test_steps_cover_the_grid_in_order(tmp_path):
    cfg = composed(
        ["profile=test", f"paths.root={tmp_path}", "seeds=[0,1]", "fit_laws.backbones=[rn18,rn50]"]
    )
    steps = study_steps(cfg, [])
    stages = [s.stage for s in steps]
    assert stages[:7] == ["generate", "validate", "split", "label", "make-splits", "plan", "held-out-frames"]
    runs = 3 * 2 * 2  # rungs x backbones x seeds
    assert stages.count("train") == stages.count("evaluate") == stages.count("closed-loop") == runs
    last_eval = max(i for i, s in enumerate(stages) if s == "evaluate")
    assert stages.index("fit-laws") > last_eval
    trained = {
        (str(s.cfg.dataset.name), str(s.cfg.backbone.name), int(s.cfg.train.seed))
        for s in steps
        if s.stage == "train"
    }
    assert len(trained) == runs and ("0.25h", "rn50", 1) in trained
    # each run's artifact is the one `e2e-scale train dataset=... backbone=... train.seed=...` builds
    one = next(s for s in steps if s.stage == "train" and s.cfg.backbone.name == "rn50")
    assert "backbone=rn50" in one.artifact().build_command


def test_real_logs_skip_generate_and_options_drop_steps(tmp_path):
    logs = tmp_path / "logs"
    logs.mkdir()
    cfg = composed(
        [
            f"paths.root={tmp_path}",
            "profile=test",
            f"source={logs}",
            "pipeline.closed_loop=false",
            "pipeline.plan=false",
        ]
    )
    stages = [s.stage for s in study_steps(cfg, [])]
    assert "generate" not in stages and "plan" not in stages and "closed-loop" not in stages
    assert stages[0] == "validate"


def test_a_failing_stage_stops_with_its_error_and_the_resume_command(tmp_path):
    cfg = composed(["profile=test", f"paths.root={tmp_path}", f"source={tmp_path / 'missing'}"])
    with pytest.raises(UserError) as err:
        pipeline.run(cfg)
    text = str(err.value)
    assert text.startswith("validate failed:") and "is not a directory" in text
    assert "resume with: e2e-scale pipeline" in text
    assert "\n" not in text


def _pipeline(root: Path, extra: list[str] = ()) -> list[str]:
    return [*CLI, "pipeline", "profile=test", f"paths.root={root}", *TINY_STUDY, *extra]


def _results(root: Path) -> dict[str, pd.DataFrame]:
    """Every number of the study that must not depend on interruptions: metrics and fitted tables."""
    out = {}
    for stage in ("evaluate", "closed-loop"):
        for csv in sorted((root / stage).glob("*/metrics.csv")):
            out[f"{stage}/{csv.parent.name}"] = pd.read_csv(csv)
    for csv in sorted((root / "fit-laws").glob("*/*.csv")):
        out[f"fit-laws/{csv.parent.name}/{csv.name}"] = pd.read_csv(csv)
    return out


@pytest.mark.slow
def test_the_tiny_study_survives_sigkills_and_a_second_run_does_nothing(tmp_path):
    env = {**os.environ, "PYTHONHASHSEED": "0"}
    straight = tmp_path / "straight"
    done = subprocess.run(_pipeline(straight), env=env, capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr[-3000:]
    assert (straight / "report" / "report.md").is_file()
    again = subprocess.run(_pipeline(straight), env=env, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0 and "nothing to do" in again.stderr + again.stdout

    killed = tmp_path / "killed"
    rng = np.random.default_rng(7)
    for attempt in range(3):
        proc = subprocess.Popen(
            _pipeline(killed),
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            start_new_session=True,
        )
        time.sleep(float(rng.uniform(4, 12)) * (attempt + 1))
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    final = subprocess.run(_pipeline(killed), env=env, capture_output=True, text=True, timeout=900)
    assert final.returncode == 0, final.stderr[-3000:]
    assert not list(killed.glob("*/.tmp-*")), "a killed build left a temp folder that was not cleaned up"
    want, got = _results(straight), _results(killed)
    assert want and sorted(want) == sorted(got)
    for name, table in want.items():
        pd.testing.assert_frame_equal(table, got[name], check_exact=False, rtol=1e-6, obj=name)


def test_the_paper_profile_trains_three_cameras_up_to_1024h_only(tmp_path):
    cfg = composed(["profile=paper", f"paths.root={tmp_path}"])
    runs = [
        (float(s.cfg.dataset.hours), str(s.cfg.backbone.name), str(s.cfg.cameras.name))
        for s in study_steps(cfg, [])
        if s.stage == "train"
    ]
    # 16-8192 h x rn18/rn50 with the front camera, 16-1024 h with three (rn18 only, as the paper)
    assert len(runs) == 10 * 2 + 7
    assert {b for _, b, cams in runs if cams == "three"} == {"rn18"}
    assert max(h for h, _, cams in runs if cams == "three") == 1024.0
