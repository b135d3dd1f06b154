"""Shape and pose blend shapes (pure array kernels)."""

from __future__ import annotations

import numpy as np

__all__ = ["blend", "coefficient_basis", "pose_feature"]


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


def coefficient_basis(v_template: np.ndarray, shapedirs: np.ndarray, posedirs: np.ndarray,
                      ) -> np.ndarray:
    """Pose correctives, template and shape blend shapes stacked into one matrix, so that the
    rest-pose mesh with both blend shapes is a single product with one coefficient vector:
    ``v_posed[..., c, v] = sum_q coeffs[..., q] basis[q, c V + v]`` with
    ``coeffs = [pose_feature (P), 1, betas (S)]``.

    Rows are ordered so that the products with no pose (rows ``P:``) or with no betas (rows
    ``:P + 1``) use a contiguous block. Coordinates are the slow column index (``c V + v``), so
    each coordinate of the result is a contiguous row of V values.

    v_template : (V, 3);  shapedirs : (V, 3, S);  posedirs : (V, 3, P)  ->  (P + 1 + S, 3 V)
    """
    n = v_template.shape[0]
    p, s = posedirs.shape[2], shapedirs.shape[2]
    basis = np.empty((p + 1 + s, 3, n), dtype=np.result_type(v_template, shapedirs, posedirs))
    basis[:p] = posedirs.transpose(2, 1, 0)
    basis[p] = v_template.T
    basis[p + 1:] = shapedirs.transpose(2, 1, 0)
    return basis.reshape(p + 1 + s, 3 * n)
