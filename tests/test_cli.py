"""The dispatcher: help, unknown stages, unknown overrides, status."""

from __future__ import annotations

import subprocess
import sys

from e2e_scale.cli import main
from e2e_scale.stages import registry


def test_help_lists_every_stage(capsys):
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    for name in registry.stages():
        assert f"  {name} " in out


def test_unknown_stage_exits_2_with_the_list(capsys):
    assert main(["trian"]) == 2
    err = capsys.readouterr().err
    assert "unknown stage 'trian'" in err
    assert "generate" in err and "fit-laws" in err


def test_a_stage_whose_input_is_not_built_exits_3_naming_the_command(tmp_path, capsys):
    assert main(["split", "profile=test", f"paths.root={tmp_path}"]) == 3
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("e2e-scale split: error: ")
    assert err[0].endswith(f"build it with: e2e-scale validate profile=test paths.root={tmp_path}")
    assert main(["split", "profile=test", f"paths.root={tmp_path}", "split.ratios.train=2"]) == 1  # a setting


def test_unknown_override_fails_at_start_up(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "e2e_scale.cli", "generate", "world.hourz=3", f"paths.root={tmp_path}"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode != 0
    assert "hourz" in proc.stderr
    assert "Traceback" not in proc.stderr
    assert not (tmp_path / "generate").exists()


def test_status_lists_artifacts_for_the_composed_config(tmp_path, capsys):
    assert main(["status", f"paths.root={tmp_path}", "profile=test"]) == 0
    out = capsys.readouterr().out
    assert "generate" in out and "missing: e2e-scale generate" in out
    assert str(tmp_path / "generate" / "test-") in out


def test_unknown_group_option_is_one_line_listing_the_choices(capsys):
    assert main(["status", "dataset=7h"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "unknown dataset=7h" in err and "0.125h" in err and err.index("16h") < err.index("512h")


def test_unknown_key_is_one_line_naming_the_node_and_its_keys(capsys):
    assert main(["status", "split.resolutoin=8"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "unknown key split.resolutoin" in err and "'split' has no 'resolutoin'" in err
    assert "resolution" in err


def test_every_key_of_every_stage_config_passes_the_key_check():
    """The check never refuses a key a stage's composed config has (free-form nodes included)."""
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from e2e_scale.cli import unknown_config_key
    from e2e_scale.config import CONFIG_DIR

    def leaves(node, prefix=""):
        for k, v in node.items():
            key = f"{prefix}{k}"
            yield from leaves(v, f"{key}.") if isinstance(v, dict) and v else [key]

    with initialize_config_dir(str(CONFIG_DIR), version_base="1.3"):
        for spec in registry.stages().values():
            if spec.config_dir is not None:
                continue
            cfg = compose(spec.config_name, overrides=["profile=demo"] if spec.name == "pipeline" else [])
            keys = list(leaves(OmegaConf.to_container(cfg, resolve=False)))
            assert keys
            assert unknown_config_key([f"{k}=1" for k in keys]) is None, spec.name
