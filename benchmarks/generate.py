"""Speed figures of the synthetic-world generator: camera rendering (frames/s per core).

Run with ``.venv/bin/python benchmarks/generate.py``. It builds a realistic road network from RoadLanes
(motorway ring, curved urban radials, a winding rural road, a residential loop; a few hundred lanes),
renders frames at poses along the lanes with every camera of the rig under a mix of ODDs, and compares the
frame rate with the targets and with a baseline measured in the same run: ``cv2.fillPoly`` of 60 random
convex polygons per frame at the same resolution.
"""

from __future__ import annotations

import argparse
import math
import os
import time
from collections import defaultdict
from dataclasses import dataclass

import cv2
import numpy as np
from trajdata.maps.vec_map import VectorMap
from trajdata.maps.vec_map_elements import MapElementType, RoadLane

from e2e_scale.training.hardware import facts_line, machine_facts
from e2e_scale.world.camera import Camera, camera_rig
from e2e_scale.world.driving import plan_route, route_length_for, simulate_drive
from e2e_scale.world.geography import REGIONS
from e2e_scale.world.network import road_lane, to_vector_map
from e2e_scale.world.raster import render
from e2e_scale.world.region import build_region_network
from e2e_scale.world.scene import Scene

RESOLUTIONS = ((128, 48), (734, 270))
TARGET_FPS = {(128, 48): 2000.0, (734, 270): 400.0}  # frames/s per core, render only
ODDS = (
    ("day", "dry"),
    ("day", "wet"),
    ("night", "dry"),
    ("twilight", "dry"),
    ("day", "snow"),
    ("night", "wet"),
)
LANE_W = 3.5
SEGMENT_M = 100.0


def _lane(lid: str, c: np.ndarray) -> RoadLane:
    """A RoadLane with edges half a lane width either side of centre line c (vertices <= 1 m apart)."""
    return road_lane(lid, c)


def _road(
    name: str,
    path: np.ndarray,
    lanes_per_dir: int,
    road_type: str,
    lanes: dict[str, RoadLane],
    types: dict[str, str],
) -> None:
    """Both directions of a road along a reference path (its centre line), cut into ~100 m lanes."""
    seg = np.diff(path, axis=0)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(seg, axis=1))])
    t = np.linspace(0.0, s[-1], math.ceil(s[-1] / 0.8) + 1)
    p = np.stack([np.interp(t, s, path[:, 0]), np.interp(t, s, path[:, 1])], axis=1)
    d = np.gradient(p, axis=0)
    nrm = np.stack([-d[:, 1], d[:, 0]], axis=1) / np.linalg.norm(d, axis=1, keepdims=True)
    cuts = np.unique(np.r_[np.arange(0, len(p) - 1, int(SEGMENT_M / 0.8)), len(p) - 1])
    nseg = len(cuts) - 1
    for direction, sign in (("f", -1.0), ("b", 1.0)):
        for k in range(lanes_per_dir):
            centre = p + nrm * sign * (k + 0.5) * LANE_W
            for j in range(nseg):
                a, b = cuts[j], cuts[j + 1]
                c = centre[a : b + 1] if direction == "f" else centre[a : b + 1][::-1]
                jj = j if direction == "f" else nseg - 1 - j
                lid = f"{name}_{direction}{k}_{jj}"
                lane = _lane(lid, c)
                if k > 0:
                    lane.adj_lanes_left.add(f"{name}_{direction}{k - 1}_{jj}")
                if k < lanes_per_dir - 1:
                    lane.adj_lanes_right.add(f"{name}_{direction}{k + 1}_{jj}")
                if jj > 0:
                    lane.prev_lanes.add(f"{name}_{direction}{k}_{jj - 1}")
                if jj < nseg - 1:
                    lane.next_lanes.add(f"{name}_{direction}{k}_{jj + 1}")
                lanes[lid] = lane
                types[lid] = road_type


def build_network() -> tuple[VectorMap, dict[str, str]]:
    """A curved multi-lane road network with a few hundred lanes and all four road types."""
    lanes: dict[str, RoadLane] = {}
    types: dict[str, str] = {}
    a = np.linspace(0.0, 2.0 * np.pi, 1500)
    _road("ring", np.stack([700 * np.cos(a), 500 * np.sin(a)], axis=1), 3, "motorway", lanes, types)
    for i, ang in enumerate(np.linspace(0.3, 2.0 * np.pi, 4, endpoint=False)):
        r = np.linspace(60.0, 460.0, 400)
        wob = 0.15 * np.sin(r / 60.0)
        path = np.stack([r * np.cos(ang + wob), r * np.sin(ang + wob)], axis=1)
        _road(f"radial{i}", path, 2, "urban", lanes, types)
    x = np.linspace(900.0, 2100.0, 1200)
    _road("rural", np.stack([x, 150.0 * np.sin(x / 140.0)], axis=1), 1, "rural", lanes, types)
    b = np.linspace(0.0, 2.0 * np.pi, 900)
    loop = np.stack([1500 + 260 * np.cos(b) + 40 * np.cos(3 * b), 700 + 160 * np.sin(b)], axis=1)
    _road("resid", loop, 1, "residential", lanes, types)
    el: dict = defaultdict(dict)
    el[MapElementType.ROAD_LANE] = lanes
    pts = np.concatenate([ln.center.xy for ln in lanes.values()])
    extent = np.array([*(pts.min(axis=0) - 100.0), 0.0, *(pts.max(axis=0) + 100.0), 0.0])
    return VectorMap("synthetic:bench", extent=extent, elements=el), types


def poses_along_lanes(vec_map: VectorMap, n: int, seed: int = 0) -> np.ndarray:
    """(n, 3) ego poses (x, y, heading) at random centre-line vertices of random lanes."""
    rng = np.random.default_rng(seed)
    lanes = list(vec_map.lanes)
    out = np.empty((n, 3))
    for i in range(n):
        pts = lanes[int(rng.integers(len(lanes)))].center.points
        out[i] = pts[int(rng.integers(len(pts))), [0, 1, 3]]
    return out


@dataclass
class RenderResult:
    width: int
    height: int
    frames: int
    render_fps: float  # map index warm (poses revisit cached 16 m cells, as 10 Hz driving does)
    cold_fps: float  # every pose in a cell not seen before (the index is rebuilt; frames every few seconds)
    jpeg_fps: float  # render + cv2.imencode JPEG, index warm
    baseline_fps: float


def _render_pass(
    scene: Scene,
    cameras: list[Camera],
    poses: np.ndarray,
    out: np.ndarray,
    jpeg_params: list[int] | None = None,
    cold: bool = False,
) -> float:
    """Frames/s of one pass over every pose x camera, ODDs cycling."""
    if cold:
        scene.clear_cache()
    frames = 0
    t0 = time.perf_counter()
    for i, pose in enumerate(poses):
        odd = ODDS[i % len(ODDS)]
        for cam in cameras:
            img = render(scene, cam, pose, *odd, out=out)
            if jpeg_params is not None:
                cv2.imencode(".jpg", img, jpeg_params)
            frames += 1
    return frames / (time.perf_counter() - t0)


def bench_render(
    scene: Scene, cameras: list[Camera], poses: np.ndarray, jpeg_quality: int = 90, repeats: int = 3
) -> tuple[float, float, float]:
    """Frames/s of render with a cold and a warm map index, and of render + JPEG (best of repeats, to
    reduce the noise of a shared machine)."""
    cam0 = cameras[0]
    out = np.empty((cam0.height, cam0.width, 3), dtype=np.uint8)
    for cam in cameras:  # the per-camera images (background, gain maps) are built once per run
        for odd in ODDS:
            render(scene, cam, poses[0], *odd, out=out)
    cold = max(_render_pass(scene, cameras, poses, out, cold=True) for _ in range(repeats))
    warm = max(_render_pass(scene, cameras, poses, out) for _ in range(repeats))
    params = [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality]
    jpeg = max(_render_pass(scene, cameras, poses, out, params) for _ in range(repeats))
    return warm, cold, jpeg


def bench_fillpoly_baseline(width: int, height: int, frames: int, seed: int = 0) -> float:
    """Frames/s of cv2.fillPoly of 60 random convex polygons (hexagons) per frame: the reference cost."""
    rng = np.random.default_rng(seed)
    img = np.zeros((height, width, 3), dtype=np.uint8)
    sets = []
    for _ in range(16):
        c = rng.random((60, 1, 2)) * (width, height)
        r = (rng.random((60, 1, 1)) * 0.15 + 0.02) * width
        ang = np.sort(rng.random((60, 6)), axis=1) * 2.0 * np.pi
        sets.append(list((c + r * np.stack([np.cos(ang), np.sin(ang)], axis=-1)).astype(np.int32)))
    t0 = time.perf_counter()
    for i in range(frames):
        cv2.fillPoly(img, sets[i % len(sets)], (int(i % 255), 128, 64))
    return frames / (time.perf_counter() - t0)


def print_render_table(results: list[RenderResult]) -> None:
    print()
    print("Rendering (single process, cv2.setNumThreads(1); frames/s per core)")
    head = f"{'resolution':>10} {'frames':>7} {'render':>8} {'target':>7} {'ok':>3}"
    print(head + f" {'cold idx':>8} {'+JPEG90':>8} {'fillPoly60':>10} {'render/fillPoly60':>18}")
    for r in results:
        target = TARGET_FPS.get((r.width, r.height), float("nan"))
        ok = "yes" if r.render_fps >= target else "NO"
        print(
            f"{r.width:>4}x{r.height:<5} {r.frames:>7} {r.render_fps:>8.0f} {target:>7.0f} {ok:>3} "
            f"{r.cold_fps:>8.0f} {r.jpeg_fps:>8.0f} {r.baseline_fps:>10.0f} "
            f"{r.render_fps / r.baseline_fps:>18.2f}"
        )


def bench_pose_simulation(
    sessions: int = 40, minutes: float = 5.0, seed: int = 0
) -> tuple[float, float, float]:
    """Simulated driving hours per wall-clock minute of route planning + pose simulation (one core).

    Runs the world generator's own driver on a hub region's network (all road types). Returns
    (hours per minute, network build seconds, simulated hours).
    """
    rng = np.random.default_rng(seed)
    t0 = time.perf_counter()
    net = build_region_network(REGIONS[0], True, rng)
    t1 = time.perf_counter()
    districts = list(net.districts.values())
    simulated_s = 0.0
    for i in range(sessions):
        district = districts[i % len(districts)]
        route = plan_route(net, district, route_length_for(minutes * 60, net, district), 0.45, 0.8, rng)
        drive = simulate_drive(net, route, minutes * 60, 10.0, 0.15, 0.06, rng)
        simulated_s += float(drive.timestamp_s[-1])
    elapsed = time.perf_counter() - t1
    return simulated_s / 3600.0 / (elapsed / 60.0), t1 - t0, simulated_s / 3600.0


def _world_scene(seed: int) -> tuple[Scene, list[tuple[str, np.ndarray]]]:
    """A hub region's Scene and, per district, the (x, y, heading) poses of a 2-minute session every 2 s."""
    rng = np.random.default_rng(seed)
    net = build_region_network(REGIONS[0], True, rng)
    scene = Scene.from_vector_map(
        to_vector_map(net, "synthetic:bench"), {k: v.road_type for k, v in net.lanes.items()}
    )
    poses = []
    for district in net.districts.values():
        route = plan_route(net, district, route_length_for(120, net, district), 0.45, 0.8, rng)
        drive = simulate_drive(net, route, 120, 10.0, 0.15, 0.06, rng)
        poses.append((district.name, np.stack([drive.x, drive.y, drive.heading], axis=1)[::20]))
    return scene, poses


_LIGHTS, _SURFACES = ("day", "night", "twilight"), ("dry", "wet", "snow")


def bench_world_render(width: int, height: int, frames: int = 600, seed: int = 0) -> float:
    """Frames/s per core on a real generated region (its VectorMap, poses of its own sessions)."""
    scene, poses = _world_scene(seed)
    pose_arr = np.concatenate([p for _, p in poses])
    cams = camera_rig(["front", "left", "right"], width, height, 100.0, 70.0, 1.5, 1.0)
    t0 = time.perf_counter()
    n = 0
    while n < frames:
        for k, pose in enumerate(pose_arr):
            render(scene, cams[k % 3], pose, _LIGHTS[k % 3], _SURFACES[(k // 3) % 3])
            n += 1
            if n >= frames:
                break
    return n / (time.perf_counter() - t0)


def bench_world_render_by_district(
    width: int, height: int, seed: int = 0, repeats: int = 3
) -> dict[str, float]:
    """Frames/s per core by kind of district (name without its number), every camera of the rig at every
    pose, ODDs cycling, map index warm (best of repeats)."""
    scene, poses = _world_scene(seed)
    cams = camera_rig(["front", "left", "right"], width, height, 100.0, 70.0, 1.5, 1.0)
    by_kind: dict[str, list[np.ndarray]] = defaultdict(list)
    for name, p in poses:
        by_kind[name.rstrip("0123456789")].append(p)
    out = {}
    for kind, ps in by_kind.items():
        pose_arr = np.concatenate(ps)
        best = 0.0
        for _ in range(repeats + 1):  # the first pass warms the map index
            t0 = time.perf_counter()
            for k, pose in enumerate(pose_arr):
                for cam in cams:
                    render(scene, cam, pose, _LIGHTS[k % 3], _SURFACES[(k // 3) % 3])
            best = max(best, len(pose_arr) * len(cams) / (time.perf_counter() - t0))
        out[kind] = best
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--poses", type=int, default=400, help="poses per resolution (x3 cameras = frames)")
    args = parser.parse_args()
    print(f"machine: {facts_line(machine_facts(threads=1))}; load average (1 min) {os.getloadavg()[0]:.1f}")
    cv2.setNumThreads(1)
    t0 = time.perf_counter()
    vec_map, types = build_network()
    t1 = time.perf_counter()
    scene = Scene.from_vector_map(vec_map, types, seed=0)
    t2 = time.perf_counter()
    print(f"network: {len(vec_map.lanes)} lanes, built in {t1 - t0:.2f} s")
    print(f"scene: {scene.n_rings} rings ({scene.n_ground} ground), precomputed in {t2 - t1:.2f} s")
    poses = poses_along_lanes(vec_map, args.poses)
    results = []
    for width, height in RESOLUTIONS:
        cams = camera_rig(["front", "left", "right"], width, height, 100.0, 70.0, 1.5, 1.0)
        warm, cold, jpeg = bench_render(scene, cams, poses)
        base = max(bench_fillpoly_baseline(width, height, 3000) for _ in range(3))
        results.append(RenderResult(width, height, len(poses) * len(cams), warm, cold, jpeg, base))
    print_render_table(results)
    print("render: frames/s per core, map index warm; cold idx: every pose in a new grid cell;")
    print("+JPEG90: render + cv2.imencode; fillPoly60: cv2.fillPoly of 60 random convex hexagons per frame")
    print()
    print(
        "Rendering a generated region (hub map of the synthetic world, poses of its own sessions, mixed ODD)"
    )
    for (width, height), target in zip(RESOLUTIONS, (2000, 400), strict=True):
        fps = bench_world_render(width, height)
        base = max(bench_fillpoly_baseline(width, height, 3000) for _ in range(3))
        print(
            f"  {width}x{height}: {fps:8.0f} frames/s/core   target >= {target}  "
            f"{'ok' if fps >= target else 'MISSED'}   (fillPoly60 {base:.0f}, ratio {fps / base:.3f})"
        )
        kinds = bench_world_render_by_district(width, height)
        print("    by district, map index warm: " + ", ".join(f"{k} {v:.0f}" for k, v in kinds.items()))
    print(f"  (1-min load average {os.getloadavg()[0]:.2f})")
    print()
    per_minute, build_s, hours = bench_pose_simulation()
    print("Pose simulation (route planning + 10 Hz driver, one core)")
    print(
        f"  {hours:.2f} simulated h: {per_minute:8.0f} simulated h per minute   target >= 100  "
        f"{'ok' if per_minute >= 100 else 'MISSED'}   (region network built in {build_s:.2f} s)"
    )


if __name__ == "__main__":
    main()
