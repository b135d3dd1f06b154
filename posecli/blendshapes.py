"""Shape and pose blend shapes (pure array kernels)."""

from __future__ import annotations

import numpy as np

__all__ = ["blend", "pose_feature"]


def blend(base: np.ndarray, dirs: np.ndarray, coeffs: np.ndarray) -> np.ndarray:
    """``base + dirs . coeffs``, that is
    ``out[..., v, c] = base[v, c] + sum_k dirs[v, c, k] coeffs[..., k]``.

    Used for shape blend shapes (dirs ``(V, 3, S)``, betas), pose correctives (``(V, 3, P)``, the
    pose feature) and the folded joint regression (``(J, 3, S)``).

    base : (N, 3) or (..., N, 3) float;  dirs : (N, 3, K) float;  coeffs : (..., K) float
    -> (..., N, 3) float
    """
    n, c, k = dirs.shape
    if k == 0:
        return np.broadcast_to(base, coeffs.shape[:-1] + base.shape[-2:]).copy()
    # (..., K) @ (K, N*3): one GEMM over the whole batch.
    flat = coeffs @ dirs.reshape(n * c, k).T
    return base + flat.reshape(coeffs.shape[:-1] + (n, c))


def pose_feature(rotations: np.ndarray) -> np.ndarray:
    """``vec(R_j - I, j = 1..J-1)``: the root excluded, each 3x3 row-major, joints in order.

    rotations : (..., J, 3, 3) float  ->  (..., 9 (J - 1)) float
    """
    eye = np.eye(3, dtype=rotations.dtype)
    rel = rotations[..., 1:, :, :] - eye
    return rel.reshape(rotations.shape[:-3] + (-1,))
