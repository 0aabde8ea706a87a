"""`e2e-scale validate`: a hand-built valid log folder passes; each defect quarantines the right session.

The folder is built here (not by the world generator) so these tests pin the contract, not one producer.
"""

from __future__ import annotations

import json
import math
import shutil
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest

from _log_fixtures import (  # the hand-built log folder and its defects
    CAM_H,
    CAM_W,
    CORRUPTIONS,
    PARAMS,
    SESSIONS,
    STATES,
    _edit_ego,
    _latlon,
    ego_for,
    lat_out_of_range,
    missing_frame,
    nan_timestamp,
    quarantined,
    run_checks,
    run_cli,
    teleport_xy,
    undecodable_frame,
    validate_dir,
    write_log_folder,
)
from e2e_scale.logs import checks, io, schema


@pytest.fixture(scope="module")
def template(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_log_folder(tmp_path_factory.mktemp("template") / "logs")


@pytest.fixture
def logs(template: Path, tmp_path: Path) -> Path:
    """A fresh copy of the valid folder, to corrupt."""
    return Path(shutil.copytree(template, tmp_path / "logs"))


# ---------------------------------------------------------------------------------------------- tests


def test_valid_folder_has_no_defects(template: Path) -> None:
    report = run_checks(template)
    assert report.defects == []
    assert report.usable and report.usable_sessions == len(SESSIONS)


@pytest.mark.parametrize(("corrupt", "check", "sessions"), CORRUPTIONS, ids=[c[1] for c in CORRUPTIONS])
def test_defect_is_caught_and_right_session_quarantined(
    logs: Path, corrupt: Callable[[Path], None], check: str, sessions: set[str]
) -> None:
    corrupt(logs)
    report = run_checks(logs)
    assert check in report.counts_by_check(), report.counts_by_check()
    assert quarantined(report) == sessions
    assert report.usable  # the other sessions survive
    found = [d for d in report.defects if d.check == check]
    assert all(d.file for d in found)
    status = report.sessions.set_index("session_id")
    for s in sessions:
        assert check in status.at[s, "reason"] or "map '" in status.at[s, "reason"]


def test_defect_rows_point_at_the_file_row(logs: Path) -> None:
    nan_timestamp(logs)
    lat_out_of_range(logs)
    report = run_checks(logs)
    ego = pd.read_parquet(logs / "ego_states.parquet")
    by_check = {d.check: d for d in report.defects}
    d = by_check["nan_timestamp"]
    assert d.file == "ego_states.parquet" and d.session_id == "s1" and d.map_id == "test:m0"
    assert math.isnan(ego["timestamp_s"].iat[d.row])
    d = by_check["lat_out_of_range"]
    assert ego["lat"].iat[d.row] == 123.0 and d.session_id == "s2"
    assert (by_check["nan_timestamp"].row, d.row) == (STATES + 100, 2 * STATES + 10)


def test_teleport_is_one_defect_at_the_jump(logs: Path) -> None:
    teleport_xy(logs)
    jumps = [d for d in run_checks(logs).defects if d.check == "jump_xy"]
    assert [d.row for d in jumps] == [150]  # s0 starts at row 0; the states after the jump move normally


def test_decode_frames_false_only_checks_existence(logs: Path) -> None:
    undecodable_frame(logs)
    missing_frame(logs)
    counts = run_checks(logs, decode_frames=False).counts_by_check()
    assert counts == {"missing_frame": 1}


def test_frame_size_must_match_camera(logs: Path) -> None:
    _, buf = cv2.imencode(".jpg", np.zeros((CAM_H * 2, CAM_W, 3), np.uint8))
    (logs / io.frame_path("s0", "right", 0)).write_bytes(buf.tobytes())
    report = run_checks(logs)
    assert report.counts_by_check() == {"frame_size_mismatch": 1} and quarantined(report) == {"s0"}


@pytest.mark.parametrize(
    ("table", "drop", "check"),
    [
        ("frames.parquet", None, "incomplete_cameras"),  # cameras.parquet and frames/ are there
        ("ego_states.parquet", None, "missing_table"),
        ("ego_states.parquet", "lat", "missing_column"),
        ("sessions.parquet", "road_surface", "missing_column"),
    ],
)
def test_structural_defects_make_the_folder_unusable(
    logs: Path, table: str, drop: str | None, check: str
) -> None:
    if drop is None:
        (logs / table).unlink()
    else:
        df = pd.read_parquet(logs / table).drop(columns=[drop])
        df.to_parquet(logs / table, index=False)
    report = run_checks(logs)
    assert report.structural and not report.usable
    assert {d.check for d in report.structural} == {check}
    assert all(d.file == table for d in report.structural)
    # a folder that is not usable never reports a usable session
    assert report.usable_sessions == 0 and set(report.sessions["status"]) == {"quarantined"}
    assert report.sessions["reason"].str.startswith("folder not usable").all()


def test_ego_states_as_a_folder_of_parts(logs: Path) -> None:
    ego = pd.read_parquet(logs / "ego_states.parquet")
    (logs / "ego_states.parquet").unlink()
    ego.loc[ego.index[STATES + 7], "lat"] = -91.0  # s1, row 7 of the second part
    for k, s in enumerate(SESSIONS):
        io.write_table(
            ego[ego["session_id"] == s], logs / "ego_states.parquet" / f"part-{k}.parquet", schema.EGO_STATES
        )
    report = run_checks(logs)
    (d,) = report.defects
    assert (d.check, d.file, d.row, d.session_id) == (
        "lat_out_of_range",
        "ego_states.parquet/part-1.parquet",
        7,
        "s1",
    )


def test_ego_checks_are_order_independent_and_nan_cannot_hide_a_step_back() -> None:
    ego = ego_for("a", "m:a", 0.0)
    shuffled = ego.sample(frac=1.0, random_state=1)
    assert checks.check_ego_states(shuffled, ["a"], {"m:a"}, **PARAMS) == []
    ts = ego["timestamp_s"].to_numpy().copy()
    ts[10] = np.nan
    ts[11] = ts[9] - 0.05  # behind the last finite timestamp, ahead of nothing (the NaN)
    found = checks.check_ego_states(ego.assign(timestamp_s=ts), ["a"], {"m:a"}, **PARAMS)
    assert [(d.check, d.row) for d in found] == [("nan_timestamp", 10), ("non_monotonic_timestamp", 11)]


def test_jump_threshold_scales_with_dt() -> None:
    ego = ego_for("a", "m:a", 0.0).iloc[:3].copy()
    ego["x"] = [0.0, 0.0, 0.0]
    ego["lat"], ego["lon"] = _latlon(ego["x"].to_numpy(), ego["y"].to_numpy())
    limit = PARAMS["max_speed_mps"] * 0.1 + PARAMS["max_jump_slack_m"]
    ego["x"] = [0.0, limit - 0.1, 2 * limit + 0.1]  # first step allowed, second one just too far
    found = checks.check_ego_states(ego, ["a"], {"m:a"}, **PARAMS)
    assert [(d.check, d.row) for d in found] == [("jump_xy", 2)]


def test_ego_checks_report_duplicate_state_and_unknown_session() -> None:
    ego = pd.concat([ego_for("a", "m:a", 0.0), ego_for("zz", "m:a", 0.0)], ignore_index=True)
    ego.loc[5, "state_index"] = 4
    found = checks.check_ego_states(ego, ["a", "b"], {"m:a"}, **PARAMS)
    got = {(d.check, d.session_id) for d in found}
    assert (
        ("bad_state_index", "a") in got and ("unknown_session", "zz") in got and ("empty_session", "b") in got
    )


def test_orphan_states_are_reported_once_and_not_checked_row_by_row() -> None:
    orphan = ego_for("zz", "m:a", 0.0).assign(timestamp_s=np.nan)
    ego = pd.concat([ego_for("a", "m:a", 0.0), orphan], ignore_index=True)
    ego.loc[len(ego) - 1, "session_id"] = None
    found = checks.check_ego_states(ego, ["a"], {"m:a"}, **PARAMS)
    assert sorted((d.row, d.check, d.session_id) for d in found) == [
        (STATES, "unknown_session", "zz"),
        (2 * STATES - 1, "unknown_session", None),
    ]


def test_wrong_column_type_is_structural(logs: Path) -> None:
    ego = pd.read_parquet(logs / "ego_states.parquet")
    ego.assign(timestamp_s=ego["timestamp_s"].astype(str)).to_parquet(
        logs / "ego_states.parquet", index=False
    )
    report = run_checks(logs)
    assert [(d.check, d.file) for d in report.structural] == [("wrong_column_type", "ego_states.parquet")]
    assert not report.usable


def test_check_lanes_on_plain_records() -> None:
    from e2e_scale.logs.maps import DroppedRef, dangling_refs

    lanes = [
        checks.LaneRefs("a", next_lanes=frozenset({"b"})),
        checks.LaneRefs("b", adj_lanes_left=frozenset({"x"})),
    ]
    assert checks.check_lanes("m:x", lanes, "maps/m__x.pb") == []  # no geometry: only the count
    assert dangling_refs(lanes) == [DroppedRef("b", "adj_lanes_left", "x")]
    assert checks.check_lanes("m:x", [], "maps/m__x.pb")[0].check == "no_lanes"


def test_quarantine_by_map_and_orphans() -> None:
    defects = [
        checks.Defect("maps/m__1.pb", None, None, "m:1", "no_lanes", "no lanes"),
        checks.Defect("frames.parquet", 3, "ghost", None, "unknown_session", "orphan"),
    ]
    out = checks.quarantine(defects, ["a", "b"], {"a": {"m:1"}, "b": {"m:2"}})
    assert list(out["status"]) == ["quarantined", "ok"] and "no_lanes" in out["reason"].iat[0]


# --------------------------------------------------------------------------------------------- the CLI


def test_cli_valid_folder_passes_and_rerun_is_a_no_op(
    logs: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    root = tmp_path / "out"
    assert run_cli(monkeypatch, logs, root) == 0
    art = validate_dir(root)
    for name in ("report.md", "defects.parquet", "sessions.parquet", "manifest.json", "COMPLETE"):
        assert (art / name).is_file(), name
    summary = json.loads((art / "manifest.json").read_text())["summary"]
    assert summary["usable"] is True and summary["usable_sessions"] == 3 and summary["defects_by_check"] == {}
    assert summary["source"] == str(logs.resolve())
    sessions = pd.read_parquet(art / "sessions.parquet")
    assert list(sessions["status"]) == ["ok"] * 3
    assert "**Usable**" in (art / "report.md").read_text()

    stamp = (art / "manifest.json").stat().st_mtime_ns, (art / "COMPLETE").stat().st_mtime_ns
    assert run_cli(monkeypatch, logs, root) == 0
    assert validate_dir(root) == art
    assert ((art / "manifest.json").stat().st_mtime_ns, (art / "COMPLETE").stat().st_mtime_ns) == stamp

    # a changed folder is a new artifact and is checked again
    undecodable_frame(logs)
    assert run_cli(monkeypatch, logs, root) == 0
    arts = sorted(p for p in (root / "validate").iterdir() if not p.name.startswith("."))
    assert len(arts) == 2
    new = next(p for p in arts if p != art)
    new_sessions = pd.read_parquet(new / "sessions.parquet").set_index("session_id")
    assert new_sessions.at["s2", "status"] == "quarantined"
    defects = pd.read_parquet(new / "defects.parquet")
    assert list(defects["check"]) == ["undecodable_frame"] and defects["file"].iat[0] == "frames.parquet"
    report = (new / "report.md").read_text()
    assert "undecodable_frame" in report and "s2" in report


def test_cli_unusable_folder_exits_1_with_one_line(
    logs: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capfd: pytest.CaptureFixture[str]
) -> None:
    (logs / "cameras.parquet").unlink()
    assert run_cli(monkeypatch, logs, tmp_path / "out") == 1
    err = capfd.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "report.md" in err[0] and "structural" in err[0]
    assert "Traceback" not in err[0]


def test_cli_all_sessions_quarantined_exits_1(
    logs: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capfd: pytest.CaptureFixture[str]
) -> None:
    _edit_ego(logs, lambda df: df.assign(road_type="autobahn"))
    assert run_cli(monkeypatch, logs, tmp_path / "out") == 1
    err = capfd.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no usable session" in err[0] and "report.md" in err[0]
    sessions = pd.read_parquet(validate_dir(tmp_path / "out") / "sessions.parquet")
    assert set(sessions["status"]) == {"quarantined"}


def test_cli_folder_without_sessions_table(
    logs: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capfd: pytest.CaptureFixture[str]
) -> None:
    (logs / "sessions.parquet").unlink()
    assert run_cli(monkeypatch, logs, tmp_path / "out") == 1
    err = capfd.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "sessions.parquet" in err[0] and "Traceback" not in err[0]
    assert not (tmp_path / "out" / "validate").exists() or not any(
        p for p in (tmp_path / "out" / "validate").iterdir() if not p.name.startswith(".")
    )


@pytest.mark.parametrize("kind", ["file", "missing"])
def test_cli_source_not_a_directory(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capfd: pytest.CaptureFixture[str], kind: str
) -> None:
    source = tmp_path / "logs.txt"
    if kind == "file":
        source.write_text("not a folder")
    assert run_cli(monkeypatch, source, tmp_path / "out") == 1
    err = capfd.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not a directory" in err[0] and "Traceback" not in err[0]


def test_cli_without_source_needs_the_generate_artifact(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capfd: pytest.CaptureFixture[str]
) -> None:
    assert run_cli(monkeypatch, None, tmp_path / "out", "profile=test") == 3  # not built yet
    err = capfd.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "e2e-scale generate" in err[0]
