"""The rasteriser: what the ego's cameras see of a :class:`~e2e_scale.world.scene.Scene`.

The world is flat (z = 0 is the road) and drawn as polygons: ground rings (road surface, verges and
sidewalks, lane markings) and vertical clutter (facades, houses, trees, guard rails, noise barriers), all
precomputed per map as fixed-size rings in big numpy arrays with a grid index, so that one frame costs a
handful of vectorised numpy operations (select the rings near the ego, transform, clip at the near plane,
project) and one ``cv2.fillPoly`` call per colour layer. The ODD (daylight, road surface) picks the palette
and adds cached per-pixel images (see :mod:`e2e_scale.world.palette`).
"""

from __future__ import annotations

import math
from functools import lru_cache

import cv2
import numpy as np

from e2e_scale.world.camera import NEAR_M, Camera, _ego_from_cam
from e2e_scale.world.palette import (
    _MARKING_RANK,
    _SENTINEL,
    _background,
    _check_odd,
    _night_gain_u8,
    _palette,
    _wet_road,
)
from e2e_scale.world.rings import RING
from e2e_scale.world.scene import _CULL_SLACK_M, Scene

SHIFT = 4  # fixed-point bits of the pixel coordinates handed to cv2.fillPoly
LOD_MIN_FX = 150.0  # cameras with fx at least this [px] also draw fine detail (windows)

GROUND_LOD_PX = 0.25  # a ground ring is drawn as its coarse quad where that is off by less [px]


def _clip_indices(valid: np.ndarray) -> np.ndarray:
    """(M, 2 n) for (M, n) masks of the vertices in front: where each output vertex of _clip_rings comes
    from, as an index into the ring's vertices (0..n-1) followed by its edges' crossings (n..2n-1)."""
    m, n = valid.shape
    ar = np.arange(n)
    cand = np.where(np.concatenate([valid, valid], axis=1), np.arange(2 * n), 4 * n)
    nxt = np.minimum.accumulate(cand[:, ::-1], axis=1)[:, : n - 1 : -1]  # first valid index >= i
    run_end = n + (nxt - 1) % n  # the crossing where the run of hidden vertices from i ends
    prev = n + (ar - 1) % n  # the crossing on the edge from the predecessor
    first = np.where(valid, ar, np.where(valid[:, (ar - 1) % n], prev, run_end))
    second = np.where(valid, ar, run_end)
    return np.stack([first, second], axis=2).reshape(m, 2 * n)


@lru_cache(maxsize=4)
def _clip_table(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """For n-rings: the successor of every vertex, the bit weights of a mask of vertices, a (2^n, 2 n)
    table of the _clip_indices of every mask (filled in as masks turn up; -1: not yet) and the row
    offsets of a flat (S * 2 n) gather."""
    table = np.full((1 << n, 2 * n), -1, dtype=np.int32)
    rows = (np.arange(1 << 12) * (2 * n)).astype(np.int32)[:, None]
    return (np.arange(n) + 1) % n, (1 << np.arange(n)).astype(np.int64), table, rows


def _clip_rings(q: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Clip (S, n, 3) rings at the near plane (third coordinate = depth) exactly, as (S, 2 n, 3).

    Every vertex becomes two. A vertex in front stays (twice). A hidden one becomes the crossing on the edge
    from its predecessor if that is in front, else the crossing where its run of hidden vertices ends; its
    second copy is that run-end crossing. This is Sutherland-Hodgman with a fixed vertex count, so that all
    rings stay in one array; which vertex goes where depends only on the mask and is looked up. Every row
    must have at least one vertex in front.
    """
    s, n, _ = q.shape
    nxt, bits, table, rows = _clip_table(n)
    nq = q[:, nxt]
    z = q[..., 2]
    dz = nq[..., 2] - z
    dz[dz == 0.0] = 1e-12
    t = (NEAR_M - z) / dz
    aug = np.concatenate([q, q + t[..., None] * (nq - q)], axis=1)  # vertices, then edge crossings
    code = valid @ bits
    idx = table[code]
    if idx[:, 0].min() < 0:
        new = np.unique(code[idx[:, 0] < 0])
        table[new] = _clip_indices(((new[:, None] >> np.arange(n)) & 1).astype(bool))
        idx = table[code]
    idx += rows[:s] if s <= len(rows) else (np.arange(s) * (2 * n))[:, None]
    return aug.reshape(-1, 3)[idx]


_R_COL = np.array([[-1.0], [-1.0], [-1.0], [0.0]])  # the culling outputs minus r
_CULL_LIM = np.array([0.0, 0.0, 0.0, np.inf])
_ALL4 = np.frombuffer(b"\x01\x01\x01\x01", dtype=np.uint32)[0]  # four True bytes


@lru_cache(maxsize=256)
def _camera_consts(camera: Camera) -> tuple:
    """Per camera: K (fixed point) @ cam_from_ego as 3x4, the camera position, the fixed-point focal
    lengths (billboard scale), the LOD level, the ground LOD factor fx / GROUND_LOD_PX, whether the camera
    is close enough to the ego for per-cell back-face culling, the camera depth below which the ground is
    off screen and the culling transform of _draw as 4x5 on (ego-frame x, y, z, 1, r)."""
    one = float(1 << SHIFT)
    k = np.array(
        [[camera.fx * one, 0.0, camera.cx * one], [0.0, camera.fy * one, camera.cy * one], [0, 0, 1.0]]
    )
    kc = np.zeros((4, 4))
    kc[:3, :3] = k @ _ego_from_cam(camera).T
    kc[3, 3] = 1.0
    # a bounding sphere (r, centre) can be in view only where z > NEAR_M - r and |x / z| < tx + r sec / z
    # in camera terms (u' = fx' x + cx' z): three outputs below r, the fourth is z
    tx = max(camera.cx, camera.width - camera.cx) / camera.fx
    sx = math.sqrt(1.0 + tx * tx)
    ca, cb, cxk = 1.0 / (camera.fx * one * sx), tx / sx, camera.cx * one
    cull = np.array(
        [
            [ca, 0.0, -cxk * ca - cb, 0.0],
            [-ca, 0.0, cxk * ca - cb, 0.0],
            [0.0, 0.0, -1.0, NEAR_M],
            [0.0, 0.0, 1.0, 0.0],
        ]
    )
    # ground points this close (camera depth) are off screen (2 px margin): the depth of a ray through
    # (u, v) per unit of camera depth falls linearly in u and v, so its steepest descent is at a corner
    corners = np.array([[u, v] for u in (-2.0, camera.width + 2.0) for v in (-2.0, camera.height + 2.0)])
    rays = np.c_[(corners[:, 0] - camera.cx) / camera.fx, (corners[:, 1] - camera.cy) / camera.fy, np.ones(4)]
    steep = float(-(rays @ _ego_from_cam(camera).T)[:, 2].min())
    near_ground = (camera.z_m / steep if steep > 0.0 else np.inf) if camera.z_m > 0.0 else 0.0
    return (
        np.ascontiguousarray(kc[:3]),
        (camera.x_m, camera.y_m, camera.z_m),
        np.array([camera.fx * one, camera.fy * one, 0.0]),
        1 if camera.fx >= LOD_MIN_FX else 0,
        camera.fx / GROUND_LOD_PX,
        math.hypot(camera.x_m, camera.y_m) <= _CULL_SLACK_M,
        near_ground,
        np.concatenate([cull @ kc, _R_COL], axis=1),
    )


def _matrices(consts: tuple, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The pixel matrix (3x4: homogeneous map points to (u, v) * depth * 2^SHIFT and depth) and the
    culling transform (4x5, of (r, x, y, z, 1)) for the ego at pose."""
    x, y, h = float(pose[0]), float(pose[1]), float(pose[2])
    c, s = math.cos(h), math.sin(h)
    mx, my, mz = consts[1]
    # (r, x, y, z, 1) -> (camera position relative x, y, z in the ego frame, 1, r)
    tx, ty = -c * x - s * y - mx, s * x - c * y - my
    ego = np.array(
        [
            (0.0, c, s, 0.0, tx),
            (0.0, -s, c, 0.0, ty),
            (0.0, 0.0, 0.0, 1.0, -mz),
            (0.0, 0.0, 0.0, 0.0, 1.0),
            (1.0, 0.0, 0.0, 0.0, 0.0),
        ]
    )
    return consts[0] @ ego[:4, 1:], consts[7] @ ego


def render(
    scene: Scene,
    camera: Camera,
    pose: np.ndarray,
    daylight: str,
    surface: str,
    out: np.ndarray | None = None,
) -> np.ndarray:
    """The (height, width, 3) uint8 BGR image the camera sees with the ego at pose (x, y, heading)."""
    h, w = camera.height, camera.width
    if out is None:
        out = np.empty((h, w, 3), dtype=np.uint8)
    elif out.shape != (h, w, 3) or out.dtype != np.uint8:
        raise ValueError(f"out must be ({h}, {w}, 3) uint8, got {out.shape} {out.dtype}")
    key = (daylight, surface)
    pal = _PALETTES.get(key)
    if pal is None:
        _check_odd(daylight, surface)
        pal = _PALETTES[key] = _palette(daylight, surface)
    hit = _CAMERAS.get(id(camera))
    if hit is None or hit[0] is not camera:
        if len(_CAMERAS) > 256:
            _CAMERAS.clear()
        hit = _CAMERAS[id(camera)] = (camera, _camera_consts(camera))
    consts = hit[1]
    data = scene._cell_data(float(pose[0]), float(pose[1]), consts[3], consts[4], consts[5])
    np.copyto(out, _background(camera, daylight, surface, data[1]))
    if len(data[0]):
        _draw(scene, camera, consts, pose, data, pal, out, surface == "wet", daylight)
    if daylight == "night":
        cv2.multiply(out, _night_gain_u8(camera), dst=out, scale=1.0 / 128.0)
    return out


_PALETTES: dict[tuple[str, str], tuple[tuple[int, int, int], ...]] = {}
_CAMERAS: dict[int, tuple[Camera, tuple]] = {}  # _camera_consts by id (hashing a Camera costs)


def _to_pixels(q: np.ndarray) -> np.ndarray:
    """(S, n, 3) homogeneous fixed-point pixel coordinates -> (S, n, 2) int32 for cv2.fillPoly."""
    s, n, _ = q.shape
    return cv2.convertPointsFromHomogeneous(q.reshape(-1, 3)).astype(np.int32).reshape(s, n, 2)


def _draw(
    scene: Scene,
    camera: Camera,
    consts: tuple,
    pose: np.ndarray,
    data: tuple,
    pal: tuple,
    out: np.ndarray,
    wet: bool,
    daylight: str,
) -> None:
    """Cull, transform, clip and project the candidate rings, then fill them: ground, then clutter.

    Level of detail: a ground ring whose coarse quad (its four corners) is within GROUND_LOD_PX of it on
    screen is drawn as that quad (see Scene._cell_data, which also leaves out hidden side walls).
    """
    cand, _, spheres, ngc, thr, has_bb = data
    m, mc = _matrices(consts, pose)
    o = cv2.transform(spheres, mc).reshape(-1, 4)  # culling: the first three must be < 0, the last is z
    keep = (o < _CULL_LIM).view(np.uint32).ravel() == _ALL4
    sel = cand[keep]
    if len(sel) == 0:
        return
    depth = o[keep, 3]
    kg = keep[:ngc]
    ng = int(np.count_nonzero(kg))
    n_ground = scene.n_ground
    coarse = np.zeros(len(sel), dtype=bool)
    coarse[:ng] = depth[:ng] > thr[kg]
    sel_c = sel[coarse]
    if len(sel_c) < len(sel):
        rest = ~coarse
        sel, depth = sel[rest], depth[rest]
        ng -= len(sel_c)
    else:
        sel, depth = sel[:0], depth[:0]
    pts_c = _to_pixels(cv2.transform(scene.quads[sel_c].reshape(-1, 1, 3), m).reshape(-1, 4, 3))
    n = len(sel)
    q = cv2.transform(scene.rings[sel].reshape(-1, 1, 3), m).reshape(n, RING, 3)
    if has_bb and ng < n:
        off = scene.bb_off[sel[ng:] - n_ground]
        off *= consts[2]
        q[ng:] += off
    z = q[..., 2]
    zmin, zmax = z.min(axis=1), z.max(axis=1)
    full = zmin > NEAR_M
    part = ~full & (zmax > NEAR_M)
    if ng:  # ground rings all nearer than the ground seen at the image's edge are off screen
        off_screen = zmax[:ng] < consts[6]
        full[:ng] &= ~off_screen
        part[:ng] &= ~off_screen
    sel_f, d_f, pts_f = sel[full], depth[full], _to_pixels(q[full])
    sel_p, d_p = sel[part], depth[part]
    pts_p = _to_pixels(_clip_rings(q[part], z[part] > NEAR_M)) if len(sel_p) else pts_f[:0]
    ng_f = int(np.searchsorted(sel_f, n_ground))
    ng_p = int(np.searchsorted(sel_p, n_ground))
    if ng_f or ng_p or len(sel_c):  # ground: fillPoly per (class, layer) group and ring size, in draw order
        starts = scene.group_starts
        sets = [
            (pts, np.searchsorted(s_[:k], starts).tolist())
            for pts, s_, k in ((pts_c, sel_c, len(sel_c)), (pts_f, sel_f, ng_f), (pts_p, sel_p, ng_p))
            if k
        ]
        ranks = scene.group_rank_list
        gcls = scene.group_cls_list
        sheen_done = not wet
        fill = cv2.fillPoly
        for g in range(len(starts) - 1):
            col = None
            for pts, bd in sets:
                a, b = bd[g], bd[g + 1]
                if b > a:
                    if col is None:
                        if not sheen_done and ranks[g] >= _MARKING_RANK:
                            _apply_sheen(out, camera, daylight)
                            sheen_done = True
                        col = pal[gcls[g]]
                    fill(out, pts[a:b], col, cv2.LINE_8, SHIFT)
        if not sheen_done:
            _apply_sheen(out, camera, daylight)
    nc_f, nc_p = len(sel_f) - ng_f, len(sel_p) - ng_p
    if nc_f or nc_p:  # clutter: one convex polygon at a time, far to near (an object's parts share a depth)
        if nc_p:
            polys = [*pts_f[ng_f:], *pts_p[ng_p:]]
            dep = np.concatenate([d_f[ng_f:], d_p[ng_p:]])
            cls = np.concatenate([scene.cls[sel_f[ng_f:]], scene.cls[sel_p[ng_p:]]])
        else:
            polys = pts_f[ng_f:]
            dep = d_f[ng_f:]
            cls = scene.cls[sel_f[ng_f:]]
        # far to near; the parts of one object (same anchor, so the same depth up to rounding noise of
        # cv2.transform) in the order they were made
        idx = np.concatenate([sel_f[ng_f:], sel_p[ng_p:]]) if nc_p else sel_f[ng_f:]
        order = np.lexsort((idx, np.round(-dep, 6)))
        fill_convex = cv2.fillConvexPoly
        for i, c in zip(order.tolist(), cls[order].tolist(), strict=True):
            fill_convex(out, polys[i], pal[c], cv2.LINE_8, SHIFT)


def _apply_sheen(out: np.ndarray, camera: Camera, daylight: str) -> None:
    """Replace the sentinel-coloured wet road by its reflective appearance."""
    mask = cv2.inRange(out, _SENTINEL, _SENTINEL)
    cv2.copyTo(_wet_road(camera, daylight), mask, out)
