"""Dual-quaternion skinning (Kavan, Collins, Zara and O'Sullivan 2007/2008), pure array kernels.

Conventions: quaternions are scalar first, ``(w, x, y, z)``; a unit dual quaternion is the
8-vector ``[real | dual]`` with ``real = q`` (the rotation) and ``dual = (0, t) q / 2`` (``t`` the
translation), so it maps a point ``p`` to ``R(q) p + t``.

Per vertex ``v`` with weights ``w_vj`` and main (largest-weight, first on ties) influence
``m(v)``:

1. each joint's rigid skinning transform ``A_j = G_j [I | -J_j]`` becomes a unit dual
   quaternion ``d_j``;
2. ``s_vj = sign(real(d_j) . real(d_m(v)))`` (+1 for 0) puts every influence in the hemisphere
   of the main one, and ``b_v = sum_j w_vj s_vj d_j``;
3. ``b_v / |real(b_v)|`` is applied to the posed (corrected) rest vertex.

Vertices are grouped by their main influence (:class:`InfluenceGroups`): within a group the
signs depend on the frame and the joint only, so step 2 is one small matrix product per group
over the group's joints, not a dense product over all joints.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from posecli.kernels.rotations import matrix_to_quat

__all__ = ["InfluenceGroups", "apply_dual_quats", "blend_quats", "gather_sorted",
           "grouped_product", "influence_groups", "scatter_sorted",
           "rigid_to_dual_quat", "rotate_rows"]

# Bytes of blended quaternions made and used at once (a few frames of a whole mesh): the
# element-wise steps then run on data still in cache.
_BLOCK_BYTES = 4 << 20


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
    v = q[..., 1:]
    out[..., 4] = -0.5 * np.sum(t * v, axis=-1)
    out[..., 5:] = 0.5 * (q[..., :1] * t + np.cross(t, v))
    return out


@dataclass(frozen=True, eq=False)
class InfluenceGroups:
    """Vertices sorted by main influence, and each group's joints and weights.

    order : (V,) vertex of each sorted position;  inverse : (V,) sorted position of each vertex
    mains : (G,) main joint of each group
    starts : (G + 1,) sorted positions where the groups start (and the end)
    pair_main, pair_joint : (K,) a group's main joint and one of its joints, group by group
    pair_starts : (G + 1,) where each group's pairs start in those arrays
    weights : G arrays (k_g, n_g), weight of the group's pair joints for its vertices
    """

    order: np.ndarray
    inverse: np.ndarray
    mains: np.ndarray
    starts: np.ndarray
    pair_main: np.ndarray
    pair_joint: np.ndarray
    pair_starts: np.ndarray
    weights: tuple[np.ndarray, ...]


def influence_groups(weights: np.ndarray) -> InfluenceGroups:
    """The groups of ``weights : (V, J)`` (non-negative) for :func:`blend_quats`."""
    w = np.asarray(weights)
    main = np.argmax(w, axis=1)
    order = np.argsort(main, kind="stable")
    mains, starts = np.unique(main[order], return_index=True)
    starts = np.append(starts, len(order))
    pair_main, pair_joint, pair_starts, blocks = [], [], [0], []
    for g, m in enumerate(mains.tolist()):
        rows = w[order[starts[g]:starts[g + 1]]]
        joints = np.flatnonzero(np.any(rows != 0, axis=0))
        pair_main.extend([m] * len(joints))
        pair_joint.extend(joints.tolist())
        pair_starts.append(len(pair_joint))
        blocks.append(np.ascontiguousarray(rows[:, joints].T))
    return InfluenceGroups(order=order, inverse=np.argsort(order), mains=mains, starts=starts,
                           pair_main=np.array(pair_main, dtype=np.int64),
                           pair_joint=np.array(pair_joint, dtype=np.int64),
                           pair_starts=np.array(pair_starts, dtype=np.int64),
                           weights=tuple(blocks))


def blend_quats(quats: np.ndarray, groups: InfluenceGroups, out: np.ndarray) -> np.ndarray:
    """Hemisphere-aligned weighted sums of per-joint (dual) quaternions, in sorted vertex order.

    ``out[b, c, i] = sum_j w_vj s_bvj quats[b, j, c]`` for the vertex ``v = order[i]``, with
    ``s_bvj`` the sign of ``quats[b, j, :4] . quats[b, m(v), :4]`` (+1 for 0).

    quats : (B, J, C) float, C = 4 (quaternions) or 8 (dual quaternions), real part first
    out : (B, C, V) float, written and returned
    """
    real = quats[..., :4]
    # dots[b, k] = sum_c real[b, main_k, c] real[b, joint_k, c]
    dots = np.einsum("bkc,bkc->bk", real[:, groups.pair_main], real[:, groups.pair_joint])
    flipped = quats[:, groups.pair_joint] * np.where(dots < 0, -1, 1).astype(quats.dtype)[..., None]
    rows = np.ascontiguousarray(flipped.transpose(0, 2, 1))  # (B, C, K)
    return grouped_product(rows, groups, groups.weights, out)


def grouped_product(rows: np.ndarray, groups: InfluenceGroups, blocks: tuple[np.ndarray, ...],
                    out: np.ndarray) -> np.ndarray:
    """Group by group, ``out[:, :, group's vertices] = rows[:, :, group's pairs] @ block``.

    rows : (B, C, m K) float, ``m`` columns per pair, pair by pair
    blocks : G arrays (m k_g, n_g);  out : (B, C, V) float in sorted vertex order, returned
    """
    m = rows.shape[2] // max(1, len(groups.pair_joint))
    ps, vs = m * groups.pair_starts, groups.starts
    for g, block in enumerate(blocks):
        np.matmul(rows[:, :, ps[g]:ps[g + 1]], block, out=out[:, :, vs[g]:vs[g + 1]])
    return out


def gather_sorted(points: np.ndarray, groups: InfluenceGroups, out: np.ndarray) -> np.ndarray:
    """``points (B, 3, V)`` in sorted vertex order, into ``out``."""
    return np.take(points, groups.order, axis=2, out=out, mode="clip")


def scatter_sorted(moved: np.ndarray, groups: InfluenceGroups, out: np.ndarray) -> None:
    """``out[b, v, c] = moved[b, c, inverse[v]]``: sorted rows (B, 3, V) back to vertex order
    in ``out (B, V, 3)`` (may be a strided view)."""
    np.take(moved.transpose(0, 2, 1), groups.inverse, axis=1, out=out, mode="clip")


def _cross(a: tuple, b: tuple) -> tuple:
    ax, ay, az = a
    bx, by, bz = b
    return ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx


def rotate_rows(real: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotations of unnormalised quaternions applied to points, by coordinate rows.

    real : (B, 4, V) float ``(w, x, y, z)``, non-zero;  points : (B, 3, V) float
    -> (rotated - points) (B, 3, V), and ``2 / |real|^2`` (B, V)
    ``R(q / |q|) p = p + 2 v x (v x p + w p) / |q|^2`` with ``q = (w, v)``.
    """
    w, v = real[:, 0], (real[:, 1], real[:, 2], real[:, 3])
    scale = 2.0 / np.einsum("bcv,bcv->bv", real, real)
    p = (points[:, 0], points[:, 1], points[:, 2])
    c = tuple(x + w * pc for x, pc in zip(_cross(v, p), p, strict=True))
    e = _cross(v, c)
    return np.stack([x * scale for x in e], axis=1), scale


def apply_dual_quats(blended: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Blended dual quaternions (normalised here by their real parts' norms) applied to points.

    blended : (B, 8, V) float;  points : (B, 3, V) float  ->  (B, 3, V) float
    ``t = 2 (w d_v - d_w v + v x d_v) / |q|^2`` with real ``q = (w, v)`` and dual ``(d_w, d_v)``.
    """
    moved, scale = rotate_rows(blended[:, :4], points)
    w, v = blended[:, 0], (blended[:, 1], blended[:, 2], blended[:, 3])
    dw, dv = blended[:, 4], (blended[:, 5], blended[:, 6], blended[:, 7])
    cross = _cross(v, dv)
    for c in range(3):
        moved[:, c] += (w * dv[c] - dw * v[c] + cross[c]) * scale
    moved += points
    return moved


class DualQuatSkinner:
    """The ``skinner`` of :func:`posecli.kernels.forward.pose_frames` for DQS.

    weights_t : (J, V) float skinning weights in the plan's joint order (the plan's
    ``weights_t`` without its row of ones)
    """

    channels = 8

    def __init__(self, weights_t: np.ndarray) -> None:
        self.weights_t = weights_t
        self._groups: dict[tuple[int, int], InfluenceGroups] = {}

    def groups(self, v0: int, v1: int) -> InfluenceGroups:
        """Groups of the vertex tile ``v0:v1`` (cached: tiles repeat from chunk to chunk)."""
        key = (v0, v1)
        if key not in self._groups:
            self._groups[key] = influence_groups(self.weights_t[:, v0:v1].T)
        return self._groups[key]

    def __call__(self, skin: np.ndarray, posed: np.ndarray, v0: int, v1: int,
                 transl: np.ndarray | None, out: np.ndarray, shape_coeffs: np.ndarray) -> None:
        """skin : (n, J, 4, 4) ``A_j`` (no translation);  posed : (n, 3, w) posed rest vertices
        of the tile;  transl : (n, 3) or None;  out : (n, w, 3) the tile's output vertices."""
        groups = self.groups(v0, v1)
        dq = rigid_to_dual_quat(skin).astype(posed.dtype, copy=False)
        n, _, width = posed.shape
        step = max(1, _BLOCK_BYTES // (self.channels * width * posed.dtype.itemsize))
        blended = np.empty((min(step, n), self.channels, width), dtype=posed.dtype)
        points = np.empty((min(step, n), 3, width), dtype=posed.dtype)
        for b0 in range(0, n, step):
            b1 = min(b0 + step, n)
            part = blend_quats(dq[b0:b1], groups, blended[:b1 - b0])
            moved = apply_dual_quats(part, gather_sorted(posed[b0:b1], groups, points[:b1 - b0]))
            if transl is not None:
                moved += transl[b0:b1, :, None]
            scatter_sorted(moved, groups, out[b0:b1])
