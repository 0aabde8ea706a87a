"""Issue #16.1: validate, label and sample building hold a bounded part of the log at a time (tasks that read
only their sessions' row groups, label tables spilled to part files and streamed back, samples per chunk of
sessions) and their outputs equal those of one whole-table pass, for parts far smaller than a session."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from e2e_scale.cli import main
from e2e_scale.labeling import quality
from e2e_scale.logs import checks, io
from test_scale_chunks import _log_folder
from test_validate import (  # the hand-built log folder and its defects
    dangling_lane_ref,
    non_monotonic_timestamp,
    teleport_xy,
    undecodable_frame,
    write_log_folder,
)


def test_read_sessions_reads_the_rows_of_the_sessions_in_file_order(tmp_path: Path) -> None:
    _, ego = _log_folder(tmp_path, reverse=True)  # 50-row groups: sessions span several
    index = io.row_groups(tmp_path, "ego_states.parquet", listed=["s01", "s03"])
    assert set(index.groups) == set(ego["session_id"]) and index.others  # s00, s02, ... are "others"
    assert all(len(g) > 1 for g in index.groups.values())
    for some in (["s07", "s02", "s05"], ["s04"], ["nobody"]):
        got = io.read_sessions(tmp_path, "ego_states.parquet", list(ego.columns), some, index.subset(some))
        want = ego[ego["session_id"].isin(some)].reset_index(drop=True)
        pd.testing.assert_frame_equal(got, want, check_exact=True, check_dtype=False)


def test_stream_histogram_is_the_histogram_of_the_whole(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    for width in (10.0, 2.0, 0.1):
        values = np.r_[rng.exponential(25.0, 3000), 0.0, 7 * width, np.nan, np.inf]
        rng.shuffle(values)
        h = quality.StreamHistogram(width)
        for chunk in np.array_split(values, 41):
            h.add(chunk)
        pd.testing.assert_frame_equal(h.table("m"), quality.histogram(values, width, "m"), check_exact=True)


def test_validate_reading_row_groups_finds_what_a_full_scan_finds(tmp_path: Path) -> None:
    """Ego states and frames in 5-row groups, every session its own part, orphan rows in between: the
    parts (each reading only its row groups) report every defect, at the same file and row, as one full
    scan of the folder does."""
    logs = write_log_folder(tmp_path / "logs")
    for defect in (teleport_xy, undecodable_frame, non_monotonic_timestamp, dangling_lane_ref):
        defect(logs)
    ego = io.read_table(logs, "ego_states.parquet")
    ghost = ego.head(3).assign(session_id="ghost")
    ego = pd.concat([ego.iloc[:7], ghost, ego.iloc[7:]], ignore_index=True)
    pq.write_table(
        pa.Table.from_pandas(ego, preserve_index=False), logs / "ego_states.parquet", row_group_size=5
    )
    frames = pq.read_table(logs / "frames.parquet")
    pq.write_table(frames, logs / "frames.parquet", row_group_size=5)
    params = {"max_speed_mps": 90.0, "max_jump_slack_m": 5.0}
    scan = checks.scan_folder(logs)
    assert set(scan.row_groups) == {"ego_states.parquet", "frames.parquet"}
    assert scan.row_groups["ego_states.parquet"].others  # the ghost's row groups

    def report(scan: checks.FolderScan, one_part: bool) -> checks.FolderReport:
        maps, sessions = sorted(scan.map_ids), list(dict.fromkeys(scan.session_ids))
        if one_part:
            tasks = [checks.part_task(scan, maps, sessions, True, **params, threads=1)]
        else:
            tasks = [checks.part_task(scan, maps, [], True, **params, threads=1)]
            tasks += [checks.part_task(scan, [], [s], False, **params, threads=1) for s in sessions]
        return checks.merge_parts(scan, [checks.check_part(t) for t in tasks])

    full = checks.scan_folder(logs)
    full.row_groups = {}  # no index: every part scans the tables, as before #16
    whole = report(full, one_part=True)
    assert {d.check for d in whole.defects} >= {"jump_xy", "undecodable_frame", "unknown_session"}
    for got in (report(scan, one_part=True), report(scan, one_part=False)):
        assert got.defects == whole.defects
        pd.testing.assert_frame_equal(got.sessions, whole.sessions)


def _artifact_tables(root: Path, stage: str) -> tuple[dict[str, pd.DataFrame], dict, dict]:
    (folder,) = [f for f in (root / stage).iterdir() if (f / "COMPLETE").is_file()]
    manifest = json.loads((folder / "manifest.json").read_text())
    tables = {p.name: pd.read_parquet(p) for p in sorted(folder.glob("*.parquet"))}
    summary = {k: v for k, v in manifest["summary"].items() if k != "check_seconds"}
    schema = {p.name: pq.read_schema(p) for p in sorted(folder.glob("*.parquet"))}
    return tables, summary, {"counts": manifest["counts"], "schema": schema, "folder": folder}


@pytest.mark.slow
def test_validate_and_label_in_tiny_tasks_write_the_same_artifacts(tmp_path: Path, monkeypatch) -> None:
    """The test world validated and labelled in its default tasks, then again with tasks of one session
    (validate) and of 500 ego states (label: a session cut into several tasks, each its own part file)
    and labels.parquet written in 1,000-row groups: every table, summary and count is the same."""
    from e2e_scale.labeling import io as label_io
    from e2e_scale.labeling import report
    from e2e_scale.stages import label, validate

    args = ["profile=test", f"paths.root={tmp_path}"]
    for stage in ("generate", "validate", "label"):
        assert main([stage, *args]) == 0, stage
    before = {s: _artifact_tables(tmp_path, s) for s in ("validate", "label")}
    monkeypatch.setattr(validate, "TASK_WEIGHT", 1e-6)
    monkeypatch.setattr(label, "TASK_STATES", 500)
    monkeypatch.setattr(label, "OPEN_PARTS", 2)
    monkeypatch.setattr(label_io, "ROW_GROUP_ROWS", 1000)
    monkeypatch.setattr(report, "ROW_GROUP_ROWS", 1000)
    for stage in ("validate", "label"):
        assert main([stage, *args, "force=true"]) == 0, stage
        tables, summary, meta = _artifact_tables(tmp_path, stage)
        tables0, summary0, meta0 = before[stage]
        assert tables.keys() == tables0.keys() and summary == summary0 and meta["counts"] == meta0["counts"]
        for name in tables:
            pd.testing.assert_frame_equal(tables[name], tables0[name], check_exact=True, obj=name)
            assert meta["schema"][name].equals(meta0["schema"][name], check_metadata=True), name
    folder = meta["folder"]
    assert not (folder / label.LABEL_PARTS).exists()
    assert pq.ParquetFile(folder / label_io.LABELS_FILE).metadata.num_row_groups > 1
