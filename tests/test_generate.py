"""`e2e-scale generate` end to end on the test profile: the log format, the summary, reruns and kills."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest

from e2e_scale.cli import main
from e2e_scale.logs import io, schema
from e2e_scale.store import COMPLETE_MARKER


@pytest.fixture(scope="module")
def world(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("out")
    assert main(["generate", "profile=test", f"paths.root={root}"]) == 0
    (path,) = (root / "generate").glob("test-*")
    return path


def test_writes_every_table_of_the_contract(world):
    for name, table_schema in schema.TABLES.items():
        df = pd.read_parquet(world / name)
        assert set(table_schema.names) <= set(df.columns), name
        assert len(df) > 0, name
    maps = pd.read_parquet(world / "maps.parquet")
    for map_id in maps["map_id"]:
        assert len(io.load_vector_map(io.map_file(world, map_id)).lanes) > 100
    assert (world / "contact_sheet.png").is_file() and (world / "regions.png").is_file()
    assert (world / io.GROUND_TRUTH_DIR / "maneuvers.parquet").is_file()
    assert (world / COMPLETE_MARKER).is_file()


def test_states_are_10hz_and_frames_decode_at_the_configured_size(world):
    ego = pd.read_parquet(world / "ego_states.parquet")
    dt = ego.groupby("session_id")["timestamp_s"].diff().dropna()
    assert np.allclose(dt, 0.1)
    assert set(ego["road_type"]) <= set(schema.ROAD_TYPES)
    frames = pd.read_parquet(world / "frames.parquet")
    cams = pd.read_parquet(world / "cameras.parquet").set_index("camera")
    assert set(frames["camera"]) == {"front", "left", "right"}
    for row in frames.sample(10, random_state=0).itertuples():
        image = cv2.imread(str(world / row.path))
        assert image.shape == (cams.loc[row.camera, "height"], cams.loc[row.camera, "width"], 3)
    assert (frames.groupby(["session_id", "camera"])["state_index"].diff().dropna() == 100).all()


def test_manifest_summary_reports_the_realised_mix(world):
    summary = json.loads((world / "manifest.json").read_text())["summary"]
    assert summary["hours"] == pytest.approx(0.6, rel=0.25)
    assert summary["regions"] >= 3 and summary["countries"] >= 2
    for key in ("road_type_mix", "daylight_mix", "surface_mix", "action_mix"):
        assert sum(summary[key].values()) == pytest.approx(1.0, abs=0.01), key
    assert summary["road_type_mix"]["urban"] > 0.2 and summary["road_type_mix"]["motorway"] > 0.15
    assert summary["action_mix"]["lane_keep"] > 0.6


def test_generate_then_validate_passes(world, capsys):
    root = world.parent.parent
    assert main(["validate", "profile=test", f"paths.root={root}"]) == 0
    (report,) = (root / "validate").glob("generate-test-*")
    assert json.loads((report / "manifest.json").read_text())["summary"]["quarantined_sessions"] == 0


def test_a_rerun_is_a_no_op(world):
    before = (world / "manifest.json").read_text()
    assert main(["generate", "profile=test", f"paths.root={world.parent.parent}"]) == 0
    assert (world / "manifest.json").read_text() == before


def test_a_killed_run_leaves_no_completion_marker(tmp_path, capsys):
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "e2e_scale.cli",
            "generate",
            "profile=test",
            f"paths.root={tmp_path}",
            "world.hours=0.3",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env=env,
    )
    deadline = time.time() + 120
    while time.time() < deadline and not list((tmp_path / "generate").glob(".tmp-*/frames")):
        time.sleep(0.2)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    assert list((tmp_path / "generate").glob(".tmp-*")), "the kill should have hit a build in progress"
    assert not list((tmp_path / "generate").glob("*/" + COMPLETE_MARKER))
    capsys.readouterr()
    assert main(["status", "profile=test", f"paths.root={tmp_path}", "world.hours=0.3"]) == 0
    generate_row = next(line for line in capsys.readouterr().out.splitlines() if line.startswith("generate"))
    assert "missing: e2e-scale generate" in generate_row


def test_the_same_seed_gives_the_same_world(tmp_path):
    small = [
        "profile=test",
        "world.hours=0.05",
        "world.regions=1",
        "world.hub_regions=0",
        "generate.contact_sheet_frames=1",
    ]
    paths = []
    for name in ("a", "b"):
        assert main(["generate", *small, f"paths.root={tmp_path / name}"]) == 0
        (path,) = (tmp_path / name / "generate").glob("test-*")
        paths.append(path)
    for table in ("sessions.parquet", "ego_states.parquet", "frames.parquet", "lane_attributes.parquet"):
        pd.testing.assert_frame_equal(pd.read_parquet(paths[0] / table), pd.read_parquet(paths[1] / table))
    frames = pd.read_parquet(paths[0] / "frames.parquet")
    for rel in frames["path"].iloc[::7]:
        assert (paths[0] / rel).read_bytes() == (paths[1] / rel).read_bytes()
    other = tmp_path / "c"
    assert main(["generate", *small, "world.seed=1", f"paths.root={other}"]) == 0
    (path_c,) = (other / "generate").glob("test-*")
    assert not pd.read_parquet(path_c / "ego_states.parquet").equals(
        pd.read_parquet(paths[0] / "ego_states.parquet")
    )
