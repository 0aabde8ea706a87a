"""trajdata's VectorizedMap protobuf, encoded and decoded with numpy.

trajdata pins protobuf 3.19.4, whose only implementation on Python 3.11 is pure Python: serialising one
demo region took ~4.5 s and parsing one ~3 s, which made map I/O the largest share of generate, validate
and label on a slow CPU. The map files keep the exact wire format (``tests/test_mapcodec.py`` checks the
bytes against protobuf's own serialiser and the decoded maps against ``VectorMap.from_proto``); only the
packed coordinate arrays, where the time went, are converted in bulk instead of value by value.
"""

from __future__ import annotations

import struct
from collections import defaultdict
from typing import Any

import numpy as np

from e2e_scale.passes import point_groups

MM_PER_M = 1000.0

# Field numbers of trajdata/proto/vectorized_map.proto (proto3).
_MAP_NAME, _MAP_ELEMENTS, _MAP_MAX_PT, _MAP_MIN_PT, _MAP_ORIGIN = 1, 2, 3, 4, 5
_ELEM_ID, _ELEM_LANE, _ELEM_AREA, _ELEM_CROSSWALK, _ELEM_WALKWAY = 1, 2, 3, 4, 5
_LANE_CENTER, _LANE_LEFT, _LANE_RIGHT = 1, 2, 3
_LANE_ENTRY, _LANE_EXIT, _LANE_ADJ_LEFT, _LANE_ADJ_RIGHT = 4, 5, 6, 7
_AREA_EXTERIOR, _AREA_HOLES = 1, 2
_POLYGON = 1
_PL_DX, _PL_DY, _PL_DZ, _PL_H = 1, 2, 3, 4
_VARINT, _FIXED64, _LEN, _FIXED32 = 0, 1, 2, 5


class MapDecodeError(ValueError):
    """The bytes are not a VectorizedMap this codec can read (truncated or foreign file)."""


# ----------------------------------------------------------------------------------------------- encoding
def _varint(value: int) -> bytes:
    out = bytearray()
    while value >= 0x80:
        out.append((value & 0x7F) | 0x80)
        value >>= 7
    out.append(value)
    return bytes(out)


def _field(number: int, payload: bytes) -> bytes:
    """A length-delimited field (a sub-message, bytes or a packed array)."""
    return _varint((number << 3) | _LEN) + _varint(len(payload)) + payload


#: values zig-zag encoded at a time: a city's map holds millions, and whole-array temporaries of that size
#: cost page faults on first touch (585 ns a value at 3 M, against ~30 in chunks that stay in cache)
_VARINT_CHUNK = 1 << 15


def _packed_sint32(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Zig-zag varint bytes of int32 values, and each value's byte length (1-5, uint8), in cache-sized
    chunks."""
    if len(values) <= _VARINT_CHUNK:
        return _packed_sint32_chunk(values)
    chunks = range(0, len(values), _VARINT_CHUNK)
    parts = [_packed_sint32_chunk(values[i : i + _VARINT_CHUNK]) for i in chunks]
    return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])


def _packed_sint32_chunk(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    v = values.astype(np.int64)
    z = ((v << 1) ^ (v >> 31)).astype(np.uint64) & np.uint64(0xFFFFFFFF)
    lengths = np.ones(len(z), dtype=np.int64)
    for bits in (7, 14, 21, 28):
        lengths += z >= np.uint64(1 << bits)
    out = np.empty(int(lengths.sum()), dtype=np.uint8)
    starts = np.cumsum(lengths) - lengths
    for k in range(5):
        sel = lengths > k
        if not sel.any():
            break
        byte = (z[sel] >> np.uint64(7 * k)) & np.uint64(0x7F)
        more = (lengths[sel] > k + 1).astype(np.uint64) << np.uint64(7)
        out[starts[sel] + k] = (byte | more).astype(np.uint8)
    return out, lengths.astype(np.uint8)


class _PolylineBatch:
    """Polylines collected in emission order, their coordinate arrays encoded in bulk, a chunk a pass."""

    def __init__(self, origin: np.ndarray) -> None:
        self.origin = origin
        self.points: list[np.ndarray] = []
        self.headings: list[np.ndarray | None] = []
        self.encoded: list[list[bytes]] = []

    def add(self, xyz: np.ndarray, heading: np.ndarray | None) -> int:
        self.points.append(xyz)
        self.headings.append(heading)
        return len(self.points) - 1

    def encode(self) -> None:
        """Every polyline's message parts, ~``_VARINT_CHUNK`` points a pass: whole-map temporaries of a
        city's millions of points cost more in first-touch page faults than the per-polyline numpy calls
        they save (3.3 s against 0.3 s, measured on a 13,000-lane map)."""
        for run in point_groups([len(p) for p in self.points], _VARINT_CHUNK):
            self._encode_pass(self.points[run], self.headings[run])

    def _encode_pass(self, points: list[np.ndarray], headings: list[np.ndarray | None]) -> None:
        compressed = self._compressed(points)
        columns = np.concatenate([c.T.ravel() for c in compressed])
        data, lengths = _packed_sint32(columns)
        value_counts = np.repeat([len(c) for c in compressed], 3)
        # bytes per (polyline, axis), summed over its values: no cumulative sum over every value
        filled = value_counts > 0
        array_bytes = np.zeros(len(value_counts), dtype=np.int64)
        starts = (np.cumsum(value_counts) - value_counts)[filled]
        array_bytes[filled] = np.add.reduceat(lengths, starts, dtype=np.int64)
        byte_ends = np.cumsum(array_bytes)
        byte_starts = byte_ends - array_bytes
        raw = data.tobytes()
        for i, heading in enumerate(headings):
            parts = []
            for axis, number in enumerate((_PL_DX, _PL_DY, _PL_DZ)):
                start, end = byte_starts[3 * i + axis], byte_ends[3 * i + axis]
                if end > start:
                    parts.append(_field(number, raw[start:end]))
            if heading is not None and len(heading):
                parts.append(_field(_PL_H, np.ascontiguousarray(heading, dtype="<f8").tobytes()))
            self.encoded.append(parts)

    def _compressed(self, points: list[np.ndarray]) -> list[np.ndarray]:
        """Each polyline's millimetre steps: trajdata.utils.map_utils.compress_values' arithmetic
        (``np.diff(xyz - origin, prepend=0) * 1000`` to int32), over the polylines together."""
        counts = np.array([len(p) for p in points])
        ends = np.cumsum(counts)
        shifted = np.concatenate(points).astype(float, copy=False) - self.origin
        steps = np.empty_like(shifted)
        steps[1:] = shifted[1:] - shifted[:-1]
        firsts = (ends - counts)[counts > 0]
        steps[firsts] = shifted[firsts]  # a polyline's first step is from 0 (prepend=0.0)
        mm = (steps * MM_PER_M).astype(np.int32)
        return np.split(mm, ends[:-1])

    def message(self, index: int) -> bytes:
        return b"".join(self.encoded[index])


def _point(xyz: np.ndarray) -> bytes:
    tag = [_varint((n << 3) | _FIXED64) for n in (1, 2, 3)]
    return b"".join(t + struct.pack("<d", v) for t, v in zip(tag, map(float, xyz), strict=True) if v != 0.0)


def _ids(number: int, ids) -> bytes:
    return b"".join(_field(number, i.encode()) for i in ids)


def encode_vector_map(vec_map) -> bytes:
    """``vec_map.to_proto().SerializeToString()``, the same bytes, with the coordinates packed in bulk."""
    from trajdata.maps.vec_map_elements import MapElementType

    extent = np.asarray(vec_map.extent, dtype=float)
    origin = extent[:3]
    batch = _PolylineBatch(origin)
    plan: list[tuple[str, int, Any, list]] = []
    for lane_id, lane in vec_map.elements[MapElementType.ROAD_LANE].items():
        refs = [batch.add(lane.center.xyz, lane.center.h)]
        refs.append(batch.add(lane.left_edge.xyz, None) if lane.left_edge is not None else None)
        refs.append(batch.add(lane.right_edge.xyz, None) if lane.right_edge is not None else None)
        plan.append((lane_id, _ELEM_LANE, lane, refs))
    for area_id, area in vec_map.elements[MapElementType.ROAD_AREA].items():
        refs = [batch.add(area.exterior_polygon.xyz, None)]
        refs += [batch.add(hole.xyz, None) for hole in area.interior_holes]
        plan.append((area_id, _ELEM_AREA, area, refs))
    for kind, number in (
        (MapElementType.PED_CROSSWALK, _ELEM_CROSSWALK),
        (MapElementType.PED_WALKWAY, _ELEM_WALKWAY),
    ):
        for elem_id, elem in vec_map.elements[kind].items():
            plan.append((elem_id, number, elem, [batch.add(elem.polygon.xyz, None)]))
    batch.encode()

    elements = []
    for elem_id, number, elem, refs in plan:
        if number == _ELEM_LANE:
            center, left, right = refs
            body = _field(_LANE_CENTER, batch.message(center))
            if left is not None:
                body += _field(_LANE_LEFT, batch.message(left))
            if right is not None:
                body += _field(_LANE_RIGHT, batch.message(right))
            body += _ids(_LANE_ENTRY, elem.prev_lanes) + _ids(_LANE_EXIT, elem.next_lanes)
            body += _ids(_LANE_ADJ_LEFT, elem.adj_lanes_left) + _ids(_LANE_ADJ_RIGHT, elem.adj_lanes_right)
        elif number == _ELEM_AREA:
            body = _field(_AREA_EXTERIOR, batch.message(refs[0]))
            body += b"".join(_field(_AREA_HOLES, batch.message(r)) for r in refs[1:])
        else:
            body = _field(_POLYGON, batch.message(refs[0]))
        head = _field(_ELEM_ID, elem_id.encode()) if elem_id else b""
        elements.append(_field(_MAP_ELEMENTS, head + _field(number, body)))
    name = _field(_MAP_NAME, vec_map.map_id.encode()) if vec_map.map_id else b""
    return b"".join(
        [
            name,
            *elements,
            _field(_MAP_MAX_PT, _point(extent[3:6])),
            _field(_MAP_MIN_PT, _point(extent[:3])),
            _field(_MAP_ORIGIN, _point(origin)),
        ]
    )


# ----------------------------------------------------------------------------------------------- decoding
def _read_varint(buf: bytes, pos: int) -> tuple[int, int]:
    result = shift = 0
    while True:
        if pos >= len(buf):
            raise MapDecodeError("truncated varint")
        byte = buf[pos]
        pos += 1
        result |= (byte & 0x7F) << shift
        if byte < 0x80:
            return result, pos
        shift += 7
        if shift > 63:
            raise MapDecodeError("varint longer than 10 bytes")


def _fields(buf: bytes, start: int, end: int):
    """(field number, wire type, value or (start, end) of a length-delimited payload) of one message."""
    pos = start
    while pos < end:
        key, pos = _read_varint(buf, pos)
        number, wire = key >> 3, key & 7
        if wire == _LEN:
            length, pos = _read_varint(buf, pos)
            if pos + length > end:
                raise MapDecodeError(f"field {number} runs past its message")
            yield number, wire, (pos, pos + length)
            pos += length
        elif wire == _VARINT:
            value, pos = _read_varint(buf, pos)
            yield number, wire, value
        elif wire == _FIXED64:
            yield number, wire, (pos, pos + 8)
            pos += 8
        elif wire == _FIXED32:
            yield number, wire, (pos, pos + 4)
            pos += 4
        else:
            raise MapDecodeError(f"unsupported wire type {wire} in field {number}")


class _PackedReader:
    """Packed sint32 regions of a buffer, decoded together once the whole map has been walked."""

    def __init__(self, buf: bytes) -> None:
        self.buf = buf
        self.regions: list[tuple[int, int]] = []

    def add(self, span: tuple[int, int]) -> int:
        self.regions.append(span)
        return len(self.regions) - 1

    def decode(self) -> list[np.ndarray]:
        """Every region's values, decoded a group of regions of ~``_VARINT_CHUNK`` bytes at a time."""
        if not self.regions:
            return []
        data = np.frombuffer(self.buf, dtype=np.uint8)
        spans = np.asarray(self.regions, dtype=np.int64)
        out: list[np.ndarray] = []
        for run in point_groups(spans[:, 1] - spans[:, 0], _VARINT_CHUNK):
            out += _decode_regions(data, spans[run])
        return out


def _decode_regions(data: np.ndarray, spans: np.ndarray) -> list[np.ndarray]:
    """The zig-zag varint values of each (start, end) byte span of ``data``."""
    lengths = spans[:, 1] - spans[:, 0]
    index = np.repeat(spans[:, 0] - np.concatenate([[0], np.cumsum(lengths)[:-1]]), lengths)
    index += np.arange(int(lengths.sum()))
    picked = data[index].astype(np.uint64)
    last = picked < 0x80
    byte_bounds = np.concatenate([[0], np.cumsum(lengths)])
    ends_of_regions = byte_bounds[1:][lengths > 0] - 1
    if not last[ends_of_regions].all():
        raise MapDecodeError("truncated packed coordinates")
    terminators = np.concatenate([[0], np.cumsum(last)])
    counts = terminators[byte_bounds[1:]] - terminators[byte_bounds[:-1]]
    value_of_byte = terminators[:-1]
    first_of_value = np.concatenate([[0], np.flatnonzero(last)[:-1] + 1])
    shift = (np.arange(len(picked)) - first_of_value[value_of_byte]) * 7
    if len(picked) and shift.max() > 28:
        raise MapDecodeError("packed coordinate wider than 32 bits")
    chunks = (picked & np.uint64(0x7F)) << shift.astype(np.uint64)
    values = np.add.reduceat(chunks, first_of_value) if len(chunks) else np.zeros(0, dtype=np.uint64)
    signed = (values >> np.uint64(1)).astype(np.int64) ^ -(values & np.uint64(1)).astype(np.int64)
    return np.split(signed, np.cumsum(counts)[:-1])


def _polyline(buf: bytes, span: tuple[int, int], packed: _PackedReader) -> dict:
    refs: dict = {}
    for number, wire, value in _fields(buf, *span):
        if wire != _LEN:
            continue
        if number in (_PL_DX, _PL_DY, _PL_DZ):
            refs[number] = packed.add(value)
        elif number == _PL_H:
            refs[_PL_H] = value
    return refs


def _polyline_points(buf: bytes, refs: dict, ints: list[np.ndarray], origin: np.ndarray, heading: bool):
    """The same arithmetic as trajdata.utils.map_utils.proto_to_np (+ the shifted origin)."""
    empty = np.zeros(0, dtype=np.int64)
    dx = ints[refs[_PL_DX]] if _PL_DX in refs else empty
    dy = ints[refs[_PL_DY]] if _PL_DY in refs else empty
    dz = ints[refs[_PL_DZ]] if _PL_DZ in refs else np.zeros_like(dx)
    pts = np.cumsum(np.stack([dx, dy, dz], axis=1), axis=0, dtype=float) / MM_PER_M
    if heading:
        if _PL_H not in refs:
            raise MapDecodeError("a lane centre line has no headings")
        start, end = refs[_PL_H]
        pts = np.concatenate((pts, np.frombuffer(buf, "<f8", (end - start) // 8, start)[:, None]), axis=1)
        return pts + origin
    return pts + origin[:3]


def decode_vector_map(
    buf: bytes,
    incl_road_lanes: bool = True,
    incl_road_areas: bool = False,
    incl_ped_crosswalks: bool = False,
    incl_ped_walkways: bool = False,
):
    """``VectorMap.from_proto(VectorizedMap.FromString(buf), ...)``: the same map, parsed in bulk."""
    from trajdata.maps.vec_map import VectorMap
    from trajdata.maps.vec_map_elements import (
        MapElementType,
        PedCrosswalk,
        PedWalkway,
        Polyline,
        RoadArea,
        RoadLane,
    )

    buf = bytes(buf)
    packed = _PackedReader(buf)
    name = ""
    points = {_MAP_MAX_PT: np.zeros(3), _MAP_MIN_PT: np.zeros(3), _MAP_ORIGIN: np.zeros(3)}
    pending: list[tuple] = []
    for number, wire, value in _fields(buf, 0, len(buf)):
        if number == _MAP_NAME and wire == _LEN:
            name = buf[value[0] : value[1]].decode()
        elif number in points and wire == _LEN:
            for coord, cwire, cspan in _fields(buf, *value):
                if cwire == _FIXED64 and 1 <= coord <= 3:
                    points[number][coord - 1] = struct.unpack_from("<d", buf, cspan[0])[0]
        elif number == _MAP_ELEMENTS and wire == _LEN:
            elem_id, kind, body = "", None, None
            for enumber, ewire, evalue in _fields(buf, *value):
                if enumber == _ELEM_ID and ewire == _LEN:
                    elem_id = buf[evalue[0] : evalue[1]].decode()
                elif ewire == _LEN and enumber in (_ELEM_LANE, _ELEM_AREA, _ELEM_CROSSWALK, _ELEM_WALKWAY):
                    kind, body = enumber, evalue
            wanted = {
                _ELEM_LANE: incl_road_lanes,
                _ELEM_AREA: incl_road_areas,
                _ELEM_CROSSWALK: incl_ped_crosswalks,
                _ELEM_WALKWAY: incl_ped_walkways,
            }
            if kind is None or not wanted[kind]:
                continue
            parts: dict = defaultdict(list)
            for lnumber, lwire, lvalue in _fields(buf, *body):
                if lwire != _LEN:
                    continue
                if kind == _ELEM_LANE and lnumber >= _LANE_ENTRY:
                    parts[lnumber].append(buf[lvalue[0] : lvalue[1]].decode())
                else:
                    parts[lnumber].append(_polyline(buf, lvalue, packed))
            pending.append((elem_id, kind, parts))

    ints = packed.decode()
    origin = np.concatenate([points[_MAP_ORIGIN], [0.0]])
    elements: dict = defaultdict(dict)
    empty_line: dict = {}
    for elem_id, kind, parts in pending:
        if kind == _ELEM_LANE:
            center = parts[_LANE_CENTER][-1] if parts[_LANE_CENTER] else empty_line
            left = parts[_LANE_LEFT][-1] if parts[_LANE_LEFT] else None
            right = parts[_LANE_RIGHT][-1] if parts[_LANE_RIGHT] else None
            elements[MapElementType.ROAD_LANE][elem_id] = RoadLane(
                elem_id,
                Polyline(_polyline_points(buf, center, ints, origin, heading=True)),
                Polyline(_polyline_points(buf, left, ints, origin, heading=False))
                if left is not None
                else None,
                Polyline(_polyline_points(buf, right, ints, origin, heading=False))
                if right is not None
                else None,
                set(parts[_LANE_ADJ_LEFT]),
                set(parts[_LANE_ADJ_RIGHT]),
                set(parts[_LANE_EXIT]),
                set(parts[_LANE_ENTRY]),
            )
        elif kind == _ELEM_AREA:
            exterior = parts[_AREA_EXTERIOR][-1] if parts[_AREA_EXTERIOR] else empty_line
            holes = [
                Polyline(_polyline_points(buf, h, ints, origin, heading=False)) for h in parts[_AREA_HOLES]
            ]
            poly = Polyline(_polyline_points(buf, exterior, ints, origin, heading=False))
            elements[MapElementType.ROAD_AREA][elem_id] = RoadArea(elem_id, poly, holes)
        else:
            line = parts[_POLYGON][-1] if parts[_POLYGON] else empty_line
            cls, key = (
                (PedCrosswalk, MapElementType.PED_CROSSWALK)
                if kind == _ELEM_CROSSWALK
                else (PedWalkway, MapElementType.PED_WALKWAY)
            )
            elements[key][elem_id] = cls(
                elem_id, Polyline(_polyline_points(buf, line, ints, origin, heading=False))
            )
    return VectorMap(
        map_id=name,
        extent=np.concatenate([points[_MAP_MIN_PT], points[_MAP_MAX_PT]]),
        elements=elements,
        search_kdtrees=None,
        search_rtrees=None,
        traffic_light_status=None,
    )
