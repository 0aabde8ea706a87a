"""The sweep on a real SLURM cluster (scripts/slurm/start-cluster.sh; `make test-slurm`).

A sweep finishes and fit-laws finds every run; a job SIGKILLed mid-run fails the sweep in bounded time
instead of hanging it; a job requeued mid-run resumes from its checkpoint. Skipped without a cluster,
failed without one under E2E_SLURM_REQUIRED=1 (what `make test-slurm` sets).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import time
from pathlib import Path

import pytest

from _sweep_helpers import TINY, build_world, evaluation_grid, grid_overrides, popen_sweep, sweep
from e2e_scale.cli import main

pytestmark = [pytest.mark.slurm, pytest.mark.sweep]

#: one core, 1 GiB and no GPU per job on the two-core test node
SLURM = [
    "hydra.launcher.gpus_per_node=null",
    "hydra.launcher.cpus_per_task=1",
    "hydra.launcher.mem_gb=1",
    "hydra.launcher.timeout_min=10",
]


def _slurm(*args: str) -> str:
    return subprocess.run(list(args), capture_output=True, text=True, timeout=30, check=True).stdout


@pytest.fixture(scope="session")
def cluster() -> None:
    ok = shutil.which("sinfo") is not None
    if ok:
        ok = subprocess.run(["sinfo", "-h"], capture_output=True, timeout=30).returncode == 0
    if ok:
        ok = (
            subprocess.run(["sacct", "-n", "-X", "-S", "now"], capture_output=True, timeout=30).returncode
            == 0
        )
    if not ok:
        why = "no SLURM cluster with accounting answers (scripts/slurm/start-cluster.sh; make test-slurm)"
        if os.environ.get("E2E_SLURM_REQUIRED") == "1":
            pytest.fail(why)
        pytest.skip(why)


@pytest.fixture(scope="session")
def world(tmp_path_factory, cluster):
    root = tmp_path_factory.getbasetemp() / "sweep-world"
    return root, build_world(root)


def _job_ids(root: Path, sweep_dirs_before: set[Path]) -> list[str]:
    """The SLURM ids (``<id>``, or ``<array>_<task>`` for several) of the jobs of the sweeps started after
    ``sweep_dirs_before``: submitit's folder of each holds its pickled call."""
    new = set(root.glob(".hydra/train-evaluate-multirun/*")) - sweep_dirs_before
    return sorted(
        p.name for d in new for p in (d / ".submitit").iterdir() if (p / f"{p.name}_submitted.pkl").is_file()
    )


def _states(job_id: str) -> list[str]:
    """Every accounting record of a job (-D: each requeue is one), oldest first."""
    out = _slurm("sacct", "-n", "-X", "-D", "-P", "-o", "State", "-j", job_id)
    return [line.split()[0] for line in out.splitlines() if line.strip()]


def test_slurm_sweep_then_fit_laws_finds_every_run(world):
    root, common = world
    study = [*common, *TINY, "seeds=[1]"]  # seed 1: runs of their own, not the local sweep's
    before = set(root.glob(".hydra/train-evaluate-multirun/*"))
    grid = grid_overrides(*study)
    assert grid[0] == "dataset=0.0625h,0.125h,0.25h" and grid[-1] == "train.seed=1"
    result = sweep("slurm", *study, *SLURM, *grid)
    assert result.returncode == 0, result.stderr[-3000:]
    jobs = _job_ids(root, before)
    assert len(jobs) == 3
    for job in jobs:
        deadline = time.time() + 30  # the controller's last record reaches slurmdbd a moment later
        while _states(job)[-1:] != ["COMPLETED"] and time.time() < deadline:
            time.sleep(1)
        assert _states(job)[-1] == "COMPLETED", job
    assert set(evaluation_grid(*study).values()) == {True}
    # fit-laws with no path typed: the evaluation grid of the same config, through the store
    assert main(["fit-laws", *study, "fit_laws.bootstrap.replicates=0", "fit_laws.figures=false"]) == 0
    (fit,) = root.glob("fit-laws/test-study-*")
    points = (fit / "points.csv").read_text()
    assert all(f"{h}," in points for h in ("0.0625", "0.125", "0.25"))


def test_a_job_killed_mid_run_fails_the_sweep_instead_of_hanging(world):
    root, common = world
    before = set(root.glob(".hydra/train-evaluate-multirun/*"))
    started = time.time()
    # the job SIGKILLs its own process when step 3 begins (after the checkpoint of step 2)
    result = sweep(
        "slurm",
        *common,
        *TINY,
        *SLURM,
        "dataset=0.0625h",
        "train.seed=2",
        "train.fault_at_step=3",
        timeout=240,
    )
    elapsed = time.time() - started
    assert result.returncode != 0
    assert "has not produced any output" in result.stderr and "FAILED" in result.stderr
    assert elapsed < 120, f"the failed job took {elapsed:.0f} s to surface"
    (job,) = _job_ids(root, before)
    assert _states(job)[-1] == "FAILED"
    assert not list(root.glob("train/test-0.0625h-rn18-front-s2-*"))  # nothing published
    (work,) = root.glob("train/.work-test-0.0625h-rn18-front-s2-*")
    assert (work / "checkpoint.pt").is_file()  # the progress before the kill is kept for a rerun


@pytest.mark.parametrize(
    ("how", "seed"),
    [
        ("scontrol", 3),  # `scontrol requeue`: an admin's requeue or a preemption
        ("timeout", 4),  # the USR2 SLURM sends signal_delay_s before the time limit: submitit requeues
    ],
)
def test_a_requeued_job_resumes_from_its_checkpoint(world, tmp_path, how, seed):
    root, common = world
    before = set(root.glob(".hydra/train-evaluate-multirun/*"))
    slow = ["dataset=0.0625h", f"train.seed={seed}", "train.max_steps=12", "train.step_delay_s=1.0"]
    name = f"test-0.0625h-rn18-front-s{seed}"
    log = tmp_path / "sweep.log"
    proc = popen_sweep("slurm", *common, *TINY, *SLURM, *slow, log=log)
    try:
        deadline = time.time() + 120
        while not list(root.glob(f"train/.work-{name}-*/checkpoint.pt")):
            assert proc.poll() is None, log.read_text()[-3000:]
            assert time.time() < deadline, "no checkpoint after 120 s"
            time.sleep(0.5)
        (job,) = _job_ids(root, before)
        if how == "scontrol":
            _slurm("scontrol", "requeue", job)
        else:
            _slurm("scancel", "--signal=USR2", job)
        # SLURM holds a requeued job ~2 min (BeginTime); a test need not wait for that
        deadline = time.time() + 60
        while "PENDING" not in _slurm("squeue", "-h", "-j", job, "-o", "%T"):
            assert time.time() < deadline, "the requeued job never went back to PENDING"
            time.sleep(0.5)
        _slurm("scontrol", "update", f"JobId={job}", "StartTime=now")
        proc.wait(timeout=180)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, log.read_text()[-3000:]
    assert "REQUEUED" in _states(job)
    if how == "timeout":
        job_log = next(root.glob(f".hydra/train-evaluate-multirun/*/.submitit/{job}/{job}_0_log.out"))
        assert "remaining timeouts" in job_log.read_text()  # submitit's requeue, max_num_timeout
    (run,) = root.glob(f"train/{name}-*")
    summary = json.loads((run / "manifest.json").read_text())["summary"]
    assert 2 <= summary["resumed_from_step"] < 12 and summary["total_steps"] == 12
    steps = [json.loads(line)["step"] for line in (run / "steps.jsonl").read_text().splitlines()]
    assert steps == list(range(12))  # no step lost or repeated across the requeue
    (ev,) = root.glob(f"evaluate/{name}-*")
    assert (ev / "COMPLETE").is_file()
