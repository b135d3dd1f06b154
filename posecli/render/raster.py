"""A z-buffer triangle rasteriser in numpy: exact per-sample depth order, no painter's sort.

Every triangle's pixel bounding box is expanded into candidate samples with one ``repeat``
(no padding to a common box size), the candidates are tested against the triangle's three edge
functions at once, and the nearest fragment per sample wins through ``np.minimum.at`` on the
depth buffer. Work is done in chunks of triangles whose candidate count is bounded, so memory
stays bounded for any mesh and image size.

Screen coordinates are pixels with the origin at the top-left corner of the image, x right and
y down; the centre of pixel (i, j) (column, row) is (i + 0.5, j + 0.5).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Fragments", "rasterise"]

CHUNK_CANDIDATES = 1 << 21  # candidate samples tested at once: ~50 MB of temporaries
EDGE_EPS = 1e-5  # a sample on a shared edge is kept by both triangles (no cracks)


@dataclass(frozen=True)
class Fragments:
    """The nearest surface at every sample of a ``height`` x ``width`` grid.

    face : (H, W) int32 triangle index, -1 where nothing is drawn
    bary12 : (H, W, 2) float32 barycentric weights of the triangle's corners 1 and 2 (corner
    0 has the rest)
    depth : (H, W) float32 interpolated depth key (inf where empty; smaller is nearer)
    """

    face: np.ndarray
    bary12: np.ndarray
    depth: np.ndarray

    @property
    def covered(self) -> np.ndarray:
        return self.face >= 0


def rasterise(xy: np.ndarray, depth: np.ndarray, faces: np.ndarray, width: int, height: int,
              *, cull: bool = True) -> Fragments:
    """Draw triangles with a depth test.

    xy : (V, 2) float screen positions in pixels;  depth : (V,) float depth key, linear in
    screen space (camera depth for orthographic views, -1/depth for perspective ones), smaller
    is nearer;  faces : (F, 3) int;  cull : drop triangles whose corners run clockwise on the
    screen as seen (counter-clockwise from outside means front-facing)
    """
    xy = np.asarray(xy, dtype=np.float64)
    p0, p1, p2 = xy[faces[:, 0]], xy[faces[:, 1]], xy[faces[:, 2]]
    # Twice the signed area; with y down, a triangle counter-clockwise as seen has area < 0.
    area = ((p1[:, 0] - p0[:, 0]) * (p2[:, 1] - p0[:, 1])
            - (p1[:, 1] - p0[:, 1]) * (p2[:, 0] - p0[:, 0]))
    keep = area < -1e-12 if cull else np.abs(area) > 1e-12
    finite = np.isfinite(xy).all(axis=1)[faces].all(axis=1) & np.isfinite(depth)[faces].all(axis=1)
    lo = np.floor(np.minimum(np.minimum(p0, p1), p2) - 0.5) + 1  # first centre >= min
    hi = np.floor(np.maximum(np.maximum(p0, p1), p2) - 0.5)      # last centre <= max
    lo = np.maximum(lo, 0)
    hi = np.minimum(hi, [width - 1, height - 1])
    keep &= finite & (hi[:, 0] >= lo[:, 0]) & (hi[:, 1] >= lo[:, 1])
    tri = np.flatnonzero(keep)

    size = width * height
    zbuf = np.full(size, np.inf, dtype=np.float32)
    face_buf = np.full(size, -1, dtype=np.int32)
    bary_buf = np.zeros((size, 2), dtype=np.float32)
    if tri.size:
        _draw(tri, p0, p1, p2, area, lo.astype(np.int64), hi.astype(np.int64),
              np.asarray(depth, dtype=np.float64)[faces], width, zbuf, face_buf, bary_buf)
    return Fragments(face_buf.reshape(height, width), bary_buf.reshape(height, width, 2),
                     zbuf.reshape(height, width))


SIDES = np.array([1, 2, 3, 4, 6, 8, 12, 16])  # box sides of the groups; larger: powers of 2


def _bucket(n: np.ndarray) -> np.ndarray:
    """Box sides rounded up to a few sizes (a factor of at most 1.5 up to 16, then 2), so
    that a mesh's triangles fall into few groups."""
    small = SIDES[np.minimum(np.searchsorted(SIDES, n), len(SIDES) - 1)]
    big = 2 ** np.ceil(np.log2(np.maximum(n, 1)))
    return np.where(n <= SIDES[-1], small, big).astype(np.int64)


def _draw(tri, p0, p1, p2, area, lo, hi, corner_depth, width, zbuf, face_buf, bary_buf) -> None:
    # Barycentrics as affine functions of the sample position: b_k = a_k x + c_k y + e_k,
    # b1 from the edge (p2 -> p0), b2 from the edge (p0 -> p1), both over twice the area.
    inv = 1.0 / area[tri]
    q0, q1, q2 = p0[tri], p1[tri], p2[tri]
    a1, c1 = (q2[:, 1] - q0[:, 1]) * inv, (q0[:, 0] - q2[:, 0]) * inv
    a2, c2 = (q0[:, 1] - q1[:, 1]) * inv, (q1[:, 0] - q0[:, 0]) * inv
    x0, y0 = lo[tri, 0], lo[tri, 1]
    w, h = hi[tri, 0] - x0 + 1, hi[tri, 1] - y0 + 1
    # b_k at the first sample centre of the box; steps of a_k per column, c_k per row
    base1 = a1 * (x0 + 0.5 - q0[:, 0]) + c1 * (y0 + 0.5 - q0[:, 1])
    base2 = a2 * (x0 + 0.5 - q0[:, 0]) + c2 * (y0 + 0.5 - q0[:, 1])
    d = corner_depth[tri]
    d0, d10, d20 = d[:, 0], d[:, 1] - d[:, 0], d[:, 2] - d[:, 0]
    # Triangles grouped by (rounded) box size: each group is one broadcast (n, rows, cols).
    bw, bh = _bucket(w), _bucket(h)
    key = bh * (int(bw.max()) + 1) + bw
    order = np.argsort(key, kind="stable")
    starts = np.flatnonzero(np.diff(key[order], prepend=-1))
    for first, stop in zip(starts, [*starts[1:], order.size], strict=True):
        cw, ch = int(bw[order[first]]), int(bh[order[first]])
        per = max(1, CHUNK_CANDIDATES // (cw * ch))
        for s in range(first, stop, per):
            _draw_group(order[s:min(stop, s + per)], cw, ch, tri, a1, c1, a2, c2, base1, base2,
                        w, h, x0, y0, d0, d10, d20, width, zbuf, face_buf, bary_buf)


def _draw_group(idx, cw, ch, tri, a1, c1, a2, c2, base1, base2, w, h, x0, y0, d0, d10, d20,
                width, zbuf, face_buf, bary_buf) -> None:
    # float32 from here: values near the box origin, errors ~1e-7, well inside EDGE_EPS
    dx = np.arange(cw, dtype=np.float32)[None, None, :]
    dy = np.arange(ch, dtype=np.float32)[None, :, None]
    col = lambda v: v[idx].astype(np.float32)[:, None, None]  # noqa: E731 - (n, 1, 1)
    b1 = col(base1) + col(a1) * dx + col(c1) * dy
    b2 = col(base2) + col(a2) * dx + col(c2) * dy
    inside = (b1 >= -EDGE_EPS) & (b2 >= -EDGE_EPS) & (b1 + b2 <= 1 + EDGE_EPS)
    if cw * ch > 1:
        inside &= (dx < col(w)) & (dy < col(h))
    t, yi, xi = np.nonzero(inside)
    b1, b2 = b1[inside], b2[inside]
    g = idx[t]
    pix = (y0[g] + yi) * width + (x0[g] + xi)
    # summed in float64 (the corners' keys), kept as float32 like the depth buffer it meets
    z = (d0[g] + b1 * d10[g] + b2 * d20[g]).astype(np.float32)
    np.minimum.at(zbuf, pix, z)
    win = z <= zbuf[pix]
    pix = pix[win]
    face_buf[pix] = tri[g[win]]
    bary_buf[pix, 0] = b1[win]
    bary_buf[pix, 1] = b2[win]
