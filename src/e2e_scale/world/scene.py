"""The scene: everything the renderer needs of one map, precomputed once, and its grid index.

:meth:`Scene.from_vector_map` builds the geometry (see :mod:`e2e_scale.world.scene_build`) and packs it
into big arrays of rings with their colour classes, bounding spheres and back-face planes; the grid index
lists per cell the rings possibly in view from there, so one frame touches only those.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping

import numpy as np
from scipy.spatial import cKDTree
from trajdata.maps.vec_map import VectorMap

from e2e_scale.world.camera import NEAR_M
from e2e_scale.world.palette import _GROUND_RANK, CLASS_NAMES
from e2e_scale.world.rings import _BB, _NO_CULL, _QUAD, RING, _Builder, _layers, _quad_error, _valid_polys
from e2e_scale.world.scene_build import _Lane, build_geometry

log = logging.getLogger(__name__)

GROUND_RANGE_M = 110.0  # ground rings farther than this from the ego are not drawn [m]
CLUTTER_RANGE_M = 90.0  # clutter farther than this is not drawn [m]
CELL_M = 16.0  # grid cell of the ring index [m]
_MAX_CELLS = 8192  # cached grid cells per scene before the cache is dropped
_CULL_SLACK_M = 4.0  # back-face culling per grid cell holds for cameras this close to the ego's position [m]


class Scene:
    """Everything the renderer needs of one map, precomputed: rings, their colour classes and an index."""

    def __init__(
        self,
        rings: np.ndarray,
        cls: np.ndarray,
        centres: np.ndarray,
        radii: np.ndarray,
        n_ground: int,
        group_starts: np.ndarray,
        group_cls: np.ndarray,
        group_rank: np.ndarray,
        bb: np.ndarray,
        lod: np.ndarray,
        lane_points: np.ndarray,
        lane_types: np.ndarray,
        quad_err: np.ndarray | None = None,
        cull: np.ndarray | None = None,
    ) -> None:
        self.rings = rings  # (N, RING, 3): ground rings (z = 0) first, then clutter parts
        self.cls = cls  # (N,) colour class
        self.centres = centres  # (N, 3): culling centre (ground) / anchor used for depth order (clutter)
        self.radii = radii  # (N,)
        self.n_ground = n_ground
        self.group_starts = group_starts  # (G + 1,) first ring of each ground draw group, then n_ground
        self.group_cls = group_cls  # (G,)
        self.group_rank = group_rank  # (G,) rank in _GROUND_ORDER
        # (N - n_ground, RING, 3): camera-frame billboard offsets of clutter parts (x right, y down) [m]
        self.bb_off = (
            _BB[bb[:, 0].astype(np.intp)] * np.stack([bb[:, 1], bb[:, 2], np.zeros(len(bb))], 1)[:, None]
        )
        self.lod = lod  # (N,)
        # (n_ground,) how far [m] a ground ring is from its coarse quad (drawn instead where sub-pixel)
        self.quad_err = np.full(n_ground, np.inf) if quad_err is None else quad_err
        # (N - n_ground, 2, 3) back-face planes (a, b, d) of clutter parts, s = a x + b y - d at the camera:
        # a part is not drawn while s < 0 for its first plane and s > 0 for its second one
        nc = len(rings) - n_ground
        self.cull = np.broadcast_to(_NO_CULL, (nc, 2, 3)) if cull is None else cull
        self.is_billboard = np.concatenate([np.zeros(n_ground, bool), bb[:, 0] > 0])  # (N,)
        # (n_ground, 4, 3) the coarse quads of the ground rings
        self.quads = np.ascontiguousarray(rings[:n_ground][:, _QUAD])
        # (N, 1, 4) (r, x, y, z) of every bounding sphere, as raster._draw's culling transform takes them
        self._spheres = np.ascontiguousarray(np.concatenate([radii[:, None], centres], axis=1)[:, None, :])
        self.group_rank_list = [int(v) for v in group_rank]
        self.group_cls_list = [int(v) for v in group_cls]
        self._lane_tree = cKDTree(lane_points) if len(lane_points) else None
        self._lane_types = lane_types
        self._max_radius = float(radii.max()) if len(radii) else 0.0
        self._xy = centres[:, 0] + 1j * centres[:, 1]
        # per LOD level: how far from a cell's centre a ring may lie to be listed for it (-1: never)
        far = radii + np.where(np.arange(len(radii)) < n_ground, GROUND_RANGE_M, CLUTTER_RANGE_M)
        far += CELL_M * math.sqrt(0.5)
        self._reach = np.stack([np.where(lod <= lv, far, -1.0) for lv in (0, 1)])
        # the back-face planes as (a, b, d, +-(|a| + |b|)): times (x, y, -1, h), the largest s of the first
        # and the smallest of the second plane over the square of half-side h around (x, y)
        spread = np.abs(self.cull[..., 0]) + np.abs(self.cull[..., 1])
        self._cull_box = np.concatenate([self.cull, (spread * [1.0, -1.0])[..., None]], axis=2)
        # the rings binned by grid cell of their centre, sorted by (row, column): a cell's neighbourhood
        # is one slice of this order per row of cells
        if len(centres):
            b = np.floor(centres[:, :2] / CELL_M).astype(np.int64)
            self._bin0 = b.min(axis=0)
            b -= self._bin0
            self._bin_shape = (int(b[:, 0].max()) + 1, int(b[:, 1].max()) + 1)
            keys = b[:, 1] * self._bin_shape[0] + b[:, 0]
            self._bin_order = np.argsort(keys, kind="stable")
            self._bin_keys = keys[self._bin_order]
        self._cells: dict[tuple, tuple] = {}

    @property
    def n_rings(self) -> int:
        return len(self.rings)

    @classmethod
    def from_vector_map(cls, vec_map: VectorMap, road_types: Mapping[str, str], seed: int = 0) -> Scene:
        """Precompute the drawable geometry of a map; lanes missing from road_types count as urban."""
        b, lanes = build_geometry(vec_map, road_types, seed)
        return cls._assemble(b, lanes)

    @classmethod
    def _assemble(cls, b: _Builder, lanes: list[_Lane]) -> Scene:
        if b.g_rings:
            g_xy = np.concatenate(b.g_rings)
            g_cls = np.concatenate(b.g_cls)
        else:
            g_xy = np.zeros((0, RING, 2))
            g_cls = np.zeros(0, dtype=np.int32)
        # layer every ground class so that overlapping rings never share a fillPoly call
        rank = np.array([_GROUND_RANK[CLASS_NAMES[c]] for c in g_cls], dtype=np.int64)
        layer = np.zeros(len(g_cls), dtype=np.int64)
        for r in np.unique(rank):
            m = np.flatnonzero(rank == r)
            layer[m] = _layers(_valid_polys(g_xy[m]), min_area=0.05)
        key = rank * 1000 + layer
        order = np.argsort(key, kind="stable")
        g_xy, g_cls, key = g_xy[order], g_cls[order], key[order]
        starts = (
            np.flatnonzero(np.concatenate([[True], key[1:] != key[:-1]])) if len(key) else np.zeros(0, int)
        )
        group_cls = g_cls[starts] if len(starts) else np.zeros(0, dtype=np.int32)
        group_rank = (key[starts] // 1000) if len(starts) else np.zeros(0, dtype=np.int64)
        n_ground = len(g_xy)
        g_rings = np.concatenate([g_xy, np.zeros((n_ground, RING, 1))], axis=2)
        g_centre2 = (g_xy.min(axis=1) + g_xy.max(axis=1)) / 2.0 if n_ground else np.zeros((0, 2))
        g_radius = (
            np.linalg.norm(g_xy - g_centre2[:, None, :], axis=2).max(axis=1) if n_ground else np.zeros(0)
        )
        g_centres = np.concatenate([g_centre2, np.zeros((n_ground, 1))], axis=1)

        nc = len(b.c_rings)
        c_rings = np.stack(b.c_rings) if nc else np.zeros((0, RING, 3))
        c_cull = np.stack(b.c_cull) if nc else np.zeros((0, 2, 3))
        c_cls = np.array(b.c_cls, dtype=np.int32)
        c_centres = np.stack(b.c_anchor) if nc else np.zeros((0, 3))
        c_radius = np.array(b.c_radius, dtype=np.float64)
        bb = np.array(b.c_bb, dtype=np.float64).reshape(nc, 3)
        lod = np.concatenate([np.zeros(n_ground, dtype=np.int32), np.array(b.c_lod, dtype=np.int32)])
        lane_pts = np.concatenate([ln.c for ln in lanes]) if lanes else np.zeros((0, 2))
        lane_types = (
            np.concatenate([np.full(len(ln.c), ln.road_type) for ln in lanes]) if lanes else np.zeros(0)
        )
        scene = cls(
            rings=np.ascontiguousarray(np.concatenate([g_rings, c_rings])),
            cls=np.concatenate([g_cls, c_cls]).astype(np.int32),
            centres=np.concatenate([g_centres, c_centres]),
            radii=np.concatenate([g_radius, c_radius]),
            n_ground=n_ground,
            group_starts=np.concatenate([starts, [n_ground]]).astype(np.int64),
            group_cls=np.asarray(group_cls, dtype=np.int64),
            group_rank=np.asarray(group_rank, dtype=np.int64),
            bb=bb,
            lod=lod,
            lane_points=lane_pts,
            lane_types=lane_types,
            quad_err=_quad_error(g_xy),
            cull=c_cull,
        )
        log.debug(
            "scene: %d lanes, %d ground rings in %d groups, %d clutter parts",
            len(lanes),
            n_ground,
            len(starts),
            nc,
        )
        return scene

    def cell(self, x: float, y: float, lod: int) -> tuple[np.ndarray, str]:
        """Rings possibly in view from anywhere in the grid cell of (x, y), and the bare-ground kind there."""
        key = (math.floor(x / CELL_M), math.floor(y / CELL_M), lod)
        return self._build_cell(key)

    def _cell_data(self, x: float, y: float, lod: int, fx_lod: float, cull: bool) -> tuple:
        """What _draw needs of the rings possibly in view from a camera within _CULL_SLACK_M of the grid
        cell of (x, y) (``cull``; else from the cell): (their indices, the bare-ground kind, their
        _spheres, how many are ground rings, the depth beyond which those are drawn as their coarse quads
        on a camera with fx / GROUND_LOD_PX = ``fx_lod``, whether any is a billboard). Side walls that face
        away from every such camera position in front of their building (see Scene.cull) are left out."""
        key = (math.floor(x / CELL_M), math.floor(y / CELL_M), lod, fx_lod, cull)
        hit = self._cells.get(key)
        if hit is None:
            if len(self._cells) >= _MAX_CELLS:
                self._cells.clear()
            hit = self._cells[key] = self._draw_cell(key)
        return hit

    def _draw_cell(self, key: tuple) -> tuple:
        idx, ground = self._build_cell(key[:3])
        ng = int(np.searchsorted(idx, self.n_ground))
        if key[4] and ng < len(idx):
            half = CELL_M / 2.0 + _CULL_SLACK_M
            box = np.array([(key[0] + 0.5) * CELL_M, (key[1] + 0.5) * CELL_M, -1.0, half])
            s = self._cull_box[idx[ng:] - self.n_ground] @ box
            hidden = (s[:, 0] < 0.0) & (s[:, 1] > 0.0)
            idx = np.concatenate([idx[:ng], idx[ng:][~hidden]])
        g = idx[:ng]
        err = self.quad_err[g]
        # coarse where the ring lies beyond the near plane and its quad error is below GROUND_LOD_PX
        thr = self.radii[g] + NEAR_M + np.where(err > 0.0, err * key[3], 0.0)
        return idx, ground, self._spheres[idx], ng, thr, bool(self.is_billboard[idx].any())

    def clear_cache(self) -> None:
        """Forget the per-cell ring lists (they are rebuilt on demand)."""
        self._cells.clear()

    def _build_cell(self, key: tuple[int, int, int]) -> tuple[np.ndarray, str]:
        cx, cy = (key[0] + 0.5) * CELL_M, (key[1] + 0.5) * CELL_M
        ground = self._ground_kind(key[0], key[1])
        if len(self.centres) == 0:
            return np.zeros(0, dtype=np.int64), ground
        reach = GROUND_RANGE_M + CELL_M * math.sqrt(0.5) + self._max_radius
        nx, ny = self._bin_shape
        bx, by = int(self._bin0[0]), int(self._bin0[1])
        x0, x1 = (
            max(math.floor((cx - reach) / CELL_M) - bx, 0),
            min(math.floor((cx + reach) / CELL_M) - bx, nx - 1),
        )
        y0, y1 = (
            max(math.floor((cy - reach) / CELL_M) - by, 0),
            min(math.floor((cy + reach) / CELL_M) - by, ny - 1),
        )
        if x0 > x1 or y0 > y1:
            return np.zeros(0, dtype=np.int64), ground
        rows = np.arange(y0, y1 + 1) * nx
        lo = np.searchsorted(self._bin_keys, rows + x0)
        n = np.searchsorted(self._bin_keys, rows + x1, side="right") - lo
        total = int(n.sum())
        if total == 0:
            return np.zeros(0, dtype=np.int64), ground
        idx = self._bin_order[np.arange(total) + np.repeat(lo - (np.cumsum(n) - n), n)]
        keep = np.abs(self._xy[idx] - complex(cx, cy)) <= self._reach[min(key[2], 1)][idx]
        return np.sort(idx[keep]), ground

    def _ground_kind(self, ix: int, iy: int) -> str:
        """The bare ground of a grid cell: pavement where the lane nearest its centre is urban, else grass."""
        if self._lane_tree is None:
            return "grass"
        _, i = self._lane_tree.query(((ix + 0.5) * CELL_M, (iy + 0.5) * CELL_M))
        return "pavement" if self._lane_types[i] == "urban" else "grass"
