"""Data stages at fleet scale: `<stage>.workers` processes and `shards=N` jobs give the unsharded artifact.

The partition helpers are checked directly; the validate checks are cut into parts on a hand-built folder
with defects (the order of defects.parquet must not depend on the cut); the CLI refuses bad shard values
and names the missing parts; and one slow test builds generate, validate and label of a test world both
ways and compares keys, tables and files.
"""

from __future__ import annotations

import os
import pickle
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hydra import compose, initialize_config_dir

from _log_fixtures import (  # the hand-built log folder and its defects
    dangling_lane_ref,
    non_monotonic_timestamp,
    teleport_xy,
    undecodable_frame,
    write_log_folder,
)
from e2e_scale.cli import main
from e2e_scale.config import CONFIG_DIR
from e2e_scale.errors import UserError
from e2e_scale.logs import checks, io
from e2e_scale.stages import _shards
from e2e_scale.stages._shards import Parts, Units, check_sharding, compact, partition, task_ranges
from e2e_scale.stages.registry import artifact_for
from e2e_scale.store import COMPLETE_MARKER, Artifact

# ------------------------------------------------------------------------------------------- partition


@pytest.mark.parametrize("n", [1, 2, 3, 7, 20])
def test_partition_is_contiguous_covering_and_balanced(n: int) -> None:
    rng = np.random.default_rng(n)
    weights = rng.uniform(1, 3, 40)
    parts = partition(weights, n)
    assert len(parts) == n
    assert [i for r in parts for i in r] == list(range(40))  # every unit once, in order
    assert parts == partition(list(weights), n)  # deterministic
    loads = [weights[r.start : r.stop].sum() for r in parts]
    assert max(loads) - min(loads) <= 2 * weights.max() + 1e-9


def test_partition_edge_cases() -> None:
    assert partition([], 3) == [range(0, 0)] * 3
    assert [len(r) for r in partition([0.0, 0.0, 0.0, 0.0], 2)] == [2, 2]  # no weights: equal counts
    assert sum(len(r) for r in partition([1.0, 1.0], 5)) == 2  # more parts than units: some empty
    heavy = partition([100.0, 1.0, 1.0, 1.0], 2)
    assert heavy[0] == range(0, 1) and heavy[1] == range(1, 4)
    with pytest.raises(ValueError):
        partition([1.0], 0)


def test_task_ranges_keep_a_key_together_with_one_worker_and_cut_long_runs_with_more() -> None:
    units = Units(weights=[1.0] * 10, keys=["a"] * 8 + ["b"] * 2, sizes=[1] * 10)
    assert task_ranges(units, range(10), 1) == [range(0, 8), range(8, 10)]
    assert task_ranges(units, range(3, 9), 1) == [range(3, 8), range(8, 9)]
    cut = task_ranges(units, range(10), 2)  # limit 10 / (2*2) = 2.5: the run of 8 goes in 4 pieces
    assert [i for r in cut for i in r] == list(range(10))
    assert all(len({units.keys[i] for i in r}) == 1 for r in cut)
    assert len(cut) == 5 and max(len(r) for r in cut) <= 3


def test_compact_and_bad_shard_values() -> None:
    assert compact([7, 0, 1, 2, 3, 9, 10]) == "0-3, 7, 9-10"
    assert check_sharding({"shards": None, "shard": None}) == (None, None)
    assert check_sharding({"shards": 4, "shard": 3}) == (4, 3)
    for bad in ({"shards": None, "shard": 1}, {"shards": 0, "shard": None}, {"shards": 4, "shard": 4}):
        with pytest.raises(UserError):
            check_sharding(bad)


def test_parts_are_written_atomically_and_the_merge_names_the_missing_ones(tmp_path: Path) -> None:
    art = Artifact("label", "test", "abc", tmp_path, build_command="e2e-scale label profile=test shards=3")
    parts = Parts(art, 3)
    assert parts.missing() == [0, 1, 2]

    def boom(tmp: Path) -> list:
        (tmp / "half.txt").write_text("x")
        raise RuntimeError("killed")

    with pytest.raises(RuntimeError):
        parts.write(1, boom)
    assert not parts.path(1).exists() and not list(parts.folder.glob(".tmp-*"))
    path = parts.write(1, lambda tmp: [{"n": 1}])
    assert (path / COMPLETE_MARKER).is_file() and parts.results(1) == [{"n": 1}]
    (parts.path(2)).mkdir()  # renamed but killed before its marker: not finished
    assert parts.missing() == [0, 2]
    with pytest.raises(UserError) as err:
        parts.require()
    msg = str(err.value)
    assert "\n" not in msg and "2 of 3 parts" in msg and "shard 0, 2" in msg
    assert msg.endswith("e2e-scale label -m profile=test shards=3 shard=0,2")


def test_link_tree_links_files_and_keeps_existing(tmp_path: Path) -> None:
    src, dest = tmp_path / "part", tmp_path / "art"
    (src / "frames" / "s0").mkdir(parents=True)
    (src / "frames" / "s0" / "0.jpg").write_bytes(b"jpg")
    (src / "maps").mkdir()
    (src / "maps" / "m.pb").write_bytes(b"new")
    (src / _shards.RESULTS_FILE).write_bytes(pickle.dumps([]))
    (dest / "maps").mkdir(parents=True)
    (dest / "maps" / "m.pb").write_bytes(b"old")
    assert _shards.link_tree(src, dest, skip=frozenset({_shards.RESULTS_FILE})) == 1
    assert (dest / "frames" / "s0" / "0.jpg").read_bytes() == b"jpg"
    assert os.stat(dest / "frames" / "s0" / "0.jpg").st_ino == os.stat(src / "frames" / "s0" / "0.jpg").st_ino
    assert (dest / "maps" / "m.pb").read_bytes() == b"old" and not (dest / _shards.RESULTS_FILE).exists()


# --------------------------------------------------------------------------------- validate in parts


def test_validate_parts_give_the_whole_folders_report(tmp_path: Path) -> None:
    logs = write_log_folder(tmp_path / "logs")
    for defect in (teleport_xy, undecodable_frame, non_monotonic_timestamp, dangling_lane_ref):
        defect(logs)
    orphan = io.read_table(logs, "ego_states.parquet").head(3).assign(session_id="ghost")
    ego = pd.concat([io.read_table(logs, "ego_states.parquet"), orphan], ignore_index=True)
    ego.to_parquet(logs / "ego_states.parquet", index=False)
    params = {"max_speed_mps": 90.0, "max_jump_slack_m": 5.0}
    whole = checks.check_folder(logs, **params)
    assert {d.check for d in whole.defects} >= {"jump_xy", "undecodable_frame", "unknown_session"}
    scan = checks.scan_folder(logs)
    maps, sessions = sorted(scan.map_ids), list(dict.fromkeys(scan.session_ids))
    units = [("map", m) for m in maps] + [("orphans",)] + [("session", s) for s in sessions]
    for n in (2, 3, len(units)):
        reports = []
        for span in partition([1.0] * len(units), n)[::-1]:  # any order of parts, merged in unit order
            picked = [units[i] for i in span]
            task = checks.part_task(
                scan,
                [u[1] for u in picked if u[0] == "map"],
                [u[1] for u in picked if u[0] == "session"],
                ("orphans",) in picked,
                **params,
                threads=1,
            )
            reports.insert(0, checks.check_part(task))
        merged = checks.merge_parts(scan, reports)
        assert merged.defects == whole.defects, n
        pd.testing.assert_frame_equal(merged.sessions, whole.sessions)


# ----------------------------------------------------------------------------------------- the stages


def _composed(*overrides: str, stage: str):
    with initialize_config_dir(str(CONFIG_DIR), version_base="1.3"):
        return compose(config_name=stage, overrides=list(overrides))


def test_keys_do_not_depend_on_shards_shard_or_workers(tmp_path: Path) -> None:
    base = ["profile=test", f"paths.root={tmp_path}"]
    for stage in ("generate", "validate", "label"):
        keys = {
            artifact_for(stage, _composed(*base, *extra, stage=stage)).key
            for extra in (
                [],
                ["shards=8"],
                ["shards=8", "shard=3"],
                [f"{stage}.workers=3"],
            )
        }
        assert len(keys) == 1, stage


def test_cli_refuses_bad_shards_and_names_missing_parts(tmp_path: Path, capfd: pytest.CaptureFixture) -> None:
    args = ["generate", "profile=test", f"paths.root={tmp_path}"]
    assert main([*args, "shard=1"]) == 1
    assert "needs shards=N" in capfd.readouterr().err
    assert main([*args, "shards=4", "shard=4"]) == 1
    assert "0 <= shard < shards=4" in capfd.readouterr().err
    assert main([*args, "shards=4"]) == 3  # no part built yet
    err = capfd.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "4 of 4 parts not finished" in err[0]
    assert err[0].endswith("shards=4 shard='range(4)'") and "e2e-scale generate -m profile=test" in err[0]
    assert not list((tmp_path / "generate").glob("test-*"))


@pytest.mark.slow
def test_sharded_generate_validate_label_equal_the_unsharded_build(tmp_path: Path) -> None:
    """profile=test world: unsharded (1 worker) against parts built by jobs of 2 workers, then merged."""
    world = ["profile=test", "world.hours=0.2", "world.regions=2", "generate.contact_sheet_frames=2"]
    one, many = tmp_path / "one", tmp_path / "many"
    for stage in ("generate", "validate", "label"):
        assert main([stage, *world, f"paths.root={one}", f"{stage}.workers=1"]) == 0
    jobs = {"generate": 3, "validate": 3, "label": 2}
    for stage, n in jobs.items():
        sharded = [*world, f"paths.root={many}", f"shards={n}", f"{stage}.workers=2"]
        assert main([stage, "-m", *sharded, f"shard=range(0,{n - 1})"]) == 0
        assert main([stage, *sharded]) == 3  # the last part is missing: no artifact
        assert not list((many / stage).glob("*/" + COMPLETE_MARKER))
        assert main([stage, "-m", *sharded, f"shard={n - 1}"]) == 0
        assert main([stage, *sharded]) == 0  # the merge
        assert not list((many / stage).glob(_shards.PARTS_PREFIX + "*"))  # parts removed once merged
        assert main([stage, *sharded, "shard=0"]) == 0  # a finished artifact: the part is not rebuilt
        assert not list((many / stage).glob(_shards.PARTS_PREFIX + "*"))
        (a,) = [p for p in (one / stage).iterdir() if not p.name.startswith(".")]
        (b,) = [p for p in (many / stage).iterdir() if not p.name.startswith(".")]
        assert a.name == b.name, stage  # same key
        tables = sorted(p.relative_to(a) for p in a.rglob("*.parquet"))
        assert tables and tables == sorted(p.relative_to(b) for p in b.rglob("*.parquet"))
        for rel in tables:
            pd.testing.assert_frame_equal(pd.read_parquet(a / rel), pd.read_parquet(b / rel), obj=str(rel))
        files = sorted(p.relative_to(a) for p in a.rglob("*") if p.suffix in (".jpg", ".png"))
        assert files == sorted(p.relative_to(b) for p in b.rglob("*") if p.suffix in (".jpg", ".png"))
        assert all((a / f).read_bytes() == (b / f).read_bytes() for f in files), stage
    gen_a, gen_b = (next((r / "generate").glob("test-*")) for r in (one, many))
    for map_id in pd.read_parquet(gen_a / "maps.parquet")["map_id"]:
        la, lb = (
            {lane.id: lane for lane in io.load_vector_map(io.map_file(g, map_id)).lanes}
            for g in (gen_a, gen_b)
        )
        assert la.keys() == lb.keys()
        assert all(np.array_equal(la[k].center.points, lb[k].center.points) for k in la)
        assert all(la[k].next_lanes == lb[k].next_lanes for k in la)
