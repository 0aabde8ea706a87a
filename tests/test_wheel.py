"""A wheel of the project, installed into a fresh virtualenv outside the checkout, runs the study: the configs
(the checkout's top-level ``configs/``) ship inside the package as ``e2e_scale/configs``, nothing is read from
the source tree."""

from __future__ import annotations

import os
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_a_wheel_in_a_fresh_venv_runs_help_and_the_test_study(tmp_path):
    wheels = tmp_path / "wheels"
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "-q",
            "--no-deps",
            "--no-build-isolation",
            "-w",
            str(wheels),
            str(REPO),
        ],
        check=True,
        timeout=600,
    )
    (wheel,) = wheels.glob("e2e_scale-*.whl")
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=300)
    # the dependencies (torch, trajdata, ...) come from this interpreter's site-packages as a plain path: the
    # .pth files inside a path added by a .pth line are not run, so the checkout's editable install stays out
    purelib = Path(sysconfig.get_paths()["purelib"])
    (site,) = (venv / "lib").glob("python3*/site-packages")
    (site / "deps.pth").write_text(f"{purelib}\n")
    py = venv / "bin" / "python"
    subprocess.run(
        [str(py), "-m", "pip", "install", "-q", "--no-deps", "--ignore-installed", str(wheel)],
        check=True,
        timeout=600,
    )
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "E2E_SCALE_CONFIG_DIR")}
    where = subprocess.run(
        [
            str(py),
            "-c",
            "import e2e_scale.config as c; print(c.__file__); print(c.CONFIG_DIR)",
        ],
        cwd=elsewhere,
        env=env,
        capture_output=True,
        text=True,
        check=True,
    ).stdout.split()
    assert all(str(REPO) not in w for w in where), where  # the wheel's package and configs, not the checkout
    shipped = {n for n in zipfile.ZipFile(wheel).namelist() if n.startswith("e2e_scale/configs/")}
    for path in (REPO / "configs").rglob("*.yaml"):  # every file of the top-level configs/
        assert f"e2e_scale/configs/{path.relative_to(REPO / 'configs').as_posix()}" in shipped, path
    composed = subprocess.run(
        [
            str(py),
            "-c",
            "from e2e_scale import study\n"
            "for p in ('demo', 'test', 'paper'):\n"
            "    cfg = study.compose([f'profile={p}', 'closed_loop/sim=highway_env'], 'closed-loop')\n"
            "    print(p, cfg.run_name, cfg.split.resolution, cfg.closed_loop.sim.name)",
        ],
        cwd=elsewhere,
        env=env,
        capture_output=True,
        text=True,
    )
    assert composed.returncode == 0, composed.stderr[-3000:]
    assert [line.split()[0] for line in composed.stdout.splitlines()] == ["demo", "test", "paper"]
    assert all(line.endswith(" 11 highway_env") for line in composed.stdout.splitlines()), composed.stdout
    cli = venv / "bin" / "e2e-scale"
    helped = subprocess.run([str(cli), "--help"], cwd=elsewhere, env=env, capture_output=True, text=True)
    assert helped.returncode == 0 and "pipeline" in helped.stdout
    tiny = [
        "profile=test",
        f"paths.root={tmp_path / 'outputs'}",
        "model.planner_width=64",
        "train.batch_size=8",
        "train.max_steps=2",
        "train.progress=false",
        "evaluate.figure_samples=2",
        "fit_laws.bootstrap.replicates=10",
        "pipeline.closed_loop=false",
    ]
    run = subprocess.run(
        [str(cli), "pipeline", *tiny], cwd=elsewhere, env=env, capture_output=True, text=True, timeout=1200
    )
    assert run.returncode == 0, run.stderr[-3000:]
    assert (tmp_path / "outputs" / "report" / "report.md").is_file()
