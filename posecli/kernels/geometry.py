"""Mesh geometry kernels."""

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
    face_n = np.cross(v1 - v0, v2 - v0)  # length = 2 * area: area weighting for free
    n_verts = vertices.shape[-2]
    # One sparse sum over corners: scatter matrix (V, 3F) times the corners' face normals.
    corners = faces.reshape(-1)
    out = np.zeros(vertices.shape, dtype=np.float64)
    flat = np.repeat(face_n, 3, axis=-2)  # (..., 3F, 3), corner c belongs to face c // 3
    for axis in range(3):
        out[..., axis] = _scatter_sum(corners, flat[..., axis], n_verts)
    norm = np.linalg.norm(out, axis=-1, keepdims=True)
    unit = np.where(norm > 0, out / np.where(norm > 0, norm, 1), [0.0, 1.0, 0.0])
    return unit.astype(vertices.dtype, copy=False)


def _scatter_sum(index: np.ndarray, values: np.ndarray, size: int) -> np.ndarray:
    """``out[..., i] = sum of values[..., k] where index[k] == i``."""
    if values.ndim == 1:
        return np.bincount(index, weights=values, minlength=size)
    flat = values.reshape(-1, values.shape[-1])
    rows = np.stack([np.bincount(index, weights=r, minlength=size) for r in flat])
    return rows.reshape(values.shape[:-1] + (size,))
