"""Linear blend skinning (pure array kernel)."""

from __future__ import annotations

import numpy as np

__all__ = ["linear_blend_skinning"]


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
