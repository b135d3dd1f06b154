"""Shape and pose blend shapes (pure array kernels), in the fixed order of
:mod:`posecli.kernels.ordered`."""

from __future__ import annotations

import numpy as np

__all__ = ["blend", "pose_feature"]


def blend(base: np.ndarray, dirs: np.ndarray, coeffs: np.ndarray) -> np.ndarray:
    """``base + dirs . coeffs``, that is
    ``out[..., v, c] = ((dirs[v, c, 0] coeffs[..., 0] + dirs[v, c, 1] coeffs[..., 1]) + ...)
    + base[v, c]``, each product rounded before it is added, the base last (as
    :func:`posecli.kernels.ordered.blend`).

    Used for shape blend shapes (dirs ``(V, 3, S)``, betas) and the folded joint regression
    (``(J, 3, S)``); the forward pass itself runs the same order in
    :func:`posecli.kernels.ordered.blend`.

    base : (N, 3) or (..., N, 3) float;  dirs : (N, 3, K) float;  coeffs : (..., K) float
    -> (..., N, 3) float
    """
    coeffs = np.asarray(coeffs)
    dtype = np.result_type(base, dirs, coeffs)
    out = np.zeros(np.broadcast_shapes(coeffs.shape[:-1] + (1, 1), base.shape), dtype=dtype)
    for k in range(dirs.shape[2]):
        out += coeffs[..., k, None, None] * dirs[:, :, k]
    out += base
    out += 0.0
    return out


def pose_feature(rotations: np.ndarray) -> np.ndarray:
    """``vec(R_j - I, j = 1..J-1)``: the root excluded, each 3x3 row-major, joints in order.

    rotations : (..., J, 3, 3) float  ->  (..., 9 (J - 1)) float
    """
    eye = np.eye(3, dtype=rotations.dtype)
    rel = rotations[..., 1:, :, :] - eye
    return rel.reshape(rotations.shape[:-3] + (-1,))
