"""Damaged input, per importer: every kind of file an importer reads truncated, corrupted, emptied and
mistyped. Each case ends in one line naming the file (a UserError) or, with ``importer.on_error=skip``,
in the unit quarantined and counted while the other units are imported; never in a traceback, and never
in a half-written artifact.

The datasets are the importers' own test fixtures, written once per module; a case hard-links a copy and
replaces the one file it damages. The cases run the converters as the import stage does
(``units`` then ``run_task``); the CLI cases at the end check what is published.
"""

from __future__ import annotations

import json
import os
import pickle
import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from _import_helpers import artifact, manifest, run
from e2e_scale.errors import UserError
from e2e_scale.importers.base import UnitError
from e2e_scale.importers.writer import ImportTask, TaskResult, run_task

DAMAGES = ("truncate", "corrupt", "empty", "mistype")
#: bytes no text or columnar format starts or ends with (a clobbered header and footer)
NOISE = bytes((i * 97 + 13) % 256 for i in range(64))


def damage(path: Path, how: str, mistype: Callable[[bytes], bytes]) -> None:
    """Replace ``path`` (unlinked first: the copy is hard-linked) by its damaged bytes."""
    data = path.read_bytes()
    path.unlink()
    if how == "truncate":  # cut inside a record, as an interrupted copy leaves it
        cut = len(data) * 3 // 5
        while cut > 1 and data[cut - 1 : cut] in (b"\n", b"\r", b","):
            cut -= 1
        data = data[:cut]
    elif how == "corrupt":
        data = NOISE + data[len(NOISE) : -len(NOISE)] + NOISE
    elif how == "empty":
        data = b""
    else:
        data = mistype(data)
    path.write_bytes(data)


def copy(source: Path, dest: Path) -> Path:
    shutil.copytree(source, dest, copy_function=os.link)
    return dest


def convert(fmt, source: Path, out: Path, on_error: str) -> TaskResult:
    """What the import stage does with one task over every unit."""
    out.mkdir(parents=True, exist_ok=True)
    return run_task(ImportTask(fmt, str(source), fmt.units(source), str(out), on_error=on_error))


def check(fmt, source: Path, victim: Path, tmp: Path, shared: bool | None) -> None:
    """``on_error=fail``: one line naming ``victim``. ``skip``: the victim's unit quarantined and the rest
    imported, or (``shared``: a file every unit needs) the same one line; ``None``: either, as the error
    says (a table every scene reads, whose damage may lie in one scene's records)."""
    with pytest.raises(UserError) as failed:
        convert(fmt, source, tmp / "fail", "fail")
    message = str(failed.value)
    assert victim.name in message and "\n" not in message, message
    if shared is None:
        shared = not isinstance(failed.value, UnitError)
    if shared:
        with pytest.raises(UserError) as again:
            convert(fmt, source, tmp / "skip", "skip")
        assert victim.name in str(again.value)
        return
    assert isinstance(failed.value, UnitError) and "importer.on_error=skip" in message
    result = convert(fmt, source, tmp / "skip", "skip")
    assert len(result.quarantined) == 1, result.quarantined
    assert victim.name in result.quarantined[0]["message"] or result.quarantined[0]["path"] in str(victim)
    assert len(result.sessions) > 0  # the other units came through
    assert not result.sessions["session_id"].str.startswith(result.quarantined[0]["unit"]).any()


def replace_first(old: bytes, new: bytes) -> Callable[[bytes], bytes]:
    def edit(data: bytes) -> bytes:
        assert old in data, old
        return data.replace(old, new, 1)

    return edit


def retyped_table(read: Callable, write: Callable, column: str) -> Callable[[bytes], bytes]:
    """A columnar file whose numeric ``column`` holds strings (as a careless export writes them)."""

    def edit(data: bytes) -> bytes:
        import io

        df = read(io.BytesIO(data))
        df[column] = [f"n{v}" for v in df[column]]
        buf = io.BytesIO()
        write(df, buf)
        return buf.getvalue()

    return edit


# ------------------------------------------------------------------------------------------------ gnss


@pytest.fixture(scope="module")
def gnss_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("gnss-fuzz")
    t = np.arange(0, 30.0, 1.0)
    for name in ("good", "victim"):
        df = pd.DataFrame({"time_s": t, "lat": 52.5 + 1e-5 * t, "lon": 13.4, "speed_mps": 1.1})
        df.to_csv(folder / f"{name}.csv", index=False)
        df.to_parquet(folder / f"{name}.parquet")
    return folder


@pytest.mark.parametrize("how", DAMAGES)
@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_gnss_damaged_trace(gnss_dir: Path, tmp_path: Path, suffix: str, how: str) -> None:
    from e2e_scale.importers.gnss import GnssFormat

    source = tmp_path / "src"
    source.mkdir()
    for name in ("good", "victim"):
        os.link(gnss_dir / f"{name}{suffix}", source / f"{name}{suffix}")
    victim = source / f"victim{suffix}"
    if suffix == ".csv":
        mistype = replace_first(b"\n3.0,52.50003,", b"\n3.0,north,")
    else:
        mistype = retyped_table(pd.read_parquet, lambda df, buf: df.to_parquet(buf), "lat")
    damage(victim, how, mistype)
    check(GnssFormat(), source, victim, tmp_path, shared=False)


def test_gnss_header_only_trace_is_counted_not_an_error(tmp_path: Path) -> None:
    from e2e_scale.importers.gnss import GnssFormat

    (tmp_path / "src").mkdir()
    (tmp_path / "src" / "a.csv").write_text("time_s,lat,lon\n")
    pd.DataFrame({"time_s": [0.0, 1.0, 2.0], "lat": 52.5, "lon": [13.4, 13.40001, 13.40002]}).to_csv(
        tmp_path / "src" / "b.csv", index=False
    )
    result = convert(GnssFormat(), tmp_path / "src", tmp_path / "out", "fail")
    assert result.stats["traces_without_fixes"] == 1 and len(result.sessions) == 1


def test_gnss_last_line_without_newline_is_dropped_and_counted(tmp_path: Path) -> None:
    """A last record with all its fields but no newline may have lost digits of its last number."""
    from e2e_scale.importers.gnss import GnssFormat

    (tmp_path / "src").mkdir()
    (tmp_path / "src" / "a.csv").write_text("time_s,lat,lon\n0,52.5,13.4\n1,52.50001,13.4\n2,52.50002,13")
    result = convert(GnssFormat(), tmp_path / "src", tmp_path / "out", "fail")
    assert result.stats["csv_last_lines_without_newline_dropped"] == 1
    assert float(result.sessions["duration_s"].iloc[0]) == pytest.approx(1.0)


def test_unit_error_keeps_its_reason_through_a_workers_pickle() -> None:
    err = pickle.loads(pickle.dumps(UnitError("x.csv is empty", "empty")))
    assert isinstance(err, UnitError) and err.reason == "empty" and str(err) == "x.csv is empty"


# ------------------------------------------------------------------------------------------------- av2


@pytest.fixture(scope="module")
def av2_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    pytest.importorskip("av2", reason="format=av2 needs the av2 package: pip install -e '.[av2]'")
    from _av2_fixture import LOG_A, LOG_B, write_log

    root = tmp_path_factory.mktemp("av2-fuzz") / "sensor"
    write_log(root / "val", LOG_A, cameras=False)
    write_log(root / "val", LOG_B, cameras=True)
    return root


def _av2_victims() -> list[tuple[str, str]]:
    return [
        ("city_SE3_egovehicle.feather", "tx_m"),
        ("map/*.json", ""),
        ("calibration/intrinsics.feather", "fx_px"),
        ("calibration/egovehicle_SE3_sensor.feather", "qw"),
    ]


@pytest.mark.parametrize("how", DAMAGES)
@pytest.mark.parametrize(("pattern", "column"), _av2_victims(), ids=lambda v: v.split("/")[-1] or "-")
def test_av2_damaged_log_file(av2_dir: Path, tmp_path: Path, pattern: str, column: str, how: str) -> None:
    from _av2_fixture import LOG_B
    from e2e_scale.importers.av2 import Av2Format

    source = copy(av2_dir, tmp_path / "src")
    victim = next((source / "val" / LOG_B).glob(pattern))
    if column:
        mistype = retyped_table(pd.read_feather, lambda df, buf: df.to_feather(buf), column)
    else:  # a lane's boundary points as a string
        mistype = replace_first(b'"left_lane_boundary": [', b'"left_lane_boundary": "x", "_": [')
    damage(victim, how, mistype)
    check(Av2Format(), source, victim, tmp_path, shared=False)


# ------------------------------------------------------------------------------------------ commonroad


@pytest.fixture(scope="module")
def commonroad_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    pytest.importorskip("commonroad", reason="format=commonroad needs commonroad-io")
    from _commonroad_fixture import write_freeway

    folder = tmp_path_factory.mktemp("commonroad-fuzz")
    for name in ("USA_A-1_1_T-1", "USA_B-1_1_T-1"):
        write_freeway(folder / f"{name}.xml", vehicles=3, seconds=4.0, lanes=2, length_m=120.0)
    return folder


@pytest.mark.parametrize("how", DAMAGES)
def test_commonroad_damaged_scenario(commonroad_dir: Path, tmp_path: Path, how: str) -> None:
    from e2e_scale.importers.commonroad import CommonRoadFormat

    source = copy(commonroad_dir, tmp_path / "src")
    victim = source / "USA_B-1_1_T-1.xml"
    damage(victim, how, lambda data: data.replace(b"<exact>", b"<exact>x", 3))
    check(CommonRoadFormat(), source, victim, tmp_path, shared=False)


# -------------------------------------------------------------------------------------------- nuscenes


@pytest.fixture(scope="module")
def nuscenes_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    pytest.importorskip("nuscenes", reason="format=nuscenes needs nuscenes-devkit")
    import _nuscenes_fixture as nf

    return nf.write_dataset(tmp_path_factory.mktemp("nuscenes-fuzz") / "nuscenes", scenes=2)


def _retype_json(field: str) -> Callable[[bytes], bytes]:
    def edit(data: bytes) -> bytes:
        rows = json.loads(data)
        rows[0][field] = "x"
        return json.dumps(rows).encode()

    return edit


@pytest.mark.parametrize("how", DAMAGES)
@pytest.mark.parametrize(
    ("table", "field"),
    [("scene.json", "nbr_samples"), ("ego_pose.json", "translation"), ("sample_data.json", "ego_pose_token")],
)
def test_nuscenes_damaged_table(nuscenes_dir: Path, tmp_path: Path, table: str, field: str, how: str) -> None:
    """A table is every scene's: one line naming it, with on_error=skip too, unless the damage lies in one
    scene's records (that scene is quarantined)."""
    import _nuscenes_fixture as nf
    from e2e_scale.importers.nuscenes import NuScenesFormat
    from e2e_scale.importers.nuscenes_tables import _DATABASES

    source = copy(nuscenes_dir, tmp_path / "src")
    victim = source / nf.VERSION / table
    damage(victim, how, _retype_json(field))
    _DATABASES.clear()  # the database is loaded once per process and folder
    check(NuScenesFormat(version=nf.VERSION, cameras=False), source, victim, tmp_path, shared=None)


# -------------------------------------------------------------------------------------------- trajdata


@pytest.fixture(scope="module")
def interaction_src(tmp_path_factory: pytest.TempPathFactory) -> Path:
    pytest.importorskip("lanelet2", reason="trajdata's INTERACTION reader needs lanelet2")
    from _trajdata_fixture import SHARED_MAP, write_interaction

    if not SHARED_MAP.exists():
        pytest.skip(f"../shared is absent ({SHARED_MAP})")
    return write_interaction(tmp_path_factory.mktemp("interaction-fuzz") / "DR", {"train": 1, "val": 1})


@pytest.mark.parametrize("how", ["truncate", "empty"])
def test_trajdata_damaged_raw_table_is_one_line_before_trajdata_reads(
    interaction_src: Path, tmp_path: Path, how: str
) -> None:
    """trajdata's reader takes a cut-off or empty CSV without a word; the importer names it first."""
    from _trajdata_fixture import GEO, LOCATION
    from e2e_scale.importers.trajdata import TrajdataFormat

    source = copy(interaction_src, tmp_path / "src")
    victim = source / "val" / f"DR_{LOCATION}_val.csv"
    damage(victim, how, lambda d: d)
    origin = {k.split("=")[0].split(".")[1]: float(k.split("=")[1]) for k in GEO}
    fmt = TrajdataFormat(dataset="interaction_multi", cache_dir=str(tmp_path / "cache"), **origin)
    check(fmt, source, victim, tmp_path, shared=True)


# ---------------------------------------------------------------------------------- what is published


def test_cli_fail_publishes_nothing_and_skip_counts_the_quarantined(
    gnss_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    source = tmp_path / "src"
    source.mkdir()
    for name in ("good.csv", "victim.parquet"):  # undamaged here
        os.link(gnss_dir / name, source / name)
    (source / "cut.csv").write_text("time_s,lat,lon\n0,52.5,13.4\n1,52.5")
    (source / "empty.csv").write_bytes(b"")
    root = tmp_path / "root"
    args = ["import", "format=gnss", f"source={source}", f"paths.root={root}", "importer.workers=2"]
    assert run(monkeypatch, *args) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "cut.csv" in err[0] and "Traceback" not in err[0], err
    assert not any((p / "COMPLETE").exists() for p in (root / "import").iterdir())
    assert not [p for p in (root / "import").iterdir() if p.name.startswith(".tmp-")]

    assert run(monkeypatch, *args, "importer.on_error=skip") == 0
    folder = artifact(root, "import")
    summary = manifest(folder)["summary"]
    assert summary["quarantined"] == {"empty": 1, "truncated": 1}
    assert summary["sessions"] == 2
    listed = json.loads((folder / "quarantined.json").read_text())
    assert sorted(q["path"] for q in listed) == ["cut.csv", "empty.csv"]


def test_on_error_default_keeps_the_import_key(gnss_dir: Path, tmp_path: Path) -> None:
    """fail (the default) leaves the key as it was; skip, which may leave units out, is another artifact."""
    from e2e_scale.stages import registry
    from e2e_scale.study import compose

    base = ["format=gnss", f"source={gnss_dir}", f"paths.root={tmp_path}"]
    keys = {
        extra: registry.artifact_for("import", compose([*base, *extra], "import")).path.name
        for extra in ((), ("importer.on_error=fail",), ("importer.on_error=skip",))
    }
    assert keys[()] == keys[("importer.on_error=fail",)] != keys[("importer.on_error=skip",)]


@pytest.mark.parametrize("how", ["corrupt", "mistype"])
def test_trajdata_damaged_raw_table_inside_is_one_line_from_trajdata(
    interaction_src: Path, tmp_path: Path, how: str
) -> None:
    """Bytes or values trajdata's reader refuses: one line naming the dataset folder (trajdata reads the
    whole folder at once and does not say which file), never a traceback."""
    from _trajdata_fixture import GEO, LOCATION
    from e2e_scale.importers.trajdata import TrajdataFormat

    source = copy(interaction_src, tmp_path / "src")
    damage(source / "val" / f"DR_{LOCATION}_val.csv", how, replace_first(b"\n1.0,1,1,", b"\n1.0,1,x,"))
    origin = {k.split("=")[0].split(".")[1]: float(k.split("=")[1]) for k in GEO}
    fmt = TrajdataFormat(dataset="interaction_multi", cache_dir=str(tmp_path / "cache"), **origin)
    with pytest.raises(UserError) as failed:
        fmt.units(source)
    assert str(source) in str(failed.value) and "\n" not in str(failed.value)
