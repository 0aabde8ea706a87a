"""The numpy map codec writes protobuf's own bytes and reads back trajdata's own map."""

from __future__ import annotations

import numpy as np
import pytest
import trajdata.proto.vectorized_map_pb2 as map_proto
from trajdata.maps.vec_map import VectorMap
from trajdata.maps.vec_map_elements import (
    MapElementType,
    PedCrosswalk,
    PedWalkway,
    Polyline,
    RoadArea,
    RoadLane,
)

from e2e_scale.logs import io
from e2e_scale.logs.mapcodec import MapDecodeError, decode_vector_map, encode_vector_map
from e2e_scale.world.geography import REGIONS
from e2e_scale.world.network import to_vector_map
from e2e_scale.world.region import build_region_network

ALL = {
    "incl_road_lanes": True,
    "incl_road_areas": True,
    "incl_ped_crosswalks": True,
    "incl_ped_walkways": True,
}


def _odd_map() -> VectorMap:
    """Every element kind and the awkward cases: no edges, empty and long id lists, negative and huge
    coordinates, a zero extent corner, a one-point polyline."""
    line = np.array([[-3.2, 4.1, 0.0], [-1.0, 5.5, 0.25], [2500.0, -7000.3, -1.5]])
    heading = np.array([[0.3], [-2.9], [3.14159]])
    lanes = [
        RoadLane(
            "a",
            Polyline(np.hstack([line, heading])),
            Polyline(line + 1.5),
            Polyline(line - 1.5),
            {"b"},
            set(),
            {"b", "c", ""},
            {"far-away-lane"},
        ),
        RoadLane("b", Polyline(np.array([[0.0, 0.0, 0.0, 0.0]]))),
        RoadLane("c", Polyline(np.hstack([line[::-1], heading])), None, Polyline(line * 2)),
    ]
    vm = VectorMap("test:odd", extent=np.array([0.0, -7000.3, -1.5, 2500.0, 11.0, 0.25]))
    for lane in lanes:
        vm.add_map_element(lane)
    vm.add_map_element(RoadArea("area", Polyline(line[:, :2]), [Polyline(line[:2]), Polyline(line[1:])]))
    vm.add_map_element(PedCrosswalk("cross", Polyline(line)))
    vm.add_map_element(PedWalkway("walk", Polyline(line[:2])))
    return vm


def _assert_same_map(a: VectorMap, b: VectorMap) -> None:
    assert a.map_id == b.map_id and np.array_equal(a.extent, b.extent)
    assert set(a.elements) == set(b.elements)
    for kind, elems in a.elements.items():
        assert list(elems) == list(b.elements[kind]), kind
        for elem_id, x in elems.items():
            y = b.elements[kind][elem_id]
            for name, value in vars(x).items():
                other = getattr(y, name)
                if isinstance(value, Polyline) or value is None:
                    assert (value is None) == (other is None), (elem_id, name)
                    if value is not None:
                        assert np.array_equal(value.points, other.points), (elem_id, name)
                elif isinstance(value, list):
                    assert [p.points.tolist() for p in value] == [p.points.tolist() for p in other]
                else:
                    assert value == other, (elem_id, name)


def _maps(shared_dir=None):
    yield _odd_map()
    net = build_region_network(REGIONS[0], False, np.random.default_rng(3), 0.15, 3)
    yield to_vector_map(net, "synthetic:" + REGIONS[0].name)


def test_encode_is_protobufs_bytes_and_decode_is_from_proto():
    for vm in _maps():
        reference = vm.to_proto().SerializeToString()
        assert encode_vector_map(vm) == reference
        parsed = map_proto.VectorizedMap.FromString(reference)
        for flags in (ALL, {}):
            _assert_same_map(VectorMap.from_proto(parsed, **flags), decode_vector_map(reference, **flags))


def test_real_lanelet2_map_round_trips(shared_dir):
    from e2e_scale.labeling.lanelet2 import vector_map

    vm = vector_map(shared_dir / "data" / "lanelet2" / "mapping_example.osm")[0]
    reference = vm.to_proto().SerializeToString()
    assert encode_vector_map(vm) == reference
    _assert_same_map(
        VectorMap.from_proto(map_proto.VectorizedMap.FromString(reference)), decode_vector_map(reference)
    )
    assert len(decode_vector_map(reference).elements[MapElementType.ROAD_LANE]) > 300


def test_save_and_load_go_through_the_codec(tmp_path):
    vm = _odd_map()
    path = tmp_path / "maps" / "odd.pb"
    io.save_vector_map(vm, path)
    assert path.read_bytes() == vm.to_proto().SerializeToString()
    _assert_same_map(
        VectorMap.from_proto(map_proto.VectorizedMap.FromString(path.read_bytes())), io.load_vector_map(path)
    )


@pytest.mark.parametrize("cut", [1, 7, 100])
def test_truncated_map_is_refused(cut):
    data = encode_vector_map(_odd_map())
    with pytest.raises(MapDecodeError):
        decode_vector_map(data[:-cut])


def test_packed_varints_in_chunks_equal_one_pass(monkeypatch: pytest.MonkeyPatch) -> None:
    """Encoding a map's coordinates chunk by chunk gives the bytes of one pass over them, across chunk
    boundaries and at the int32 extremes (1 to 5 bytes a value)."""
    from e2e_scale.logs import mapcodec

    rng = np.random.default_rng(3)
    spread = rng.integers(-(2**31), 2**31 - 1, 997) >> rng.integers(0, 31, 997)  # every byte length
    values = np.concatenate([spread, [0, -1, 63, -64, 2**31 - 1, -(2**31)]])
    values = values.astype(np.int32)
    whole = mapcodec._packed_sint32_chunk(values)
    monkeypatch.setattr(mapcodec, "_VARINT_CHUNK", 64)
    chunked = mapcodec._packed_sint32(values)
    assert np.array_equal(chunked[0], whole[0]) and np.array_equal(chunked[1], whole[1])
    assert set(whole[1].tolist()) == {1, 2, 3, 4, 5}


def test_coding_in_chunks_is_protobufs_bytes_and_map(monkeypatch: pytest.MonkeyPatch) -> None:
    """With the packed coordinates coded a few values (regions) at a time, the bytes are still protobuf's
    and the map read back is still ``VectorMap.from_proto``'s (the maps here span many chunks)."""
    from e2e_scale.logs import mapcodec

    monkeypatch.setattr(mapcodec, "_VARINT_CHUNK", 64)
    for vm in _maps():
        reference = vm.to_proto().SerializeToString()
        assert encode_vector_map(vm) == reference
        parsed = map_proto.VectorizedMap.FromString(reference)
        _assert_same_map(VectorMap.from_proto(parsed, **ALL), decode_vector_map(reference, **ALL))
