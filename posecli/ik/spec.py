"""The ``ik:`` mapping of a pose spec: validation into an :class:`IKProblem`, the report lines,
and the plain pose spec that reproduces a solution.

```yaml
ik:
  solver: lm                    # lm (default) or ccd
  targets:                      # label -> [x, y, z] or a mapping; metres, world frame
    left_wrist: [0.45, 1.30, 0.25]
    right_ankle: {position: [0.1, 0.08, 0.0], weight: 2.0}
    fingertip: {vertex: 3021, position: [0.5, 1.3, 0.3]}
  fixed: [pelvis]               # joints that keep their starting rotation
  limits: human                 # human, none, or {joint: {min: [3], max: [3], degrees: true}}
                                # (a mapping bounds components in the parent frame)
  stiffness: {spine_01: 20}     # LM: per-joint resistance (> 0) over the built-in defaults;
                                # a number for every joint, none for all 1
  max_iterations: 100
  tolerance: 1.0e-4             # metres
  regularization: 1.0e-3        # pull towards the starting pose (LM), fades as it converges
```
Errors are PosecliError naming the key path (``ik.targets.left_wristt: unknown joint; did you
mean left_wrist?``); the caller prefixes the file name.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from posecli import limits
from posecli.ik.core import SOLVERS, IKOptions, IKResult, Skeleton, Targets
from posecli.ik.limits import default_stiffness, human_joint_limits
from posecli.ik.solve import solve
from posecli.model.body import BodyModel
from posecli.motion.spec import (
    Context,
    boolean,
    check_keys,
    integer,
    joint_index,
    kind_of,
    number,
    number_list,
)
from posecli.textdocs import cut, printable

__all__ = ["IKProblem", "effectors", "format_report", "parse_ik", "solve_keyframes",
           "solved_pose_spec"]

_KEYS = ("solver", "targets", "fixed", "limits", "stiffness", "max_iterations", "tolerance",
         "regularization")
_TARGET_KEYS = ("position", "weight", "vertex", "joint")
_UNSET = object()  # ``limits`` not given: human where the model has the names, else none


@dataclass(frozen=True, eq=False)
class IKProblem:
    """A validated ``ik:`` mapping bound to a model, betas and transl.

    skeleton, targets : the arrays :func:`posecli.ik.solve` takes (targets in the model frame)
    options : solver settings;  labels : one name per target for the report
    limits : "human", "none" or "custom";  transl : (3,) metres, added back to reached positions
    """

    skeleton: Skeleton
    targets: Targets
    options: IKOptions
    labels: tuple[str, ...]
    limits: str
    transl: np.ndarray

    def solve(self, pose0: np.ndarray | None = None) -> IKResult:
        """Solve from ``pose0 (J, 3)`` (None: rest); reached positions are world positions."""
        result = solve(self.skeleton, self.targets, pose0, self.options)
        return _to_world(result, self.transl)


def _to_world(result: IKResult, transl: np.ndarray) -> IKResult:
    return replace(result, positions=result.positions + transl)


def solve_keyframes(problems: Sequence[IKProblem],
                    pose0: np.ndarray | None = None) -> list[IKResult]:
    """Solve one problem per keyframe, each warm-started (and regularised) from the previous
    solution; -> one result per problem."""
    results, pose = [], pose0
    for problem in problems:
        results.append(problem.solve(pose))
        pose = results[-1].pose
    return results


def _vector(value: Any, ctx: Context) -> np.ndarray:
    if not isinstance(value, list) or len(value) != 3:
        found = f"{len(value)} values" if isinstance(value, list) else kind_of(value)
        raise ctx.error(f"expected [x, y, z] in metres, found {found}")
    return number_list(value, ctx, 3)


def parse_ik(ik: Any, model: BodyModel, *, betas: Any = None, transl: Any = None,
             path: str = "ik") -> IKProblem:
    """Validate the ``ik:`` mapping (from a parsed document) against ``model``.

    betas : (<= S,) shape coefficients the pose uses (rest joints and vertices depend on them)
    transl : (3,) metres, the pose's translation: targets are world positions, so the solver
    aims at ``target - transl``
    """
    ctx = Context("", path)  # the caller names the file
    if not isinstance(ik, Mapping):
        raise ctx.error(f"expected a mapping, found {kind_of(ik)}")
    check_keys(ik, _KEYS, ctx)
    names = list(model.joint_names)
    solver = ik.get("solver", "lm")
    if not isinstance(solver, str) or solver not in SOLVERS:
        raise ctx.child("solver").error(f"expected one of {', '.join(SOLVERS)}, found "
                                        f"{kind_of(solver)}")
    options = IKOptions(
        solver=solver,
        max_iterations=integer(ik.get("max_iterations", 100), ctx.child("max_iterations"),
                               minimum=1, maximum=limits.limit("IK_ITERATIONS")),
        tolerance=number(ik.get("tolerance", 1e-4), ctx.child("tolerance"), positive=True),
        regularization=number(ik.get("regularization", 1e-3), ctx.child("regularization"),
                              minimum=0.0))

    v_shaped, rest = (np.asarray(a, dtype=np.float64) for a in model.shape(betas))
    shift = np.zeros(3) if transl is None else np.asarray(transl, dtype=np.float64).reshape(3)
    targets, labels = _targets(ik.get("targets"), model, v_shaped, rest, shift,
                               ctx.child("targets"))

    free = np.ones(len(names), dtype=bool)
    fixed = ik.get("fixed", [])
    if not isinstance(fixed, list):
        raise ctx.child("fixed").error(f"expected a list of joint names, found {kind_of(fixed)}")
    for i, name in enumerate(fixed):
        free[joint_index(name, model, ctx.child("fixed").child(i))] = False

    limits_given = ik.get("limits", _UNSET)
    lower, upper, frames, kind = _limits(limits_given, model, names, rest, ctx.child("limits"))
    stiffness = _stiffness(ik.get("stiffness", _UNSET), model, names, ctx.child("stiffness"))
    skeleton = Skeleton(model.parents, model.levels, rest, free, lower, upper, frames, stiffness)
    return IKProblem(skeleton, targets, options, tuple(labels), kind, shift)


def _targets(raw, model, v_shaped, rest, shift, ctx: Context):
    if not isinstance(raw, Mapping) or not raw:
        found = "an empty mapping" if isinstance(raw, Mapping) else kind_of(raw)
        raise ctx.error(f"expected a mapping of targets (joint: [x, y, z]), found {found}")
    limits.check("IK_TARGETS", len(raw), ctx.path)
    rows, labels = [], []
    for label, value in raw.items():
        where = ctx.child(label)
        if isinstance(value, Mapping):
            check_keys(value, _TARGET_KEYS, where)
            if "position" not in value:
                raise where.error("missing key 'position' ([x, y, z] in metres)")
            position = _vector(value["position"], where.child("position"))
            weight = number(value.get("weight", 1.0), where.child("weight"), positive=True)
        else:
            value, position, weight = {}, _vector(value, where), 1.0
        if "vertex" in value and "joint" in value:
            raise where.error("expected either 'vertex' or 'joint', found both")
        if "vertex" in value:
            v = integer(value["vertex"], where.child("vertex"), minimum=0,
                        maximum=model.num_vertices - 1, what="a vertex index")
            rows.append(("vertex", v, position - shift, weight))
            labels.append(f"{label} (vertex {v})")
        else:
            key = where.child("joint") if "joint" in value else where
            j = joint_index(value.get("joint", label), model, key)
            rows.append(("joint", j, position - shift, weight))
            labels.append(str(label) if "joint" not in value
                          else f"{label} ({model.joint_names[j]})")
    return effectors(rows, model, v_shaped, rest), labels


def effectors(rows, model, v_shaped, rest) -> Targets:
    """Targets arrays from rows ``(kind, index, position, weight)`` ("joint" or "vertex"):
    joints as single influences, vertices with their skinning weights and pose correctives."""
    weights = np.asarray(model.weights, dtype=np.float64)
    influences = [np.flatnonzero(weights[i]) if kind == "vertex" else np.array([i])
                  for kind, i, _, _ in rows]
    k = max(len(idx) for idx in influences)
    t = len(rows)
    joints, blend = np.zeros((t, k), dtype=np.int64), np.zeros((t, k))
    points = np.zeros((t, 3))
    correctives = np.zeros((t, 3, model.num_pose_correctives))
    for row, ((kind, i, _, _), idx) in enumerate(zip(rows, influences, strict=True)):
        joints[row, : len(idx)] = idx
        if kind == "vertex":
            blend[row, : len(idx)] = weights[i, idx]
            points[row] = v_shaped[i]
            correctives[row] = model.posedirs[i]
        else:
            blend[row, 0] = 1.0
            points[row] = rest[i]
    return Targets(positions=np.array([r[2] for r in rows]), weights=np.array([r[3] for r in rows]),
                   joints=joints, blend=blend, points=points, correctives=correctives)


def _stiffness(raw, model, names, ctx: Context) -> np.ndarray:
    """(J,) stiffness: the rig's defaults, overridden per joint; a number for all; none."""
    if raw is _UNSET:
        return default_stiffness(names)
    if raw is None or raw == "none":
        return np.ones(len(names))
    if not isinstance(raw, Mapping):
        if isinstance(raw, str):
            raise ctx.error(f"expected a number > 0, none or a mapping joint -> number, found "
                            f"{kind_of(raw)}")
        return np.full(len(names), number(raw, ctx, positive=True))
    out = default_stiffness(names)
    if "default" in raw and "default" not in names:
        out[:] = number(raw["default"], ctx.child("default"), positive=True)
    for name, value in raw.items():
        if name == "default" and "default" not in names:
            continue
        where = ctx.child(name)
        out[joint_index(name, model, where)] = number(value, where, positive=True)
    return out


def _limits(raw, model, names, rest, ctx: Context):
    n = len(names)
    lower, upper = np.full((n, 3), -np.inf), np.full((n, 3), np.inf)
    if raw is _UNSET:
        table = human_joint_limits(names, rest)
        raw = "human" if table is not None else "none"
    if raw is None or raw == "none":
        return lower, upper, None, "none"
    if raw == "human":
        table = human_joint_limits(names, rest)
        if table is None:
            raise ctx.error(f"no built-in human limits for model '{model.name}': its joint names "
                            "are neither the SMPL family's nor the makehuman rig's; give "
                            "per-joint ranges or 'none'")
        return (*table, "human")
    if not isinstance(raw, Mapping):
        raise ctx.error(f"expected human, none or a mapping joint -> {{min, max}}, found "
                        f"{kind_of(raw)}")
    for name, value in raw.items():
        where = ctx.child(name)
        j = joint_index(name, model, where)
        if not isinstance(value, Mapping):
            raise where.error(f"expected {{min: [x, y, z], max: [x, y, z]}}, found "
                              f"{kind_of(value)}")
        check_keys(value, ("min", "max", "degrees"), where)
        degrees = boolean(value.get("degrees", False), where.child("degrees"))
        scale = math.pi / 180.0 if degrees else 1.0
        for key, out, default in (("min", lower, -np.inf), ("max", upper, np.inf)):
            bound, sub = value.get(key, [None] * 3), where.child(key)
            if not isinstance(bound, list) or len(bound) != 3:
                raise sub.error(f"expected 3 axis-angle components (null for no bound), found "
                                f"{kind_of(bound)}")
            out[j] = [default if b is None else scale * number(b, sub.child(i))
                      for i, b in enumerate(bound)]
        if np.any(lower[j] > upper[j]):
            raise where.error(f"expected min <= max per component, found min "
                              f"{lower[j].tolist()} and max {upper[j].tolist()}")
    return lower, upper, None, "custom"


def format_report(problem: IKProblem, result: IKResult, *, prefix: str = "ik") -> list[str]:
    """Lines for stderr: one summary line, then each target's remaining error."""
    tol = problem.options.tolerance
    missed = int(np.sum(result.errors > tol))
    status = (f"all targets within {tol:g} m" if not missed else
              f"{missed} of {len(result.errors)} not reached within {tol:g} m (closest found)")
    lines = [f"{prefix}: {result.solver}, {len(result.errors)} targets, {result.iterations} "
             f"iterations, {result.seconds * 1e3:.1f} ms, limits {problem.limits}: {status}"]
    labels = [printable(cut(label, 60)) for label in problem.labels]  # names from a file
    width = max(len(label) for label in labels)
    for label, err in zip(labels, result.errors, strict=True):
        note = "" if err <= tol else "  not reached"
        lines.append(f"{prefix}:   {label:<{width}}  error {err:.2e} m{note}")
    return lines


def solved_pose_spec(joint_names: Sequence[str], pose: np.ndarray, betas: Any = None,
                     transl: Any = None, *, rotation_key: str | None = None) -> dict[str, Any]:
    """A plain pose-spec document for a solved pose: every joint's axis-angle in radians as
    Python floats (``yaml.safe_dump`` writes their shortest repr, which reads back to the same
    float64), so loading the spec reproduces the solved pose bit for bit.

    pose : (J, 3) axis-angle, radians;  betas : (S',) or None;  transl : (3,) or None (zeros)
    rotation_key : None writes ``joint: [x, y, z]``; a key such as ``"axis_angle"`` writes
    ``joint: {axis_angle: [x, y, z]}``
    """
    pose = np.asarray(pose, dtype=np.float64).reshape(len(joint_names), 3)
    doc: dict[str, Any] = {}
    if betas is not None:
        doc["betas"] = [float(b) for b in np.asarray(betas, dtype=np.float64).ravel()]
    doc["transl"] = [float(t) for t in (np.zeros(3) if transl is None else
                                        np.asarray(transl, dtype=np.float64).ravel())]
    rows = {name: [float(c) for c in row] for name, row in zip(joint_names, pose, strict=True)}
    doc["pose"] = rows if rotation_key is None else {n: {rotation_key: r} for n, r in rows.items()}
    return doc
