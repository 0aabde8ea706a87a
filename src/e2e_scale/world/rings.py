"""Rings: the fixed-size polygons the whole scene is made of, and the builder that collects them.

Every polygon is padded to RING vertices so that all of a map's geometry sits in one numpy array and a
frame transforms, clips and projects it in a handful of vectorised steps (see :mod:`e2e_scale.world.raster`).
"""

from __future__ import annotations

from collections import defaultdict

import numpy as np
import shapely

from e2e_scale.world.palette import _CID

STEP_M = 2.0  # cross-section spacing of the resampled lanes [m]
SECTIONS = 8  # cross-sections per strip chunk
RING = 2 * SECTIONS  # vertices per ring (every polygon is padded to this)


def _strip_rings(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(C, RING, 2) rings covering the strip between polylines a and b (same length) in chunks."""
    m = len(a)
    starts = np.arange(0, max(m - 1, 1), SECTIONS - 1)
    idx = np.minimum(starts[:, None] + np.arange(SECTIONS)[None, :], m - 1)
    return np.concatenate([a[idx], b[idx][:, ::-1]], axis=1)


# the vertices of a ground ring's coarse version: the corners of a strip chunk (ends of both sides)
_QUAD = np.array([0, SECTIONS - 1, SECTIONS, RING - 1])
# a quad (4 vertices) as a ring with its corners at _QUAD, each repeated: the same polygon
_DASH_IDX = np.repeat(np.arange(4), [1, SECTIONS - 1, 1, SECTIONS - 1])


def _quad_error(rings_xy: np.ndarray) -> np.ndarray:
    """(N,) how far [m] the vertices of each (N, RING, 2) ground ring lie from its coarse quad (_QUAD)."""
    if len(rings_xy) == 0:
        return np.zeros(0)
    err = np.zeros(len(rings_xy))
    for lo, hi in ((0, SECTIONS - 1), (SECTIONS, RING - 1)):  # each side against its chord
        a, b = rings_xy[:, lo : lo + 1], rings_xy[:, hi : hi + 1]
        p = rings_xy[:, lo : hi + 1]
        ab = b - a
        t = np.clip(((p - a) * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-18), 0.0, 1.0)
        d = np.linalg.norm(p - (a + t[..., None] * ab), axis=-1)
        err = np.maximum(err, d.max(axis=1))
    return err


def _pad_ring(pts: np.ndarray) -> np.ndarray:
    """A polygon (k <= RING vertices) padded to RING vertices by repeating its last vertex."""
    k = len(pts)
    if k > RING:
        raise ValueError(f"polygon has {k} > {RING} vertices")
    return np.concatenate([pts, np.repeat(pts[-1:], RING - k, axis=0)], axis=0)


class _Builder:
    """Accumulates ground rings and clutter parts while a Scene is built."""

    def __init__(self) -> None:
        self.g_rings: list[np.ndarray] = []  # (k, RING, 2) arrays
        self.g_cls: list[np.ndarray] = []
        self.c_rings: list[np.ndarray] = []  # (RING, 3)
        self.c_cls: list[int] = []
        self.c_anchor: list[np.ndarray] = []
        self.c_radius: list[float] = []
        self.c_bb: list[tuple[int, float, float]] = []  # (template, scale x, scale y)
        self.c_lod: list[int] = []
        self.c_cull: list[np.ndarray] = []  # (2, 3) back-face planes, see Scene.cull

    def ground(self, rings: np.ndarray, cls: str) -> None:
        if len(rings):
            self.g_rings.append(rings)
            self.g_cls.append(np.full(len(rings), _CID[cls], dtype=np.int32))

    def part(
        self,
        pts: np.ndarray,
        cls: str,
        anchor: np.ndarray,
        radius: float,
        lod: int = 0,
        bb: tuple[int, float, float] = (0, 0.0, 0.0),
        cull: np.ndarray | None = None,
    ) -> None:
        self.c_rings.append(_pad_ring(np.asarray(pts, dtype=np.float64)))
        self.c_cull.append(_NO_CULL if cull is None else np.asarray(cull, dtype=np.float64))
        self.c_cls.append(_CID[cls])
        self.c_anchor.append(np.asarray(anchor, dtype=np.float64))
        self.c_radius.append(float(radius))
        self.c_bb.append(bb)
        self.c_lod.append(lod)


_NO_CULL = np.array([[0.0, 0.0, -1.0], [0.0, 0.0, 0.0]])  # never culled (see Scene.cull)


def _bb_templates() -> np.ndarray:
    """Camera-frame offsets of billboards: 0 none, 1 a disc (tree crown), 2 a bar (tree trunk)."""
    t = np.zeros((3, RING, 3))
    ang = np.linspace(0.0, 2.0 * np.pi, RING, endpoint=False)
    t[1, :, 0] = np.cos(ang)
    t[1, :, 1] = np.sin(ang)
    t[2, :4, 0] = (-0.5, 0.5, 0.5, -0.5)
    t[2, 4:, 0] = -0.5
    return t


_BB = _bb_templates()


def _layers(polys: np.ndarray, min_area: float) -> np.ndarray:
    """Greedy colouring of polygons so that no two overlapping ones share a layer.

    ``cv2.fillPoly`` fills with the even-odd rule, so overlapping polygons in one call cancel out.
    """
    n = len(polys)
    layer = np.zeros(n, dtype=np.int32)
    if n < 2:
        return layer
    tree = shapely.STRtree(polys)
    i, j = tree.query(polys, predicate="intersects")
    m = i < j
    i, j = i[m], j[m]
    if len(i) == 0:
        return layer
    area = shapely.area(shapely.intersection(polys[i], polys[j]))
    m = area > min_area
    nbrs: dict[int, list[int]] = defaultdict(list)
    for a, b in zip(i[m].tolist(), j[m].tolist(), strict=True):
        nbrs[a].append(b)
        nbrs[b].append(a)
    for k in sorted(nbrs):
        used = {int(layer[o]) for o in nbrs[k] if o < k}
        lv = 0
        while lv in used:
            lv += 1
        layer[k] = lv
    return layer


def _valid_polys(rings_xy: np.ndarray | list[np.ndarray]) -> np.ndarray:
    """Shapely polygons of rings (repaired where self-intersecting) for overlap tests."""
    if isinstance(rings_xy, np.ndarray):
        polys = shapely.polygons(rings_xy)
    else:
        polys = np.array([shapely.Polygon(r) for r in rings_xy], dtype=object)
    bad = ~shapely.is_valid(polys)
    if bad.any():
        polys[bad] = shapely.make_valid(polys[bad])
    return polys
