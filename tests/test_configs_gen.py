"""The generated files are current: the commented section YAMLs and common.yaml's top-level keys (from the
schema's field metadata) and the plug-in tables of docs/plugins.md (from the registry). A stale one fails
naming the command to rerun."""

from __future__ import annotations

from dataclasses import dataclass, fields

import yaml
from omegaconf import OmegaConf

from e2e_scale import configs_gen
from e2e_scale.config import CONFIG_DIR
from e2e_scale.fields import setting


def test_the_section_yamls_and_the_plugin_tables_are_current():
    stale = configs_gen.stale()
    assert not stale, f"stale generated files {[str(p) for p in stale]}: run `{configs_gen.COMMAND}`"


def test_every_key_of_every_section_has_a_help_and_a_file():
    assert configs_gen.missing_help() == []
    names = configs_gen.section_names()
    assert sorted(p.stem for p in (CONFIG_DIR / "section").glob("*.yaml")) == sorted(names)


def test_a_section_yaml_loads_to_the_schema_defaults():
    defaults, groups = configs_gen.schema_defaults(), configs_gen.group_keys()
    files = configs_gen.section_files()
    for path, text in files.items():
        name = path.stem
        loaded = yaml.safe_load(text)
        if name == "common":  # the schema's own keys, beside the defaults list and hydra's settings
            top = {k: v for k, v in defaults.items() if not isinstance(v, dict) and k not in groups}
            assert {k: loaded[k] for k in top} == top
            continue
        expected = {k: v for k, v in defaults[name].items() if f"{name}.{k}" not in groups}
        assert loaded == {name: expected}, name


@dataclass
class _Toy:
    gap_m: float = setting(5.0, "m", "fixes further apart get points this densely")
    mix: dict = setting({"day": 0.8, "night": 0.2}, "fraction", "share of driving", keys={"day": "sun up"})
    names: list = setting(["a", "b"], "", "in this order")
    plain: bool = True


def test_setting_keeps_unit_help_and_a_fresh_copy_of_a_mutable_default():
    a, b = _Toy(), _Toy()
    a.mix["day"] = 0.0
    assert b.mix == {"day": 0.8, "night": 0.2} and a.names is not b.names
    meta = {f.name: f.metadata for f in fields(_Toy)}
    assert meta["gap_m"]["unit"] == "m" and meta["gap_m"]["help"].startswith("fixes")
    lines = configs_gen._node_lines(_Toy, OmegaConf.to_container(OmegaConf.structured(_Toy)), "t", 2, set())
    assert lines[0] == "  gap_m: 5.0                   # fixes further apart get points this densely [m]"
    assert lines[1].startswith("  mix:") and lines[1].endswith("# share of driving [fraction]")
    assert lines[2] == "    day: 0.8                   # sun up" and lines[3] == "    night: 0.2"
    assert lines[4].startswith("  names: [a, b]") and lines[5] == "  plain: true"


def test_a_checkout_reads_its_top_level_configs(monkeypatch, tmp_path):
    from pathlib import Path

    from e2e_scale.config import config_dir

    monkeypatch.delenv("E2E_SCALE_CONFIG_DIR", raising=False)
    assert config_dir() == Path(__file__).resolve().parents[1] / "configs"
    monkeypatch.setenv("E2E_SCALE_CONFIG_DIR", str(tmp_path))
    assert config_dir() == tmp_path
