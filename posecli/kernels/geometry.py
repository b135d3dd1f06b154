"""Mesh geometry kernels, in the fixed order of :mod:`posecli.kernels.ordered` (the same bits on
every machine)."""

from __future__ import annotations

import numpy as np

__all__ = ["vertex_normals"]


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals (faces counter-clockwise seen from outside).

    vertices : (..., V, 3) float;  faces : (F, 3) int  ->  (..., V, 3) float, unit length
    (a vertex in no face, or only in degenerate faces, gets (0, 1, 0))
    """
    v0 = vertices[..., faces[:, 0], :]
    v1 = vertices[..., faces[:, 1], :]
    v2 = vertices[..., faces[:, 2], :]
    a, b = v1 - v0, v2 - v0
    # a x b, its length twice the area: area weighting for free
    face_n = np.stack([a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
                       a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
                       a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]], axis=-1)
    n_verts = vertices.shape[-2]
    # Each vertex sums its corners' face normals in corner order (np.bincount adds its weights
    # one by one in index order, in float64).
    corners = faces.reshape(-1)
    out = np.zeros(vertices.shape, dtype=np.float64)
    flat = np.repeat(face_n, 3, axis=-2)  # (..., 3F, 3), corner c belongs to face c // 3
    for axis in range(3):
        out[..., axis] = _scatter_sum(corners, flat[..., axis], n_verts)
    norm = np.sqrt((out[..., 0:1] * out[..., 0:1] + out[..., 1:2] * out[..., 1:2])
                   + out[..., 2:3] * out[..., 2:3])
    unit = np.where(norm > 0, out / np.where(norm > 0, norm, 1), [0.0, 1.0, 0.0])
    return unit.astype(vertices.dtype, copy=False) + 0.0


def _scatter_sum(index: np.ndarray, values: np.ndarray, size: int) -> np.ndarray:
    """``out[..., i] = sum of values[..., k] where index[k] == i``."""
    if values.ndim == 1:
        return np.bincount(index, weights=values, minlength=size)
    flat = values.reshape(-1, values.shape[-1])
    rows = np.stack([np.bincount(index, weights=r, minlength=size) for r in flat])
    return rows.reshape(values.shape[:-1] + (size,))
