"""Speed of `e2e-scale import`: 10 Hz states written per second per core, for each importer.

Each importer converts a fixture in its vendor's layout, made larger: GNSS traces of 30 min at 1 Hz;
CommonRoad scenarios at NGSIM US-101's scale (tests/_commonroad_fixture.py: 100 cars of up to 40 s at
10 Hz on one freeway network; "commonroad-25hz": the same recorded at 25 Hz, as highD's scenarios are;
"commonroad-small": copies of the test's 2-vehicle scenario, mostly fixed cost per file); AV2 logs of
15 s (their real length) without cameras; nuScenes scenes of 20 s (their real length) on the location's map
(tests/_nuscenes_fixture.py: a road per scene, so the map grows with the scenes; "-dense": ~45 lanes
within 50 m of a scene; "-city": dense, four scenes a road);
INTERACTION cases read by trajdata. A unit is converted once untimed first (the process's set-up:
importing trajdata, torch and the dataset's package, loading the nuScenes tables and map expansion),
then every unit is converted as an import task does it (maps written, tables built) and the tables
written as the artifact's finish does; listing the units is timed too (column "listing": its share of
the CPU s; for trajdata's first read that is its reader parsing the raw files into its cache, done once
per dataset; "trajdata cached" is an import after that).
Column "tables": the share of writing the artifact's tables (a fixed ~10 ms per import: pandas to
Arrow and Parquet per table, whatever its size). Column "reader": the share of commonroad-io's own
CommonRoadFileReader.open, whose speed alone is printed under the row. Speeds are per CPU-second of
this process (one core; robust to other load), the fastest of --repeat (3) conversions, wall time
beside; nuScenes' first conversion ("cold": each location's map built in the timed conversion, as once
per import process) is shown apart. Each importer
runs at two sizes, so the cost per state shows whether it stays flat as the work grows (10 -> 100 ->
1,000 h is then that times the hours).
With frames (AV2's three ring cameras, nuScenes' three front cameras): frames placed per second,
hard-linked (the default) and copied.
Target: >= 20,000 states/s/core without frames.

    .venv/bin/python benchmarks/import.py [--formats gnss,commonroad,av2,nuscenes,trajdata] [--scales 1,4]
"""

from __future__ import annotations

import argparse
import logging
import shutil
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd

from e2e_scale.geo.frames import EARTH_RADIUS_M
from e2e_scale.importers import writer as writer_module
from e2e_scale.importers.writer import ImportTask, run_task, write_log
from e2e_scale.training.hardware import facts_line, machine_facts

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))  # the fixtures' writers
TARGET = 20_000.0  # states/s/core without frames
BOXES_PER_SAMPLE = 35  # nuScenes' annotated boxes per key frame (1.4 M in 40 k), which an import never reads
#: the nuScenes fixtures' tables as large a scene as the real ones: the boxes, the whole rig's sample_data
REAL_TABLES = {"annotations": BOXES_PER_SAMPLE, "full_rig": True}
writer_io = writer_module.io


def gnss_source(folder: Path, scale: int) -> tuple[object, Path]:
    """2 x scale traces of 30 min at 1 Hz, a slow curve with speed and course columns."""
    from e2e_scale.importers.gnss import GnssFormat

    folder.mkdir(parents=True)
    t = np.arange(0, 1800.0)
    for k in range(2 * scale):
        a = t / 300.0 + k
        lat = 48.0 + k * 0.01 + np.degrees(400 * np.sin(a) / EARTH_RADIUS_M)
        lon = 11.0 + np.degrees(400 * np.cos(a) / (EARTH_RADIUS_M * np.cos(np.radians(48.0))))
        df = pd.DataFrame({"time_s": 1.7e9 + t, "lat": lat, "lon": lon, "speed_mps": 400 / 300.0})
        df.to_csv(folder / f"trace_{k:03d}.csv", index=False)
    return GnssFormat(), folder


def commonroad_source(folder: Path, scale: int) -> tuple[object, Path]:
    """``scale`` copies of a scenario at NGSIM US-101's scale (tests/_commonroad_fixture.py: one freeway
    network of 24 lanelets, 100 cars with trajectories of up to 40 s at 10 Hz, ~27,000 states): what
    recorded traffic costs per state."""
    return _freeway_copies(folder, scale, "USA_US101", dt=0.1)


def commonroad_25hz_source(folder: Path, scale: int) -> tuple[object, Path]:
    """As ``commonroad_source``, recorded at 25 Hz (highD's CommonRoad scenarios: dt = 0.04 s): 2.5 source
    states read for each 10 Hz state imported, ~69,000 a file."""
    return _freeway_copies(folder, scale, "DEU_Freeway", dt=0.04)


def _freeway_copies(folder: Path, scale: int, recording: str, dt: float) -> tuple[object, Path]:
    """``scale`` copies of the freeway scenario at time step ``dt``, named as a recording's files are."""
    import _commonroad_fixture as crf
    from e2e_scale.importers.commonroad import CommonRoadFormat

    first = folder / f"{recording}-1_1_T-1.xml"
    crf.write_freeway(first, dt=dt)
    for k in range(2, scale + 1):
        shutil.copy(first, folder / f"{recording}-{k}_1_T-1.xml")
    return CommonRoadFormat(), folder


def commonroad_small_source(folder: Path, scale: int) -> tuple[object, Path]:
    """10 x scale copies of the test's scenario (2 vehicles of 11 s and 8 s at 25 Hz, 7 lanelets): mostly
    the fixed cost per file (reading the map, the file's header), not a real scenario's per-state cost.
    Named as CommonRoad names a recording's files (``USA_Fixture-<k>_1_T-1``), so they share a task."""
    import test_import_commonroad as cr
    from e2e_scale.importers.commonroad import CommonRoadFormat

    first = folder / "USA_Fixture-1_1_T-1.xml"
    cr.write_scenario(first)
    for k in range(2, 10 * scale + 1):
        shutil.copy(first, folder / f"USA_Fixture-{k}_1_T-1.xml")
    return CommonRoadFormat(), folder


def av2_source(folder: Path, scale: int, cameras: bool = False) -> tuple[object, Path]:
    """4 x scale AV2 logs of 15 s (20 Hz poses), with or without the three ring cameras."""
    import test_import_av2 as av
    from e2e_scale.importers.av2 import Av2Format

    av.SECONDS = 15.0
    for k in range(4 * scale):
        av.write_log(folder / "val", f"{k:08d}-bdfa-3061-8d3d-03b13aa21f68", cameras=cameras)
    return Av2Format(cameras=cameras), folder


def nuscenes_source(folder: Path, scale: int, cameras: bool = False) -> tuple[object, Path]:
    """4 x scale nuScenes scenes of 20 s (20 Hz lidar poses, 12 Hz cameras) on the fixture's Boston map."""
    import _nuscenes_fixture as nf
    from e2e_scale.importers.nuscenes import NuScenesFormat

    nf.write_dataset(folder, scenes=4 * scale, **REAL_TABLES)
    return NuScenesFormat(cameras=cameras), folder


def nuscenes_dense_source(folder: Path, scale: int) -> tuple[object, Path]:
    """As ``nuscenes_source`` with 16 more lane/connector/lane triples beside each road: about 45 lanes
    within 50 m of a scene, a real scene's density (the fixture's own roads hold 4-6)."""
    import _nuscenes_fixture as nf
    from e2e_scale.importers.nuscenes import NuScenesFormat

    nf.write_dataset(folder, scenes=4 * scale, extra_lanes=16, **REAL_TABLES)
    return NuScenesFormat(cameras=False), folder


def trajdata_source(folder: Path, scale: int) -> tuple[object, Path]:
    """INTERACTION-DR-multi as trajdata reads it: the test's map (the shared Karlsruhe Lanelet2 map, 371
    lanelets) and 10 x scale 4 s cases of three cars (and a short car and a pedestrian, left out)."""
    import trajdata  # noqa: F401  (the process's set-up: trajdata and torch imported before timing)

    import test_import_trajdata as td
    from e2e_scale.importers.trajdata import TrajdataFormat

    td.write_interaction(folder, {"train": 8 * scale, "val": 2 * scale})
    fmt = TrajdataFormat(dataset="interaction_multi", origin_lat=td.ORIGIN[0], origin_lon=td.ORIGIN[1])
    fmt.cache_dir = str(folder.parent / "trajdata-cache")
    return fmt, folder


def nuscenes_city_source(folder: Path, scale: int) -> tuple[object, Path]:
    """As ``nuscenes_dense_source`` with four scenes on each road (scene k on road k % scale): a city's
    scenes crossing the same streets share its map (how many share in real nuScenes is not measured here;
    the cost per state of the map is the location's lanes over its scenes' states)."""
    import _nuscenes_fixture as nf
    from e2e_scale.importers.nuscenes import NuScenesFormat

    nf.write_dataset(folder, scenes=4 * scale, extra_lanes=16, roads=scale, **REAL_TABLES)
    return NuScenesFormat(cameras=False), folder


SOURCES: dict[str, Callable[[Path, int], tuple[object, Path]]] = {
    "gnss": gnss_source,
    "commonroad": commonroad_source,
    "commonroad-25hz": commonroad_25hz_source,
    "commonroad-small": commonroad_small_source,
    "av2": av2_source,
    "nuscenes": nuscenes_source,
    "nuscenes-dense": nuscenes_dense_source,
    "nuscenes-city": nuscenes_city_source,
    "trajdata": trajdata_source,
}
#: formats whose process keeps what scenes share (nuScenes' map of each location, built once per process):
#: timed cold (the map built inside the timed conversion) and warm (built; written once per task still)
WARM_PASS = {"nuscenes", "nuscenes-dense", "nuscenes-city"}
#: the formats with cameras: frames placed per second, hard-linked and copied
WITH_FRAMES = {"av2": ("av2 + 3 cameras", av2_source), "nuscenes": ("nuscenes + 3 cameras", nuscenes_source)}


MAP_CPU = [0.0]  # CPU seconds spent serialising maps (trajdata's protobuf), measured apart


def _timed_save(save: Callable) -> Callable:
    def wrapped(vec_map, path: Path) -> None:
        c0 = time.process_time()
        save(vec_map, path)
        MAP_CPU[0] += time.process_time() - c0

    return wrapped


writer_io.save_vector_map = _timed_save(writer_io.save_vector_map)

READER = {"cpu": 0.0, "states": 0}  # commonroad-io's CommonRoadFileReader.open: CPU s, source states read


def _patch_commonroad_reader() -> None:
    """Time commonroad-io's own reader inside the conversion, and count the source states it built."""
    try:
        from commonroad.common.file_reader import CommonRoadFileReader
    except ImportError:
        return
    original = CommonRoadFileReader.open

    def timed_open(self, *args, **kwargs):
        c0 = time.process_time()
        out = original(self, *args, **kwargs)
        READER["cpu"] += time.process_time() - c0
        for o in out[0].dynamic_obstacles:
            trajectory = getattr(o.prediction, "trajectory", None)
            READER["states"] += 1 + (len(trajectory.state_list) if trajectory is not None else 0)
        return out

    CommonRoadFileReader.open = timed_open


def forget_trajdata_cache_lookup() -> None:
    """Forget which trajdata cache this process found: the next listing looks it up again (fingerprints
    the folder, reads the scene list), as a second import of the same dataset does."""
    from e2e_scale.importers import trajdata as td

    td._CACHES.clear()


def forget_shared() -> None:
    """Drop what a process keeps across units (nuScenes' location maps, built once per process), keeping
    the loaded tables and map expansions: the "cold" pass then times building each location's map. (With
    an older importer on PYTHONPATH, its per-process lane geometry cache, for a before/after run.)"""
    from e2e_scale.importers import nuscenes, nuscenes_map

    getattr(nuscenes, "_MAP_OUTS", {}).clear()
    for lm in nuscenes_map._MAPS.values():
        for cache in ("built", "_geometry"):
            getattr(lm, cache, {}).clear()


def timed_import(
    fmt, source: Path, out: Path, link: bool = True, repeat: int = 1, mode: str = ""
) -> dict[str, float]:
    """Convert every unit (after one untimed warm-up) and write the tables: states, frames, CPU s, wall s,
    the CPU s of those that went into serialising maps, and the CPU s of listing the units (for trajdata:
    its reader parsing the raw files into its cache, done once), which the CPU s include. The conversion
    runs ``repeat`` times and the fastest counts (on a shared machine the others carry its load).
    ``mode``: "cold" (nuScenes: forget the location maps before each conversion), "cached" (trajdata: its
    cache is on disk from a first read, found again by the listing)."""
    if mode == "cached":
        forget_trajdata_cache_lookup()
    u0 = time.process_time()
    units = fmt.units(source)
    units_cpu = time.process_time() - u0
    warm = out.parent / f"{out.name}-warm"
    run_task(ImportTask(fmt, str(source), units[:1], str(warm), link))
    shutil.rmtree(warm, ignore_errors=True)  # gnss writes no file of its own
    best: dict[str, float] = {}
    for _ in range(repeat):
        shutil.rmtree(out, ignore_errors=True)
        out.mkdir(parents=True)
        if mode == "cold":
            forget_shared()
        MAP_CPU[0] = 0.0
        READER.update(cpu=0.0, states=0)
        c0, w0 = time.process_time(), time.perf_counter()
        result = run_task(ImportTask(fmt, str(source), units, str(out), link))
        c1 = time.process_time()
        counts = write_log([result], out, source)
        cpu, wall = time.process_time() - c0, time.perf_counter() - w0
        tables_cpu = time.process_time() - c1
        if not best or cpu < best["conversion_cpu"]:
            best = {
                "tables_cpu": tables_cpu,
                "conversion_cpu": cpu,
                "wall": wall,
                "map_cpu": MAP_CPU[0],
                **{f"reader_{k}": v for k, v in READER.items()},
            }
    return {
        "units": len(units),
        "states": counts["ego_states"],
        "frames": counts["frames"],
        "cpu": best["conversion_cpu"] + units_cpu,
        "units_cpu": units_cpu,
        "wall": best["wall"],
        "map_cpu": best["map_cpu"],
        "tables_cpu": best["tables_cpu"],
        "reader_cpu": best["reader_cpu"],
        "reader_states": best["reader_states"],
    }


DEVKIT_LOAD = """
import sys, time
from nuscenes.nuscenes import NuScenes
from e2e_scale.importers.nuscenes_tables import import_channels, pose_tables_class
cls = NuScenes if sys.argv[1] == "full" else pose_tables_class(import_channels(cameras=False))
c0 = time.process_time()
cls(version=sys.argv[3], dataroot=sys.argv[2], verbose=False)
print(time.process_time() - c0)
"""


def devkit_load(source: Path, version: str) -> str:
    """The nuScenes devkit's table load (set-up, untimed above), each in a fresh process as an import
    loads it once per process: ``NuScenes()`` against the import's database (no annotation tables, a
    pose-only import's channels), CPU s of the load alone."""
    import subprocess

    def load(which: str) -> float:
        cmd = [sys.executable, "-c", DEVKIT_LOAD, which, str(source), version]
        return float(subprocess.run(cmd, capture_output=True, text=True, check=True).stdout.split()[-1])

    full, ours = load("full"), load("import")
    return (
        f"the devkit's tables (set-up, once per process, a fresh one each): NuScenes() {full:.2f} CPU s, "
        f"the import's (no annotation tables, pose channels) {ours:.2f} CPU s: {full / ours:.1f}x"
    )


def table_scan_ceiling(source: Path, version: str, states: int) -> str:
    """What nuScenes' tables alone cost a state: the bytes of the two big tables a state's scene brings,
    the CPU s of reading them, of one regex pass over them, and of the import's scan (``rows_where``, a
    pose-only import's channel): the states/s the import cannot pass, whatever else it costs."""
    import re

    from e2e_scale.importers import nuscenes_tables as nt

    root = source / version
    sd, ego = root / "sample_data.json", root / "ego_pose.json"
    size = sd.stat().st_size + ego.stat().st_size
    c0 = time.process_time()
    raw = sd.read_bytes(), ego.read_bytes()
    read = time.process_time() - c0
    c0 = time.process_time()
    for text, field in zip(raw, ("calibrated_sensor_token", "token"), strict=True):
        re.findall(rb'"' + field.encode() + rb'"\s*:\s*"([^"\\]*)"', text)
    regex = time.process_time() - c0
    del raw
    sensors = {r["token"] for r in nt.read_table(root / "sensor.json") if r["channel"] == "LIDAR_TOP"}
    calibrated = nt.read_table(root / "calibrated_sensor.json")
    calibs = {r["token"] for r in calibrated if r["sensor_token"] in sensors}
    scans = []
    for _ in range(2):  # the first in fresh memory (as an import runs it), then in memory freed by it
        c0 = time.process_time()
        kept = nt.rows_where(sd, "calibrated_sensor_token", calibs)
        nt.rows_where(ego, "token", {r["ego_pose_token"] for r in kept})
        scans.append(time.process_time() - c0)
        del kept
    return (
        f"sample_data + ego_pose: {size / states / 1e3:.1f} KB a state; reading them {read / size * 1e9:.2f} "
        f"ns/byte, one regex pass {regex / size * 1e9:.2f}, the import's scan {scans[0] / size * 1e9:.2f} "
        f"(again: {scans[1] / size * 1e9:.2f}): at most {states / scans[0]:,.0f} "
        f"({states / scans[1]:,.0f}) states/s/core, the tables alone"
    )


def passes(name: str, repeat: int) -> list[tuple[str, int, str]]:
    """(row label, conversions, mode) of a format's timed passes."""
    if name in WARM_PASS:
        return [(f"{name} cold", repeat, "cold"), (name, repeat, "")]
    if name == "trajdata":  # its reader fills its cache on the first read; an import after that reads it
        return [("trajdata 1st read", 1, ""), ("trajdata cached", repeat, "cached")]
    return [(name, repeat, "")]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--formats", default=",".join(SOURCES))
    parser.add_argument("--scales", default="1,4", help="fixture sizes to compare (multiples)")
    parser.add_argument("--repeat", type=int, default=3, help="conversions per size; the fastest counts")
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING)
    _patch_commonroad_reader()
    print(facts_line(machine_facts()))
    scales = [int(s) for s in args.scales.split(",")]
    print(
        f"{'importer':<22}{'scale':>6}{'units':>7}{'states':>10}{'CPU s':>8}{'wall s':>8}"
        f"{'states/s/core':>15}{'us/state':>10}{'map share':>10}{'listing':>9}{'tables':>8}{'reader':>8}"
        "  target"
    )
    with tempfile.TemporaryDirectory(prefix="e2e-import-bench-") as tmp:
        for name in args.formats.split(","):
            for scale in scales:
                try:
                    fmt, source = SOURCES[name](Path(tmp) / f"{name}-{scale}" / "src", scale)
                    fmt.check()
                except Exception as err:  # an optional package missing: say so, go on
                    print(f"{name:<22}{scale:>6}  skipped: {err}")
                    break
                for k, (label, repeat, mode) in enumerate(passes(name, args.repeat)):
                    out = Path(tmp) / f"{name}-{scale}" / f"out{k}"
                    r = timed_import(fmt, source, out, repeat=repeat, mode=mode)
                    rate = r["states"] / r["cpu"]
                    ok = "ok" if rate >= TARGET else "BELOW"
                    reader = f"{r['reader_cpu'] / r['cpu']:>8.0%}" if r["reader_cpu"] else f"{'-':>8}"
                    print(
                        f"{label:<22}{scale:>6}{r['units']:>7}{r['states']:>10}{r['cpu']:>8.2f}"
                        f"{r['wall']:>8.2f}{rate:>15,.0f}{1e6 / rate:>10.1f}{r['map_cpu'] / r['cpu']:>10.0%}"
                        f"{r['units_cpu'] / r['cpu']:>9.0%}{r['tables_cpu'] / r['cpu']:>8.0%}{reader}"
                        f"  >= {TARGET:,.0f}: {ok}"
                    )
                    if name.startswith("nuscenes") and k == 0:
                        print(f"{'':<22}  {devkit_load(source, fmt.version)}")
                        print(f"{'':<22}  {table_scan_ceiling(source, fmt.version, r['states'])}")
                    if r["reader_cpu"]:
                        rest = r["cpu"] - r["reader_cpu"]
                        print(
                            f"{'':<22}  commonroad-io's reader (CommonRoadFileReader.open) alone: "
                            f"{r['reader_states'] / r['reader_cpu']:,.0f} source states/s/core "
                            f"({r['reader_states']} in {r['reader_cpu']:.2f} CPU s, "
                            f"{r['reader_states'] / r['states']:.1f} a state imported); the rest of the "
                            f"import {r['states'] / max(rest, 1e-9):,.0f} states/s/core"
                        )
        for name in args.formats.split(","):
            if name not in WITH_FRAMES:
                continue
            label, make = WITH_FRAMES[name]
            for link in (True, False):
                try:
                    fmt, source = make(Path(tmp) / f"{name}-frames-{link}" / "src", 1, cameras=True)
                    fmt.check()
                except Exception as err:
                    print(f"{name} with frames: skipped: {err}")
                    break
                r = timed_import(fmt, source, Path(tmp) / f"{name}-frames-{link}" / "out", link=link)
                how = "hard-linked" if link else "copied"
                print(
                    f"{label:<22}{1:>6}{r['units']:>7}{r['states']:>10}{r['cpu']:>8.2f}"
                    f"{r['wall']:>8.2f}  {r['frames'] / r['wall']:,.0f} frames/s wall ({how}, "
                    f"{r['frames']} frames)"
                )
    print("The generate renderer's frames/s on this machine: python benchmarks/generate.py")


if __name__ == "__main__":
    main()
