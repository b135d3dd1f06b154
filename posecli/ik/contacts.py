"""Contacts: find where a source motion plants a foot (or a hand) and keep the target's there.

Detection on the source: joint c is in contact in frame f when it is near the floor and
nearly still, both relative to the source's size ``L`` (its hip height over the floor):
``y_c(f) - floor - lift_c < height L`` and ``|v_c(f)| < speed L`` (per second, central
differences), with ``lift_c`` the joint's own rest height over the floor for feet and toes
(an ankle at rest is "on the floor") and 0 for hands.

Holding on the target: during a contact span (consecutive contact frames) the target joint's
goal is its own position at the span's first frame; after the span the goal eases back to the
retargeted position over ``blend`` frames. Each frame with a goal is solved with the LM solver
of :mod:`posecli.ik`: the joints with a goal are the targets, the chains that carry them (from
each up to, not including, the first joint with several children: the pelvis for legs) are
free, every other joint keeps its retargeted rotation, and the start is warm from the previous
frame: the previous frame's correction ``C = R_solved R^T`` of each joint still free applied to
this frame's rotation. The solve runs on the joints between the root and the held joints only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from posecli.ik.core import IKOptions, Skeleton, Targets
from posecli.ik.solve import solve
from posecli.kernels.kinematics import forward_kinematics, is_below, tree_levels
from posecli.kernels.rotations import matrix_to_rotvec, rotvec_to_matrix
from posecli.progress import counted

__all__ = ["ContactResult", "detect_contacts", "hold_goals", "keep_contacts"]

UP = 1
HEIGHT = 0.05   # contact height threshold, in units of the source's size
SPEED = 0.3     # contact speed threshold, source sizes per second
BLEND = 0.2     # seconds to ease a released joint back to its retargeted position


def detect_contacts(positions: np.ndarray, lift: np.ndarray, floor: float, size: float,
                    fps: float, *, height: float = HEIGHT, speed: float = SPEED) -> np.ndarray:
    """Contact flags of C joints over F frames.

    positions : (F, C, 3) world positions, metres;  lift : (C,) rest height over the floor
    counted as on the floor (0 for hands);  floor : metres;  size : the source's size, metres
    -> (F, C) bool
    """
    frames = positions.shape[0]
    if frames > 1:
        velocity = np.gradient(positions, axis=0) * fps
    else:
        velocity = np.zeros_like(positions)
    low = positions[..., UP] - floor - lift < height * size
    still = np.linalg.norm(velocity, axis=-1) < speed * size
    return low & still


def hold_goals(contacts: np.ndarray, positions: np.ndarray, blend: int
               ) -> tuple[np.ndarray, np.ndarray]:
    """Goals for the target joints: held at each span's first position, then eased back.

    contacts : (F, C) bool;  positions : (F, C, 3) retargeted target positions
    -> (goals (F, C, 3), active (F, C) bool: a goal differs from the retargeted position)
    """
    goals = positions.copy()
    active = np.zeros(contacts.shape, dtype=bool)
    frames = contacts.shape[0]
    for c in range(contacts.shape[1]):
        flags = np.concatenate([[False], contacts[:, c], [False]])
        starts = np.flatnonzero(~flags[:-1] & flags[1:])
        ends = np.flatnonzero(flags[:-1] & ~flags[1:])
        for k, (s, e) in enumerate(zip(starts, ends, strict=True)):
            held = positions[s, c]
            goals[s:e, c] = held
            active[s:e, c] = True
            stop = min(e + blend, frames, starts[k + 1] if k + 1 < len(starts) else frames)
            if stop > e:
                u = (np.arange(e, stop) - e + 1) / (blend + 1)
                goals[e:stop, c] = held + u[:, None] * (positions[e:stop, c] - held)
                active[e:stop, c] = True
    return goals, active


@dataclass(frozen=True)
class ContactResult:
    """rotations : (F, J, 3, 3) local rotations with the held chains solved;
    contacts : (F, C) bool detected on the source;  goals : (F, C, 3);  solved : frames solved
    errors : (F, C) distance of each held joint from its goal after solving, metres"""

    rotations: np.ndarray
    contacts: np.ndarray
    goals: np.ndarray
    solved: int
    errors: np.ndarray


def _chains(parents: np.ndarray, joints: np.ndarray) -> np.ndarray:
    """Joints from each of ``joints`` up to (not including) the first with several children."""
    counts = np.bincount(parents[parents >= 0], minlength=len(parents))
    free = set()
    for j in joints:
        p = int(parents[j])
        while p >= 0 and counts[p] <= 1:
            free.add(p)
            p = int(parents[p])
        if p >= 0 and j != p:
            # the joint just below the branch turns the whole chain (the hip for a leg)
            below = int(j)
            while int(parents[below]) != p:
                below = int(parents[below])
            free.add(below)
    return np.array(sorted(free), dtype=np.int64)


def keep_contacts(parents: np.ndarray, rest: np.ndarray, rotations: np.ndarray,
                  root: np.ndarray, joints: np.ndarray, contacts: np.ndarray, fps: float, *,
                  options: IKOptions | None = None) -> ContactResult:
    """Hold the target ``joints`` where the source is in contact (see the module docstring).

    parents : (J,) int;  rest : (J, 3) target rest joints;  rotations : (F, J, 3, 3) local
    root : (F, 3) root joint positions;  joints : (C,) target joints;  contacts : (F, C) bool
    """
    options = options or IKOptions(max_iterations=8, tolerance=5e-4, regularization=1e-4)
    parents = np.asarray(parents, dtype=np.int64)
    joints = np.asarray(joints, dtype=np.int64)
    # Forward kinematics of the paths from the root to the held joints only.
    path = _closure(parents, joints)
    index = {int(j): i for i, j in enumerate(path)}
    path_parents = np.array([index.get(int(parents[j]), -1) for j in path], dtype=np.int64)
    path_rest = np.asarray(rest, dtype=np.float64)[path]
    path_levels = tree_levels(path_parents)
    world_r, pos = forward_kinematics(rotations[:, path], path_rest, path_parents, path_levels)
    pos = pos + (root - path_rest[path_levels[0][0]])[:, None]
    positions = pos[:, [index[int(j)] for j in joints]]
    goals, active = hold_goals(contacts, positions, max(0, int(round(BLEND * fps))))

    # The IK problem below the joint where the moving chains meet (the pelvis for the legs):
    # that joint becomes the root, turned and placed as the frame has it.
    chains = _chains(parents, joints)
    if chains.size == 0:  # only the root is held: no chain can move it
        return ContactResult(rotations.copy(), contacts, goals, 0, np.zeros(contacts.shape))
    top = _meeting(parents, np.where(parents[chains] >= 0, parents[chains], chains))
    tree = np.array([j for j in path if j == top or is_below(parents, int(j), top)])
    where = {int(j): i for i, j in enumerate(tree)}
    tree_parents = np.array([where.get(int(parents[j]), -1) for j in tree], dtype=np.int64)
    tree_rest = np.asarray(rest, dtype=np.float64)[tree]
    levels = tree_levels(tree_parents)
    local = rotations[:, tree]
    local[:, 0] = world_r[:, index[top]]
    shift = pos[:, index[top]] - tree_rest[0]  # world = model frame + shift
    held = np.array([where[int(j)] for j in joints])
    lower, upper = np.full((len(tree), 3), -np.inf), np.full((len(tree), 3), np.inf)

    out = rotations.copy()
    errors = np.zeros(contacts.shape)
    problems: dict[tuple, tuple] = {}
    previous, solved = None, 0
    moving = np.flatnonzero(active.any(axis=1))
    for f in counted(moving, "contacts", len(moving)):
        on = active[f]
        key = tuple(on.tolist())
        if key not in problems:
            # only the held joints are targets, only their chains move
            free = np.isin(tree, _chains(parents, joints[on]))
            problems[key] = (Skeleton(tree_parents, levels, tree_rest, free, lower, upper),
                             Targets.at_joints(held[on], goals[f, on], tree_rest),
                             np.flatnonzero(free))
        skeleton, targets, free_idx = problems[key]
        start = local[f].copy()
        if previous is not None and previous[0] == f - 1:
            # warm start: last frame's correction of each still-free joint, C = R_solved R^T
            same = np.isin(free_idx, previous[1])
            lookup = np.searchsorted(previous[1], free_idx[same])
            start[free_idx[same]] = previous[2][lookup] @ start[free_idx[same]]
        result = solve(skeleton, targets.moved_to(goals[f, on] - shift[f]),
                       matrix_to_rotvec(start), options)
        solved_rot = rotvec_to_matrix(result.pose[free_idx])
        out[f, tree[free_idx]] = solved_rot
        previous = (f, free_idx, solved_rot @ np.swapaxes(local[f, free_idx], -1, -2))
        errors[f, on] = result.errors
        solved += 1
    return ContactResult(out, contacts, goals, solved, errors)


def _closure(parents: np.ndarray, joints: np.ndarray) -> np.ndarray:
    """``joints`` and all their ancestors, sorted."""
    keep: set[int] = set()
    for j in joints:
        j = int(j)
        while j >= 0 and j not in keep:
            keep.add(j)
            j = int(parents[j])
    return np.array(sorted(keep), dtype=np.int64)



def _meeting(parents: np.ndarray, joints: np.ndarray) -> int:
    """The deepest joint that is ``joints[k]`` or an ancestor of it for every k."""
    paths = []
    for j in joints:
        chain = []
        j = int(j)
        while j >= 0:
            chain.append(j)
            j = int(parents[j])
        paths.append(chain[::-1])
    top = paths[0][0]
    for depth in range(min(len(p) for p in paths)):
        if len({p[depth] for p in paths}) != 1:
            break
        top = paths[0][depth]
    return top
