"""Retargeting: a motion of one skeleton onto another, on arrays, vectorised over frames.

Conventions (column vectors, world frame +Y up, metres). Both skeletons are at rest when all
local rotations are I, so every joint's world rotation at rest is I and a world rotation from
forward kinematics *is* the rotation relative to the rest orientation.

- ``map[t]`` is the source joint of target joint t, or -1 (unmapped).
- Bone direction of a mapped target joint t: ``d_t = J_t[c] - J_t[t]`` at rest, where c, the
  *direction child*, is the nearest mapped target descendant (through unmapped joints) whose
  source joint descends from ``map[t]`` and whose bone from t has a length in both skeletons
  (else the search goes on below it); with several, the one that best continues the bone into
  t (for the root-most mapped joint: the one pointing most upwards). Its source
  counterpart is ``d_s = J_s[map[c]] - J_s[map[t]]``. Where the way to c passes a mapped
  joint e whose source joint sits on ``map[t]`` (CMU's lowerback, of no length on its Hips,
  against makehuman's spine_01 above the pelvis), the source bone spans two target bones:
  t's own bone, to e, is the one aligned (``d_t = J_t[e] - J_t[t]``), and in every frame e
  turns by the smallest rotation that puts c back on the source bone's line from t (a span;
  the torso as a whole follows the source's then, not only its bones one by one).
- Alignment: ``A_t = S(A_p d_t -> d_s) A_p``, with ``S(a -> b)`` the smallest rotation taking
  direction a to b and ``A_p`` the alignment of t's nearest mapped ancestor (I for none). For
  the root-most joint this is the smallest rotation turning ``d_t`` onto ``d_s``; further down
  it is the smallest rotation on top of the parent's, so twist carries down a chain and a
  subtree that differs between the two rest poses by one rigid turn is aligned exactly by it
  (a joint without a direction child, a leaf, takes ``A_p``). Always ``A_t d_t ∥ d_s``. The
  root-most joint's is then turned about ``d_s`` until it also takes the target's
  thigh-to-thigh direction to the source's: an upright spine leaves the facing open, and a
  source facing +X (Rokoko's rest) would otherwise twist the target's shoulders a quarter turn.
- Transfer: with ``Q_s`` the world rotation in a frame (relative to rest) of the source joint
  that turns the bone, the *driver* (``map[t]``, or the deepest joint below it on the way to
  ``map[c]`` (``map[e]`` for a span) that still sits where ``map[t]`` sits: CMU's Neck, of
  no length on Spine1, turns the bone from the chest to Neck1, while the pelvis turns with
  the Hips, not with the lowerback on them), the target's is ``Q_t = Q_s A_t``. Then
  ``Q_t d_t ∥ Q_s d_s``: every mapped bone points the way its source bone points. Where the
  source bone passes a joint of its own that does not sit on ``map[t]`` (MakeHuman's thigh
  twist joint ``upperleg02`` half way to the knee), whose turn bends it, ``Q_t`` is then
  turned in every frame by the smallest rotation that puts the bone on the source joints'
  actual direction, ``p_s[map c] - p_s[map t]`` (an *aimed* joint). At the
  source's rest (``Q_s = I``) the target takes the source's rest pose; a skeleton onto itself
  gives ``A = I`` and the motion back exactly.
- Unmapped target joints keep local rotation I (at rest relative to their parent); local
  rotations follow from the target tree: ``R_t = Q_parent^T Q_t``.
- Root motion follows the *anchor*: the midpoint of the two thigh joints (the leg roots) when
  both legs are mapped, else the hips h (the root-most mapped target joint); the source's
  anchor is the midpoint of their source joints. The motion is scaled by k, the ratio of the
  legs' bone lengths (thigh to ankle, target / source), or without legs of the hips' heights
  over the lowest foot joint at rest. The target's anchor goes to ``A_t + k (a_s(f) - A_s)``
  (rest positions ``A``, source anchor ``a_s``) across the floor, and the root is placed under
  it through the target's own forward kinematics. The output's floor is y = 0.
- Height, when the source has feet: ``h(f)``, the source's feet over their floor, is per
  frame the least over its foot joints of their height less their rest height over the
  lowest of them (standing flat); the floor under the source is ``h`` in the frames where it
  stands (``grounded``: a foot near the floor and still), linear between those (its least
  value without any). The root's height puts the target's lowest sole point at
  ``k max(0, h(f) - floor(f))`` over its standing height: on the floor where the source
  stands, k times higher where it does not. Sole points are the feet's vertices blended with
  their skinning weights (``sole``; standing height 0), or without a mesh the target's foot
  joints (standing height: their rest height over the target's floor). A source whose rest
  pose is off its floor (CMU's hips at the origin, SMPL's template hanging below it) makes no
  difference. Without source feet the anchor's height follows ``A_t + k (a_s(f) - A_s)`` too,
  and the root is only raised where a sole point would go below its standing height.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from posecli.errors import PosecliError
from posecli.kernels.axes import UP
from posecli.kernels.kinematics import ancestor_matrix, is_below, tree_depths, tree_levels
from posecli.kernels.rotations import smallest_rotation
from posecli.motion.floor import feet_clearance, feet_over_floor, ground, lowest_sole
from posecli.motion.skeleton import SkeletonMotion

__all__ = ["RetargetPlan", "plan_retarget", "retarget", "retarget_arrays",
           "smallest_rotation", "source_ground"]


@dataclass(frozen=True, eq=False)
class RetargetPlan:
    """What a retarget between two skeletons needs, computed once from the rest poses.

    parents, levels : target tree;  rest : (J_t, 3) target rest joints, metres
    mapping : (J_t,) int source joint per target joint or -1;  align : (J_t, 3, 3) the A_t
    direction_child : (J_t,) int target joint defining each bone's direction or -1
    driver : (J_t,) int source joint whose world rotation a target joint takes (its mapped
    joint, or below it the deepest joint at its place on the way to the direction child's)
    anchors : (1 or 2,) target joints whose midpoint the root motion follows;  scale : k
    source_rest : (J_s, 3)
    feet : (n,) target joints held above the floor;  source_feet : (m,) source joints
    source_floor : height of the source's lowest foot joints at rest, metres
    sole_joints, sole_weights : (P, K) joints and weights that carry the points kept at or
    above ``sole_level`` (the output's floor is y = 0);  sole_points : (P, 3) their rest
    positions, metres;  sole_correctives : (P, 3, 9 (J_t - 1)) their pose correctives, or None
    feet_clearance : (m,) each source foot joint's height over the lowest of them at rest
    spans : (S, 3) int target joints (j, e, c) where one source bone (``map[j]`` to
    ``map[c]``, ``map[e]`` on ``map[j]``) spans two target bones (j to e, e to c): e turns
    per frame so that c lies along it from j
    aimed : (N,) int target joints whose source bone passes joints of its own on the way to
    the direction child's (MakeHuman's thigh twist joint ``upperleg02``): turned per frame
    onto the source bone's direction
    """

    parents: np.ndarray
    levels: tuple[np.ndarray, ...]
    rest: np.ndarray
    mapping: np.ndarray
    align: np.ndarray
    direction_child: np.ndarray
    driver: np.ndarray
    anchors: np.ndarray
    scale: float
    source_rest: np.ndarray
    feet: np.ndarray
    source_feet: np.ndarray
    source_floor: float
    sole_joints: np.ndarray
    sole_weights: np.ndarray
    sole_points: np.ndarray
    sole_correctives: np.ndarray | None
    sole_level: float
    feet_clearance: np.ndarray
    spans: np.ndarray
    aimed: np.ndarray

    @property
    def sole(self) -> tuple:
        """The sole points as :func:`posecli.motion.floor.lowest_sole` takes them."""
        return self.sole_joints, self.sole_weights, self.sole_points, self.sole_correctives


def _mapped_ancestor(parents: np.ndarray, mapping: np.ndarray) -> np.ndarray:
    out = np.full(len(parents), -1, dtype=np.int64)
    for j in np.concatenate(tree_levels(parents)):
        p = parents[j]
        if p >= 0:
            out[j] = p if mapping[p] >= 0 else out[p]
    return out


def _direction_options(j, children, mapping, s_par, s_rest, t_rest) -> list[int]:
    """Mapped descendants of j that can give its bone direction: the nearest along each
    branch whose bone from j has a length in both skeletons (past zero-length bones, as CMU's
    LowerBack sits on its Hips) and whose source joint descends from j's."""
    out, stack = [], list(children[j])
    while stack:
        c = stack.pop()
        if not is_below(s_par, mapping[c], mapping[j]):
            continue
        if (np.linalg.norm(t_rest[c] - t_rest[j]) > 1e-9
                and np.linalg.norm(s_rest[mapping[c]] - s_rest[mapping[j]]) > 1e-9):
            out.append(c)
        else:
            stack.extend(children[c])
    return sorted(out)


def _driver(s_par, s_rest, top: int, below: int) -> int:
    """The deepest source joint on the way from ``top`` down to ``below`` that sits where
    ``top`` sits: its rotation turns the bone to ``below`` (CMU's Neck, of no length on
    Spine1, turns the bone from the chest to Neck1)."""
    path, j = [], int(s_par[below])
    while j >= 0 and j != top:
        path.append(j)
        j = int(s_par[j])
    out = top
    for j in reversed(path):
        if np.linalg.norm(s_rest[j] - s_rest[top]) > 1e-9:
            break
        out = j
    return out


def _chain_length(rest: np.ndarray, chain) -> float:
    points = rest[np.asarray(chain)]
    return float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum())


def _ratio(target: float, source: float, what: str) -> float:
    """The scale ``target / source``, refused when the source's measure has no length."""
    if not source > 1e-6 * max(target, 1e-9):
        raise PosecliError(f"retarget: the source skeleton's {what} are {source:.3g} m (the "
                           f"target's {target:.3g} m): expected a length to scale the motion "
                           "by, found none (its joints sit at one point)")
    return float(target / source)


def _floor(rest: np.ndarray, feet: np.ndarray) -> float:
    return float(np.min(rest[feet, UP])) if len(feet) else float(np.min(rest[:, UP]))


def _facing(align: np.ndarray, d_s: np.ndarray, sideways) -> np.ndarray:
    """``align`` turned about ``d_s`` so that it also takes the target's sideways direction
    (thigh to thigh) to the source's, both seen across ``d_s``."""
    if sideways is None:
        return align
    n = d_s / np.linalg.norm(d_s)
    a, b = align @ sideways[0], sideways[1]
    a, b = a - (a @ n) * n, b - (b @ n) * n
    if min(np.linalg.norm(a), np.linalg.norm(b)) < 1e-9:
        return align
    if a @ b / (np.linalg.norm(a) * np.linalg.norm(b)) < -1.0 + 1e-9:
        return (2.0 * np.outer(n, n) - np.eye(3)) @ align  # a half turn about d_s
    return smallest_rotation(a, b) @ align


def _first_on_path(up_anc: np.ndarray, j: int, c: int, t_rest: np.ndarray) -> int:
    """The mapped target joint next below ``j`` on the way to its direction child ``c``: the
    end of j's own bone (``c`` itself, or a joint whose source counterpart sits on j's, as
    makehuman's spine_01 for CMU's lowerback on the Hips), if that bone has a length."""
    first = c
    while up_anc[first] != j:
        first = int(up_anc[first])
    return first if np.linalg.norm(t_rest[first] - t_rest[j]) > 1e-9 else c


def _alignments(s_par, s_rest, t_par, t_rest, mapping, levels, sideways=None):
    """(align (J_t, 3, 3), direction_child (J_t,), spans (S, 3)) as the module docstring says;
    ``sideways``
    (target, source) thigh-to-thigh vectors turn the root-most alignment about its bone to the
    source's facing (a spine is upright in both: its direction alone leaves the yaw open)."""
    up_anc = _mapped_ancestor(t_par, mapping)
    n = len(t_par)
    children: list[list[int]] = [[] for _ in range(n)]
    for j in range(n):
        if mapping[j] >= 0 and up_anc[j] >= 0:
            children[up_anc[j]].append(j)
    align = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
    direction = np.full(n, -1, dtype=np.int64)
    bone_end = np.full(n, -1, dtype=np.int64)
    spans = []
    for j in np.concatenate(levels):
        if mapping[j] < 0:
            continue
        a_p = align[up_anc[j]] if up_anc[j] >= 0 else np.eye(3)
        options = _direction_options(j, children, mapping, s_par, s_rest, t_rest)
        align[j] = a_p
        if not options:
            continue
        incoming = (t_rest[j] - t_rest[up_anc[j]]) if up_anc[j] >= 0 else np.eye(3)[UP]
        if np.linalg.norm(incoming) < 1e-9:
            incoming = np.eye(3)[UP]
        incoming = incoming / np.linalg.norm(incoming)
        score = [incoming @ (t_rest[c] - t_rest[j]) / np.linalg.norm(t_rest[c] - t_rest[j])
                 for c in options]
        c = options[int(np.argmax(score))]
        direction[j], bone_end[j] = c, _first_on_path(up_anc, j, c, t_rest)
        d_t = a_p @ (t_rest[bone_end[j]] - t_rest[j])
        d_s = s_rest[mapping[c]] - s_rest[mapping[j]]
        align[j] = smallest_rotation(d_t, d_s) @ a_p
        if up_anc[j] < 0:
            align[j] = _facing(align[j], d_s, sideways)
        e = bone_end[j]
        if e != c and up_anc[c] == e:
            spans.append((j, e, c))
    return align, direction, np.array(spans, dtype=np.int64).reshape(-1, 3)


def _scale(s_rest, t_rest, mapping, anchors, mapped_legs, floor_t, floor_s) -> float:
    """k: the legs' bone lengths (a rest pose may splay them: CMU's does), else the anchors'
    heights over the feet, else the skeletons' heights."""
    if len(mapped_legs) == 2 and all(len(leg) > 1 for leg in mapped_legs):
        length_t = sum(_chain_length(t_rest, leg) for leg in mapped_legs)
        length_s = sum(_chain_length(s_rest, mapping[leg]) for leg in mapped_legs)
        return _ratio(length_t, length_s, "legs' bone lengths")
    rise_t = t_rest[anchors, UP].mean() - floor_t
    rise_s = s_rest[mapping[anchors], UP].mean() - floor_s
    if rise_t > 1e-6 and rise_s > 1e-6:
        return float(rise_t / rise_s)
    return _ratio(np.ptp(t_rest[:, UP]), np.ptp(s_rest[:, UP]), "heights")


def plan_retarget(source_parents: np.ndarray, source_rest: np.ndarray,
                  target_parents: np.ndarray, target_rest: np.ndarray, mapping: np.ndarray, *,
                  target_feet=(), source_feet=(), target_floor: float | None = None, legs=(),
                  sole=None) -> RetargetPlan:
    """Alignments, direction children, hips and scale (see the module docstring).

    source_rest : (J_s, 3), target_rest : (J_t, 3) rest joints, metres;  mapping : (J_t,) int
    target_feet, source_feet : joint indices of feet and toes (floor and scale; empty: the
    lowest joint at rest sets the floor)
    target_floor : height of the target's floor at rest (a body's lowest rest vertex), or None
    (its lowest foot joint);  legs : the target's two legs as joint chains (thigh, shin, foot)
    sole : (joints (P, K) int, weights (P, K), points (P, 3) rest positions, metres): the
    target's sole blended by its skin (:func:`posecli.motion.floor.sole_points`), or None:
    the feet joints
    """
    s_par, t_par = np.asarray(source_parents), np.asarray(target_parents)
    s_rest = np.asarray(source_rest, dtype=np.float64)
    t_rest = np.asarray(target_rest, dtype=np.float64)
    mapping = np.asarray(mapping, dtype=np.int64)
    levels = tree_levels(t_par)
    legs = [[int(j) for j in leg] for leg in legs]
    mapped_legs = [leg for leg in legs if leg and all(mapping[j] >= 0 for j in leg)]
    sideways = None
    if len(mapped_legs) == 2:
        (l_t, r_t) = (leg[0] for leg in mapped_legs)
        sideways = (t_rest[l_t] - t_rest[r_t], s_rest[mapping[l_t]] - s_rest[mapping[r_t]])
    align, direction, spans = _alignments(s_par, s_rest, t_par, t_rest, mapping, levels,
                                             sideways)
    mapped = np.flatnonzero(mapping >= 0)
    if mapped.size == 0:
        raise PosecliError("retarget: no target joint is mapped to a source joint")
    hips = int(mapped[np.argmin(tree_depths(t_par, levels)[mapped])])
    t_feet = np.asarray(target_feet, dtype=np.int64)
    s_feet = np.asarray(source_feet, dtype=np.int64)
    floor_t, floor_s = _floor(t_rest, t_feet), _floor(s_rest, s_feet)
    anchors = np.array([leg[0] for leg in mapped_legs] if len(mapped_legs) == 2 else [hips],
                       dtype=np.int64)
    scale = _scale(s_rest, t_rest, mapping, anchors, mapped_legs, floor_t, floor_s)
    ground_t = floor_t if target_floor is None else float(target_floor)
    ends = direction.copy()
    ends[spans[:, 0]] = spans[:, 1]
    driver = np.array([_driver(s_par, s_rest, mapping[j], mapping[e]) if e >= 0 else mapping[j]
                       for j, e in enumerate(ends)], dtype=np.int64)
    starts = np.zeros(len(t_par), dtype=bool)  # a span's first joint aims its own bone
    starts[spans[:, 0]] = True
    aimed = np.array([j for j, c in enumerate(direction) if c >= 0 and not starts[j]
                      and s_par[mapping[c]] != driver[j]], dtype=np.int64)
    if sole is None:
        sole_joints, sole_weights = t_feet[:, None], np.ones((t_feet.size, 1))
        sole_points, sole_correctives = t_rest[t_feet], None
        sole_level = max(0.0, floor_t - ground_t)
    else:
        sole_joints = np.asarray(sole[0], dtype=np.int64)
        sole_weights = np.asarray(sole[1], dtype=np.float64)
        sole_points = np.asarray(sole[2], dtype=np.float64)
        sole_correctives = sole[3] if len(sole) > 3 else None
        sole_level = 0.0
    return RetargetPlan(t_par, levels, t_rest, mapping, align, direction, driver, anchors,
                        scale, s_rest, t_feet, s_feet, floor_s, sole_joints, sole_weights,
                        sole_points, sole_correctives, sole_level,
                        feet_clearance(s_rest, s_feet), spans, aimed)


def _governing(plan: RetargetPlan) -> np.ndarray:
    """For each target joint, the column of its world rotation among the mapped joints'
    (itself when mapped, else its nearest mapped ancestor's, else the trailing identity)."""
    mapped = np.flatnonzero(plan.mapping >= 0)
    column = np.full(len(plan.parents), len(mapped), dtype=np.int64)
    column[mapped] = np.arange(len(mapped))
    for idx in plan.levels[1:]:
        off = idx[plan.mapping[idx] < 0]
        column[off] = column[plan.parents[off]]
    return column


def _local_and_points(plan: RetargetPlan, source_rotations: np.ndarray,
                      source_positions: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Local rotations of every target joint, the positions of its anchors ``(F, n, 3)`` and the
    height of its lowest sole point ``(F,)`` relative to the root joint (linear blend skinning),
    touching only the mapped joints and the paths to those points."""
    frames = source_rotations.shape[0]
    mapped = np.flatnonzero(plan.mapping >= 0)
    eye = np.broadcast_to(np.eye(3), (frames, 1, 3, 3))
    world_m = np.concatenate([source_rotations[:, plan.driver[mapped]] @ plan.align[mapped],
                              eye], axis=1)
    column = _governing(plan)
    _aim(plan, world_m, column, source_positions)
    _follow_spans(plan, world_m, column)
    above = np.array([column[p] if p >= 0 else len(mapped) for p in plan.parents[mapped]])
    local = np.empty((frames, len(plan.parents), 3, 3))
    local[:] = np.eye(3)
    # R[f, m] = Q[f, parent(m)]^T Q[f, m]; unmapped joints between keep I
    local[:, mapped] = np.swapaxes(world_m[:, above], -1, -2) @ world_m[:, :len(mapped)]
    ends = np.unique(np.concatenate([plan.anchors, plan.sole_joints.ravel()]))
    on_path = ancestor_matrix(plan.parents, plan.levels)[ends].any(axis=0)  # they and above
    pos = np.zeros((frames, len(plan.parents), 3))
    for idx in plan.levels[1:]:
        idx = idx[on_path[idx]]
        par = plan.parents[idx]
        # p[f, j] = p[f, parent] + Q[f, parent] (J_j - J_parent)
        pos[:, idx] = pos[:, par] + (world_m[:, column[par]] @ (
            plan.rest[idx] - plan.rest[par])[..., None])[..., 0]
    if not plan.sole_joints.size:
        return local, pos[:, plan.anchors], None
    lowest = lowest_sole(world_m[:, column], pos, plan.rest, plan.sole, local)
    return local, pos[:, plan.anchors], lowest


def _aim(plan: RetargetPlan, world: np.ndarray, column: np.ndarray,
         source_positions: np.ndarray) -> None:
    """Turn, in place, the world rotation of each aimed joint t by the smallest rotation that
    takes its bone (to its direction child c) onto the source's, ``p_s[map c] - p_s[map t]``
    in each frame: a source joint between them bends the bone its driver does not turn."""
    for t in plan.aimed.tolist():
        c = int(plan.direction_child[t])
        bone = world[:, column[t]] @ (plan.rest[c] - plan.rest[t])
        seen = source_positions[:, plan.mapping[c]] - source_positions[:, plan.mapping[t]]
        folded = np.linalg.norm(seen, axis=-1) < 1e-9  # the source's joints meet: left be
        seen[folded] = bone[folded]
        world[:, column[t]] = smallest_rotation(bone, seen) @ world[:, column[t]]


def _follow_spans(plan: RetargetPlan, world: np.ndarray, column: np.ndarray) -> None:
    """Turn, in place, the world rotation (F, M + 1, 3, 3) of the middle joint e of each span
    (j, e, c) by the smallest rotation that puts c on the source bone's line from j: with
    ``u`` that line's direction (where e's bone points), ``a = Q_j (J_e - J_j)`` and the bone
    ``b = Q_e (J_c - J_e)``, c goes to ``j + s u`` where ``|s u - a| = |b|``, the farther
    root (the nearest point of the line when it is out of reach)."""
    rest = plan.rest
    for j, e, c in plan.spans.tolist():
        a = world[:, column[j]] @ (rest[e] - rest[j])  # (F, 3)
        b = world[:, column[e]] @ (rest[c] - rest[e])
        u = b / np.linalg.norm(b, axis=-1, keepdims=True)
        au = np.sum(a * u, axis=-1)
        reach = au * au - np.sum(a * a, axis=-1) + np.sum(b * b, axis=-1)
        wanted = (au + np.sqrt(np.maximum(reach, 0.0)))[:, None] * u - a
        world[:, column[e]] = smallest_rotation(b, wanted) @ world[:, column[e]]


def source_ground(plan: RetargetPlan, source_positions: np.ndarray) -> float:
    """The lowest the source's feet go over the clip (the lowest foot joint at rest when the
    source has no feet), metres."""
    if not plan.source_feet.size:
        return plan.source_floor
    return float(source_positions[:, plan.source_feet, UP].min())


def retarget_arrays(plan: RetargetPlan, source_rotations: np.ndarray,
                    source_positions: np.ndarray, grounded: np.ndarray | None = None
                    ) -> tuple[np.ndarray, np.ndarray]:
    """The retarget of a source motion given by its forward kinematics.

    source_rotations : (F, J_s, 3, 3) world rotations;  source_positions : (F, J_s, 3) metres
    grounded : (F,) bool frames where the source stands on its floor (a foot in contact), or
    None: its feet are on the floor where they are lowest over the clip
    -> (local rotations (F, J_t, 3, 3), root positions (F, 3) of the target, metres)
    """
    k = plan.scale
    s_anchor = source_positions[:, plan.mapping[plan.anchors]].mean(axis=1)
    rest_s = plan.source_rest[plan.mapping[plan.anchors]].mean(axis=0)
    rest_t = plan.rest[plan.anchors].mean(axis=0)
    local, anchors, lowest = _local_and_points(plan, source_rotations, source_positions)
    root = rest_t + k * (s_anchor - rest_s) - anchors.mean(axis=1)
    if lowest is None:
        return local, root
    if plan.source_feet.size:
        # the sole k (h(f) - floor(f)) over its standing height: on it where the source stands
        over = feet_over_floor(source_positions, plan.source_feet, plan.feet_clearance)
        rise = np.maximum(0.0, over - ground(over, grounded))
        root[:, UP] = k * rise + plan.sole_level - lowest
    else:
        root[:, UP] += np.maximum(0.0, plan.sole_level - lowest - root[:, UP])
    return local, root


def retarget(source: SkeletonMotion, plan: RetargetPlan, names) -> SkeletonMotion:
    """``source`` on the plan's target skeleton (joint ``names``), as a SkeletonMotion."""
    rot, pos = source.world()
    local, root = retarget_arrays(plan, rot, pos)
    rest = plan.rest
    offsets = rest - np.where((plan.parents >= 0)[:, None], rest[np.maximum(plan.parents, 0)],
                              0.0)
    return SkeletonMotion(tuple(names), plan.parents, offsets, local, root, source.fps)
