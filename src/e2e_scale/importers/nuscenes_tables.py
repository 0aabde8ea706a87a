"""nuScenes' tables as an import loads them: the devkit's ``NuScenes`` database, without the rows no import
reads.

A real scene holds ~3,100 sample_data rows (six cameras, five radars, the lidar) and as many ego poses, of
which a pose-only import reads the lidar's 400 (with cameras, the front three's 720 more); trainval's
sample_data.json alone is 2.6 M rows. Parsing, indexing and holding the rest cost more than the import, so
the two big tables are read through :func:`rows_where`: the rows whose key field is kept, found by
msgspec's parser in C, and only those made Python objects. The result is the devkit's database of those
rows: its records, its reverse index, its getters.
"""

from __future__ import annotations

import json
import re
from collections.abc import Collection
from itertools import compress
from operator import attrgetter
from pathlib import Path

from e2e_scale.errors import UserError

#: the tables NuScenes() loads (``NuScenes.table_names``), each ``<version>/<table>.json`` (the import's
#: database loads :data:`UNREAD_TABLES` empty, so only the others need be there)
DATA_TABLES = ("sensor", "calibrated_sensor", "ego_pose", "log", "scene", "sample", "sample_data", "map")
TABLES = ("category", "attribute", "visibility", "instance", "sample_annotation", *DATA_TABLES)
#: the devkit's tables an import never reads, loaded empty: a row per annotated box (nuScenes publishes 1.4 M
#: boxes in 40 k key frames), parsed, indexed and held in memory for nothing
UNREAD_TABLES = frozenset({"sample_annotation", "instance"})
POSE_CHANNELS = ("LIDAR_TOP", "CAM_FRONT")  # the pose series: the first channel a scene has
#: nuScenes' front cameras that match the paper's rig -> the log format's names
CAMERAS = {"CAM_FRONT": "front", "CAM_FRONT_LEFT": "left", "CAM_FRONT_RIGHT": "right"}


#: rows_where reads a table in blocks of this size [bytes], so an import holds one block, not the table
#: (trainval's sample_data.json is ~1 GB; at the fixture's 64 scenes, peak memory 412 -> 348 MB)
TABLE_BLOCK_BYTES = 8 << 20
_SPACE = re.compile(rb"[ \t\n\r]*")  # JSON's whitespace, at a block's start
_OPEN, _CLOSE, _COMMA = b"[],"  # the bytes an array's elements are framed and separated by


def _loads(raw: bytes):
    """JSON bytes to Python: msgspec where installed (faster), else :mod:`json`; what msgspec refuses and
    json takes (NaN) goes to json, so the records are json's."""
    try:
        import msgspec
    except ImportError:
        return json.loads(raw)
    try:
        return msgspec.json.decode(raw)
    except msgspec.DecodeError:
        return json.loads(raw)


def read_table(path: Path) -> list[dict]:
    """A whole table's rows; one line naming the file when it is empty, cut off or not JSON (a table is
    shared by every scene: no scene can be imported without it)."""
    try:
        rows = _loads(path.read_bytes())
    except (ValueError, UnicodeDecodeError) as err:
        text = " ".join(str(err).split())[:200]
        raise UserError(
            f"import format=nuscenes: {path}: not a readable JSON table ({text}); extract it again"
        ) from None
    if not isinstance(rows, list) or not all(isinstance(r, dict) for r in rows):
        raise UserError(f"import format=nuscenes: {path}: not a table (a JSON array of records)")
    return rows


def rows_where(path: Path, field: str, keep: Collection[str]) -> list[dict]:
    """The rows of the table at ``path`` whose string ``field`` is in ``keep``, in the file's order: what
    ``[r for r in read_table(path) if r[field] in keep]`` returns.

    msgspec's parser reads each block of the array twice, in C: once to each record's ``field`` alone, once
    to each record's raw bytes; only the kept records become Python objects. A block ends after its last
    ``}``: where that is not the end of an element (a brace in a string or a nested object), the block is
    not valid JSON and the whole table is parsed instead. So is any table msgspec does not take as an array
    of objects with a string ``field`` (a record without it, NaN, a cut-off file), and any table without
    msgspec installed: the answer is always the whole parse's.
    """
    try:
        import msgspec
    except ImportError:
        return [r for r in read_table(path) if r[field] in keep]
    key_of = msgspec.json.Decoder(list[msgspec.defstruct("Key", [(field, str)], gc=False)])
    raw_of = msgspec.json.Decoder(list[msgspec.Raw])
    key, wanted = attrgetter(field), frozenset(keep)
    pieces: list[bytes] = []
    # one buffer for every block, so no block costs fresh pages: buf[0] is where a block's elements get
    # their "[", and the byte after the data their "]"; the rest of a block is moved to buf[1:]
    buf = bytearray(TABLE_BLOCK_BYTES + 2)
    filled, opened, first = 1, False, True
    with open(path, "rb") as fh:
        while True:
            if filled >= len(buf) - 1:  # the carried rest fills the buffer: an element longer than a block
                buf.extend(bytes(TABLE_BLOCK_BYTES))
            with memoryview(buf) as view:
                n = fh.readinto(view[filled : len(buf) - 1])
            filled += n
            pos = 1
            if not opened:  # the array's "["
                pos = _skip_space(buf, pos, filled)
                if pos == filled:
                    if not n:
                        break  # an empty file: the whole parse says what it is
                    filled = 1
                    continue
                if buf[pos] != _OPEN:
                    break  # not an array
                pos, opened = pos + 1, True
            cut = buf.rfind(b"}", pos, filled) + 1 if n else 0
            if cut > pos:
                start = _skip_space(buf, pos, cut)  # the block's first element (or its comma)
                if not first:  # the comma between the last block's element and this one's
                    if buf[start] != _COMMA:
                        break
                    start += 1
                first = False
                after, buf[start - 1], buf[cut] = buf[cut], _OPEN, _CLOSE
                with memoryview(buf) as view, view[start - 1 : cut + 1] as elements:
                    try:
                        keys, raws = key_of.decode(elements), raw_of.decode(elements)
                    except msgspec.DecodeError:  # ValidationError too: a subclass
                        break
                    kept = b",".join(compress(raws, map(wanted.__contains__, map(key, keys))))
                    del keys, raws  # they hold the buffer
                if kept:
                    pieces.append(kept)
                buf[cut] = after
            else:
                cut = pos
            rest = filled - cut
            buf[1 : 1 + rest] = buf[cut:filled]
            filled = 1 + rest
            if not n:
                if bytes(buf[1:filled]).strip() == b"]":  # the array's end
                    return _loads(b"[" + b",".join(pieces) + b"]")
                break
    return [r for r in read_table(path) if r[field] in keep]


def _skip_space(buf: bytearray, pos: int, end: int) -> int:
    """The first position from ``pos`` (before ``end``) that is not JSON whitespace, else ``end``."""
    return _SPACE.match(buf, pos, end).end()  # type: ignore[union-attr]  # "*": it always matches


def import_channels(cameras: bool) -> frozenset[str]:
    """The channels an import reads first: the lidar's (the pose series) and, with cameras, the three front
    cameras'. A scene without lidar takes its poses from ``CAM_FRONT``: the first such scene in a process
    loads a second database of the whole version with ``CAM_FRONT``'s rows too."""
    return frozenset(POSE_CHANNELS[:1]) | (frozenset(CAMERAS) if cameras else frozenset())


def pose_tables_class(channels: frozenset[str] | None = None):
    """The devkit's ``NuScenes`` with :data:`UNREAD_TABLES` empty and, given ``channels``, only those
    channels' sample_data and the ego poses they point at: the same records and reverse index for every row
    an import reads."""
    from nuscenes.nuscenes import NuScenes

    class PoseTables(NuScenes):
        def __load_table__(self, table_name: str) -> list:  # the devkit's own loader (a dunder: not mangled)
            if table_name in UNREAD_TABLES:
                return []
            path = Path(self.table_root) / f"{table_name}.json"
            if channels is None or table_name not in ("ego_pose", "sample_data"):
                return read_table(path)
            if table_name == "ego_pose":  # the devkit loads it first; the sample_data kept say which poses
                return rows_where(path, "token", {r["ego_pose_token"] for r in self.read_sample_data()})
            return self.read_sample_data()

        def read_sample_data(self) -> list[dict]:
            """The sample_data rows of ``channels``, read once (whichever table the devkit loads first)."""
            if "_kept_sample_data" not in self.__dict__:
                root = Path(self.table_root)
                sensors = {r["token"] for r in read_table(root / "sensor.json") if r["channel"] in channels}
                calibs = {
                    r["token"]
                    for r in read_table(root / "calibrated_sensor.json")
                    if r["sensor_token"] in sensors
                }
                table = root / "sample_data.json"
                self._kept_sample_data = rows_where(table, "calibrated_sensor_token", calibs)
            return self._kept_sample_data

    return PoseTables


_DATABASES: dict[tuple[str, str, frozenset[str]], object] = {}


def database(source: Path, version: str, channels: frozenset[str]):
    """The devkit's database of ``source``/``version`` (``channels``' rows), loaded once per process
    (trainval: many seconds)."""
    key = (str(source), version, channels)
    if key not in _DATABASES:
        try:
            nusc = pose_tables_class(channels)(version=version, dataroot=str(source), verbose=False)
        except (AssertionError, KeyError, TypeError, ValueError, OSError) as err:
            raise UserError(
                f"import format=nuscenes: {source / version}: the devkit cannot load it ({err!r})"
            ) from None
        nusc.scene_by_name = {s["name"]: s for s in nusc.scene}
        _DATABASES[key] = nusc
    return _DATABASES[key]
