"""Kinematic trees and forward kinematics, batched over leading dimensions.

A tree is a ``parents (J,)`` integer array with ``-1`` for the root. Parents need not come before
their children: :func:`tree_levels` orders the joints by depth once, and the kernels walk those
levels, so every joint of one depth is composed in a single vectorised step.
"""

from __future__ import annotations

import numpy as np

from .errors import PosecliError

__all__ = ["forward_kinematics", "skinning_transforms", "tree_levels", "to_homogeneous"]


def tree_levels(parents: np.ndarray) -> tuple[np.ndarray, ...]:
    """Joint indices grouped by depth, root first; raises PosecliError unless ``parents`` is one
    tree (exactly one root, every joint reaches it, no cycle).

    parents : (J,) int, -1 for the root  ->  tuple of (n_d,) int arrays, depth d = 0, 1, ...
    """
    parents = np.asarray(parents, dtype=np.int64)
    n = parents.shape[0]
    roots = np.flatnonzero(parents < 0)
    if n == 0:
        raise PosecliError("the kinematic tree has no joints")
    if len(roots) != 1:
        raise PosecliError(
            f"the kinematic tree must have exactly one root (parent -1); found {len(roots)}"
            + (f" at joints {roots.tolist()[:8]}" if len(roots) else ""))
    if parents.max() >= n:
        bad = int(np.flatnonzero(parents >= n)[0])
        raise PosecliError(
            f"joint {bad} has parent {int(parents[bad])}, expected an index below {n}")
    children: list[list[int]] = [[] for _ in range(n)]
    for j, p in enumerate(parents):
        if p >= 0:
            children[p].append(j)
    levels = []
    frontier = [int(roots[0])]
    seen = 0
    while frontier:
        levels.append(np.array(frontier, dtype=np.int64))
        seen += len(frontier)
        frontier = [c for j in frontier for c in children[j]]
    if seen != n:
        reached = np.zeros(n, dtype=bool)
        reached[np.concatenate(levels)] = True
        stray = np.flatnonzero(~reached).tolist()
        raise PosecliError(
            f"the kinematic tree has a cycle: joints {stray[:8]} never reach the root "
            f"{int(roots[0])}")
    return tuple(levels)


def forward_kinematics(
    rotations: np.ndarray, joints: np.ndarray, parents: np.ndarray,
    levels: tuple[np.ndarray, ...],
) -> tuple[np.ndarray, np.ndarray]:
    """World rotation and position of every joint frame.

    ``G_root = [R_root | J_root]`` and ``G_j = G_parent(j) [R_j | J_j - J_parent(j)]``, kept as
    the rotation part ``(..., J, 3, 3)`` and the translation part ``(..., J, 3)`` so no 4x4
    products are formed.

    rotations : (..., J, 3, 3) float, each joint's rotation relative to its parent
    joints : (..., J, 3) float, rest joint positions
    parents : (J,) int, -1 for the root;  levels : from :func:`tree_levels`
    -> (world_rotations (..., J, 3, 3), world_positions (..., J, 3))
    """
    batch = np.broadcast_shapes(rotations.shape[:-3], joints.shape[:-2])
    rotations = np.broadcast_to(rotations, batch + rotations.shape[-3:])
    joints = np.broadcast_to(joints, batch + joints.shape[-2:])
    world_r = np.empty_like(rotations)
    world_t = np.empty(batch + joints.shape[-2:], dtype=np.result_type(rotations, joints))
    root = levels[0]
    world_r[..., root, :, :] = rotations[..., root, :, :]
    world_t[..., root, :] = joints[..., root, :]
    for idx in levels[1:]:
        par = parents[idx]
        offset = joints[..., idx, :] - joints[..., par, :]
        pr = world_r[..., par, :, :]
        world_r[..., idx, :, :] = pr @ rotations[..., idx, :, :]
        # t_j = R_parent (J_j - J_parent) + t_parent
        world_t[..., idx, :] = (pr @ offset[..., None])[..., 0] + world_t[..., par, :]
    return world_r, world_t


def skinning_transforms(
    world_rotations: np.ndarray, world_positions: np.ndarray, joints: np.ndarray,
) -> np.ndarray:
    """``A_j = G_j [I | -J_j]``: the transform taking rest-pose points to posed points for joint j.

    world_rotations : (..., J, 3, 3);  world_positions : (..., J, 3);  joints : (..., J, 3) rest
    -> (..., J, 3, 4) float, rows of ``[R | t]`` with ``t = t_j - R_j J_j``
    """
    t = world_positions - (world_rotations @ joints[..., None])[..., 0]
    return np.concatenate([world_rotations, t[..., None]], axis=-1)


def to_homogeneous(rotations: np.ndarray, translations: np.ndarray) -> np.ndarray:
    """Stack ``(..., 3, 3)`` rotations and ``(..., 3)`` translations into ``(..., 4, 4)``."""
    batch = np.broadcast_shapes(rotations.shape[:-2], translations.shape[:-1])
    out = np.zeros(batch + (4, 4), dtype=np.result_type(rotations, translations))
    out[..., :3, :3] = rotations
    out[..., :3, 3] = translations
    out[..., 3, 3] = 1
    return out
