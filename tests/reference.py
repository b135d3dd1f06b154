"""A straightforward body-model forward pass, the reference for every fast path.

Written from the formulation in docs/models.md's "The pipeline" section alone: float64
throughout, one frame at a time, explicit loops over shape coefficients, pose-feature entries,
joints and frames, its own Rodrigues, and none of posecli's kernels.
Slow on purpose; keep models small (a few hundred vertices) when calling it from tests.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["forward", "forward_batch", "rodrigues", "world_transforms"]


def rodrigues(rotvec) -> np.ndarray:
    """``R = I + sin t K + (1 - cos t) K^2`` with ``K = [r / t]x``; the identity for ``t = 0``.

    rotvec : (3,) radians  ->  (3, 3) float64
    """
    x, y, z = (float(c) for c in rotvec)
    t = math.sqrt(x * x + y * y + z * z)
    if t == 0.0:
        return np.eye(3)
    kx, ky, kz = x / t, y / t, z / t
    k = np.array([[0.0, -kz, ky], [kz, 0.0, -kx], [-ky, kx, 0.0]])
    return np.eye(3) + math.sin(t) * k + (1.0 - math.cos(t)) * (k @ k)


def world_transforms(rotations: np.ndarray, rest_joints: np.ndarray, parents) -> list:
    """``G_root = [R_root | J_root]``, ``G_j = G_parent [R_j | J_j - J_parent]``, in any joint
    order (each parent is resolved before its child by recursion).

    rotations : (J, 3, 3);  rest_joints : (J, 3);  parents : J ints, -1 for the root
    -> list of J (4, 4) float64 matrices
    """
    world: list = [None] * len(parents)

    def solve(j: int) -> np.ndarray:
        if world[j] is None:
            local = np.eye(4)
            local[:3, :3] = rotations[j]
            p = int(parents[j])
            local[:3, 3] = rest_joints[j] - (rest_joints[p] if p >= 0 else 0.0)
            world[j] = local if p < 0 else solve(p) @ local
        return world[j]

    for j in range(len(parents)):
        solve(j)
    return world


def forward(model, pose=None, betas=None, transl=None):
    """One frame of ``model`` (a :class:`posecli.BodyModel`, only its arrays are read).

    pose : (J, 3) axis-angle radians or (J, 3, 3) matrices, None for the rest pose
    betas : (<= S,) or None;  transl : (3,) or None
    -> vertices (V, 3), joints (J, 3), transforms (J, 4, 4), float64
    """
    v_template = np.array(model.v_template, dtype=np.float64)
    shapedirs = np.array(model.shapedirs, dtype=np.float64)
    posedirs = np.array(model.posedirs, dtype=np.float64)
    regressor = np.array(model.J_regressor, dtype=np.float64)
    weights = np.array(model.weights, dtype=np.float64)
    parents = [int(p) for p in model.parents]
    n_v, n_j = weights.shape

    if pose is None:
        rotations = np.stack([np.eye(3)] * n_j)
    else:
        pose = np.asarray(pose, dtype=np.float64)
        rotations = pose if pose.shape == (n_j, 3, 3) else np.stack([rodrigues(r) for r in pose])

    v_shaped = v_template.copy()
    for s, beta in enumerate([] if betas is None else list(betas)):
        v_shaped += shapedirs[:, :, s] * float(beta)
    rest = regressor @ v_shaped

    v_posed = v_shaped.copy()
    if posedirs.shape[2]:
        feature = []
        for j in range(1, n_j):
            feature.extend((rotations[j] - np.eye(3)).ravel())
        for p, f in enumerate(feature):
            v_posed += posedirs[:, :, p] * f

    world = world_transforms(rotations, rest, parents)
    homogeneous = np.concatenate([v_posed, np.ones((n_v, 1))], axis=1)
    vertices = np.zeros((n_v, 3))
    for j in range(n_j):
        unbind = np.eye(4)
        unbind[:3, 3] = -rest[j]
        moved = homogeneous @ (world[j] @ unbind).T
        vertices += weights[:, j:j + 1] * moved[:, :3]
    shift = np.zeros(3) if transl is None else np.asarray(transl, dtype=np.float64)
    transforms = np.stack(world)
    transforms[:, :3, 3] += shift
    return vertices + shift, transforms[:, :3, 3].copy(), transforms


def forward_batch(model, pose=None, betas=None, transl=None):
    """:func:`forward` over broadcast batch dimensions, frame by frame.

    pose : (..., J, 3) or (..., J, 3, 3) or None;  betas : (..., S') or None;
    transl : (..., 3) or None  ->  vertices (..., V, 3), joints (..., J, 3), transforms
    (..., J, 4, 4)
    """
    n_j = model.parents.shape[0]
    parts = {}
    if pose is not None:
        pose = np.asarray(pose, dtype=np.float64)
        tail = 3 if pose.shape[-3:] == (n_j, 3, 3) else 2
        parts["pose"] = (pose, tail)
    if betas is not None:
        parts["betas"] = (np.asarray(betas, dtype=np.float64), 1)
    if transl is not None:
        parts["transl"] = (np.asarray(transl, dtype=np.float64), 1)
    batch = np.broadcast_shapes(*(a.shape[:a.ndim - t] for a, t in parts.values()))
    full = {k: np.broadcast_to(a, batch + a.shape[a.ndim - t:]) for k, (a, t) in parts.items()}
    outs = [], [], []
    for index in np.ndindex(*batch):
        frame = forward(model, **{k: a[index] for k, a in full.items()})
        for acc, value in zip(outs, frame, strict=True):
            acc.append(value)
    return tuple(np.stack(acc).reshape(batch + acc[0].shape) if acc else None for acc in outs)
