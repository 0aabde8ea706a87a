"""The stage contract: a stage added with one module and one registration line is picked up by the CLI, the
study's order, ``status``, the pipeline and the report, with no other file touched (its primary config is
made by the registry)."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from _study_helpers import tiny_study_once
from e2e_scale.errors import UserError
from e2e_scale.stages import dag, registry
from e2e_scale.stages.contract import Command, Input, Stage
from e2e_scale.stages.status import status_rows
from e2e_scale.study import compose

TOY_MODULE = "toy_cluster_sizes"
TOY_SOURCE = textwrap.dedent(
    '''
    """A toy stage: the split's cluster sizes (what a contributor's first stage looks like)."""

    import pandas as pd

    from e2e_scale.stages import registry
    from e2e_scale.stages._runner import run_stage
    from e2e_scale.stages.contract import Input, Reader, Stage
    from e2e_scale.store import BuildResult


    class ClusterSizesReader(Reader):
        def sizes(self) -> pd.DataFrame:
            return pd.read_csv(self.path / "sizes.csv")


    class ClusterSizes(Stage):
        name = "cluster-sizes"
        help = "a toy stage: how many sessions each cluster of the split holds"
        inputs = (Input("split"),)
        reader = ClusterSizesReader

        def identity(self, cfg):
            return cfg.run_name, {"resolution": cfg.split.resolution}

        def run(self, cfg):
            sessions = registry.read("split", cfg).sessions()

            def build(cfg, artifact, out):
                sizes = sessions.groupby("cluster").size().rename("sessions").reset_index()
                sizes.to_csv(out / "sizes.csv", index=False)
                return BuildResult(summary={"clusters": len(sizes), "largest": int(sizes["sessions"].max())})

            return run_stage(cfg, self.name, build).path


    STAGE = ClusterSizes()
    '''
)


def write_toy(folder: Path) -> None:
    """The toy stage's one module (no file of the project is touched)."""
    (folder / f"{TOY_MODULE}.py").write_text(TOY_SOURCE)


@pytest.fixture
def toy_stage(tmp_path, monkeypatch):
    write_toy(tmp_path)
    monkeypatch.syspath_prepend(str(tmp_path))
    registry.register(TOY_MODULE)  # the one registration line
    yield tmp_path
    registry.unregister(TOY_MODULE)
    sys.modules.pop(TOY_MODULE, None)


def test_the_derived_order_is_the_papers(tmp_path):
    names = [s.name for s in dag.study_order()]
    assert names == [
        "generate",
        "import",
        "convert-frames",
        "validate",
        "split",
        "label",
        "make-splits",
        "plan",
        "held-out-frames",
        "train",
        "evaluate",
        "fit-laws",
        "plan-data",
        "closed-loop",
        "report",
    ]
    cfg = compose(["profile=test", f"paths.root={tmp_path}"], "pipeline")
    assert (
        [s.name for s in dag.data_stages(cfg)]
        == [  # no source=, no convert_frames.to
            n for n in names[:9] if n not in ("import", "convert-frames")
        ]
    )
    real = compose(["profile=test", f"paths.root={tmp_path}", f"source={tmp_path}"], "pipeline")
    assert "generate" not in [s.name for s in dag.data_stages(real)]


def test_a_toy_stage_joins_the_order_status_and_the_help(toy_stage, tmp_path, capsys):
    names = [s.name for s in dag.study_order()]
    assert names.index("split") < names.index("cluster-sizes") < names.index("train")
    assert names[-1] == "report"  # the report reads every other step, the toy one too
    cfg = compose(["profile=test", f"paths.root={tmp_path}"], "pipeline")
    steps = [s.label for s in dag.study_steps(cfg)]
    assert steps.index("cluster-sizes") < steps.index("train 0.0625h rn18 front s0")
    rows = {step: state for step, _key, state, _path in status_rows(cfg, [])}
    assert rows["cluster-sizes"] == "missing: e2e-scale cluster-sizes"
    assert compose(["profile=test"], "cluster-sizes").stage == "cluster-sizes"  # its generated primary
    from e2e_scale.cli import main

    assert main(["--help"]) == 0
    assert re.search(r"\n  cluster-sizes +a toy stage", capsys.readouterr().out)


def test_a_cycle_of_inputs_is_one_line(toy_stage, monkeypatch):
    split = registry.get("split")
    monkeypatch.setattr(type(split), "inputs", (Input("validate"), Input("cluster-sizes")))
    with pytest.raises(UserError, match=r"inputs form a cycle: split -> cluster-sizes -> split$"):
        dag.study_order()


def test_a_stage_reads_another_only_through_its_reader(toy_stage, tmp_path):
    cfg = compose(["profile=test", f"paths.root={tmp_path}"], "pipeline")
    with pytest.raises(UserError, match="build it with: e2e-scale split"):
        registry.read("split", cfg)


def test_no_stage_module_imports_another():
    """Stages meet only through the registry and readers: no `from e2e_scale.stages import <stage>`."""
    stages_dir = Path(registry.__file__).parent
    stage_modules = {m.rsplit(".", 1)[1] for m in registry.STAGE_MODULES if m.startswith("e2e_scale.stages.")}
    offenders = []
    for path in stages_dir.glob("*.py"):
        text = path.read_text()
        for mod in stage_modules - {path.stem}:
            if f"from e2e_scale.stages import {mod}" in text or f"e2e_scale.stages.{mod} import" in text:
                offenders.append(f"{path.name} imports {mod}")
            if f"from e2e_scale.stages import {mod} as" in text:
                offenders.append(f"{path.name} imports {mod}")
    assert not offenders, offenders


def test_help_imports_no_heavy_library():
    """Stage modules keep torch, the simulator and figures inside their functions: `--help` stays quick."""
    code = (
        "import sys; from e2e_scale.cli import main; main(['--help']); "
        "print(sorted(m for m in ('torch', 'trajdata', 'matplotlib', 'networkx', 'shapely', 'cv2') "
        "if m in sys.modules))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True
    )
    assert out.stdout.strip().splitlines()[-1] == "[]"


def test_every_entry_is_a_stage_with_an_identity_or_a_command_without_one():
    stages, commands = registry.stages(), registry.commands()
    assert set(commands) == {"pipeline", "status", "train-evaluate"}
    assert not set(stages) & set(commands) and {**stages, **commands}.keys() == registry.entries().keys()
    for name, stage in stages.items():
        assert isinstance(stage, Stage) and stage.name == name and stage.help
    for name, command in commands.items():
        assert isinstance(command, Command) and not isinstance(command, Stage)
        assert command.name == name and command.help
        assert not hasattr(command, "identity") and not hasattr(command, "inputs")
    with pytest.raises(UserError, match="'pipeline'; stages: generate"):
        registry.get("pipeline")  # a command is no stage: nobody reads its artifact


@pytest.fixture(scope="module")
def tiny_study(tmp_path_factory):
    return tiny_study_once(tmp_path_factory)


@pytest.mark.slow
def test_a_toy_stage_runs_in_the_pipeline_and_the_report_and_as_a_plugin(tiny_study, tmp_path):
    """On a finished tiny study: the pipeline builds only the toy stage (and the report that now has its
    section); the toy stage also runs as an installed plugin (an entry point) from the command line."""
    shared, shared_overrides, _seconds = tiny_study
    root = tmp_path / "study"
    shutil.copytree(shared, root)  # the shared tiny study stays as other tests expect it
    overrides = [o for o in shared_overrides if not o.startswith("paths.root=")] + [f"paths.root={root}"]
    plugin = tmp_path / "plugin"
    plugin.mkdir()
    write_toy(plugin)
    dist = plugin / "toy_cluster_sizes-0.1.dist-info"  # what `pip install` of a package with it writes
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: toy-cluster-sizes\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text(f"[e2e_scale.stages]\ncluster-sizes = {TOY_MODULE}\n")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(plugin), os.environ.get("PYTHONPATH", "")])}
    cli = [sys.executable, "-m", "e2e_scale.cli"]
    one = subprocess.run(
        [*cli, "cluster-sizes", *overrides], env=env, capture_output=True, text=True, timeout=300
    )
    assert one.returncode == 0, one.stderr[-2000:]
    built = list((root / "cluster-sizes").glob("test-*/COMPLETE"))
    assert len(built) == 1
    run = subprocess.run(
        [*cli, "pipeline", *overrides, "pipeline.closed_loop=false"],
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert run.returncode == 0, run.stderr[-2000:]
    assert re.search(r"cluster-sizes\s*\|\s*up to date", run.stderr + run.stdout)
    report = (root / "report" / "report.md").read_text()
    assert "cluster-sizes" in report and "largest" in report
