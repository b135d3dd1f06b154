"""Linear blend skinning (pure array kernel)."""

from __future__ import annotations

import numpy as np

__all__ = ["apply_blended", "blend_transforms"]


def blend_transforms(rows: np.ndarray, weights_t: np.ndarray, out: np.ndarray) -> np.ndarray:
    """Per-vertex blended transforms ``T_v = sum_j w_vj A_j`` for a chunk of poses, as one GEMM
    over all joints and poses, laid out entry-major so each entry is a contiguous row of V.

    ``out[b, r, v] = sum_j rows[b, r, j] weights_t[j, v]``

    rows : (B, 12, J) float, entry ``r = 4 c + d`` of ``A_j``;  weights_t : (J, V) float
    out : (B, 12, V) float, written and returned
    """
    b, r, j = rows.shape
    np.matmul(rows.reshape(b * r, j), weights_t, out=out.reshape(b * r, -1))
    return out


def apply_blended(blended: np.ndarray, points: np.ndarray, out: np.ndarray) -> None:
    """``out[b, v, c] = sum_d T[b, c, d, v] p[b, d, v] + T[b, c, 3, v]``: each vertex moved by its
    own blended 3x4 transform, as two whole-array operations on coordinate rows (no per-vertex
    3x4 products).

    blended : (B, 12, V) float from :func:`blend_transforms`;  points : (B, 3, V) float
    out : (B, V, 3) float, may be a strided view (the caller's output array)
    """
    b, _, n = blended.shape
    t = blended.reshape(b, 3, 4, n)
    # rot[b, c, v] = sum_d T[b, c, d, v] p[b, d, v], contiguous, so that the strided write to
    # ``out`` is a single pass.
    rot = np.empty((b, 3, n), dtype=np.result_type(blended, points))
    np.einsum("bcdv,bdv->bcv", t[:, :, :3], points, out=rot)
    np.add(rot, t[:, :, 3], out=out.transpose(0, 2, 1))
