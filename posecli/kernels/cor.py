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
i.e. ``t_i = LBS(p*_i) - R_i p*_i``. ``LBS(p*_i)`` is the vertex's blended transform
``T_i = w_1 A_{j_1} + ...`` applied to ``p*_i`` in the order of
:func:`posecli.kernels.ordered.lbs`.

With shape coefficients the centres move with the joints: ``p*_i(betas) = p*_i + sum_j w_ij
(J_j(betas) - J_j(0))``, which keeps a centre at its place relative to the bones it lies between
(the paper computes the centres for one rest mesh).

Everything, the centres included, is computed in the fixed order of
:mod:`posecli.kernels.ordered` (pairwise tree sums, its own ``exp``), so the same model gives the
same centres and vertices on every machine.
"""

from __future__ import annotations

import numpy as np

from posecli.kernels.dqs import blend_rows, main_influence, rotate
from posecli.kernels.ordered import Influences, compiled_module, exp, tree_sum
from posecli.kernels.rotations import matrix_to_quat

__all__ = ["SIGMA", "CentreSkinner", "cor_centers", "cor_work"]

SIGMA = 0.1  # the paper's kernel width
# Vertex-triangle cells evaluated at once while computing the centres.
_CELLS = 1 << 19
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


def _corner_mean(values: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """``((a + b) + c) / 3`` over each face's corners.  values : (V, ...) -> (F, ...)"""
    return ((values[faces[:, 0]] + values[faces[:, 1]]) + values[faces[:, 2]]) / 3.0


def cor_work(weights: np.ndarray, faces: np.ndarray) -> int:
    """Vertex-triangle terms :func:`cor_centers` evaluates (its cost)."""
    tri_w = _corner_mean(weights, faces)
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
    e1, e2 = v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]
    n = (e1[:, 1] * e2[:, 2] - e1[:, 2] * e2[:, 1], e1[:, 2] * e2[:, 0] - e1[:, 0] * e2[:, 2],
         e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    area = 0.5 * np.sqrt((n[0] * n[0] + n[1] * n[1]) + n[2] * n[2])
    centroid = _corner_mean(v, f)
    tri_w = _corner_mean(w, f)  # (F, J)
    num = np.zeros((len(v), 3))
    den = np.zeros(len(v))
    inv = 1.0 / (sigma * sigma)
    for j, k in _pairs(w):
        verts = np.flatnonzero((w[:, j] > 0) & (w[:, k] > 0))
        tris = np.flatnonzero((tri_w[:, j] > 0) & (tri_w[:, k] > 0))
        if not len(verts) or not len(tris):
            continue
        tj, tk = tri_w[tris, j], tri_w[tris, k]
        scale = 2.0 * (tj * tk) * area[tris]  # both orders (j, k) and (k, j)
        weighted = scale[:, None] * centroid[tris]  # (T, 3)
        step = max(1, _CELLS // len(tris))
        for s0 in range(0, len(verts), step):
            idx = verts[s0:s0 + step]
            pj, pk = w[idx, j][:, None], w[idx, k][:, None]
            # sim[p, t] = w_pj w_pk exp(-(w_pj w_tk - w_pk w_tj)^2 / sigma^2)
            gap = pj * tk - pk * tj
            sim = exp(-inv * (gap * gap)) * (pj * pk)
            den[idx] += tree_sum(sim * scale, axis=1)
            num[idx] += tree_sum(sim[..., None] * weighted, axis=1)
    # Relative to what the vertex's own weights against themselves would give.
    own = tree_sum(w * w, axis=1)
    own = own * own
    total = float(tree_sum(area))
    empty = den <= _EMPTY * np.maximum(own, 1e-300) * max(total, 1e-300)
    centres = v.copy()
    full = ~empty
    centres[full] = num[full] / den[full, None]
    return centres


class CentreSkinner:
    """The ``skinner`` of :func:`posecli.kernels.forward.pose_frames` for CoR skinning.

    infl : the plan's influences;  centres : (V, 3) float, in the plan's dtype
    joint_template : (J, 3) the plan's rest joints at the mean shape
    """

    def __init__(self, infl: Influences, centres: np.ndarray, joint_template: np.ndarray) -> None:
        self.infl = infl
        self.main = main_influence(infl)
        self.centres = np.ascontiguousarray(centres, dtype=joint_template.dtype)
        self.joint_template = joint_template

    def prepare(self, skin: np.ndarray, rest: np.ndarray, dtype: np.dtype) -> tuple:
        """Once per chunk, as :meth:`posecli.kernels.dqs.DualQuatSkinner.prepare`: the joints'
        quaternions (n, J, 4), transforms (n, J, 12) and moved rest joints (n, J, 3) or None."""
        n, n_j = skin.shape[:2]
        quats = np.ascontiguousarray(matrix_to_quat(skin[..., :3], scalar_first=True),
                                     dtype=dtype)
        flat = np.ascontiguousarray(skin, dtype=dtype).reshape(n, n_j, 12)
        shift = rest - self.joint_template
        return quats, flat, (np.ascontiguousarray(shift) if np.any(shift) else None)

    def __call__(self, state: tuple, posed: np.ndarray, transl: np.ndarray | None,
                 out: np.ndarray, v0: int, v1: int) -> None:
        """As :class:`posecli.kernels.dqs.DualQuatSkinner`, ``state`` from :meth:`prepare`."""
        infl = self.infl
        quats, flat, shift = state
        n, n_j = quats.shape[:2]
        dt = posed.dtype
        module = compiled_module()
        if module is not None:
            module.cor(quats, flat, infl.offsets, infl.joints, infl.weights, self.main,
                       self.centres, b"" if shift is None else shift,
                       posed, b"" if transl is None else transl, out, n, n_j,
                       infl.num_vertices, posed.shape[1], v0, v1, shift is not None,
                       transl is not None, dt == np.float64)
            return
        points = posed[:, :3 * infl.num_vertices].reshape(n, -1, 3)
        for m, verts, first in infl.groups:
            keep = (verts >= v0) & (verts < v1)
            verts, first = verts[keep], first[keep]
            if not verts.size:
                continue
            # t[b, i] = w_1 A[b, j_1] + w_2 A[b, j_2] + ...; moved joints likewise for the shift
            t = infl.weights[first][None, :, None] * flat[:, infl.joints[first]]
            for k in range(1, m):
                t += infl.weights[first + k][None, :, None] * flat[:, infl.joints[first + k]]
            centre = np.broadcast_to(self.centres[verts], (n, len(verts), 3))
            if shift is not None:
                move = infl.weights[first][None, :, None] * shift[:, infl.joints[first]]
                for k in range(1, m):
                    move += infl.weights[first + k][None, :, None] * \
                        shift[:, infl.joints[first + k]]
                centre = centre + move
            # LBS(p*) in the order of ordered.lbs
            lbs_centre = t[..., 0::4] * centre[..., 0:1]
            lbs_centre += t[..., 1::4] * centre[..., 1:2]
            lbs_centre += t[..., 2::4] * centre[..., 2:3]
            lbs_centre += t[..., 3::4]
            local = points[:, verts] - centre
            turned, _ = rotate(blend_rows(quats, infl, self.main, verts, first, m), local)
            moved = (local + turned) + lbs_centre
            if transl is not None:
                moved += transl[:, None, :]
            moved += 0.0
            out[:, verts] = moved
