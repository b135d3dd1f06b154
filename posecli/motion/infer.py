"""Body parts of a skeleton from its rest pose alone, for rigs whose joint names say nothing.

The parts are the canonical ones of :mod:`posecli.motion.joint_maps`. Along a chain of joints,
joints that sit where their parent sits (CMU's ``LHipJoint`` on ``Hips``) are one *point*
with it; a point is represented by its deepest joint, the one whose rotation turns the bone to
the next point. Then:

- legs: the lowest leaf, and the lowest other leaf whose chain parts from it more than a
  third of the root's height over the floor above the floor; they meet at the pelvis. Along a
  leg, the thigh is the first point whose bone drops more than a quarter of the leg's drop,
  the ankle the first point after it whose bone runs more along the floor than down (or the
  last point), the knee the point between them nearest to their mid-height, the toe the point
  after the ankle;
- facing: the feet point forward (the horizontal from ankle to toe; +Z without toes), the
  left is ``up x forward``; a leg's side is the side its thigh lies on;
- arms: the two leaves reaching farthest to the left and to the right; they meet at the chest.
  Along an arm, shoulder, elbow and wrist are the three points whose upper arm and forearm
  come closest to 0.72 and 0.58 of the thigh's length (a human's proportions); the point
  before the shoulder is the clavicle;
- hips: where the legs and the chest meet; spine and spine1: the first two points between the
  hips and the chest; neck and head: the first two points from the chest to the highest leaf
  (the head alone when there is only one).
"""

from __future__ import annotations

import numpy as np

from posecli.kernels.axes import UP
from posecli.kernels.kinematics import ancestors, common_ancestor, is_below

__all__ = ["MAIN_PARTS", "infer_parts", "missing_parts"]

# The parts a retarget must map (the spine: any of spine, spine1, chest).
MAIN_PARTS = ("l_thigh", "r_thigh", "l_shin", "r_shin", "l_upperarm", "r_upperarm",
              "l_forearm", "r_forearm", "spine", "head")
_SPINE = ("spine", "spine1", "chest")
_ARM = (0.72, 0.58)  # upper arm and forearm over the thigh


def missing_parts(parts: dict[str, int], mapped=None) -> list[str]:
    """The main parts (:data:`MAIN_PARTS`) that ``parts`` (part -> joint) lacks (``mapped``
    None), or that it has but whose joints ``mapped(joint)`` all reject."""
    def lacks(group):
        present = [p for p in group if p in parts]
        if mapped is None:
            return not present
        return bool(present) and not any(mapped(parts[p]) for p in present)

    return [p for p in MAIN_PARTS if lacks(_SPINE if p == "spine" else (p,))]


def _path(parents: np.ndarray, top: int, leaf: int) -> list[int]:
    """Joints strictly below ``top`` down to ``leaf``, root-most first ([] if not below)."""
    out, j = [], leaf
    while j >= 0 and j != top:
        out.append(j)
        j = int(parents[j])
    return out[::-1] if j == top else []


def _points(parents, rest, top, leaf, eps) -> list[tuple[int, np.ndarray]]:
    """Points of the chain from ``top`` to ``leaf``: (deepest joint, position); the first
    point is ``top``'s own (its joint -1 when no joint of the chain sits there)."""
    points = [(-1, rest[top])]
    for j in _path(parents, top, leaf):
        if np.linalg.norm(rest[j] - points[-1][1]) <= eps:
            points[-1] = (j, points[-1][1])
        else:
            points.append((j, rest[j]))
    return points


def _legs(parents, rest, leaves, eps):
    """(pelvis, two leg leaves) or None."""
    order = sorted(leaves, key=lambda j: rest[j, UP])
    if len(order) < 2:
        return None
    low = order[0]
    root = ([low, *ancestors(parents, low)])[-1]
    reach = (rest[root, UP] - rest[low, UP]) / 3.0
    for other in order[1:]:
        m = common_ancestor(parents, [low, other])
        if rest[m, UP] - max(rest[low, UP], rest[other, UP]) > max(reach, eps):
            return m, (low, other)
    return None


def _leg(points) -> dict[str, int] | None:
    """thigh, shin, foot, toe of a leg's points (below the pelvis point)."""
    pos = np.array([p for _, p in points])
    drop = pos[1:-1, UP] - pos[2:, UP]
    length = np.linalg.norm(pos[2:] - pos[1:-1], axis=1)
    total = pos[1, UP] - pos[:, UP].min()
    down = np.flatnonzero(drop > 0.25 * total)
    if not down.size:
        return None
    thigh = int(down[0]) + 1
    flat = [i for i in range(thigh + 1, len(points) - 1) if drop[i - 1] < 0.5 * length[i - 1]]
    ankle = flat[0] if flat else len(points) - 1
    mid = 0.5 * (pos[thigh, UP] + pos[ankle, UP])
    between = range(thigh + 1, ankle)
    if not between:
        return None
    knee = min(between, key=lambda i: abs(pos[i, UP] - mid))
    out = {"thigh": points[thigh][0], "shin": points[knee][0], "foot": points[ankle][0]}
    if ankle + 1 < len(points):
        out["toe"] = points[ankle + 1][0]
    return out


def _arm(points, thigh: float, forks: set[int]) -> dict[str, int] | None:
    """clavicle, upperarm, forearm, hand of an arm's points (from the chest point); the hand is
    the first point past the elbow where the chain forks (the fingers or the thumb leave),
    if any."""
    pos = np.array([p for _, p in points])
    n, best, pick = len(points), np.inf, None
    for s in range(1, n - 2):
        for e in range(s + 1, n - 1):
            fork = next((i for i in range(e + 1, n) if points[i][0] in forks), None)
            for w in range(e + 1, n) if fork is None else (fork,):
                cost = (abs(np.linalg.norm(pos[e] - pos[s]) - _ARM[0] * thigh)
                        + abs(np.linalg.norm(pos[w] - pos[e]) - _ARM[1] * thigh))
                if cost < best:
                    best, pick = cost, (s, e, w)
    if pick is None:
        return None
    s, e, w = pick
    out = {"upperarm": points[s][0], "forearm": points[e][0], "hand": points[w][0]}
    if points[s - 1][0] >= 0:
        out["clavicle"] = points[s - 1][0]
    return out


def _forks(parents, rest, eps) -> set[int]:
    """Joints at places where the chain forks: two or more bones leave the place (a leaf
    joint there counts as one: its End Site, which is no joint, makes a bone, as CMU's
    thumbs)."""
    has_child = np.zeros(len(parents), dtype=bool)
    has_child[parents[parents >= 0]] = True
    count: dict[int, int] = {}
    for j, p in enumerate(parents):
        if p < 0:
            continue
        moved = np.linalg.norm(rest[j] - rest[p]) > eps
        if moved or not has_child[j]:
            top = _place_top(parents, rest, int(p), eps)
            count[top] = count.get(top, 0) + 1
    return {j for top, n in count.items() if n >= 2 for j in _group(parents, rest, top, eps)}


def _place_top(parents, rest, j, eps) -> int:
    while parents[j] >= 0 and np.linalg.norm(rest[j] - rest[parents[j]]) <= eps:
        j = int(parents[j])
    return j


def _group(parents, rest, top, eps) -> list[int]:
    """``top`` and the joints at its place below it through joints at that place."""
    out, stack = [], [top]
    while stack:
        j = stack.pop()
        out.append(j)
        stack.extend(int(c) for c in np.flatnonzero(parents == j)
                     if np.linalg.norm(rest[c] - rest[top]) <= eps)
    return out


def _facing(legs: list[dict], rest) -> np.ndarray:
    """The horizontal left direction (unit) from where the toes point."""
    forward = np.array([0.0, 0.0, 1.0])
    steps = [rest[g["toe"]] - rest[g["foot"]] for g in legs if "toe" in g]
    if steps:
        f = np.mean(steps, axis=0)
        f[UP] = 0.0
        if np.linalg.norm(f) > 1e-9:
            forward = f / np.linalg.norm(f)
    return np.cross(np.eye(3)[UP], forward)


def _sided(found: dict[str, dict[str, int]]) -> dict[str, int]:
    return {f"{side}_{part}": j for side, parts in found.items() for part, j in parts.items()}


def _upper(parents, rest, leaves, hips_side, left, eps):
    """(chest, the leaf of each arm by side) among the leaves outside the legs, or None."""
    side = {j: float((rest[j] - hips_side) @ left) for j in leaves}
    if len(side) < 3:
        return None
    lft, rgt = max(side, key=side.get), min(side, key=side.get)
    if side[lft] <= eps or side[rgt] >= -eps:
        return None
    return common_ancestor(parents, [lft, rgt]), {"l": lft, "r": rgt}


def _spine_and_head(parents, rest, hips, chest, top, eps) -> dict[str, int]:
    out = {"hips": hips, "chest": chest}
    between = [j for j, _ in _points(parents, rest, hips, chest, eps)[:-1] if j >= 0]
    for part, j in zip(("spine", "spine1"), between, strict=False):
        out[part] = j
    head = [j for j, _ in _points(parents, rest, chest, top, eps)[1:]] if top >= 0 else []
    if len(head) == 1:
        out["head"] = head[0]
    elif len(head) >= 2:
        out["neck"], out["head"] = head[0], head[1]
    return out


def infer_parts(parents: np.ndarray, rest: np.ndarray) -> dict[str, int]:
    """Canonical part -> joint index from a skeleton's tree and rest pose (see the module
    docstring); {} when it shows no two legs.

    parents : (J,) int, -1 for the root;  rest : (J, 3) float rest joints, +Y up
    """
    parents, rest = np.asarray(parents), np.asarray(rest, dtype=np.float64)
    eps = 1e-6 * max(float(np.ptp(rest, axis=0).max()), 1e-12)
    has_child = np.zeros(len(parents), dtype=bool)
    has_child[parents[parents >= 0]] = True
    leaves = np.flatnonzero(~has_child).tolist()
    legs = _legs(parents, rest, leaves, eps)
    if legs is None:
        return {}
    pelvis, ends = legs
    chains = [_leg(_points(parents, rest, pelvis, e, eps)) for e in ends]
    if None in chains:
        return {}
    left = _facing(chains, rest)
    sides = [float((rest[c["thigh"]] - rest[pelvis]) @ left) for c in chains]
    if sides[0] * sides[1] >= 0:
        return {}
    found = dict(zip(("l", "r") if sides[0] > 0 else ("r", "l"), chains, strict=True))
    tops = {_path(parents, pelvis, e)[0] for e in ends}
    upper = [j for j in leaves if not tops & {j, *ancestors(parents, j)}]
    parts = _sided(found)
    arms = _upper(parents, rest, upper, rest[pelvis], left, eps)
    if arms is None:
        return parts
    chest, hands = arms
    thigh = np.mean([np.linalg.norm(rest[c["shin"]] - rest[c["thigh"]]) for c in chains])
    forks = _forks(parents, rest, eps)
    parts.update(_sided({s: a for s in "lr" if (a := _arm(
        _points(parents, rest, chest, hands[s], eps), thigh, forks)) is not None}))
    heads = [j for j in upper if j not in hands.values() and is_below(parents, j, chest)]
    top = max(heads, key=lambda j: rest[j, UP]) if heads else -1
    parts.update(_spine_and_head(parents, rest, common_ancestor(parents, [pelvis, chest]),
                                 chest, top, eps))
    return parts
