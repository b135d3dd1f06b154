"""Skinning with optimised centres of rotation (Le and Hodgins, SIGGRAPH 2016), pure array kernels.

Centres (once per model, :func:`cor_centers`): for vertex ``i`` with weights ``w_i``,

    p*_i = sum_t s(w_i, w_t) a_t c_t / sum_t s(w_i, w_t) a_t

over the triangles ``t`` (area ``a_t``, centroid ``c_t``, weights ``w_t`` the mean of its three
vertices'), with the similarity

    s(w_p, w_v) = sum_{j != k} w_pj w_pk w_vj w_vk exp(-(w_pj w_vk - w_pk w_vj)^2 / sigma^2).

A term needs both ``j`` and ``k`` among the influences of the vertex and of the triangle, so the
sum runs joint pair by joint pair over only the vertices and triangles holding both (the terms
are symmetric in ``j, k``: twice the sum over ``j < k``). A vertex whose sum is zero (a single
influence) keeps its rest position as its centre: bound to one joint, any centre skins it
rigidly, exactly as LBS does.

Per frame (:class:`CentreSkinner`): ``R_i`` is the rotation of the normalised, hemisphere-aligned
quaternion blend of the joint rotations (as in DQS), and ``v_i' = R_i (v_i - p*_i) + LBS(p*_i)``,
i.e. ``t_i = LBS(p*_i) - R_i p*_i``. ``LBS(p*_i) = sum_{j, d} A_j[c, d] M[4 j + d, i]`` with
``M[4 j + d, i] = w_ij [p*_i; 1]_d`` is a matrix product with a basis made once (per group of
vertices with one main influence, over the group's joints only, see
:class:`posecli.kernels.dqs.InfluenceGroups`).

With shape coefficients the centres move with the joints: ``p*_i(betas) = p*_i + sum_j w_ij
(J_j(betas) - J_j(0))``, which keeps a centre at its place relative to the bones it lies between
(the paper computes the centres for one rest mesh).
"""

from __future__ import annotations

import numpy as np

from posecli.kernels.dqs import (
    InfluenceGroups,
    blend_quats,
    gather_sorted,
    grouped_product,
    influence_groups,
    rotate_rows,
    scatter_sorted,
)
from posecli.kernels.rotations import matrix_to_quat

__all__ = ["SIGMA", "CentreSkinner", "cor_centers", "cor_work"]

SIGMA = 0.1  # the paper's kernel width
# Vertex-triangle cells evaluated at once while computing the centres.
_CELLS = 1 << 21
_BLOCK_BYTES = 4 << 20
# A similarity sum below this (relative to a vertex's own best possible) counts as zero.
_EMPTY = 1e-12


def _pairs(weights: np.ndarray) -> dict[tuple[int, int], None]:
    """The joint pairs ``j < k`` that some row of ``weights`` holds both of."""
    pairs: dict[tuple[int, int], None] = {}
    for row in np.unique(weights != 0, axis=0):
        joints = np.flatnonzero(row).tolist()
        for a, j in enumerate(joints):
            for k in joints[a + 1:]:
                pairs[(j, k)] = None
    return pairs


def cor_work(weights: np.ndarray, faces: np.ndarray) -> int:
    """Vertex-triangle terms :func:`cor_centers` evaluates (its cost)."""
    tri_w = weights[faces].mean(axis=1)
    total = 0
    for j, k in _pairs(weights):
        total += int(np.count_nonzero((weights[:, j] > 0) & (weights[:, k] > 0))
                     * np.count_nonzero((tri_w[:, j] > 0) & (tri_w[:, k] > 0)))
    return total


def cor_centers(vertices: np.ndarray, faces: np.ndarray, weights: np.ndarray, *,
                sigma: float = SIGMA) -> np.ndarray:
    """Optimised centres of rotation, computed in float64.

    vertices : (V, 3) rest mesh, metres;  faces : (F, 3) int;  weights : (V, J), rows sum to 1
    -> (V, 3) float64 centres (a vertex with no similar triangle keeps its rest position)
    """
    v = np.asarray(vertices, dtype=np.float64)
    w = np.asarray(weights, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    corners = v[f]
    area = 0.5 * np.linalg.norm(np.cross(corners[:, 1] - corners[:, 0],
                                         corners[:, 2] - corners[:, 0]), axis=1)
    centroid = corners.mean(axis=1)
    tri_w = w[f].mean(axis=1)  # (F, J)
    num = np.zeros((len(v), 3))
    den = np.zeros(len(v))
    inv = 1.0 / (sigma * sigma)
    for j, k in _pairs(w):
        verts = np.flatnonzero((w[:, j] > 0) & (w[:, k] > 0))
        tris = np.flatnonzero((tri_w[:, j] > 0) & (tri_w[:, k] > 0))
        if not len(verts) or not len(tris):
            continue
        tj, tk = tri_w[tris, j], tri_w[tris, k]
        scale = 2.0 * tj * tk * area[tris]  # both orders (j, k) and (k, j)
        weighted = scale[:, None] * centroid[tris]  # (T, 3)
        step = max(1, _CELLS // len(tris))
        for s0 in range(0, len(verts), step):
            idx = verts[s0:s0 + step]
            pj, pk = w[idx, j][:, None], w[idx, k][:, None]
            # sim[p, t] = w_pj w_pk exp(-(w_pj w_tk - w_pk w_tj)^2 / sigma^2) (times scale_t)
            gap = pj * tk - pk * tj
            sim = np.exp(-inv * gap * gap) * (pj * pk)
            den[idx] += sim @ scale
            num[idx] += sim @ weighted
    # Relative to what the vertex's own weights against themselves would give.
    own = (w * w).sum(axis=1) ** 2
    empty = den <= _EMPTY * np.maximum(own, 1e-300) * max(float(area.sum()), 1e-300)
    centres = v.copy()
    full = ~empty
    centres[full] = num[full] / den[full, None]
    return centres


class CentreSkinner:
    """The ``skinner`` of :func:`posecli.kernels.forward.pose_frames` for CoR skinning.

    weights_t : (J, V) float weights in the plan's joint order;  centres : (V, 3) float
    joint_basis : the plan's ``joint_basis`` (rest joints from ``[1, betas]``)
    """

    def __init__(self, weights_t: np.ndarray, centres: np.ndarray,
                 joint_basis: np.ndarray) -> None:
        self.weights_t = weights_t
        self.centres = np.asarray(centres, dtype=weights_t.dtype)
        self.joint_basis = joint_basis
        self._tiles: dict[tuple[int, int], tuple] = {}

    def tile(self, v0: int, v1: int) -> tuple[InfluenceGroups, np.ndarray, tuple]:
        """Groups, sorted centres (3, n) and per group the basis (4 k_g, n_g) of a vertex tile:
        ``basis[4 a + d, i] = w_ia [p*_i; 1]_d`` over the group's joints ``a``."""
        key = (v0, v1)
        if key not in self._tiles:
            groups = influence_groups(self.weights_t[:, v0:v1].T)
            centres = np.ascontiguousarray(self.centres[v0:v1][groups.order].T)  # (3, n)
            homo = np.concatenate([centres, np.ones((1, centres.shape[1]), centres.dtype)])
            bases = []
            for g, block in enumerate(groups.weights):
                part = homo[:, groups.starts[g]:groups.starts[g + 1]]
                bases.append(np.ascontiguousarray(
                    (block[:, None, :] * part[None]).reshape(4 * block.shape[0], -1)))
            self._tiles[key] = (groups, centres, tuple(bases))
        return self._tiles[key]

    def __call__(self, skin: np.ndarray, posed: np.ndarray, v0: int, v1: int,
                 transl: np.ndarray | None, out: np.ndarray, shape_coeffs: np.ndarray) -> None:
        """As :class:`posecli.kernels.dqs.DualQuatSkinner`."""
        groups, centres, bases = self.tile(v0, v1)
        dt = posed.dtype
        n_j = skin.shape[1]
        quats = matrix_to_quat(skin[:, :, :3, :3], scalar_first=True).astype(dt, copy=False)
        # rows[b, c, 4 p + d] = A[b, joint_p, c, d] over the groups' pairs
        pairs = skin[:, groups.pair_joint, :3, :]  # (n, K, 3, 4)
        rows = np.ascontiguousarray(pairs.transpose(0, 2, 1, 3)).reshape(
            skin.shape[0], 3, 4 * len(groups.pair_joint))
        shift = None
        if shape_coeffs.shape[1] > 1 and np.any(shape_coeffs[:, 1:]):
            # moved[b, j, c] = J_j(betas) - J_j(0); shift[b, c, i] = sum_j w_ij moved[b, j, c]
            rest = shape_coeffs[:, 1:] @ self.joint_basis[1:shape_coeffs.shape[1], :3 * n_j]
            ws = self.weights_t[:, v0:v1][:, groups.order]
            shift = np.matmul(rest.reshape(-1, n_j, 3).transpose(0, 2, 1), ws)
            # rows12[b, 4 c + d, p] = A[b, joint_p, c, d]
            rows12 = np.ascontiguousarray(pairs.reshape(skin.shape[0], -1, 12).transpose(0, 2, 1))
        n, _, width = posed.shape
        step = max(1, _BLOCK_BYTES // (16 * width * dt.itemsize))
        real = np.empty((min(step, n), 4, width), dtype=dt)
        lbs = np.empty((min(step, n), 3 if shift is None else 12, width), dtype=dt)
        points = np.empty((min(step, n), 3, width), dtype=dt)
        for b0 in range(0, n, step):
            b1 = min(b0 + step, n)
            part = blend_quats(quats[b0:b1], groups, real[:b1 - b0])
            if shift is None:
                centre = centres
                lbs_centre = grouped_product(rows[b0:b1], groups, bases, lbs[:b1 - b0])
            else:
                centre = centres + shift[b0:b1]
                blended = grouped_product(rows12[b0:b1], groups, groups.weights, lbs[:b1 - b0])
                # lbs_centre[b, c, i] = sum_d T[b, c, d, i] [p*_i; 1]_d
                t = blended.reshape(b1 - b0, 3, 4, width)
                lbs_centre = np.einsum("bcdi,bdi->bci", t[:, :, :3], centre) + t[:, :, 3]
            local = gather_sorted(posed[b0:b1], groups, points[:b1 - b0])
            local -= centre
            moved, _ = rotate_rows(part, local)
            moved += local
            moved += lbs_centre
            if transl is not None:
                moved += transl[b0:b1, :, None]
            scatter_sorted(moved, groups, out[b0:b1])
