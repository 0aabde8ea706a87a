"""Map I/O speed: the numpy codec (logs/mapcodec.py) against protobuf's own (pure-Python 3.19.4).

Builds synthetic region networks of growing size (``--scales``: ring road scale factors; 1 is the demo's
regions), and times in the same run, per map: serialising (``to_proto().SerializeToString()`` against
``encode_vector_map``) and reading back (``FromString`` + ``VectorMap.from_proto`` against
``decode_vector_map``), checking the codec's bytes are protobuf's. Prints lanes, MB, seconds (CPU time of
this process: robust to other load) and the ratios, so the growth with map size shows.

    .venv/bin/python benchmarks/map_io.py [--scales 0.25,0.5,1] [--hub]
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def serialise(vm) -> bytes:
    return vm.to_proto().SerializeToString()


def parse(data: bytes):
    import trajdata.proto.vectorized_map_pb2 as map_proto
    from trajdata.maps.vec_map import VectorMap

    return VectorMap.from_proto(map_proto.VectorizedMap.FromString(data))


def cpu_seconds(fn, *args):
    start = time.process_time()
    out = fn(*args)
    return out, time.process_time() - start


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--scales", default="0.25,0.5,1", help="ring road scale factors [factor]")
    parser.add_argument("--hub", action="store_true", help="hub regions (one large central grid)")
    args = parser.parse_args()

    from e2e_scale.logs.mapcodec import decode_vector_map, encode_vector_map
    from e2e_scale.training.hardware import facts_line, machine_facts
    from e2e_scale.world.geography import REGIONS
    from e2e_scale.world.network import to_vector_map
    from e2e_scale.world.region import build_region_network

    print(facts_line(machine_facts(1)))
    print(
        "| ring scale | lanes | MB | protobuf write [s] | codec write [s] | x "
        "| protobuf read [s] | codec read [s] | x |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for scale in (float(s) for s in args.scales.split(",")):
        net = build_region_network(REGIONS[0], args.hub, np.random.default_rng(0), scale, 7)
        vm = to_vector_map(net, "synthetic:" + REGIONS[0].name)
        reference, t_pb_write = cpu_seconds(serialise, vm)
        mine, t_write = cpu_seconds(encode_vector_map, vm)
        assert mine == reference, "the codec's bytes differ from protobuf's"
        _, t_pb_read = cpu_seconds(parse, reference)
        _, t_read = cpu_seconds(decode_vector_map, reference)
        lanes = len(vm.lanes or [])
        print(
            f"| {scale:g} | {lanes} | {len(reference) / 1e6:.2f} | {t_pb_write:.3f} | {t_write:.3f} | "
            f"{t_pb_write / t_write:.1f} | {t_pb_read:.3f} | {t_read:.3f} | {t_pb_read / t_read:.1f} |"
        )


if __name__ == "__main__":
    main()
