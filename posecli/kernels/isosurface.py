"""Marching cubes on a regular grid, in numpy: the zero set of a sampled field as a closed,
consistently wound triangle mesh.

The case table is built from the faces of the cube, not typed in: on each cube face the contour
crosses the edges whose corners differ in sign, and on a face with four crossings (the ambiguous
"checkerboard" face) the inside corners (negative values) are joined, a rule that depends on the
face alone, so both cubes sharing a face cut it the same way. The directed face segments of one
cube chain into loops; each loop becomes a triangle fan, or a star around its centroid when the
cube has an ambiguous face (so that no fan edge can be shared by the neighbour's fan). Every mesh
edge therefore lies in exactly two triangles with opposite directions: for a field that is
positive on the grid's boundary the surface is a closed 2-manifold, wound counter-clockwise seen
from the positive side (normals point from negative, inside, to positive, outside).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

__all__ = ["marching_cubes"]

# Corner c of a cube is at offset (c & 1, c >> 1 & 1, c >> 2 & 1).
_CORNERS = np.array([[c & 1, c >> 1 & 1, c >> 2 & 1] for c in range(8)])
# Edge e joins corners a < b differing along one axis: (a, b, axis).
_EDGES = [(a, a | 1 << axis, axis) for axis in range(3) for a in range(8) if not a >> axis & 1]
_EDGE_OF = {(a, b): e for e, (a, b, _) in enumerate(_EDGES)}


def _faces() -> list[list[int]]:
    """The six cube faces as corner lists, counter-clockwise seen from outside the cube."""
    faces = []
    for axis in range(3):
        u, v = (axis + 1) % 3, (axis + 2) % 3  # (u, v, axis) right-handed
        for side in (0, 1):
            square = [(0, 0), (1, 0), (1, 1), (0, 1)]
            if side == 0:  # seen from -axis: reverse the turn
                square = [(0, 0), (0, 1), (1, 1), (1, 0)]
            faces.append([side << axis | a << u | b << v for a, b in square])
    return faces


@lru_cache(maxsize=1)
def _table() -> list[tuple[np.ndarray, int]]:
    """Per sign pattern (bit c set: corner c inside): triangles as (T, 3) slots, where a slot
    below 12 is a cube edge and 12 + k is the centroid of the k-th loop listed beside them
    (each loop a list of cube edges)."""
    faces = []  # (corners, the edge from each corner to the next)
    for corners in _faces():
        pairs = [(corners[i], corners[(i + 1) % 4]) for i in range(4)]
        faces.append((corners, [_EDGE_OF[min(p), max(p)] for p in pairs]))
    table = []
    for config in range(256):
        inside = [bool(config >> c & 1) for c in range(8)]
        succ, ambiguous = {}, False
        for corners, edges in faces:
            cross = [i for i in range(4) if inside[corners[i]] != inside[corners[(i + 1) % 4]]]
            ambiguous |= len(cross) == 4
            for i in cross:
                if inside[corners[i]]:  # leaving the inside: on to the next entry
                    j = next(k for k in (i + 1, i + 2, i + 3) if k % 4 in cross
                             and not inside[corners[k % 4]]) % 4
                    succ[edges[i]] = edges[j]
        loops, seen = [], set()
        for start in succ:
            if start in seen:
                continue
            loop, e = [], start
            while e not in seen:
                seen.add(e)
                loop.append(e)
                e = succ[e]
            loops.append(loop)
        tris, centroids = [], []
        for loop in loops:
            if len(loop) == 3 or not ambiguous:
                tris += [(loop[0], loop[k], loop[k + 1]) for k in range(1, len(loop) - 1)]
            else:
                c = 12 + len(centroids)
                centroids.append(loop)
                tris += [(loop[k], loop[(k + 1) % len(loop)], c) for k in range(len(loop))]
        # Loops run with the inside on their left seen from outside the cube: reversed, the
        # triangles turn counter-clockwise seen from the outside of the surface.
        table.append((np.array(tris, dtype=np.int64).reshape(-1, 3)[:, ::-1], centroids))
    return table


def marching_cubes(values: np.ndarray, origin: np.ndarray, spacing: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
    """The surface ``values == 0`` of a field sampled on a grid.

    values : (NX, NY, NZ) float, negative inside; sample (i, j, k) lies at
        ``origin + (i, j, k) * spacing`` (metres). Exact zeros count as outside.
    -> vertices (V, 3) float, faces (F, 3) int64, counter-clockwise seen from outside
    """
    values = np.asarray(values, dtype=np.float64)
    shape = np.array(values.shape)
    inside = values < 0
    flat_in = inside.ravel()
    strides = np.array([shape[1] * shape[2], shape[2], 1])
    # Crossing grid edges -> vertex ids; edge id = 3 * (flat index of its lower end) + axis.
    lower, upper, axis_of = [], [], []
    for axis in range(3):
        cut = [slice(None)] * 3
        cut[axis] = slice(0, -1)
        idx = np.arange(values.size).reshape(values.shape)[tuple(cut)].ravel()
        hit = flat_in[idx] != flat_in[idx + strides[axis]]
        lower.append(idx[hit])
        upper.append(idx[hit] + strides[axis])
        axis_of.append(np.full(hit.sum(), axis))
    lower, upper, axis_of = map(np.concatenate, (lower, upper, axis_of))
    vertex_of = np.full(3 * values.size, -1, dtype=np.int64)
    vertex_of[3 * lower + axis_of] = np.arange(len(lower))
    f0, f1 = values.ravel()[lower], values.ravel()[upper]
    t = np.clip(f0 / (f0 - f1), 0.02, 0.98)
    p0 = np.stack(np.unravel_index(lower, values.shape), axis=1).astype(np.float64)
    p0[np.arange(len(lower)), axis_of] += t
    vertices = [origin + p0 * spacing]

    # Cubes by sign pattern.
    base = np.arange(values.size).reshape(values.shape)[:-1, :-1, :-1].ravel()
    offsets = _CORNERS @ strides
    config = np.zeros(len(base), dtype=np.int64)
    for c in range(8):
        config |= flat_in[base + offsets[c]].astype(np.int64) << c
    mixed = (config > 0) & (config < 255)
    base, config = base[mixed], config[mixed]
    edge_ids = np.stack([3 * (base + offsets[a]) + axis for a, _, axis in _EDGES], axis=1)
    cube_vertices = vertex_of[edge_ids]  # (C, 12), -1 where the edge is not crossed

    table = _table()
    faces, count = [], len(lower)
    order = np.argsort(config, kind="stable")
    ordered = config[order]
    starts = np.flatnonzero(np.r_[True, ordered[1:] != ordered[:-1]])
    configs = ordered[starts]
    for cfg, lo, hi in zip(configs, starts, [*starts[1:], len(order)], strict=True):
        tris, centroids = table[cfg]
        cubes = order[lo:hi]
        slots = cube_vertices[cubes]
        if centroids:
            extra = []
            for loop in centroids:
                extra.append(np.arange(count, count + len(cubes)))
                vertices.append(vertices[0][slots[:, loop]].mean(axis=1))
                count += len(cubes)
            slots = np.concatenate([slots, np.stack(extra, axis=1)], axis=1)
        faces.append(slots[:, tris].reshape(-1, 3))
    return np.concatenate(vertices), np.concatenate(faces)
