"""Reading and writing log folders: one place that knows file names and map serialization."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

MAPS_DIR = "maps"
FRAMES_DIR = "frames"
GROUND_TRUTH_DIR = "ground_truth"
LANE_ATTRIBUTES_FILE = "lane_attributes.parquet"


def map_file(log_dir: Path, map_id: str) -> Path:
    """trajdata map ids are ``env:name``; ':' is not portable in file names, so it becomes '__'."""
    return Path(log_dir) / MAPS_DIR / f"{map_id.replace(':', '__')}.pb"


def frame_path(session_id: str, camera: str, state_index: int) -> str:
    """Path of a frame relative to the log folder."""
    return f"{FRAMES_DIR}/{session_id}/{camera}/{state_index:06d}.jpg"


def write_table(df: pd.DataFrame, path: Path, table_schema: pa.Schema) -> None:
    """Write ``df`` with the contract's column types first (extra columns follow as they are)."""
    extra = [c for c in df.columns if c not in table_schema.names]
    table = pa.Table.from_pandas(df[list(table_schema.names) + extra], preserve_index=False)
    fields = [
        table_schema.field(n) if n in table_schema.names else table.schema.field(n)
        for n in table.column_names
    ]
    table = table.cast(pa.schema(fields))
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(table, path)


def read_table(log_dir: Path, name: str, columns: list[str] | None = None) -> pd.DataFrame:
    """A table of a log folder (a Parquet file or a folder of parts) as a DataFrame."""
    return pd.read_parquet(Path(log_dir) / name, columns=columns)


def save_vector_map(vec_map, path: Path) -> None:
    """Serialize a trajdata VectorMap the way trajdata caches maps (VectorizedMap protobuf)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(vec_map.to_proto().SerializeToString())


def load_vector_map(path: Path):
    """Read a map written by :func:`save_vector_map` back into a trajdata VectorMap with lanes."""
    import trajdata.proto.vectorized_map_pb2 as map_proto
    from trajdata.maps.vec_map import VectorMap

    proto = map_proto.VectorizedMap()
    proto.ParseFromString(Path(path).read_bytes())
    return VectorMap.from_proto(proto, incl_road_lanes=True)
