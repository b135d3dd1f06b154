"""Kinematic trees and forward kinematics, batched over leading dimensions.

A tree is a ``parents (J,)`` integer array with ``-1`` for the root. Parents need not come before
their children: :func:`tree_levels` orders the joints by depth once, and the kernels walk those
levels, so every joint of one depth is composed in a single vectorised step.

The forward pass (:mod:`posecli.kernels.forward`) uses faster variants: :func:`compose_chains`
composes whole chains by pointer jumping (``log2(depth)`` steps instead of ``depth``, each a
slice once the joints are renumbered by :func:`depth_order`).
"""

from __future__ import annotations

import numpy as np

from posecli.errors import PosecliError
from posecli.kernels.ordered import apply3, compose, matmul3

__all__ = [
    "ancestor_matrix", "ancestors", "chain_schedule", "common_ancestor", "compose_chains",
    "depth_order", "forward_kinematics", "is_below", "tree_depths", "tree_levels",
]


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
        world_r[..., idx, :, :] = matmul3(pr, rotations[..., idx, :, :])
        # t_j = R_parent (J_j - J_parent) + t_parent, each row ((r0 o0 + r1 o1) + r2 o2) + t
        world_t[..., idx, :] = apply3(pr, offset) + world_t[..., par, :]
    return world_r, world_t


def chain_schedule(parents: np.ndarray) -> tuple[tuple[slice | np.ndarray, np.ndarray], ...]:
    """Pointer-jumping schedule that composes transforms from the root down in
    ``ceil(log2(depth + 1))`` vectorised steps instead of one step per depth level.

    Step ``s`` replaces ``G_j`` by ``G_a G_j`` for every joint ``j`` whose ``2^s``-th ancestor
    ``a`` exists; afterwards each ``G_j`` is the product of the local transforms from the root
    down to ``j``. When the joints are sorted by depth (see :func:`depth_order`) the joints of
    every step are a trailing slice, which makes each step two numpy calls. The tree must be
    valid (see :func:`tree_levels`).

    parents : (J,) int, -1 for the root
    -> tuple of (joints: slice or (n_s,) int, ancestors: (n_s,) int) per step
    """
    parents = np.asarray(parents, dtype=np.int64)
    n = parents.shape[0]
    ancestor = np.append(np.where(parents < 0, n, parents), n)  # n: past the root
    steps = []
    for _ in range(max(1, n).bit_length() + 1):
        active = np.flatnonzero(ancestor[:n] != n)
        if active.size == 0:
            return tuple(steps)
        start = int(active[0])
        contiguous = active[-1] == n - 1 and active.size == n - start
        steps.append((slice(start, n) if contiguous else active, ancestor[active]))
        ancestor = ancestor[ancestor]
    raise PosecliError("the kinematic tree has a cycle")


def depth_order(parents: np.ndarray) -> np.ndarray:
    """Joints sorted by depth, root first (breadth-first): ``(J,) int``, a permutation."""
    return np.concatenate(tree_levels(parents))


def compose_chains(local: np.ndarray, schedule: tuple[tuple[slice | np.ndarray, np.ndarray], ...],
                   ) -> np.ndarray:
    """World transforms ``G_j = L_root ... L_parent(j) L_j`` from local ones, in place, each
    product in the fixed order of :func:`posecli.kernels.ordered.compose`.

    local : (B, J, 3, 4) float, each joint's rigid transform relative to its parent's frame
    schedule : from :func:`chain_schedule`  ->  the same array, now holding world transforms
    """
    for joints, ancestors in schedule:
        above = np.take(local, ancestors, axis=1)
        local[:, joints] = compose(above, local[:, joints])
    return local


# Walks of one tree (``parents`` already checked by tree_levels) ---------------------------
def ancestors(parents: np.ndarray, j: int) -> list[int]:
    """The proper ancestors of joint ``j``, nearest first: its parent, ..., the root."""
    out = []
    j = int(parents[j])
    while j >= 0:
        out.append(j)
        j = int(parents[j])
    return out


def is_below(parents: np.ndarray, j: int, ancestor: int) -> bool:
    """Whether ``ancestor`` is a proper ancestor of joint ``j`` in the tree ``parents``."""
    return int(ancestor) in ancestors(parents, j)


def common_ancestor(parents: np.ndarray, joints) -> int:
    """The deepest joint that is, for every ``k``, ``joints[k]`` or one of its ancestors."""
    paths = [[int(j), *ancestors(parents, j)] for j in joints]
    shared = set(paths[0]).intersection(*paths[1:])
    return next(j for j in paths[0] if j in shared)  # nearest joints[0]: the deepest


def tree_depths(parents: np.ndarray, levels: tuple[np.ndarray, ...] | None = None
                ) -> np.ndarray:
    """(J,) int64 each joint's depth, 0 for the root (``levels`` from tree_levels, if known)."""
    levels = tree_levels(parents) if levels is None else levels
    depth = np.zeros(len(parents), dtype=np.int64)
    for d, idx in enumerate(levels):
        depth[idx] = d
    return depth


def ancestor_matrix(parents: np.ndarray, levels: tuple[np.ndarray, ...] | None = None
                    ) -> np.ndarray:
    """(J, J) bool, ``[j, a]`` true when ``a`` is ``j`` or an ancestor of ``j``."""
    parents = np.asarray(parents)
    levels = tree_levels(parents) if levels is None else levels
    anc = np.eye(len(parents), dtype=bool)
    for idx in levels[1:]:
        anc[idx] |= anc[parents[idx]]
    return anc
