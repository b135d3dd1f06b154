"""Planted feet: where the source's foot is on its floor, the target's sole is put where the
source's foot is, scaled, by bending the target's leg (pure arrays; conventions as in
:mod:`posecli.motion.retarget`: column vectors, +Y up, metres).

One root height serves both feet. When the target's proportions differ from the source's
(shins longer than its thighs, a foot whose sole meets its joints otherwise), bones that
point exactly where the source's do put one foot lower than the source has it: that one
reaches the floor and the other hangs over it, or a foot the source lifts a little stays on
the floor. :func:`plant_feet` moves each foot straight up or down onto its wanted height by
a two-bone solve of its leg: the hip stays, the knee keeps its side of the hip-to-ankle
line, the foot keeps its world rotation, and the thigh and shin turn by at most :data:`MOST`
from the directions the source gave them. Where every leg is held the body goes half way
between what they want; a leg that cannot bend up so far brings the body up, one that
cannot stretch so far brings it down, the other legs bending to keep their soles where
they were.

How much is held is a weight per frame and leg: 1 while the source's foot, scaled, is
within :data:`NEAR` of its floor, 0 from :data:`FREE` over it, smooth between, so nothing
jumps as a foot lands or lifts. A sole within :data:`SLACK` of its wanted height is left
where the bones put it, and none is left below the floor.
"""

from __future__ import annotations

import numpy as np

from posecli.kernels.kinematics import forward_kinematics
from posecli.kernels.rotations import smallest_rotation
from posecli.motion.floor import lowest_sole

__all__ = ["FREE", "MOST", "NEAR", "SLACK", "holding", "plant_feet", "sole_heights"]

SLACK = 2e-3  # metres a sole may stand off its wanted height before its leg is bent
NEAR, FREE = 5e-3, 30e-3  # metres: a source foot held fully up to NEAR, free from FREE
_STRAIGHTEST = np.radians(3.0)  # a knee is not stretched straighter than this
MOST = np.radians(8.0)  # radians a thigh or shin turns by at most to plant its foot


def holding(height: np.ndarray) -> np.ndarray:
    """The weight of each leg's hold from the source foot's scaled height over its floor
    (any shape, metres): 1 up to :data:`NEAR`, 0 from :data:`FREE`, smoothstep between."""
    x = np.clip((FREE - np.asarray(height, dtype=np.float64)) / (FREE - NEAR), 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def sole_heights(local: np.ndarray, root: np.ndarray, rest: np.ndarray, parents: np.ndarray,
                 levels, soles) -> np.ndarray:
    """(F, S) the height of each leg's lowest sole point, blended linearly (with its pose
    correctives where the sole has them).

    local : (F, J, 3, 3) local rotations;  root : (F, 3) the root joint's world positions
    rest : (J, 3);  soles : per leg (joints (P, K), weights (P, K), rest points (P, 3) and
    correctives or None) as :func:`posecli.motion.floor.sole_points` gives them
    """
    rot, pos = _posed(local, root, rest, parents, levels)
    return np.stack([lowest_sole(rot, pos, rest, sole, local) for sole in soles], axis=1)


def plant_feet(local: np.ndarray, root: np.ndarray, rest: np.ndarray, parents: np.ndarray,
               levels, legs, soles, wanted: np.ndarray, hold: np.ndarray, *,
               move_body: bool = True, reference: np.ndarray | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
    """Local rotations and root positions with each leg's sole moved by ``hold`` times how
    far it stands off its ``wanted`` height beyond :data:`SLACK`.

    local : (F, J, 3, 3);  root : (F, 3) the root joint's world positions;  rest : (J, 3)
    legs : (S, 3) int (thigh, shin, foot) per leg;  soles : per leg as :func:`sole_heights`
    wanted : (F, S) metres;  hold : (F, S) in [0, 1] (:func:`holding`)
    move_body : whether the root may move (half way between two held legs' moves, and down
    where a leg cannot stretch so far); without, only the legs move
    reference : (F, J, 3, 3) local rotations the thigh and shin turn away from by at most
    :data:`MOST` (default ``local``: the pose the bones followed before an earlier plant)
    -> (local (F, J, 3, 3), root (F, 3)): only the thigh, shin and foot rotations of the legs
    moved and the root's height change
    """
    legs = np.asarray(legs, dtype=np.int64).reshape(-1, 3)
    tree = (rest, parents, levels)
    heights = sole_heights(local, root, *tree, soles)
    off = heights - wanted
    # never under the floor, even within the slack
    goal = np.maximum(heights - hold * np.sign(off) * np.maximum(np.abs(off) - SLACK, 0.0),
                      0.0)
    rows = np.flatnonzero(np.any(goal != heights, axis=1))
    local, root = local.copy(), root.copy()
    if not rows.size:
        return local, root
    part, base, goal = local[rows], root[rows].copy(), goal[rows]
    ref = _directions(local[rows] if reference is None else reference[rows], tree, legs)
    # where every leg is held, the body goes half way between the moves its legs want, so
    # that each bends by half the difference between them
    move = heights[rows] - goal
    if move_body:
        base[:, 1] -= np.prod(hold[rows], axis=1) * 0.5 * (move.max(axis=1)
                                                           + move.min(axis=1))
    part, short = _reach(part, base, tree, legs, soles, goal, ref)
    # a leg that could not bend up so far (its turn used up): the body up by as much
    under = np.flatnonzero(short.min(axis=1) < -1e-6)
    if under.size:
        base[under, 1] -= short[under].min(axis=1)
        part[under], short[under] = _reach(local[rows[under]], base[under], tree, legs, soles,
                                           goal[under], ref[under])
    # a leg that could not get so far down: the body down by as much, every leg to its goal,
    # where no sole then stays under its goal (the other legs bend as far as it takes)
    drop = np.maximum(short.max(axis=1), 0.0)
    low = np.flatnonzero(drop > 1e-6)
    if low.size and move_body:
        lowered = base[low].copy()
        lowered[:, 1] -= drop[low]
        bent, left = _reach(local[rows[low]], lowered, tree, legs, soles, goal[low],
                            ref[low])
        ok = np.all(left >= -1e-4, axis=1)
        part[low[ok]], base[low[ok]] = bent[ok], lowered[ok]
    local[rows], root[rows] = part, base
    return local, root


def _posed(local, root, rest, parents, levels):
    rot, pos = forward_kinematics(local, rest, parents, levels)
    return rot, pos + (root - rest[levels[0][0]])[:, None]


def _directions(local, tree, legs) -> np.ndarray:
    """(F, S, 2, 3) the unit world directions of each leg's thigh and shin."""
    _, pos = forward_kinematics(local, *tree)
    legs = np.asarray(legs)
    d = np.stack([pos[:, legs[:, 1]] - pos[:, legs[:, 0]],
                  pos[:, legs[:, 2]] - pos[:, legs[:, 1]]], axis=2)
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def _reach(local, root, tree, legs, soles, goal, ref, passes: int = 3):
    """Each leg's sole onto ``goal`` (F, S) as far as the leg goes, every leg moved from its
    pose in ``local`` -> (local, how far over its goal each sole is left (F, S))."""
    rest, parents, levels = tree
    rot, pos = _posed(local, root, *tree)
    left = np.stack([lowest_sole(rot, pos, rest, sole, local) for sole in soles],
                    axis=1) - goal
    drop = np.zeros_like(goal)
    moved = local
    for _ in range(passes):  # the sole moves with the shin's share of its skin a little too
        drop += np.where(np.abs(left) > 1e-9, left, 0.0)
        moved = local.copy()
        for s, leg in enumerate(legs):
            idx = np.flatnonzero(drop[:, s] != 0.0)
            if idx.size:
                _move_ankle(moved, rot, pos, idx, drop[idx, s], leg, parents, rest,
                            ref[idx, s])
        r, p = _posed(moved, root, *tree)
        left = np.stack([lowest_sole(r, p, rest, sole, moved) for sole in soles],
                        axis=1) - goal
    return moved, left


def _move_ankle(local, rot, pos, idx, drop, leg, parents, rest, ref) -> None:
    """Move the ankle of ``leg`` down by ``drop`` (n,) (up where negative) in frames ``idx``,
    in place in ``local``, as far as the leg stretches and by less where the thigh or the
    shin would turn by more than :data:`MOST` from their directions ``ref`` (n, 2, 3)
    (the move scaled down to that turn)."""
    thigh, shin, foot = (int(j) for j in leg)
    r_thigh, r_shin, turned = _two_bone(rot, pos, idx, drop, leg, parents, rest, ref)
    over = np.flatnonzero(turned > MOST)
    if over.size:  # the largest share of the move that turns them by no more (bisected)
        lo, hi = np.zeros(over.size), np.ones(over.size)
        for _ in range(12):
            mid = 0.5 * (lo + hi)
            turn = _two_bone(rot, pos, idx[over], drop[over] * mid, leg, parents, rest,
                             ref[over])[2]
            lo, hi = np.where(turn <= MOST, mid, lo), np.where(turn <= MOST, hi, mid)
        fit = _two_bone(rot, pos, idx[over], drop[over] * lo, leg, parents, rest, ref[over])
        r_thigh[over], r_shin[over] = fit[0], fit[1]
    above = rot[idx, parents[thigh]] if parents[thigh] >= 0 else np.eye(3)
    local[idx, thigh] = np.swapaxes(above, -1, -2) @ r_thigh
    local[idx, shin] = np.swapaxes(r_thigh, -1, -2) @ r_shin
    local[idx, foot] = np.swapaxes(r_shin, -1, -2) @ rot[idx, foot]


def _two_bone(rot, pos, idx, drop, leg, parents, rest, ref):
    """The world rotations of thigh and shin (n, 3, 3) that move the ankle down by ``drop``,
    and the larger of the angles (n,) between their bones and the directions ``ref``,
    radians."""
    thigh, shin, foot = (int(j) for j in leg)
    hip, knee, ankle = pos[idx, thigh], pos[idx, shin], pos[idx, foot]
    l1 = float(np.linalg.norm(rest[shin] - rest[thigh]))
    l2 = float(np.linalg.norm(rest[foot] - rest[shin]))
    reach = ankle - drop[:, None] * np.eye(3)[1] - hip
    dist = np.linalg.norm(reach, axis=1)
    now = np.linalg.norm(ankle - hip, axis=1)
    longest = np.sqrt(l1 * l1 + l2 * l2 + 2.0 * l1 * l2 * np.cos(_STRAIGHTEST))
    span = np.clip(dist, abs(l1 - l2) + 1e-6, np.maximum(longest, now))
    u = reach / np.maximum(dist, 1e-12)[:, None]
    # the knee's side of the hip-to-ankle line, kept (a straight leg bends where its foot
    # points)
    side = _across(knee - hip, u)
    toward = _across(rot[idx, foot] @ _forward(rest, foot, parents), u)
    side = np.where(np.linalg.norm(side, axis=1, keepdims=True) > 1e-9, side, toward)
    side /= np.maximum(np.linalg.norm(side, axis=1, keepdims=True), 1e-12)
    cos_a = np.clip((l1 * l1 + span * span - l2 * l2) / (2.0 * l1 * span), -1.0, 1.0)
    new_knee = hip + l1 * (cos_a[:, None] * u + np.sqrt(1.0 - cos_a * cos_a)[:, None] * side)
    turn = smallest_rotation(knee - hip, new_knee - hip)
    r_thigh = turn @ rot[idx, thigh]
    r_shin = turn @ rot[idx, shin]
    bend = smallest_rotation(r_shin @ (rest[foot] - rest[shin]),
                             hip + span[:, None] * u - new_knee)
    r_shin = bend @ r_shin
    bones = np.stack([r_thigh @ (rest[shin] - rest[thigh]), r_shin @ (rest[foot] - rest[shin])],
                     axis=1)
    cos = np.sum(bones * ref, axis=-1) / np.linalg.norm(bones, axis=-1)
    return r_thigh, r_shin, np.arccos(np.clip(cos, -1.0, 1.0)).max(axis=1)


def _across(v: np.ndarray, u: np.ndarray) -> np.ndarray:
    """The part of ``v`` (n, 3) across the unit directions ``u`` (n, 3)."""
    return v - np.sum(v * u, axis=1, keepdims=True) * u


def _forward(rest: np.ndarray, foot: int, parents: np.ndarray) -> np.ndarray:
    """The foot's rest direction to its first child (its toes), or +Z without one."""
    children = np.flatnonzero(np.asarray(parents) == foot)
    if children.size:
        d = rest[children[0]] - rest[foot]
        d[1] = 0.0
        if np.linalg.norm(d) > 1e-9:
            return d / np.linalg.norm(d)
    return np.array([0.0, 0.0, 1.0])
