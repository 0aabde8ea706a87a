"""The train-evaluate sweep: its grid from the profile, the launchers, submitit's DDP env, a local sweep."""

from __future__ import annotations

import importlib.util
import json
import os

import pytest
from hydra import compose, initialize_config_dir

from _sweep_helpers import REPO, TINY, build_world, composed, evaluation_grid, sweep
from e2e_scale.cli import main
from e2e_scale.config import CONFIG_DIR
from e2e_scale.errors import UserError
from e2e_scale.stages import registry, train_evaluate
from e2e_scale.training.runtime import export_submitit_distributed_env


def _sweep_grid_module():
    spec = importlib.util.spec_from_file_location("sweep_grid", REPO / "scripts" / "sweep_grid.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_sweep_grid_is_the_grid_fit_laws_looks_for(capsys):
    grid = _sweep_grid_module()
    assert grid.sweep_overrides(["profile=test"]) == [
        "dataset=0.0625h,0.125h,0.25h",
        "backbone=rn18",
        "cameras=front",
        "train.seed=0",
    ]
    wide = grid.sweep_overrides(
        [
            "profile=test",
            "fit_laws.backbones=[rn18,rn50]",
            "fit_laws.camera_sets=[front,three]",
            "seeds=[0,1]",
        ]
    )
    assert wide == [
        "dataset=0.0625h,0.125h,0.25h",
        "backbone=rn18,rn50",
        "cameras=front,three",
        "train.seed=0,1",
    ]
    assert grid.main(["profile=test", "ladder.max_hours=0.3"]) == 1
    err = capsys.readouterr().err
    assert "ladder.max_hours=0.3 is not" in err and len(err.strip().splitlines()) == 1


def test_a_grid_that_is_not_a_product_is_swept_by_run_index():
    grid = _sweep_grid_module()
    # 27 runs: 10 rungs x 2 backbones with 1 camera, 7 rungs (to 1024 h) x rn18 with 3 cameras
    assert grid.sweep_overrides(["profile=paper"]) == ["study_run=" + ",".join(map(str, range(27)))]
    study = [
        "profile=test",
        "fit_laws.camera_sets=[front,three]",
        "+fit_laws.max_hours_by_cameras.three=0.125",
    ]
    assert grid.sweep_overrides(study) == ["study_run=0,1,2,3,4"]
    # run 3: rung 0.125 h with three cameras, the very run `dataset=0.125h cameras=three` trains
    run = train_evaluate.selected_run(composed(*study, "study_run=3", stage="train-evaluate"))
    by_hand = composed(*study, "dataset=0.125h", "cameras=three", stage="train-evaluate")
    assert (run.dataset.name, run.cameras.name) == ("0.125h", "three")
    assert registry.artifact_for("evaluate", run).key == registry.artifact_for("evaluate", by_hand).key
    with pytest.raises(UserError, match="study_run=5: this study has 5 runs, 0 to 4"):
        train_evaluate.selected_run(composed(*study, "study_run=5", stage="train-evaluate"))


def test_a_sweep_with_an_unknown_group_option_fails_in_one_line(capsys):
    assert main(["train-evaluate", "-m", "dataset=0.0625h,3h"]) == 2
    err = capsys.readouterr().err
    assert "unknown dataset=3h; choose one of: 0.0625h" in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize(
    ("launcher", "target"),
    [(None, "BasicLauncher"), ("local", "LocalLauncher"), ("slurm", "SlurmLauncher")],
)
def test_launchers(launcher, target):
    overrides = ["profile=test", "dataset=0.0625h"] + ([f"launcher={launcher}"] if launcher else [])
    with initialize_config_dir(str(CONFIG_DIR), version_base="1.3"):
        cfg = compose("train-evaluate", overrides=overrides, return_hydra_config=True)
    assert cfg.hydra.launcher._target_.endswith(target)
    if launcher == "slurm":
        keys = cfg.hydra.launcher
        assert keys.max_num_timeout >= 1 and keys.tasks_per_node == 1 and keys.gpus_per_node == 1
        assert keys.partition is None and keys.timeout_min > 0 and keys.mem_gb > 0


def test_submitit_tasks_get_the_torch_distributed_env(monkeypatch):
    for key in ("RANK", "WORLD_SIZE", "LOCAL_RANK", "LOCAL_WORLD_SIZE", "MASTER_ADDR", "MASTER_PORT"):
        monkeypatch.delenv(key, raising=False)
    slurm = {
        "SUBMITIT_EXECUTOR": "slurm",
        "SLURM_JOB_ID": "42",
        "SLURM_NTASKS": "4",
        "SLURM_JOB_NUM_NODES": "2",
        "SLURM_NODEID": "1",
        "SLURM_PROCID": "3",
        "SLURM_LOCALID": "1",
        "SLURM_JOB_NODELIST": "gpu[07-08]",
    }
    for key, value in slurm.items():
        monkeypatch.setenv(key, value)
    export_submitit_distributed_env()
    env = {k: os.environ[k] for k in ("RANK", "WORLD_SIZE", "LOCAL_RANK", "LOCAL_WORLD_SIZE", "MASTER_ADDR")}
    assert env == {
        "RANK": "3",
        "WORLD_SIZE": "4",
        "LOCAL_RANK": "1",
        "LOCAL_WORLD_SIZE": "2",
        "MASTER_ADDR": "gpu07",
    }
    assert 20000 <= int(os.environ["MASTER_PORT"]) <= 60000
    # under torchrun (RANK set) or for a one-task job nothing is touched
    monkeypatch.setenv("RANK", "0")
    monkeypatch.setenv("WORLD_SIZE", "1")
    export_submitit_distributed_env()
    assert os.environ["WORLD_SIZE"] == "1"
    monkeypatch.delenv("RANK")
    monkeypatch.setenv("SLURM_NTASKS", "1")
    export_submitit_distributed_env()
    assert "RANK" not in os.environ


@pytest.fixture(scope="session")
def world(tmp_path_factory):
    root = tmp_path_factory.getbasetemp() / "sweep-world"
    return root, build_world(root)


@pytest.mark.slow
@pytest.mark.sweep
def test_local_launcher_sweep_trains_and_evaluates_two_rungs(world):
    root, common = world
    run = [*common, *TINY]
    result = sweep("local", *run, "dataset=0.0625h,0.125h")
    assert result.returncode == 0, result.stderr[-3000:]
    # two submitit jobs, each its own process, each left a result
    assert len(list(root.glob(".hydra/train-evaluate-multirun/*/.submitit/*/*_result.pkl"))) == 2
    assert evaluation_grid(*run) == {
        "test-0.0625h-rn18-front-s0": True,
        "test-0.125h-rn18-front-s0": True,
        "test-0.25h-rn18-front-s0": False,
    }
    for rung in ("0.0625h", "0.125h"):
        (ev,) = root.glob(f"evaluate/test-{rung}-rn18-front-s0-*")
        doc = json.loads((ev / "metrics.json").read_text())
        assert doc["dataset"] == rung and doc["splits"]["test"]["all"]["n"] > 0
        (tr,) = root.glob(f"train/test-{rung}-rn18-front-s0-*")
        assert json.loads((tr / "manifest.json").read_text())["summary"]["total_steps"] == 4


@pytest.mark.slow
def test_a_job_of_two_submitit_tasks_trains_with_ddp(world):
    """Task-per-GPU, on CPUs: two tasks of one job get RANK/WORLD_SIZE from submitit and train together."""
    root, common = world
    result = sweep(
        "local", *common, *TINY, "dataset=0.0625h", "train.seed=5", "hydra.launcher.tasks_per_node=2"
    )
    assert result.returncode == 0, result.stderr[-3000:]
    (tr,) = root.glob("train/test-0.0625h-rn18-front-s5-*")
    assert json.loads((tr / "manifest.json").read_text())["summary"]["world_size"] == 2
    assert list(root.glob("evaluate/test-0.0625h-rn18-front-s5-*/COMPLETE"))
