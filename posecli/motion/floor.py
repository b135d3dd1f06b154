"""The floor under a retarget: which points of the target stand on it, and how high the
source's feet are over theirs (pure arrays; see :mod:`posecli.motion.retarget`)."""

from __future__ import annotations

import numpy as np

from posecli.kernels import ordered
from posecli.kernels.axes import UP
from posecli.kernels.blendshapes import pose_feature
from posecli.kernels.kinematics import tree_levels

__all__ = ["feet_clearance", "feet_over_floor", "ground", "lowest_bound", "lowest_sole",
           "moved_by", "reaches", "sole_points"]

_CHUNK = 256  # frames at a time in lowest_sole (its (frames, points, 3) temporaries)


def feet_clearance(s_rest: np.ndarray, s_feet: np.ndarray) -> np.ndarray:
    """Each source foot joint's height over the lowest of them at rest: how high it stands
    when the foot is flat (a constant for all of them would cancel in ``h(f) - floor(f)``)."""
    return s_rest[s_feet, UP] - s_rest[s_feet, UP].min() if s_feet.size else np.zeros(0)


def sole_points(weights: np.ndarray, vertices: np.ndarray, parents: np.ndarray, feet,
                posedirs: np.ndarray | None = None) -> tuple:
    """The vertices of the feet (those a foot joint, or a joint below one, moves) with all
    their skinning influences, to keep the skinned body out of the floor by linear blending.

    weights : (V, J) float;  vertices : (V, 3) rest vertices, metres;  feet : joint indices
    posedirs : (V, 3, 9 (J - 1)) the model's pose correctives, or None
    -> (joints (P, K) int, weights (P, K) float, points (P, 3) rest positions, their pose
    correctives (P, 3, 9 (J - 1)) or None without any)
    """
    w = np.asarray(weights, dtype=np.float64)
    of_feet = np.flatnonzero(moved_by(w, parents, feet))
    w = w[of_feet]
    count = max(1, int((w > 0).sum(axis=1).max())) if len(of_feet) else 1
    joints = np.argsort(-w, axis=1, kind="stable")[:, :count]
    correctives = None
    if posedirs is not None and np.shape(posedirs)[-1]:
        correctives = np.asarray(posedirs, dtype=np.float64)[of_feet]
    return (joints, np.take_along_axis(w, joints, axis=1),
            np.asarray(vertices, dtype=np.float64)[of_feet], correctives)


def moved_by(weights: np.ndarray, parents: np.ndarray, feet) -> np.ndarray:
    """(V,) bool: the vertices that a joint of ``feet``, or a joint below one, moves."""
    below = np.zeros(len(parents), dtype=bool)
    below[np.asarray(feet, dtype=np.int64)] = True
    for idx in tree_levels(np.asarray(parents))[1:]:
        below[idx] |= below[parents[idx]]
    return (np.asarray(weights)[:, below] > 0).any(axis=1)


def feet_over_floor(source_positions: np.ndarray, feet: np.ndarray, clearance: np.ndarray
                    ) -> np.ndarray:
    """``h(f)``: the source's feet over their standing heights, the lowest of them per frame.

    source_positions : (F, J_s, 3) metres;  feet : (m,) joints;  clearance : (m,) their
    standing heights (:func:`feet_clearance`)  ->  (F,) metres (its floor is where h is least)
    """
    return (source_positions[:, feet, UP] - clearance).min(axis=1)


def ground(over: np.ndarray, grounded: np.ndarray | None) -> np.ndarray:
    """The floor under the source per frame: ``h`` in frames where it stands, linear between
    them (held before the first and after the last), its least value without any."""
    if grounded is None or not np.any(grounded):
        return np.full_like(over, over.min())
    frames = np.flatnonzero(grounded)
    return np.interp(np.arange(len(over)), frames, over[frames])


def reaches(weights: np.ndarray, vertices: np.ndarray, rest: np.ndarray, skip: np.ndarray,
            posedirs: np.ndarray | None = None) -> np.ndarray:
    """(J,) for each joint the farthest the vertices it moves get from it, leaving out the
    vertices ``skip`` ((V,) bool: the soles, kept out of the floor on their own); -inf for a
    joint that moves none of the others. With pose correctives ``posedirs (V, 3, P)`` a vertex
    moves by ``sum_k P_k f_k`` with every ``f_k`` (an entry of ``R - I``) within [-2, 2], so
    by at most ``2 sum_k |P_k|`` from its rest place."""
    w = np.asarray(weights)[~skip]
    v = np.asarray(vertices, dtype=np.float64)[~skip]
    slack = np.zeros(len(v))
    if posedirs is not None and np.shape(posedirs)[-1]:
        slack = 2.0 * np.linalg.norm(np.asarray(posedirs, dtype=np.float64)[~skip],
                                     axis=1).sum(axis=1)
    out = np.full(w.shape[1], -np.inf)
    for j in np.flatnonzero((w > 0).any(axis=0)):
        moved = w[:, j] > 0
        out[j] = (np.sqrt(((v[moved] - rest[j]) ** 2).sum(axis=1)) + slack[moved]).max()
    return out


def lowest_bound(joints: np.ndarray, reach: np.ndarray) -> np.ndarray:
    """(F,) a height no vertex a joint moves goes below, by linear blend skinning, in each frame:
    a skinned vertex is ``sum_j w_j (p_j + R_j (v - J_j))`` with weights summing to 1, so it
    lies no lower than the least of ``p_j.y - |v - J_j|``. joints : (F, J, 3) world positions;
    reach : (J,) from :func:`reaches`."""
    moving = np.isfinite(reach)
    if not moving.any():
        return np.full(joints.shape[0], np.inf)
    return (joints[:, moving, UP] - reach[moving]).min(axis=1)


def lowest_sole(rot: np.ndarray, pos: np.ndarray, rest: np.ndarray, sole,
                local: np.ndarray | None = None) -> np.ndarray:
    """(F,) the height of the lowest of the sole points ``sole`` (:func:`sole_points`' joints,
    weights, rest points and, optionally, pose correctives), blended linearly from the joints'
    world rotations ``rot`` (F, J, 3, 3) and positions ``pos`` (F, J, 3): a point's height is
    ``sum_j W_pj ((R_j[y] . x_p) + (p_j[y] - R_j[y] . J_j))`` over its joints in increasing
    order, each dot product ``(a0 b0 + a1 b1) + a2 b2``. With correctives and the local
    rotations ``local`` (F, J, 3, 3), each point is first moved by them,
    ``x_p + P_p vec(R_k - I, k >= 1)`` (:func:`posecli.kernels.ordered.blend`): the same bits
    for any BLAS, thread count or chunk of frames."""
    joints, weights, points = (np.asarray(a) for a in sole[:3])
    correctives = sole[3] if len(sole) > 3 and local is not None else None
    panels = None
    if correctives is not None:
        n = points.shape[0] * 3
        panels = ordered.pack_panels(points.reshape(-1).astype(np.float64),
                                     np.asarray(correctives, np.float64).reshape(n, -1))
    # per joint: the points it moves and their weights (a point's joints then come in order)
    groups = []
    for u in np.unique(joints[weights > 0]).tolist():
        p, k = np.nonzero((joints == u) & (weights > 0))
        order = np.argsort(p, kind="stable")
        groups.append((u, p[order], weights[p[order], k[order]]))
    out = np.empty(rot.shape[0])
    for f0 in range(0, rot.shape[0], _CHUNK):
        part = slice(f0, f0 + _CHUNK)
        n = len(out[part])
        if panels is None:
            x = np.broadcast_to(points, (n,) + points.shape)
        else:
            feature = np.ascontiguousarray(pose_feature(local[part]), dtype=np.float64)
            moved = np.empty((n, panels.padded))
            ordered.blend(panels, feature, np.arange(feature.shape[1], dtype=np.int64), moved)
            x = moved[:, :panels.columns].reshape(n, -1, 3)
        height = np.zeros((n, points.shape[0]))
        for u, idx, w in groups:
            a = rot[part, u, UP, :]  # (n, 3)
            shift = pos[part, u, UP] - ((a[:, 0] * rest[u, 0] + a[:, 1] * rest[u, 1])
                                        + a[:, 2] * rest[u, 2])
            xs = x[:, idx]
            dot = ((a[:, 0, None] * xs[..., 0] + a[:, 1, None] * xs[..., 1])
                   + a[:, 2, None] * xs[..., 2])
            height[:, idx] += w * (dot + shift[:, None])
        out[part] = np.min(height, axis=1)
    return out
