"""Tests of the pinhole renderer: projection, geometry on screen, markings, ODD looks, determinism."""

from __future__ import annotations

import math
from collections import defaultdict

import numpy as np
import pytest
from trajdata.maps.vec_map import VectorMap
from trajdata.maps.vec_map_elements import MapElementType, RoadLane

import e2e_scale.world.raster as rmod
from e2e_scale.world.camera import Camera, camera_rig, project_points
from e2e_scale.world.network import road_lane
from e2e_scale.world.palette import CLASS_NAMES, class_colour
from e2e_scale.world.raster import render
from e2e_scale.world.scene import Scene

H_M = 1.5  # camera height
FWD_M = 1.0  # camera ahead of the ego reference point
LANE_W = 3.5


def _lane(lid: str, c: np.ndarray, left=(), right=(), nxt=(), prv=()) -> RoadLane:
    return road_lane(lid, c, left_neighbors=left, right_neighbors=right, next_lanes=nxt, prev_lanes=prv)


def _road(prefix: str, path: np.ndarray, nxt: str | None = None, prv: str | None = None) -> list[RoadLane]:
    """Two lanes per direction either side of path (the centre line); f lanes run along path."""
    d = np.gradient(path, axis=0)
    nrm = np.stack([-d[:, 1], d[:, 0]], axis=1) / np.linalg.norm(d, axis=1, keepdims=True)
    lanes = []
    for k in range(2):
        other = 1 - k
        c = path - nrm * (k + 0.5) * LANE_W
        nx = [f"{nxt}f{k}"] if nxt else []
        pv = [f"{prv}f{k}"] if prv else []
        lanes.append(
            _lane(
                f"{prefix}f{k}",
                c,
                left=[f"{prefix}f{other}"] if k else [],
                right=[] if k else [f"{prefix}f{other}"],
                nxt=nx,
                prv=pv,
            )
        )
        c = (path + nrm * (k + 0.5) * LANE_W)[::-1]
        lanes.append(
            _lane(
                f"{prefix}b{k}",
                c,
                left=[f"{prefix}b{other}"] if k else [],
                right=[] if k else [f"{prefix}b{other}"],
                nxt=[f"{prv}b{k}"] if prv else [],
                prv=[f"{nxt}b{k}"] if nxt else [],
            )
        )
    return lanes


def _vec_map(lanes: list[RoadLane], name: str = "test") -> VectorMap:
    el: dict = defaultdict(dict)
    el[MapElementType.ROAD_LANE] = {ln.id: ln for ln in lanes}
    if lanes:
        pts = np.concatenate([ln.center.xy for ln in lanes])
        extent = np.array([*(pts.min(axis=0) - 50), 0.0, *(pts.max(axis=0) + 50), 0.0])
    else:
        extent = np.array([-100.0, -100.0, 0.0, 100.0, 100.0, 0.0])
    return VectorMap(f"synthetic:{name}", extent=extent, elements=el)


def _straight_and_curve() -> list[RoadLane]:
    """A straight road along +x from x=-100 to 300, then a 90-degree left curve of radius 40 m."""
    xs = np.arange(-100.0, 300.0 + 1e-9, 1.0)
    straight = np.stack([xs, np.zeros_like(xs)], axis=1)
    a = np.linspace(-np.pi / 2, 0.0, 64)
    curve = np.stack([300.0 + 40.0 * np.cos(a), 40.0 + 40.0 * np.sin(a)], axis=1)
    return _road("s", straight, nxt="c") + _road("c", curve, prv="s")


def _scene(road_type: str = "urban", seed: int = 0, lanes: list[RoadLane] | None = None) -> Scene:
    lanes = _straight_and_curve() if lanes is None else lanes
    return Scene.from_vector_map(_vec_map(lanes), {ln.id: road_type for ln in lanes}, seed=seed)


@pytest.fixture(scope="module")
def urban() -> Scene:
    return _scene("urban")


@pytest.fixture(scope="module")
def rural() -> Scene:
    return _scene("rural")


def _rig(width: int = 256, height: int = 96) -> dict[str, Camera]:
    return {c.name: c for c in camera_rig(["front", "left", "right"], width, height, 100.0, 70.0, H_M, FWD_M)}


# lane f0 of the straight road: centre at y = -1.75, heading +x
POSE = np.array([0.0, -1.75, 0.0])


# ---------------------------------------------------------------------------------------------------------
# camera model and projection


def test_camera_rig_intrinsics_and_yaws() -> None:
    cams = _rig(128, 48)
    f = 64.0 / math.tan(math.radians(50.0))
    for cam in cams.values():
        assert cam.fx == pytest.approx(f) and cam.fy == pytest.approx(f)
        assert (cam.cx, cam.cy) == (64.0, 24.0)
        assert (cam.x_m, cam.y_m, cam.z_m) == (FWD_M, 0.0, H_M)
        assert cam.pitch_rad == 0.0
    assert cams["front"].yaw_rad == 0.0
    assert cams["left"].yaw_rad == pytest.approx(math.radians(70.0))
    assert cams["right"].yaw_rad == pytest.approx(-math.radians(70.0))
    with pytest.raises(ValueError):
        camera_rig(["rear"], 128, 48, 100.0, 70.0, H_M, FWD_M)


@pytest.mark.parametrize("d", [2.0, 5.0, 12.5, 40.0])
def test_ground_point_ahead_projects_to_known_pixel(d: float) -> None:
    cam = _rig()["front"]
    uv, front = project_points(cam, np.zeros(3), np.array([[FWD_M + d, 0.0]]))
    assert front.all()
    assert uv[0] == pytest.approx([cam.cx, cam.cy + cam.fy * H_M / d], abs=1e-9)


def test_projection_follows_the_pose() -> None:
    cam = _rig()["front"]
    pose = np.array([10.0, 5.0, math.pi / 2])  # facing north
    d = 8.0
    uv, front = project_points(cam, pose, np.array([[10.0, 5.0 + FWD_M + d, 0.0]]))
    assert front.all()
    assert uv[0] == pytest.approx([cam.cx, cam.cy + cam.fy * H_M / d], abs=1e-9)
    # a point at camera height far ahead lies on the horizon row; one to the left (west) is left of centre
    uv, _ = project_points(cam, pose, np.array([[10.0, 500.0, H_M], [5.0, 20.0, 0.0]]))
    assert uv[0, 1] == pytest.approx(cam.cy, abs=1e-9)
    assert uv[1, 0] < cam.cx - 10


def test_left_point_is_left_and_side_cameras_see_their_side() -> None:
    cams = _rig()
    uv, front = project_points(cams["front"], np.zeros(3), np.array([[10.0, 3.0], [10.0, -3.0]]))
    assert front.all()
    assert uv[0, 0] < cams["front"].cx < uv[1, 0]
    pts = np.array([[FWD_M, 8.0], [FWD_M, -8.0]])  # abeam left, abeam right
    uv_l, m_l = project_points(cams["left"], np.zeros(3), pts)
    uv_r, m_r = project_points(cams["right"], np.zeros(3), pts)
    assert m_l.tolist() == [True, False] and m_r.tolist() == [False, True]
    for uv, cam in ((uv_l[0], cams["left"]), (uv_r[1], cams["right"])):
        assert 0 <= uv[0] < cam.width and cam.cy < uv[1] < cam.height
    # the left camera looks 70 degrees left: a point straight ahead is far to its right
    uv, m = project_points(cams["left"], np.zeros(3), np.array([[50.0, 0.0]]))
    assert m.all() and uv[0, 0] > cams["left"].width


def test_points_behind_are_masked() -> None:
    cam = _rig()["front"]
    pts = np.array([[-5.0, 0.0, 0.0], [FWD_M, 0.0, 0.0], [FWD_M + 0.1, 1.0, 0.0], [30.0, 0.0, 0.0]])
    uv, front = project_points(cam, np.zeros(3), pts)
    assert front.tolist() == [False, False, False, True]
    assert np.isnan(uv[:3]).all() and np.isfinite(uv[3]).all()
    with pytest.raises(ValueError):
        project_points(cam, np.zeros(3), np.zeros((3, 4)))


# ---------------------------------------------------------------------------------------------------------
# rendering basics


def test_render_shape_dtype_out_and_determinism(urban: Scene) -> None:
    cam = _rig(128, 48)["front"]
    img = render(urban, cam, POSE, "day", "dry")
    assert img.shape == (48, 128, 3) and img.dtype == np.uint8
    assert np.array_equal(img, render(urban, cam, POSE, "day", "dry"))
    buf = np.zeros((48, 128, 3), np.uint8)
    assert render(urban, cam, POSE, "day", "dry", out=buf) is buf
    assert np.array_equal(buf, img)
    with pytest.raises(ValueError):
        render(urban, cam, POSE, "day", "dry", out=np.zeros((10, 10, 3), np.uint8))
    with pytest.raises(ValueError):
        render(urban, cam, POSE, "dusk", "dry")
    with pytest.raises(ValueError):
        render(urban, cam, POSE, "day", "icy")


def test_clutter_is_deterministic_in_the_seed(rural: Scene) -> None:
    cam = _rig()["left"]
    same = _scene("rural", seed=0)
    other = _scene("rural", seed=7)
    img = render(rural, cam, POSE, "day", "dry")
    assert np.array_equal(img, render(same, cam, POSE, "day", "dry"))
    assert not np.array_equal(img, render(other, cam, POSE, "day", "dry"))


def test_empty_map_renders_sky_and_ground() -> None:
    empty = Scene.from_vector_map(_vec_map([]), {})
    assert empty.n_rings == 0
    cams = _rig()
    for cam in cams.values():
        for daylight in ("day", "night", "twilight"):
            for surface in ("dry", "wet", "snow"):
                img = render(empty, cam, np.array([3.0, 4.0, 1.0]), daylight, surface)
                assert img.shape == (96, 256, 3)
    img = render(empty, cams["front"], np.zeros(3), "day", "dry").astype(int)
    cy = int(cams["front"].cy)
    sky, ground = img[: cy - 1], img[cy + 2 :]
    assert (sky[..., 0] > sky[..., 2] + 20).all()  # blue sky (BGR)
    assert (ground[..., 1] > ground[..., 0] + 20).all()  # green ground
    # far away from every lane, a real scene draws nothing but the same sky and ground
    rural = _scene("rural")
    far = np.array([5000.0, 5000.0, 0.3])
    assert np.array_equal(
        render(rural, cams["front"], far, "day", "dry"), render(empty, cams["front"], far, "day", "dry")
    )


def test_horizon_row_separates_sky_and_ground(rural: Scene) -> None:
    cam = _rig()["front"]
    img = render(rural, cam, POSE, "day", "dry").astype(int)
    cy = int(cam.cy)
    sky_col = class_colour("sky", "day", "dry")
    above, below = img[cy - 1], img[cy + 1]
    # above the horizon: sky or tree; below: ground, road or markings — never sky
    assert (np.abs(below - np.array(sky_col)).sum(axis=1) > 40).all()
    assert (above[:, 0] > above[:, 2]).mean() > 0.5
    rows_sky = (img[:, :, 0] > img[:, :, 2] + 40).mean(axis=1)
    assert rows_sky[: cy - 2].min() > 0.3 and rows_sky[cy + 1 :].max() == 0.0


# ---------------------------------------------------------------------------------------------------------
# what is drawn


def _pixel(img: np.ndarray, uv: np.ndarray) -> np.ndarray:
    return img[round(uv[1]), round(uv[0])].astype(int)


def _is_white(px: np.ndarray) -> bool:
    return bool((px > 200).all())


def test_markings_solid_and_dashed_where_the_boundaries_project(urban: Scene) -> None:
    cam = _rig(734, 270)["front"]
    img = render(urban, cam, POSE, "day", "dry")
    xs = np.arange(FWD_M + 8.0, FWD_M + 40.0, 0.25)
    # lane f0's boundaries: centre line at y=0 (solid, inset 0.08-0.22), f0|f1 at y=-3.5 (dashed),
    # road edge at y=-7 (solid, inset 0.3-0.44)
    lines = {"centre": -0.15, "dashed": -3.5, "edge": -7.0 + 0.37}
    frac = {}
    for name, y in lines.items():
        uv, front = project_points(cam, POSE, np.stack([xs, np.full_like(xs, y)], axis=1))
        assert front.all() and (uv[:, 1] > cam.cy).all() and (uv[:, 0] < cam.width - 1).all()
        frac[name] = np.mean([_is_white(_pixel(img, p)) for p in uv])
    assert frac["centre"] > 0.95 and frac["edge"] > 0.95
    assert 0.15 < frac["dashed"] < 0.6
    # between the lines the pixels are road, not white
    road = np.array(class_colour("road", "day", "dry"))
    uv, _ = project_points(cam, POSE, np.stack([xs, np.full_like(xs, -1.75)], axis=1))
    assert all(np.abs(_pixel(img, p) - road).max() <= 2 for p in uv)


def test_road_under_the_camera_is_clipped_not_dropped(urban: Scene) -> None:
    road = np.array(class_colour("road", "day", "dry"))
    cams = _rig()
    img = render(urban, cams["front"], POSE, "day", "dry").astype(int)
    assert np.abs(img[-1, 128] - road).max() <= 2  # bottom centre: the own lane ~3.4 m ahead
    # the left camera's bottom rows see the oncoming lane abeam, whose chunks reach behind the camera
    img = render(urban, cams["left"], POSE, "day", "dry").astype(int)
    uv, front = project_points(cams["left"], POSE, np.array([[FWD_M + 1.5, 2.0]]))
    assert front.all() and 0 <= uv[0, 1] < 96
    assert np.abs(_pixel(img, uv[0]) - road).max() <= 2


def test_crossing_roads_overlap_without_holes() -> None:
    xs = np.arange(-150.0, 150.0 + 1e-9, 1.0)
    ew = _road("e", np.stack([xs, np.zeros_like(xs)], axis=1))
    ns = _road("n", np.stack([np.zeros_like(xs), xs], axis=1))
    scene = _scene("urban", lanes=ew + ns)
    cam = _rig(734, 270)["front"]
    pose = np.array([-12.0, -1.75, 0.0])
    img = render(scene, cam, pose, "day", "dry")
    road = np.array(class_colour("road", "day", "dry"))
    # points inside the crossing, on the lanes of both roads but away from any marking
    pts = np.array([[-1.75, -1.75], [1.75, -1.75], [-5.25, -5.25], [5.25, -1.75], [-1.75, 5.25]])
    uv, front = project_points(cam, pose, pts)
    assert front.all()
    for p in uv:
        assert np.abs(_pixel(img, p) - road).max() <= 2


def test_curve_is_drawn_ahead(urban: Scene) -> None:
    cam = _rig()["front"]
    lanes = {ln.id: ln for ln in _straight_and_curve()}
    pts = lanes["cf0"].center.points
    pose = pts[10, [0, 1, 3]]
    img = render(urban, cam, pose, "day", "dry")
    ahead = pts[20, :2]  # 10 vertices further along the curve
    uv, front = project_points(cam, pose, ahead[None])
    assert front.all()
    road = np.array(class_colour("road", "day", "dry"))
    assert np.abs(_pixel(img, uv[0]) - road).max() <= 2


def test_roadside_clutter_depends_on_road_type() -> None:
    cam = _rig()["left"]
    cy = int(cam.cy)

    def sky_share(road_type: str) -> float:
        img = render(_scene(road_type), cam, POSE, "day", "dry").astype(int)
        top = img[: cy - 2]
        return float((top[..., 0] > top[..., 2] + 40).mean())

    shares = {rt: sky_share(rt) for rt in ("urban", "residential", "rural", "motorway")}
    assert shares["urban"] < 0.3  # facades fill the view
    assert shares["rural"] > 0.5  # trees, mostly open sky
    assert shares["urban"] < shares["residential"] < shares["rural"]
    imgs = {rt: render(_scene(rt), cam, POSE, "day", "dry") for rt in ("urban", "rural", "motorway")}
    assert not np.array_equal(imgs["urban"], imgs["rural"])
    assert not np.array_equal(imgs["motorway"], imgs["rural"])


# ---------------------------------------------------------------------------------------------------------
# the ODD is visible


def test_odd_looks(urban: Scene) -> None:
    cam = _rig()["front"]
    img = {
        (d, s): render(urban, cam, POSE, d, s).astype(float)
        for d in ("day", "night", "twilight")
        for s in ("dry", "wet", "snow")
    }
    day = img[("day", "dry")]
    assert img[("night", "dry")].mean() < 0.4 * day.mean()
    assert img[("twilight", "dry")].mean() < 0.8 * day.mean()
    # twilight is warm: more red relative to blue than by day (BGR)
    tw = img[("twilight", "dry")]
    assert tw[..., 2].mean() / tw[..., 0].mean() > 1.2 * day[..., 2].mean() / day[..., 0].mean()
    assert img[("day", "snow")].mean() > day.mean() + 10
    wet = img[("day", "wet")]
    assert np.abs(wet - day).mean() > 5
    # the road itself: darker when wet, paler under snow; the wet road has a sheen (not one flat colour)
    rows = slice(int(cam.cy) + 10, None)
    uv, _ = project_points(cam, POSE, np.array([[FWD_M + 8.0, -1.75]]))
    r = (round(uv[0, 1]), round(uv[0, 0]))
    assert wet[r].mean() < day[r].mean() - 10
    assert img[("day", "snow")][r].mean() > day[r].mean() + 30
    strip = wet[rows, 100:156]
    assert len(np.unique(strip.reshape(-1, 3), axis=0)) > 10
    # markings are faint under snow
    uv, _ = project_points(cam, POSE, np.array([[FWD_M + 6.0, -0.15]]))
    m = (round(uv[0, 1]), round(uv[0, 0]))
    contrast_dry = day[m].mean() - day[r].mean()
    contrast_snow = img[("day", "snow")][m].mean() - img[("day", "snow")][r].mean()
    assert contrast_dry > 100 and 0 < contrast_snow < 0.5 * contrast_dry


def test_night_headlights_fall_off(urban: Scene) -> None:
    cams = _rig()
    front = render(urban, cams["front"], POSE, "night", "dry").astype(float)
    day = render(urban, cams["front"], POSE, "day", "dry").astype(float)
    ratio = (front.mean(axis=2) + 1) / (day.mean(axis=2) + 1)
    cy = int(cams["front"].cy)
    near_centre = ratio[-12:, 108:148].mean()
    far_ground = ratio[cy + 2 : cy + 6, 108:148].mean()
    near_side = ratio[-12:, :20].mean()
    assert near_centre > 0.6
    assert far_ground < 0.5 * near_centre and near_side < 0.5 * near_centre
    # the side cameras look away from the beam: darker than the front camera
    left = render(urban, cams["left"], POSE, "night", "dry").astype(float)
    assert left[cy + 1 :].mean() < front[cy + 1 :].mean()


# ---------------------------------------------------------------------------------------------------------
# level of detail: cheaper geometry where it cannot be seen


def _full_detail(monkeypatch: pytest.MonkeyPatch, scene: Scene) -> None:
    """No coarse ground quads and no back-face culling of side walls from here on."""
    monkeypatch.setattr(rmod, "GROUND_LOD_PX", 1e-12)
    monkeypatch.setattr(rmod, "_CULL_SLACK_M", -1.0)
    rmod._camera_consts.cache_clear()
    scene.clear_cache()


@pytest.mark.parametrize("road_type", ["urban", "residential"])
def test_lod_looks_like_full_detail(road_type: str, monkeypatch: pytest.MonkeyPatch) -> None:
    scene = _scene(road_type)
    curve = {ln.id: ln for ln in _straight_and_curve()}["cf0"].center.points
    poses = [POSE, np.array([60.0, 1.75, math.pi]), curve[30, [0, 1, 3]], curve[50, [0, 1, 3]]]
    frames = [(cam, p) for size in ((128, 48), (734, 270)) for cam in _rig(*size).values() for p in poses]
    lod = [render(scene, cam, p, "day", "dry") for cam, p in frames]
    _full_detail(monkeypatch, scene)
    try:
        full = [render(scene, cam, p, "day", "dry") for cam, p in frames]
    finally:
        rmod._camera_consts.cache_clear()
    for a, b in zip(lod, full, strict=True):
        assert (a != b).any(axis=2).mean() < 0.01  # at most a pixel here and there along strip edges


def test_lod_keeps_nearby_buildings_and_markings(urban: Scene) -> None:
    cams = _rig(128, 48)
    cy = int(cams["left"].cy)
    top = render(urban, cams["left"], POSE, "day", "dry").astype(int)[: cy - 2]
    assert (top[..., 0] > top[..., 2] + 40).mean() < 0.3  # the facades beside the road fill the view
    front = render(urban, cams["front"], POSE, "day", "dry")
    assert (front[cy + 2 :] > 200).all(axis=2).sum() > 20  # white markings on the road ahead


def test_only_hidden_side_walls_are_culled(urban: Scene) -> None:
    consts = rmod._camera_consts(_rig()["front"])
    x, y = float(POSE[0]), float(POSE[1])
    culled = urban._cell_data(x, y, consts[3], consts[4], True)[0]
    every = urban._cell_data(x, y, consts[3], consts[4], False)[0]
    gone = np.setdiff1d(every, culled)
    assert len(gone) and np.isin(culled, every).all()
    assert all(CLASS_NAMES[c].endswith("_side") for c in urban.cls[gone])
