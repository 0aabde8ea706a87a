"""The artifact store: keys, atomic publication, no-op reruns, clear errors for missing inputs."""

from __future__ import annotations

import pytest

from e2e_scale.errors import MissingArtifactError
from e2e_scale.store import COMPLETE_MARKER, Artifact, BuildResult, artifact_key, content_key, publish


def test_key_ignores_dict_order_but_not_values():
    assert content_key({"a": 1, "b": {"c": 2, "d": 3}}) == content_key({"b": {"d": 3, "c": 2}, "a": 1})
    assert content_key({"a": 1}) != content_key({"a": 2})


def test_key_depends_on_inputs_and_schema_version(tmp_path):
    up1 = Artifact("generate", "demo", "aaaa", tmp_path)
    up2 = Artifact("generate", "demo", "bbbb", tmp_path)
    k1 = artifact_key("validate", 1, {"x": 1}, {"generate": up1})
    assert k1 != artifact_key("validate", 1, {"x": 1}, {"generate": up2})
    assert k1 != artifact_key("validate", 2, {"x": 1}, {"generate": up1})


def _writer(calls):
    def build(tmp):
        calls.append(tmp)
        (tmp / "table.txt").write_text("data")
        return BuildResult(counts={"rows": 1}, summary={"ok": True})

    return build


def test_publish_writes_manifest_config_and_marker_then_is_a_no_op(tmp_path):
    art = Artifact("generate", "demo", "k1", tmp_path, build_command="e2e-scale generate")
    calls: list = []
    path = publish(art, "a: 1\n", _writer(calls))
    assert (path / COMPLETE_MARKER).is_file() and (path / "table.txt").read_text() == "data"
    manifest = art.manifest()
    assert manifest["counts"] == {"rows": 1} and manifest["summary"] == {"ok": True}
    assert "python" in manifest["versions"] and (path / "config.yaml").read_text() == "a: 1\n"
    publish(art, "a: 1\n", _writer(calls))
    assert len(calls) == 1  # finished: the second run built nothing
    publish(art, "a: 1\n", _writer(calls), force=True)
    assert len(calls) == 2 and art.complete


def test_a_failing_build_leaves_nothing_a_later_stage_would_read(tmp_path):
    art = Artifact("generate", "demo", "k2", tmp_path)

    def broken(tmp):
        (tmp / "half.txt").write_text("half")
        raise RuntimeError("killed")

    with pytest.raises(RuntimeError):
        publish(art, "", broken)
    assert not art.path.exists() and not art.complete
    assert list((tmp_path / "generate").iterdir()) == []


def test_missing_input_names_the_command_that_builds_it(tmp_path):
    up = Artifact("generate", "demo", "k3", tmp_path, build_command="e2e-scale generate profile=test")
    art = Artifact("validate", "x", "k4", tmp_path, inputs={"generate": up})
    with pytest.raises(MissingArtifactError, match="e2e-scale generate profile=test"):
        publish(art, "", _writer([]))
    with pytest.raises(MissingArtifactError, match="build it with: e2e-scale generate profile=test"):
        up.require()


def test_a_live_builder_is_waited_for_and_its_artifact_reused(tmp_path, monkeypatch):
    """Parallel sweep jobs share artifacts: the second builder waits for the first instead of failing."""
    import subprocess
    import sys
    import time

    from e2e_scale.errors import UserError

    slow_builder = f"""
import time
from pathlib import Path
from e2e_scale.store import Artifact, BuildResult, publish
def build(tmp):
    time.sleep(3.0)
    (tmp / "table.txt").write_text("theirs")
    return BuildResult()
publish(Artifact("frame-cache", "demo", "k1", Path({str(tmp_path)!r})), "", build)
"""
    art = Artifact("frame-cache", "demo", "k1", tmp_path)
    lock = art.path.with_name(f".{art.path.name}.lock")
    other = subprocess.Popen([sys.executable, "-c", slow_builder])
    try:
        deadline = time.monotonic() + 60
        while not (lock.is_file() and lock.read_text().strip()):
            assert other.poll() is None and time.monotonic() < deadline
            time.sleep(0.05)
        monkeypatch.setenv("E2E_SCALE_LOCK_WAIT_S", "0.2")
        with pytest.raises(UserError, match=f"another process \\(pid {other.pid}\\) is building"):
            publish(art, "", _writer([]))
        monkeypatch.setenv("E2E_SCALE_LOCK_WAIT_S", "60")
        calls: list = []
        path = publish(art, "", _writer(calls))
        assert calls == [] and (path / "table.txt").read_text() == "theirs"  # built once, by the other
        assert other.wait(timeout=30) == 0 and not lock.exists()
    finally:
        other.kill()
        other.wait()
