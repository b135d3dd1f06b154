"""Kinematic trees and forward kinematics, batched over leading dimensions.

A tree is a ``parents (J,)`` integer array with ``-1`` for the root. Parents need not come before
their children: :func:`tree_levels` orders the joints by depth once, and the kernels walk those
levels, so every joint of one depth is composed in a single vectorised step.

The forward pass (:mod:`posecli.pipeline`) uses faster variants: :func:`compose_chains` composes
whole chains by pointer jumping (``log2(depth)`` steps instead of ``depth``, each a slice once
the joints are renumbered by :func:`depth_order`), and :func:`axis_angle_matrices` is Rodrigues'
formula in few numpy calls (through the quaternion).
"""

from __future__ import annotations

import numpy as np

from .errors import PosecliError

# Below this angle (radians) sin(t/2)/t comes from its Taylor series, as the ratios do in
# posecli.rotations, so that R(0) = I exactly.
_SMALL_ANGLE = 1e-4

__all__ = [
    "axis_angle_matrices", "chain_schedule", "compose_chains", "depth_order", "forward_kinematics",
    "skinning_transforms", "to_homogeneous", "tree_levels",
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
    """World transforms ``G_j = L_root ... L_parent(j) L_j`` from local ones, in place.

    local : (B, J, 4, 4) float, each joint's transform relative to its parent's frame
    schedule : from :func:`chain_schedule`  ->  the same array, now holding world transforms
    """
    for joints, ancestors in schedule:
        above = np.take(local, ancestors, axis=1)
        if isinstance(joints, slice):
            np.matmul(above, local[:, joints], out=local[:, joints])
        else:
            local[:, joints] = above @ local[:, joints]
    return local


def axis_angle_matrices(rotvec: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Axis-angle to rotation matrices in few numpy calls, for the forward pass; the convention
    of :func:`posecli.rotations.rotvec_to_matrix` (right-handed, ``R(0) = I`` exactly, a Taylor
    series below ``1e-4`` rad).

    Goes through the unit quaternion ``q = (cos(t/2), sin(t/2) r / t)``: every entry of ``R`` is
    a quadratic form in ``q``, so ``R`` is one small product of ``q q^T`` with a constant matrix
    of 0s and 1s (no ``1 - cos t`` cancellation either).

    rotvec : (..., 3) float, radians  ->  (..., 3, 3) float, same dtype
    out : C-contiguous (..., 3, 3) array to write into, or None for a new one
    """
    r = rotvec.reshape(-1, 3)
    m = r.shape[0]
    t2 = np.add.reduce(r * r, axis=1)
    theta = np.sqrt(t2)
    small = theta < _SMALL_ANGLE
    any_small = bool(small.any())
    safe = np.where(small, 1.0, theta).astype(r.dtype) if any_small else theta
    half = 0.5 * safe
    q = np.empty((m, 4), dtype=r.dtype)
    np.cos(half, out=q[:, 0])
    s = np.sin(half)
    s /= safe  # sin(t/2) / t
    if any_small:
        s2 = t2[small]
        s[small] = 0.5 - s2 / 48.0 + s2 * s2 / 3840.0
        q[small, 0] = np.cos(0.5 * theta[small])
    np.multiply(r, s[:, None], out=q[:, 1:])
    if out is None:
        out = np.empty(rotvec.shape + (3,), dtype=rotvec.dtype)
    # out[i, 3 a + b] = sum_{k, l} q[i, k] q[i, l] _QUAT_MAP[4 k + l, 3 a + b]
    products = q[:, :, None] * q[:, None, :]
    np.matmul(products.reshape(m, 16), _QUAT_MAP.astype(r.dtype, copy=False),
              out=out.reshape(m, 9))
    return out


def _quaternion_map() -> np.ndarray:
    """(16, 9): ``vec(R) = vec(q q^T) @ map`` for a unit quaternion ``q = (w, x, y, z)``, from
    ``R = (w^2 - |v|^2) I + 2 v v^T + 2 w [v]x`` with ``v = (x, y, z)``."""
    w, x, y, z = range(4)
    terms = {
        (0, 0): [(1, w, w), (1, x, x), (-1, y, y), (-1, z, z)],
        (1, 1): [(1, w, w), (-1, x, x), (1, y, y), (-1, z, z)],
        (2, 2): [(1, w, w), (-1, x, x), (-1, y, y), (1, z, z)],
        (0, 1): [(1, x, y), (-1, w, z)], (1, 0): [(1, x, y), (1, w, z)],
        (0, 2): [(1, x, z), (1, w, y)], (2, 0): [(1, x, z), (-1, w, y)],
        (1, 2): [(1, y, z), (-1, w, x)], (2, 1): [(1, y, z), (1, w, x)],
    }
    out = np.zeros((4, 4, 3, 3))
    for (i, j), entry in terms.items():
        for sign, a, b in entry:  # 2 q_a q_b as q_a q_b + q_b q_a
            out[a, b, i, j] += sign
            if a != b:
                out[b, a, i, j] += sign
    return out.reshape(16, 9)


_QUAT_MAP = _quaternion_map()
