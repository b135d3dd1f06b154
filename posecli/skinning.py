"""Linear blend skinning (pure array kernel)."""

from __future__ import annotations

import numpy as np

__all__ = ["apply_blended", "blend_transforms", "linear_blend_skinning"]


def linear_blend_skinning(
    weights: np.ndarray, transforms: np.ndarray, points: np.ndarray,
) -> np.ndarray:
    """``v = sum_j w_vj A_j [p_v; 1]``.

    The per-joint transforms are blended first (one GEMM, ``T_v = sum_j w_vj A_j``), then each
    vertex is moved by its own blended 3x4 transform.

    weights : (V, J) float, rows sum to 1;  transforms : (..., J, 3, 4) float ``A_j``
    points : (..., V, 3) float, rest-pose positions with blend shapes applied
    -> (..., V, 3) float
    """
    j = transforms.shape[-3]
    # T[..., v, r] = sum_j weights[v, j] A[..., j, r] over the 12 entries r of A_j.
    blended = weights @ transforms.reshape(transforms.shape[:-3] + (j, 12))
    blended = blended.reshape(blended.shape[:-1] + (3, 4))
    x, y, z = points[..., 0, None], points[..., 1, None], points[..., 2, None]
    return (blended[..., 0] * x + blended[..., 1] * y + blended[..., 2] * z + blended[..., 3])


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
    own blended 3x4 transform, as a few whole-array operations on coordinate rows (no per-vertex
    3x4 products). ``blended`` is overwritten.

    blended : (B, 12, V) float from :func:`blend_transforms`;  points : (B, 3, V) float
    out : (B, V, 3) float, may be a strided view (the caller's output array)
    """
    b, _, n = blended.shape
    t = blended.reshape(b, 3, 4, n)
    t[:, :, :3, :] *= points[:, None, :, :]
    # Pairwise: (T_c0 x + T_c1 y) + (T_c2 z + T_c3), both pairs in one call.
    pairs = blended.reshape(b, 3, 2, 2, n)
    pairs[:, :, :, 0] += pairs[:, :, :, 1]
    np.add(t[:, :, 0], t[:, :, 2], out=out.transpose(0, 2, 1))
