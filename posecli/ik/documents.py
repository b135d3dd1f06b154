"""Pose documents with ``ik:`` sections -> plain pose documents with the solved poses.

A single pose: its ``pose`` is the starting pose, its ``betas`` and ``transl`` place the body.
A timeline: every keyframe with an ``ik`` mapping is solved in time order, warm-started from the
previous keyframe's solution (or the document's ``pose``), with the keyframe's own ``pose`` on
top; its solution becomes that keyframe's ``pose``. The result is a document without ``ik`` that
reproduces the solved poses exactly, which ``--save-spec`` writes.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from posecli.errors import PosecliError
from posecli.ik.spec import format_report, parse_ik
from posecli.kernels.rotations import matrix_to_rotvec, rotvec_to_matrix
from posecli.model.body import BodyModel
from posecli.motion.spec import (
    Context,
    boolean,
    number_list,
    parse_joint_rotations,
    parse_pose_spec,
)

__all__ = ["solve_document"]


def _rows(model: BodyModel, pose: np.ndarray) -> dict[str, dict[str, Any]]:
    """Every joint as ``{axis_angle: [x, y, z], degrees: false}`` (exact floats, unit stated so
    the file's own ``degrees`` default cannot change it)."""
    return {name: {"axis_angle": [float(c) for c in row], "degrees": False}
            for name, row in zip(model.joint_names, np.asarray(pose, np.float64), strict=True)}


def _problem(raw: Any, model: BodyModel, betas, transl, path: str, source: str):
    try:
        return parse_ik(raw, model, betas=betas, transl=transl, path=path)
    except PosecliError as exc:
        raise PosecliError(f"{source}: {exc}") from None


def solve_document(doc: Mapping[str, Any], model: BodyModel, source: str,
                   extra_keys: Any = ()) -> tuple[dict[str, Any], list[str]]:
    """-> (the document with every ``ik`` solved and removed, report lines for stderr)."""
    if "keyframes" in doc:
        return _solve_keyframes(doc, model, source, extra_keys)
    base = parse_pose_spec(doc, model, source, extra_keys=("ik", *extra_keys), family=False)
    problem = _problem(doc["ik"], model, base.betas, base.transl, "ik", source)
    result = problem.solve(matrix_to_rotvec(base.rotations))
    solved = {k: v for k, v in doc.items() if k not in ("ik", "pose")}
    solved["pose"] = _rows(model, result.pose)
    return solved, format_report(problem, result)


def _solve_keyframes(doc, model, source, extra_keys):
    from posecli.motion.timeline import TIMELINE_KEYS

    base = parse_pose_spec(doc, model, source, extra_keys=("ik", *TIMELINE_KEYS, *extra_keys),
                           family=False)
    if "ik" in doc:
        raise Context(source).child("ik").error("with keyframes, put 'ik' in the keyframes "
                                                "to solve")
    ctx = Context(source).child("keyframes")
    default_degrees = boolean(doc.get("degrees", False), Context(source).child("degrees"))
    current = matrix_to_rotvec(base.rotations)
    keyframes, report = [], []
    for i, key in enumerate(doc["keyframes"]):
        if not (isinstance(key, dict) and "ik" in key):
            keyframes.append(key)
            continue
        c = ctx.child(i)
        degrees = boolean(key.get("degrees", default_degrees), c.child("degrees"))
        start = rotvec_to_matrix(current)
        for j, rot in parse_joint_rotations(key.get("pose"), model, c.child("pose"),
                                            degrees).items():
            start[j] = rot
        transl = (number_list(key["transl"], c.child("transl"), 3) if "transl" in key
                  else base.transl)
        problem = _problem(key["ik"], model, base.betas, transl, f"keyframes[{i}].ik", source)
        result = problem.solve(matrix_to_rotvec(start))
        current = result.pose
        report += format_report(problem, result, prefix=f"ik keyframe {i}")
        solved = {k: v for k, v in key.items() if k not in ("ik", "pose", "degrees")}
        solved["pose"] = _rows(model, result.pose)
        keyframes.append(solved)
    return {**doc, "keyframes": keyframes}, report
