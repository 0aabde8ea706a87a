"""Plug-ins through entry points: a toy stage, a toy import format and a toy closed-loop simulator, each one
module (``tests/toy_plugins/``), installed the way ``pip install`` of a package declaring them installs them
(a ``*.dist-info`` folder with ``entry_points.txt`` on the path). Each appears in ``e2e-scale --help``, in
its config group and in the messages that list choices, and runs."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

TOYS = Path(__file__).resolve().parent / "toy_plugins"
ENTRY_POINTS = """\
[e2e_scale.stages]
import-hours = toy_import_hours

[e2e_scale.formats]
toy = toy_format

[e2e_scale.sims]
toy = toy_sim
"""


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> dict[str, str]:
    """The environment of a process in which a package declaring the three toys is installed."""
    site = tmp_path_factory.mktemp("site-packages")
    dist = site / "e2e_scale_toys-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: e2e-scale-toys\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text(ENTRY_POINTS)
    path = os.pathsep.join(p for p in (str(site), str(TOYS), os.environ.get("PYTHONPATH", "")) if p)
    return {**os.environ, "PYTHONPATH": path}


def run_python(env: dict[str, str], *args: str) -> subprocess.CompletedProcess:
    out = subprocess.run(
        [sys.executable, *args], env=env, capture_output=True, text=True, timeout=300, check=False
    )
    assert out.returncode == 0, out.stderr[-3000:]
    return out


def test_the_toys_are_listed_in_the_help(toys):
    sections = {part.split("\n", 1)[0]: part for part in toys["help"].split("\n\n")}
    stages = sections["stages:"]
    formats = sections["import formats (format=<name>):"]
    sims = sections["closed-loop simulators (closed_loop/sim=<name>):"]
    assert "  import-hours  " in stages and "a toy stage: the hours" in stages
    assert "format=gnss|commonroad|av2|nuscenes|trajdata|toy source=<dir>" in stages  # import's own line
    assert "\n  toy " in formats and "\n  toy " in sims


SCRIPT = textwrap.dedent(
    """
    import contextlib, io, json, sys
    from pathlib import Path

    from e2e_scale import cli, configs_gen
    from e2e_scale.sim import backends
    from e2e_scale.sim.vehicle import VehicleParams
    from e2e_scale.stages import registry
    from e2e_scale.study import compose

    source, root = sys.argv[1:3]
    common = ["profile=test", f"paths.root={root}", f"source={source}", "importer.workers=1"]
    out = {}
    help_text = io.StringIO()
    with contextlib.redirect_stdout(help_text):
        cli.main(["--help"])
    out["help"] = help_text.getvalue()
    out["docs_table"] = configs_gen.plugin_tables()
    out["own_table"] = configs_gen.plugin_tables(own_only=True)
    out["import"] = cli.main(["import", "format=toy", *common])
    out["stage"] = cli.main(["import-hours", "format=toy", *common])
    cfg = compose(["format=toy", *common], "import-hours")
    out["table"] = registry.read("import-hours", cfg).table().to_dict("records")
    help_text = io.StringIO()
    with contextlib.redirect_stdout(help_text):
        cli.main(["import", "--help"])  # Hydra's help: the config groups and their options
    out["groups"] = [line.strip() for line in help_text.getvalue().splitlines() if ": " in line]
    out["unknown_format"] = cli.unknown_group_option(["format=nope"])
    out["unknown_sim"] = cli.unknown_group_option(["closed_loop/sim=nope"])
    loop = compose(["profile=test", "closed_loop/sim=toy", "closed_loop.length_km=0.1",
                    "closed_loop.instances=1", "closed_loop.sim.lane_width_m=4.0"], "closed-loop").closed_loop
    sim = backends.backend_of(loop)
    sim.check(loop)
    scenarios, instances, dynamics = sim.build(loop, VehicleParams())
    out["sim"] = {"type": type(sim).__name__, "scenarios": [s.name for s in scenarios],
                  "instances": len(instances), "dynamics": dynamics,
                  "drivable": scenarios[0].drivable.geometry.area, "key": backends.key_of(loop)}
    print(json.dumps(out))
    """
)


@pytest.fixture(scope="module")
def toys(installed, tmp_path_factory) -> dict:
    """What a process with the toys installed reports: the CLI's help, the import of two toy drives and the
    toy stage on it, Hydra's config groups, the choices messages and the toy simulator's build."""
    tmp_path = tmp_path_factory.mktemp("toys")
    source = tmp_path / "drives"
    source.mkdir()
    for k, seconds in enumerate((60, 120)):  # 3 minutes at 10 m/s
        drive = {"lat": 48.1 + 0.01 * k, "lon": 11.5, "speed_mps": 10.0, "seconds": seconds}
        (source / f"drive{k}.json").write_text(json.dumps(drive))
    script = tmp_path / "toys.py"
    script.write_text(SCRIPT)
    lines = run_python(installed, str(script), str(source), str(tmp_path / "root")).stdout.splitlines()
    return json.loads(lines[-1])


def test_the_toys_are_rows_of_the_docs_tables_and_stay_out_of_the_shipped_ones(toys):
    table = toys["docs_table"]
    assert "| `e2e-scale import-hours` | `toy_import_hours` | a toy stage: the hours" in table
    assert "| `format=toy` | `toy_format` | Toy drives (one JSON file each)" in table
    assert "| `closed_loop/sim=toy` | `toy_sim` | One straight lane of a width of its own" in table
    assert "toy" not in toys["own_table"].replace("format=gnss/commonroad/av2/nuscenes/trajdata/toy", "")


def test_the_toys_run_and_sit_in_their_config_groups(toys):
    out = toys
    assert out["import"] == 0 and out["stage"] == 0
    (row,) = out["table"]
    assert row["format"] == "toy" and row["sessions"] == 2
    assert row["hours"] == pytest.approx(180 / 3600, rel=0.02)
    groups = dict(line.split(": ", 1) for line in out["groups"])
    assert "toy" in groups["format"].split(", ") and "toy" in groups["closed_loop/sim"].split(", ")
    assert "toy" in out["unknown_format"].split("choose one of: ")[1].split(", ")
    assert "toy" in out["unknown_sim"].split("choose one of: ")[1].split(", ")
    sim = out["sim"]
    assert sim["type"] == "ToySim" and sim["scenarios"] == ["straight"] and sim["instances"] == 1
    assert sim["drivable"] == pytest.approx(4.0 * (100.0 + 200.0), rel=0.05)  # the route's margin too
    assert sim["dynamics"] is None
    assert sim["key"] == {"sim": "toy", "toy": {"lane_width_m": 4.0, "speed_mps": 15.0}}
