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

from _log_fixtures import (  # hand-built log folders and the defects of one
    dangling_lane_ref,
    non_monotonic_timestamp,
    pose_log_folder,
    teleport_xy,
    undecodable_frame,
    write_log_folder,
)
from e2e_scale.cli import main
from e2e_scale.labeling import quality
from e2e_scale.logs import checks, io


def test_read_sessions_reads_the_rows_of_the_sessions_in_file_order(tmp_path: Path) -> None:
    _, ego = pose_log_folder(tmp_path, reverse=True)  # 50-row groups: sessions span several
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


@pytest.fixture(scope="module")
def world(tmp_path_factory) -> dict:
    """The test world through label and make-splits, in the default tasks and chunks."""
    root = tmp_path_factory.mktemp("chunked")
    args = ["profile=test", f"paths.root={root}"]
    for stage in ("generate", "validate", "label", "split", "make-splits"):
        assert main([stage, *args]) == 0, stage
    return {"root": root, "args": args, **{s: _artifact_tables(root, s) for s in ("validate", "label")}}


@pytest.mark.slow
def test_validate_and_label_in_tiny_tasks_write_the_same_artifacts(world, monkeypatch) -> None:
    """The test world validated and labelled in its default tasks, then again with tasks of one session
    (validate) and of 500 ego states (label: a session cut into several tasks, each its own part file)
    and labels.parquet written in 1,000-row groups: every table, summary and count is the same."""
    from e2e_scale.labeling import io as label_io
    from e2e_scale.labeling import report
    from e2e_scale.stages import label, validate

    args, root = world["args"], world["root"]
    monkeypatch.setattr(validate, "TASK_WEIGHT", 1e-6)
    monkeypatch.setattr(label, "TASK_STATES", 500)
    monkeypatch.setattr(label, "OPEN_PARTS", 2)
    monkeypatch.setattr(label_io, "ROW_GROUP_ROWS", 1000)
    monkeypatch.setattr(report, "ROW_GROUP_ROWS", 1000)
    for stage in ("validate", "label"):
        assert main([stage, *args, "force=true"]) == 0, stage
        tables, summary, meta = _artifact_tables(root, stage)
        tables0, summary0, meta0 = world[stage]
        assert tables.keys() == tables0.keys() and summary == summary0 and meta["counts"] == meta0["counts"]
        for name in tables:
            pd.testing.assert_frame_equal(tables[name], tables0[name], check_exact=True, obj=name)
            assert meta["schema"][name].equals(meta0["schema"][name], check_metadata=True), name
    folder = meta["folder"]
    assert not (folder / label.LABEL_PARTS).exists()
    assert pq.ParquetFile(folder / label_io.LABELS_FILE).metadata.num_row_groups > 1


def _same_samples(a, b) -> None:
    pd.testing.assert_frame_equal(a.table, b.table, check_exact=True)
    assert np.array_equal(np.asarray(a.waypoints), np.asarray(b.waypoints)) and a.excluded == b.excluded


def test_samples_built_per_session_chunk_equal_the_whole_build(tmp_path: Path) -> None:
    """The hand-made two-session log (a frame without a camera, unlabelled frames, frames without
    future): chunks of one session, waypoints and table in memory or memory-mapped, give the whole
    build's set."""
    from _train_helpers import tiny_labels, tiny_log
    from e2e_scale.training import samples

    ego, sessions, frames = tiny_log()
    labels = tiny_labels(frames, {("a", 10), ("a", 20)}).assign(frame=True)
    for name, df in (("ego_states", ego), ("sessions", sessions), ("frames", frames)):
        df.to_parquet(tmp_path / f"{name}.parquet", index=False)
    segs = pd.DataFrame({"session_id": ["a", "b"], "start_state": [0, 0], "end_state": [80, 20]})

    def by_session(ids):
        return labels[labels["session_id"].isin(ids)]

    for cams, sel in ((["front"], {"segments": segs}), (["front", "left"], {"session_ids": ["a", "b"]})):
        whole = samples.build_samples(ego, sessions, frames, labels, cams, **sel)
        assert len(whole) and whole.excluded["no_future"] > 0
        for spill in (None, tmp_path / "spill"):
            cut = samples.build_chunked(tmp_path, by_session, cams, **sel, spill=spill, chunk_rows=1)
            _same_samples(whole, cut)
            assert isinstance(cut.waypoints, np.memmap) == (spill is not None)
            assert (spill is not None) == (spill is not None and (spill / samples.TABLE_SPILL_FILE).is_file())


@pytest.mark.slow
def test_samples_of_a_rung_and_of_held_out_sessions_do_not_depend_on_the_chunks(world, tmp_path) -> None:
    """Train's rung samples and evaluate's val samples of the test world, built from the whole tables
    (as before #16) and per chunk of 500 ego states, reading only the frame rows of each chunk's labels."""
    from hydra import compose, initialize_config_dir

    from e2e_scale.config import CONFIG_DIR
    from e2e_scale.stages import registry
    from e2e_scale.training import samples

    with initialize_config_dir(str(CONFIG_DIR), version_base="1.3"):
        cfg = compose(config_name="train", overrides=world["args"])
    ladder = registry.read("make-splits", cfg)
    labelled = registry.read("label", cfg)
    source = registry.read("validate", cfg).usable_source()
    cams = list(cfg.cameras.views)
    sessions = io.read_table(source, "sessions.parquet")
    ego = io.read_table(source, "ego_states.parquet", columns=samples.EGO_COLUMNS)
    frames = io.read_table(source, "frames.parquet")
    labels = labelled.labels()
    for sel in (
        {"segments": ladder.rung(ladder.rungs[-1])},
        {"session_ids": list(ladder.held_out("val")["session_id"])},
    ):
        whole = samples.build_samples(ego, sessions, frames, labels, cams, **sel)
        assert len(whole) > 0
        cut = samples.build_chunked(
            source,
            lambda ids: labelled.labels(ids, frames_only=True),
            cams,
            **sel,
            spill=tmp_path,
            chunk_rows=500,
        )
        _same_samples(whole, cut)


def test_read_sessions_filters_batch_by_batch_to_the_same_frame(tmp_path: Path, monkeypatch) -> None:
    """Row groups are decoded a few rows at a time and filtered at once (memory: the selection, not the
    row groups it lies in): the frame equals a read of the whole row groups filtered afterwards."""
    _, ego = pose_log_folder(tmp_path, reverse=True)
    monkeypatch.setattr(io, "FILTER_BATCH_ROWS", 7)
    index = io.row_groups(tmp_path, "ego_states.parquet")
    some = ["s07", "s02", "s05"]
    got = io.read_sessions(tmp_path, "ego_states.parquet", list(ego.columns), some, index)
    pf = pq.ParquetFile(tmp_path / "ego_states.parquet")
    whole = pf.read_row_groups(list(index.of(some)[0])).to_pandas()
    want = whole[whole["session_id"].isin(some)].reset_index(drop=True)
    assert 0 < len(got) < len(whole)
    pd.testing.assert_frame_equal(got, want, check_exact=True)


def test_load_labels_of_some_sessions_equals_the_filtered_read(tmp_path: Path, monkeypatch) -> None:
    """load_labels skips row groups by their session statistics and filters the rest batch by batch: the
    same frame (rows, order, dtypes) as pandas' filtered read of the whole table."""
    from e2e_scale.labeling import io as label_io

    n = 60
    df = pd.DataFrame(
        {
            "session_id": np.repeat([f"s{i:02d}" for i in range(6)], n // 6),
            "state_index": np.tile(np.arange(n // 6), 6).astype(np.int32),
            "status": np.where(np.arange(n) % 7 == 0, "unlabelled", "labelled"),
            "reason": "",
            "action": "lane_keep",
            "action_distance_m": np.arange(n, dtype=float),
            "action_angle_deg": 0.0,
            "lane_sequence_id": "l",
            "match_score": 1.0,
            "match_margin": 0.5,
            "reason_category": np.where(np.arange(n) % 7 == 0, "no_future", ""),
            "reason_value": np.where(np.arange(n) % 7 == 0, 1.5, np.nan),
            "frame": np.arange(n) % 3 == 0,
        }
    )
    monkeypatch.setattr(label_io, "ROW_GROUP_ROWS", 8)
    monkeypatch.setattr(io, "FILTER_BATCH_ROWS", 3)
    path = tmp_path / label_io.LABELS_FILE
    label_io.write_labels(df, path)
    assert pq.ParquetFile(path).num_row_groups > 5
    for sessions, frames_only in ((["s04", "s01"], True), (["s03"], False), (None, True), (["nobody"], True)):
        got = label_io.load_labels(path, sessions, frames_only)
        filters = [] if sessions is None else [("session_id", "in", sorted(sessions))]
        filters += [("frame", "==", True)] if frames_only else []
        want = pd.read_parquet(path, filters=filters or None)
        want["state_index"] = want["state_index"].astype(np.int32)
        assert len(want) or sessions == ["nobody"]
        pd.testing.assert_frame_equal(got, want, check_exact=True)
