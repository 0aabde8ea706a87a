"""held-out-frames: the val/test sessions rendered densely after the split, and only they."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hydra import compose, initialize_config_dir

from e2e_scale.cli import main
from e2e_scale.config import CONFIG_DIR
from e2e_scale.errors import UserError
from e2e_scale.logs import io
from e2e_scale.stages import registry
from e2e_scale.stages.dag import study_steps


def _compose(name: str, overrides: list[str]):
    with initialize_config_dir(str(CONFIG_DIR), version_base="1.3"):
        return compose(name, overrides=overrides)


def _digest(path: Path) -> str:
    return hashlib.sha1(path.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    root = tmp_path_factory.mktemp("held-out")
    common = ["profile=test", f"paths.root={root}"]
    for stage in ("generate", "validate", "split", "make-splits"):
        assert main([stage, *common]) == 0, stage
    cfg = _compose("held-out-frames", common)
    log_dir = registry.read("validate", cfg).usable_source()
    before = _digest(log_dir / "frames.parquet")
    assert main(["held-out-frames", *common]) == 0
    return {"root": root, "common": common, "cfg": cfg, "log": log_dir, "before": before}


def test_dense_frames_only_for_held_out_sessions_and_identical_where_the_log_has_them(world):
    cfg, log_dir = world["cfg"], world["log"]
    dense = registry.read("held-out-frames", cfg)
    frames = dense.frames()
    split = registry.read("split", cfg).sessions()
    held = set(split.loc[split["split"].isin(["val", "test"]), "session_id"])
    assert set(frames["session_id"]) == held  # every held-out session, no training session
    stride = int(cfg.held_out_frames.stride.test)
    assert stride < int(cfg.camera.stride)
    assert (frames["state_index"] % stride == 0).all()
    # a held-out session has a frame every `stride` states, from its first to its last state
    ego = io.read_table(log_dir, "ego_states.parquet", columns=["session_id", "state_index"])
    for sid, g in frames[frames["camera"] == "front"].groupby("session_id"):
        n = int((ego["session_id"] == sid).sum())
        assert sorted(g["state_index"]) == list(range(0, n, stride)), sid
    assert set(frames["camera"]) == {"front"}  # the test profile's study feeds the front camera only
    # the states the log rendered too are the same pictures, byte for byte: generate's renderer, same drive
    logged = io.read_table(log_dir, "frames.parquet")
    both = logged.merge(frames, on=["session_id", "state_index", "camera"], suffixes=("_log", "_dense"))
    assert len(both) >= len(held)
    for row in both.head(6).itertuples():
        assert (log_dir / row.path_log).read_bytes() == (dense.path / row.path_dense).read_bytes()
    s = dense.summary["splits"]["test"]
    assert s["frame_states"] >= 4 * s["log_frame_states"] and s["frame_every_s"] == stride / 10


def test_training_side_is_untouched(world):
    cfg = world["cfg"]
    # the log folder train reads is not written to, and no dense session is in any rung
    assert _digest(world["log"] / "frames.parquet") == world["before"]
    dense = set(registry.read("held-out-frames", cfg).frames()["session_id"])
    ladder = registry.read("make-splits", cfg)
    for rung in ladder.rungs:
        assert not dense & set(ladder.rung(rung)["session_id"]), rung
    # train's key is what it was: held-out-frames is no input of train
    assert "held-out-frames" not in registry.get("train").upstream(cfg)
    assert "held-out-frames" in registry.get("evaluate").upstream(cfg)


def test_a_drive_that_differs_from_the_log_is_refused(world):
    from e2e_scale.world import replay

    cfg, log_dir = world["cfg"], world["log"]
    sid = registry.read("held-out-frames", cfg).frames()["session_id"].iloc[0]
    ego = io.read_table(log_dir, "ego_states.parquet", sessions=[sid])
    (task,) = replay.replay_tasks(cfg, {sid: 1000}, ego.assign(x=ego["x"] + 0.5), world["root"] / "scratch")
    with pytest.raises(UserError, match="differs from its logged ego states"):
        replay.render_sessions(task)


def test_off_for_real_logs_and_a_stride_of_null(tmp_path):
    base = ["profile=test", f"paths.root={tmp_path}"]
    real = _compose("pipeline", [*base, f"source={tmp_path}"])
    assert not registry.get("held-out-frames").enabled(real)
    assert "held-out-frames" not in registry.get("evaluate").upstream(real)
    assert "held-out-frames" not in [s.stage for s in study_steps(real, [])]
    off = _compose("pipeline", [*base, "held_out_frames.stride.val=null", "held_out_frames.stride.test=null"])
    assert "held-out-frames" not in registry.get("evaluate").upstream(off)
    assert not registry.get("held-out-frames").enabled(_compose("pipeline", ["profile=paper"]))  # 10 Hz log
    steps = [s.stage for s in study_steps(_compose("pipeline", base), [])]
    assert steps.index("split") < steps.index("held-out-frames") < steps.index("evaluate")


def test_cameras_rendered_are_those_the_study_feeds(tmp_path):
    from e2e_scale.stages.held_out_frames import rendered_cameras

    base = ["profile=test", f"paths.root={tmp_path}"]
    assert rendered_cameras(_compose("pipeline", base)) == ["front"]
    three = _compose("pipeline", [*base, "fit_laws.camera_sets=[front,three]"])
    assert rendered_cameras(three) == ["front", "left", "right"]
    # another camera set is another artifact (its key), never a silent reuse of the front-only frames
    a = registry.artifact_for("held-out-frames", _compose("pipeline", base))
    b = registry.artifact_for("held-out-frames", three)
    assert a.key != b.key


def test_bad_stride_is_one_line(tmp_path, capsys):
    args = ["held-out-frames", "profile=test", f"paths.root={tmp_path}", "held_out_frames.stride.test=0"]
    assert main(args) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "held_out_frames.stride" in err[0]


def test_samples_on_dense_frames_are_denser_with_the_same_targets(world):
    """The val/test samples evaluate builds from the dense frames: more of them, each target what the log's
    own frame at that state gives."""
    from e2e_scale.training import samples

    cfg, log_dir = world["cfg"], world["log"]
    sessions, ego, frames = samples.read_log_tables(log_dir)
    dense = registry.read("held-out-frames", cfg).frames()
    ids = registry.read("make-splits", cfg).held_out("test")["session_id"].tolist()
    states = pd.concat([frames, dense])[["session_id", "state_index"]].drop_duplicates()
    labels = states.assign(
        status="labelled",
        reason="",
        action="lane_keep",
        action_distance_m=np.nan,
        action_angle_deg=np.nan,
        lane_sequence_id="q",
        match_score=1.0,
    )
    on_log = samples.build_samples(ego, sessions, frames, labels, ["front"], session_ids=ids)
    on_dense = samples.build_samples(ego, sessions, dense, labels, ["front"], session_ids=ids)
    assert len(on_dense) >= 4 * len(on_log) > 0
    key = ["session_id", "state_index"]
    pos = on_dense.table.reset_index().merge(on_log.table[key].reset_index(), on=key, suffixes=("", "_log"))
    assert len(pos) == len(on_log)
    np.testing.assert_array_equal(on_dense.waypoints[pos["index"]], on_log.waypoints[pos["index_log"]])
