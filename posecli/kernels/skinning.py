"""Linear blend skinning (pure array kernel)."""

from __future__ import annotations

import numpy as np

__all__ = ["apply_blended", "blend_transforms"]

# Products with at most this many rows are cut into column tiles of at most this many
# multiply-adds (below where OpenBLAS starts threads, about 1e6).
_FEW_ROWS = 24
_SMALL_PRODUCT = 640_000


def blend_transforms(rows: np.ndarray, weights_t: np.ndarray, out: np.ndarray) -> np.ndarray:
    """Per-vertex blended transforms ``T_v = sum_j w_vj A_j`` for a chunk of poses, as one GEMM
    over all joints and poses, laid out entry-major so each entry is a contiguous row of V.

    ``out[b, r, v] = sum_j rows[b, r, j] weights_t[j, v]``

    rows : (B, 12, J) float, entry ``r = 4 c + d`` of ``A_j``;  weights_t : (J, V) float
    out : (B, 12, V) float, written and returned
    """
    b, r, j = rows.shape
    a, o = rows.reshape(b * r, j), out.reshape(b * r, -1)
    n = weights_t.shape[1]
    # For a frame or two the product is small enough that handing it to several BLAS threads
    # costs more than it saves (measured 2.5x slower for one SMPL-sized frame); column tiles
    # under the threading threshold run it on one core instead.
    width = n if b * r > _FEW_ROWS else max(16, _SMALL_PRODUCT // max(1, b * r * j) // 16 * 16)
    for v0 in range(0, n, width):
        np.matmul(a, weights_t[:, v0:v0 + width], out=o[:, v0:v0 + width])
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
    # ``out`` is a single pass. The sum runs over d for each (b, c) with v innermost, whatever
    # the batch, so a vertex's bits do not depend on the frames beside it (tests/test_determinism
    # checks it; summing term by term with ufuncs measured 1.5x slower).
    rot = np.empty((b, 3, n), dtype=np.result_type(blended, points))
    np.einsum("bcdv,bdv->bcv", t[:, :, :3], points, out=rot)
    np.add(rot, t[:, :, 3], out=out.transpose(0, 2, 1))
