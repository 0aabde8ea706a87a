"""train.precision=auto: the probe, its per-machine cache, and the resolved value in the train key."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
import torch
from hydra import compose, initialize_config_dir

from e2e_scale.config import CONFIG_DIR
from e2e_scale.stages import registry
from e2e_scale.training import hardware, precision

TINY_MODEL = ["model.planner_width=64", "model.token_dim=64", "model.heads=4"]


def _cfg(root, *extra):
    with initialize_config_dir(str(CONFIG_DIR), version_base="1.3"):
        return compose(
            "train",
            overrides=["profile=test", f"paths.root={root}", "dataset=0.0625h", "train.device=cpu", *extra],
        )


@pytest.fixture
def fake_probe(monkeypatch, tmp_path_factory):
    """run_probe replaced by given figures; counts its calls (the real probe is tested on its own); a
    per-user cache of the test's own."""
    monkeypatch.setenv("E2E_SCALE_PROBE_CACHE", str(tmp_path_factory.mktemp("user-cache")))
    calls = []
    rates = {"fp32": 50.0, "bf16": 20.0, "channels_last": 0.8, "load": 0.0}  # channels_last: x contiguous

    def probe(setup, device="cpu", seconds=precision.PROBE_SECONDS):
        calls.append(setup)
        variants = {
            f"{p}/{fmt}": rates[p] * (rates["channels_last"] if fmt == "channels_last" else 1.0)
            for p, fmt in precision.VARIANTS
        }
        layout = {
            p: precision.decide_layout({fmt: variants[f"{p}/{fmt}"] for fmt in precision.LAYOUTS})
            for p in precision.PRECISIONS
        }
        return {
            "samples_per_s": {p: variants[f"{p}/{layout[p]}"] for p in precision.PRECISIONS},
            "memory_format": layout,
            "variants_samples_per_s": variants,
            "load_before": [rates["load"]] * 3,
            "load_after": [rates["load"]] * 3,
        }

    monkeypatch.setattr(precision, "run_probe", probe)
    monkeypatch.setattr(precision, "_memo", {})
    return calls, rates


def test_explicit_precision_is_kept_and_probes_nothing(tmp_path, fake_probe):
    calls, _ = fake_probe
    for value in ("fp32", "bf16"):
        assert precision.resolve_precision(_cfg(tmp_path, f"train.precision={value}")) == (value, {})
    assert not calls and not (tmp_path / precision.PROBE_DIR).exists()


def test_decision_keeps_fp32_unless_bf16_is_clearly_faster():
    assert precision.decide({"fp32": 43.0, "bf16": 20.0}) == "fp32"  # issue #17, no AMX: bf16 2x slower
    assert precision.decide({"fp32": 40.0, "bf16": 68.0}) == "bf16"  # an AMX CPU: ~1.7x faster
    assert precision.decide({"fp32": 40.0, "bf16": 42.0}) == "fp32"  # within the margin: the paper's fp32


def test_auto_probes_once_per_machine_and_setup_and_caches_on_disk(tmp_path, fake_probe):
    calls, rates = fake_probe
    cfg = _cfg(tmp_path, "train.precision=auto", "train.threads=2", *TINY_MODEL)
    resolved, info = precision.resolve_precision(cfg)
    assert resolved == "fp32" and len(calls) == 1
    assert info["samples_per_s"] == {"fp32": 50.0, "bf16": 20.0}
    assert info["machine"]["cpu_model"] == hardware.cpu_model() and info["memory_format"] == "contiguous"
    assert {"cpu_capability", "amx", "threads"} <= set(info["machine"]) and info["threads"] == 2
    (cached,) = (tmp_path / precision.PROBE_DIR).glob("precision-*.json")
    doc = json.loads(cached.read_text())
    assert doc["key"]["cpu_model"] == hardware.cpu_model() and doc["key"]["threads"] == 2
    assert doc["key"]["size"] == [int(cfg.camera.width), int(cfg.camera.height)]
    precision._memo.clear()  # a new process: reads the file, does not probe
    rates["bf16"] = 500.0
    assert precision.resolve_precision(cfg)[0] == "fp32" and len(calls) == 1
    # another thread count or input size is another probe
    assert precision.resolve_precision(
        _cfg(tmp_path, "train.precision=auto", "train.threads=1", *TINY_MODEL)
    )[0] == ("bf16")
    precision.resolve_precision(
        _cfg(
            tmp_path,
            "train.precision=auto",
            "train.threads=2",
            "train.image_width=32",
            "train.image_height=16",
        )
    )
    assert len(calls) == 3 and calls[-1]["size"] == [32, 16]
    assert len(list((tmp_path / precision.PROBE_DIR).glob("precision-*.json"))) == 3


def test_a_new_root_on_the_same_machine_reuses_the_per_user_cache(tmp_path, fake_probe, monkeypatch):
    calls, _ = fake_probe
    first = precision.resolve_precision(_cfg(tmp_path / "a", "train.precision=auto"))
    second = precision.resolve_precision(_cfg(tmp_path / "b", "train.precision=auto"))
    assert first[0] == second[0] and len(calls) == 1
    assert list((tmp_path / "b" / precision.PROBE_DIR).glob("precision-*.json"))  # copied into the root
    monkeypatch.setenv("E2E_SCALE_PROBE_CACHE", "")  # no per-user cache: a third root probes again
    precision.resolve_precision(_cfg(tmp_path / "c", "train.precision=auto"))
    assert len(calls) == 2


@pytest.mark.parametrize("winner", ["fp32", "bf16"])
def test_train_key_holds_the_resolved_precision(tmp_path, fake_probe, winner):
    _, rates = fake_probe
    rates.update({"fp32": 50.0, "bf16": 100.0 if winner == "bf16" else 20.0})
    auto = registry.artifact_for("train", _cfg(tmp_path, "train.precision=auto"))
    explicit = registry.artifact_for("train", _cfg(tmp_path, f"train.precision={winner}"))
    other = registry.artifact_for(
        "train", _cfg(tmp_path, f"train.precision={'fp32' if winner == 'bf16' else 'bf16'}")
    )
    assert auto.key == explicit.key != other.key
    # evaluate and closed-loop sit on that train artifact: the same keys as with the explicit value
    for stage in ("evaluate", "closed-loop"):
        a = registry.artifact_for(stage, _cfg(tmp_path, "train.precision=auto"))
        b = registry.artifact_for(stage, _cfg(tmp_path, f"train.precision={winner}"))
        assert a.key == b.key, stage


def test_cached_decision_resolves_without_importing_torch(tmp_path, fake_probe):
    precision.resolve_precision(_cfg(tmp_path, "train.precision=auto"))  # writes the cache
    code = (
        "import sys\n"
        "from hydra import compose, initialize_config_dir\n"
        "from e2e_scale.config import CONFIG_DIR\n"
        "from e2e_scale.stages import registry\n"
        "from e2e_scale.training.precision import resolve_precision\n"
        "registry.stages()  # every stage's primary config offered to Hydra\n"
        "with initialize_config_dir(str(CONFIG_DIR), version_base='1.3'):\n"
        f"    cfg = compose('train', overrides=['profile=test', 'paths.root={tmp_path}', 'dataset=0.0625h',"
        " 'train.device=cpu', 'train.precision=auto'])\n"
        "print(resolve_precision(cfg)[0], 'torch' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split() == ["fp32", "False"]


def test_real_probe_times_both_precisions_and_restores_threads():
    setup = {
        "backbone": "rn18",
        "cameras": ["front"],
        "model": {
            "token_dim": 64,
            "heads": 4,
            "planner_width": 32,
            "planner_layers": 1,
            "distance_bins_m": [0.0, 10.0, 50.0],
            "output_scale_m": 10.0,
            "prior": "none",
        },
        "size": [32, 16],
        "batch": 2,
        "threads": 1,
    }
    before, rng = torch.get_num_threads(), torch.get_rng_state()
    figures = precision.run_probe(setup, "cpu", seconds=0.3)
    assert set(figures["samples_per_s"]) == {"fp32", "bf16"} and min(figures["samples_per_s"].values()) > 0
    assert set(figures["variants_samples_per_s"]) == {
        "fp32/contiguous",
        "fp32/channels_last",
        "bf16/contiguous",
        "bf16/channels_last",
    }
    assert min(figures["steps"].values()) >= precision.PROBE_MIN_STEPS
    for p, fmt in figures["memory_format"].items():  # each precision's rate is that of its chosen layout
        assert figures["samples_per_s"][p] == figures["variants_samples_per_s"][f"{p}/{fmt}"]
    for v, (lo, hi) in figures["samples_per_s_range"].items():
        assert lo <= figures["variants_samples_per_s"][v] <= hi
    assert torch.get_num_threads() == before and torch.equal(torch.get_rng_state(), rng)


def test_machine_facts_name_the_kernel_path():
    facts = hardware.machine_facts(3)
    assert facts["threads"] == 3 and facts["cpu_capability"] == torch.backends.cpu.get_cpu_capability()
    try:
        with open("/proc/cpuinfo") as fh:
            amx = " amx_tile" in fh.read()
    except OSError:
        amx = False
    assert facts["amx"] is amx
    line = hardware.facts_line(facts)
    assert facts["cpu_model"] in line and ("AMX yes" if amx else "AMX no") in line


@pytest.mark.parametrize("supported", [True, False])
def test_auto_on_cuda_is_bf16_where_the_device_supports_it(tmp_path, fake_probe, monkeypatch, supported):
    calls, _ = fake_probe
    monkeypatch.setattr(torch.cuda, "is_bf16_supported", lambda *a, **k: supported)
    resolved, info = precision.resolve_precision(_cfg(tmp_path, "train.precision=auto", "train.device=cuda"))
    assert resolved == ("bf16" if supported else "fp32") and "bf16" in info["reason"]
    assert not calls  # no CPU probe on a GPU


def test_layout_keeps_contiguous_unless_channels_last_is_clearly_faster():
    # the AMX Xeon, the demo's step: 97 ms contiguous against 124 ms channels-last
    assert precision.decide_layout({"contiguous": 16 / 0.097, "channels_last": 16 / 0.124}) == "contiguous"
    assert precision.decide_layout({"contiguous": 100.0, "channels_last": 104.0}) == "contiguous"
    assert precision.decide_layout({"contiguous": 100.0, "channels_last": 130.0}) == "channels_last"


def test_memory_format_explicit_or_from_the_probe_and_never_in_the_key(tmp_path, fake_probe):
    calls, rates = fake_probe
    assert precision.resolve_memory_format(_cfg(tmp_path, "train.memory_format=channels_last")) == (
        "channels_last",
        {},
    )
    assert not calls
    rates["channels_last"] = 1.3  # channels-last trains 1.3x faster here
    layout, info = precision.resolve_memory_format(_cfg(tmp_path, "train.memory_format=auto"))
    assert layout == "channels_last" and "channels_last 65.0" in info["reason"] and len(calls) == 1
    # the precision probe and the layout are one probe
    assert precision.resolve_precision(_cfg(tmp_path, "train.precision=auto", "train.memory_format=auto"))
    assert len(calls) == 1
    keys = {
        registry.artifact_for(stage, _cfg(tmp_path, f"train.memory_format={fmt}")).key
        for fmt in ("contiguous", "channels_last", "auto")
        for stage in ("train",)
    }
    assert len(keys) == 1


def test_a_probe_under_load_decides_nothing_and_is_not_kept_for_other_roots(tmp_path, fake_probe):
    calls, rates = fake_probe
    rates.update({"load": 50.0, "bf16": 100.0, "channels_last": 1.5})  # the neighbours were measured too
    resolved, info = precision.resolve_precision(_cfg(tmp_path / "a", "train.precision=auto"))
    assert resolved == "fp32" and info["loaded"] and "too noisy to decide" in info["reason"]
    cfg = _cfg(tmp_path / "a", "train.precision=auto", "train.memory_format=auto")
    assert precision.resolve_memory_format(cfg)[0] == "contiguous"
    precision.resolve_precision(_cfg(tmp_path / "a", "train.precision=auto"))
    assert len(calls) == 1  # the root keeps it
    precision._memo.clear()
    precision.resolve_precision(_cfg(tmp_path / "b", "train.precision=auto"))
    assert len(calls) == 2  # a fresh root probes again


def test_the_suite_keeps_the_probe_cache_out_of_the_users_home():
    """conftest.py gives the session a home of its own: the per-user probe cache lies inside it."""
    import os
    import pwd
    from pathlib import Path

    cache = precision.machine_cache()
    home = Path(pwd.getpwuid(os.getuid()).pw_dir)
    assert cache is not None and Path(os.environ["HOME"]) in cache.parents
    assert home not in cache.parents
