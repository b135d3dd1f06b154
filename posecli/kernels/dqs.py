"""Dual-quaternion skinning (Kavan, Collins, Zara and O'Sullivan 2007/2008), pure array kernels,
every value in the fixed order of :mod:`posecli.kernels.ordered`.

Conventions: quaternions are scalar first, ``(w, x, y, z)``; a unit dual quaternion is the
8-vector ``[real | dual]`` with ``real = q`` (the rotation) and ``dual = (0, t) q / 2`` (``t`` the
translation), so it maps a point ``p`` to ``R(q) p + t``.

Per vertex ``v`` with influences ``j_1 < j_2 < ...`` (weights ``w_k``) and main (largest-weight,
first on ties) influence ``m(v)``:

1. each joint's rigid skinning transform ``A_j = G_j [I | -J_j]`` (rotation and translation)
   becomes a unit dual quaternion ``d_j``;
2. ``s_k = sign(real(d_{j_k}) . real(d_m))`` (+1 for 0) puts every influence in the hemisphere
   of the main one, and ``b = s_1 w_1 d_{j_1} + s_2 w_2 d_{j_2} + ...`` (in that order);
3. ``b / |real(b)|`` is applied to the posed (corrected) rest vertex.
"""

from __future__ import annotations

import numpy as np

from posecli.kernels.ordered import Influences, compiled_module
from posecli.kernels.rotations import matrix_to_quat

__all__ = ["DualQuatSkinner", "apply_dual_quats", "blend_rows", "main_influence",
           "rigid_to_dual_quat", "rotate"]


def rigid_to_dual_quat(transforms: np.ndarray) -> np.ndarray:
    """Rigid transforms to unit dual quaternions.

    transforms : (..., 3 or 4, 4) float, ``[R | t]`` with R a rotation (no scale)
    -> (..., 8) float ``[w, x, y, z | w, x, y, z]`` of the real (w >= 0) and dual parts
    """
    a = np.asarray(transforms)
    q = matrix_to_quat(a[..., :3, :3], scalar_first=True)
    t = a[..., :3, 3]
    out = np.empty(a.shape[:-2] + (8,), dtype=np.result_type(a.dtype, np.float32))
    out[..., :4] = q
    # dual = (0, t) q / 2 = (-t . v, w t + t x v) / 2 with q = (w, v)
    w, (vx, vy, vz) = q[..., 0], (q[..., 1], q[..., 2], q[..., 3])
    tx, ty, tz = t[..., 0], t[..., 1], t[..., 2]
    out[..., 4] = -0.5 * ((tx * vx + ty * vy) + tz * vz)
    out[..., 5] = 0.5 * (w * tx + (ty * vz - tz * vy))
    out[..., 6] = 0.5 * (w * ty + (tz * vx - tx * vz))
    out[..., 7] = 0.5 * (w * tz + (tx * vy - ty * vx))
    return out


def main_influence(infl: Influences) -> np.ndarray:
    """(V,) the joint of each vertex's largest weight (the first of equal ones)."""
    counts = np.diff(infl.offsets)
    best = np.full(infl.num_vertices, -1.0)
    main = np.zeros(infl.num_vertices, dtype=np.int64)
    for k in range(int(counts.max(initial=0))):
        has = counts > k
        pos = infl.offsets[:-1][has] + k
        w = infl.weights[pos]
        better = w > best[has]
        idx = np.flatnonzero(has)[better]
        best[idx] = w[better]
        main[idx] = infl.joints[pos[better]]
    return main


def blend_rows(rows: np.ndarray, infl: Influences, main: np.ndarray, verts: np.ndarray,
               first: np.ndarray, m: int) -> np.ndarray:
    """``b_v = s_1 w_1 d_{j_1} + ... + s_m w_m d_{j_m}`` for a group of vertices with ``m``
    influences each, ``s_k`` the sign of ``real(d_{j_k}) . real(d_main)`` (+1 for 0).

    rows : (n, J, C) float, C = 4 (quaternions) or 8 (dual quaternions), real part first
    verts, first : (g,) the group's vertices and their first influence's position
    -> (n, g, C) float
    """
    ref = rows[:, main[verts], :4]
    out = None
    for k in range(m):
        pos = first + k
        d = rows[:, infl.joints[pos]]
        dot = ((d[..., 0] * ref[..., 0] + d[..., 1] * ref[..., 1]) + d[..., 2] * ref[..., 2]) \
            + d[..., 3] * ref[..., 3]
        weight = np.where(dot < 0, -infl.weights[pos], infl.weights[pos])
        term = weight[..., None] * d
        out = term if out is None else out + term
    return out


def _cross(a: tuple, b: tuple) -> tuple:
    ax, ay, az = a
    bx, by, bz = b
    return ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx


def rotate(real: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotations of unnormalised quaternions applied to points.

    real : (..., 4) float ``(w, x, y, z)``, non-zero;  points : (..., 3) float
    -> (rotated - points) (..., 3), and ``2 / |real|^2`` (...)
    ``R(q / |q|) p = p + 2 v x (v x p + w p) / |q|^2`` with ``q = (w, v)``.
    """
    w, v = real[..., 0], (real[..., 1], real[..., 2], real[..., 3])
    norm2 = ((w * w + v[0] * v[0]) + v[1] * v[1]) + v[2] * v[2]
    scale = 2.0 / norm2
    p = (points[..., 0], points[..., 1], points[..., 2])
    c = tuple(x + w * pc for x, pc in zip(_cross(v, p), p, strict=True))
    e = _cross(v, c)
    return np.stack([x * scale for x in e], axis=-1), scale


def apply_dual_quats(blended: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Blended dual quaternions (normalised here by their real parts' norms) applied to points.

    blended : (..., 8) float;  points : (..., 3) float  ->  (..., 3) float
    ``R p + t`` with ``t = 2 (w d_v - d_w v + v x d_v) / |q|^2`` for real ``q = (w, v)`` and dual
    ``(d_w, d_v)``, summed as ``(p + (R p - p)) + t``.
    """
    moved, scale = rotate(blended[..., :4], points)
    w, v = blended[..., 0], (blended[..., 1], blended[..., 2], blended[..., 3])
    dw, dv = blended[..., 4], (blended[..., 5], blended[..., 6], blended[..., 7])
    cross = _cross(v, dv)
    out = points + moved
    for c in range(3):
        out[..., c] += ((w * dv[c] - dw * v[c]) + cross[c]) * scale
    return out


class DualQuatSkinner:
    """The ``skinner`` of :func:`posecli.kernels.forward.pose_frames` for DQS.

    infl : the plan's influences (plan joint numbers)
    """

    def __init__(self, infl: Influences) -> None:
        self.infl = infl
        self.main = main_influence(infl)

    def prepare(self, skin: np.ndarray, rest: np.ndarray, dtype: np.dtype) -> np.ndarray:
        """Once per chunk: skin (n, J, 3, 4) ``A_j``, rest (n, J, 3) rest joints (unused)
        -> the joints' unit dual quaternions (n, J, 8)."""
        return np.ascontiguousarray(rigid_to_dual_quat(skin), dtype=dtype)

    def __call__(self, dq: np.ndarray, posed: np.ndarray, transl: np.ndarray | None,
                 out: np.ndarray, v0: int, v1: int) -> None:
        """dq : from :meth:`prepare`;  posed : (n, L) posed rest vertices (x, y, z in turn)
        transl : (n, 3) or None;  out : (n, V, 3), vertices ``v0:v1`` written"""
        infl = self.infl
        module = compiled_module()
        if module is not None:
            n, n_j = dq.shape[:2]
            module.dqs(dq, infl.offsets, infl.joints, infl.weights, self.main, posed,
                       b"" if transl is None else transl, out, n, n_j, infl.num_vertices,
                       posed.shape[1], v0, v1, transl is not None, posed.dtype == np.float64)
            return
        points = posed[:, :3 * infl.num_vertices].reshape(posed.shape[0], -1, 3)
        for m, verts, first in infl.groups:
            keep = (verts >= v0) & (verts < v1)
            verts, first = verts[keep], first[keep]
            if not verts.size:
                continue
            moved = apply_dual_quats(blend_rows(dq, infl, self.main, verts, first, m),
                                     points[:, verts])
            if transl is not None:
                moved += transl[:, None, :]
            moved += 0.0
            out[:, verts] = moved
