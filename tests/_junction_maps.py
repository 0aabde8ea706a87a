"""The lane graphs the labeler gets from the AV2, nuScenes and CommonRoad fixture maps with a four-arm
junction (tests/_junction_geometry.py, written in each dataset's own layout by its fixture writer), via
the real import path: the format's ``convert`` of one unit (as an import task runs it), the map written
with the log format's codec (``logs.io.save_vector_map``) and read back by the labeler's reader
(``labeling.maps.read_lane_graph``, as the label stage reads a log's map). Used by
tests/test_labeling_drivers.py and benchmarks/label_real.py.
"""

from __future__ import annotations

from pathlib import Path

DATASETS = ("av2", "nuscenes", "commonroad")


def _av2(folder: Path):
    from _av2_fixture import LOG_A, write_log
    from e2e_scale.importers.av2 import Av2Format

    write_log(folder / "sensor" / "val", LOG_A, cameras=False, junction=True)
    return Av2Format(cameras=False), folder / "sensor"


def _nuscenes(folder: Path):
    from _nuscenes_fixture import write_dataset
    from e2e_scale.importers.nuscenes import NuScenesFormat

    write_dataset(folder / "nuscenes", scenes=1, junction=True)
    return NuScenesFormat(cameras=False), folder / "nuscenes"


def _commonroad(folder: Path):
    from _commonroad_scenario import write_scenario
    from e2e_scale.importers.commonroad import CommonRoadFormat

    write_scenario(folder / "commonroad" / "USA_Fixture-1_1_T-1.xml", junction=True)
    return CommonRoadFormat(), folder / "commonroad"


WRITERS = {"av2": _av2, "nuscenes": _nuscenes, "commonroad": _commonroad}


def lane_graph(dataset: str, folder: Path):
    """The labeler's lane graph of ``dataset``'s fixture map with the junction, imported under ``folder``."""
    from e2e_scale.importers.writer import convert_unit
    from e2e_scale.labeling.maps import read_lane_graph
    from e2e_scale.logs import io

    fmt, source = WRITERS[dataset](Path(folder))
    unit = fmt.units(source)[0]
    (out,) = convert_unit(fmt, source, unit).maps
    path = io.map_file(Path(folder) / "log", out.map_id)
    io.save_vector_map(out.vector_map, path)
    return read_lane_graph(path)
