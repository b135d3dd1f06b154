"""Pose specs: a YAML document -> a validated :class:`PoseSpec` (names -> indices, degrees ->
radians, every rotation -> a matrix) before any maths runs.

Errors name the file and the key path (``pose.left_elbow.euler``) or, for YAML syntax, the line
and column. Parsers of later sections (keyframes, IK, family inputs) build on the helpers here:
:func:`number_list`, :func:`parse_rotation`, :func:`joint_index`.
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from posecli.errors import PosecliError, where
from posecli.kernels.rotations import euler_to_matrix, quat_to_matrix, rotvec_to_matrix
from posecli.model.body import BodyModel
from posecli.textdocs import shown

__all__ = [
    "Context", "PoseSpec", "SpecError", "check_keys", "integer", "joint_index", "kind_of",
    "load_document", "number", "number_list", "parse_pose_spec", "parse_rotation", "suggest",
]

QUAT_TOLERANCE = 1e-3   # |q| may differ from 1 by this much and is then normalised
MATRIX_TOLERANCE = 1e-3  # max |R^T R - I| entry accepted, then projected onto SO(3)
MAX_MAGNITUDE = 1e9  # no spec value (metres, seconds, coefficients) is larger: beyond, the
# maths overflows float32 into NaN meshes

# Top-level keys of a pose document and what they hold (unknown keys are an error).
CORE_KEYS = {
    "model": "the model the spec was written for (informational)",
    "degrees": "default unit of the angles in this file (false: radians)",
    "betas": "shape coefficients, zero-padded to the model's count",
    "shape": "named shape parameters (models with shape names)",
    "transl": "global translation in metres",
    "pose": "joint name -> rotation; joints not named stay at rest",
}


# Keys of the SMPL family (pose vectors, expression, hand PCA), resolved by posecli.model.families.
FAMILY_KEYS = {
    "pose_vector": "the whole pose in the family's layout (SMPL 72, SMPL+H 156, SMPL-X 165 ...)",
    "expression": "SMPL-X expression coefficients, zero-padded",
    "left_hand_pca": "SMPL+H / SMPL-X left hand PCA coefficients",
    "right_hand_pca": "SMPL+H / SMPL-X right hand PCA coefficients",
    "hand_pca": "MANO hand PCA coefficients",
    "flat_hand_mean": "false (default, as smplx) adds the file's mean hand pose",
}


class SpecError(PosecliError):
    """A bad pose spec: the message starts with the file and the key path."""


@dataclass(frozen=True)
class PoseSpec:
    """One validated pose.

    rotations : (J, 3, 3) float64 joint rotations relative to the parent (identity at rest)
    betas : (S,) float64 shape coefficients, zero-padded;  transl : (3,) float64 metres
    document : the whole parsed document, for sections parsed elsewhere (keyframes, ik ...)
    """

    rotations: np.ndarray
    betas: np.ndarray
    transl: np.ndarray
    source: str = "<spec>"
    document: Mapping[str, Any] = field(default_factory=dict, repr=False)


class Context:
    """Where a value sits: the file and the key path, for error messages."""

    def __init__(self, source: str, path: str = "") -> None:
        self.source, self.path = source, path

    def child(self, key: Any) -> Context:
        key = f"[{key}]" if isinstance(key, int) else str(key)
        if len(key) > 60:  # a key path names a huge key by its start
            key = key[:57] + "..."
        sep = "" if not self.path or key.startswith("[") else "."
        return Context(self.source, f"{self.path}{sep}{key}")

    def error(self, message: str) -> SpecError:
        return SpecError(f"{where(self.source, self.path)}{message}")


def load_document(text: str, source: str) -> dict[str, Any]:
    """Parse YAML (or JSON) text with a safe loader, bounded in depth, nodes (aliases expanded)
    and integer digits (:mod:`posecli.textdocs`); an empty document is ``{}``."""
    from posecli.textdocs import load_yaml

    try:
        doc = load_yaml(text, source)
    except SpecError:
        raise
    except PosecliError as exc:
        raise SpecError(str(exc)) from None
    if doc is None:
        return {}
    if not isinstance(doc, dict):
        raise SpecError(f"{source}: expected a mapping of keys (betas, pose, ...) at the top "
                        f"level, found {kind_of(doc)}")
    return doc


def kind_of(value: Any) -> str:
    if isinstance(value, bool):
        return f"the boolean {value}"
    if isinstance(value, int) and value.bit_length() > 64:
        try:
            return f"an integer of {len(str(abs(value))):,} digits"
        except ValueError:  # beyond Python's digit limit for str(int)
            return f"an integer of about {int(value.bit_length() * 0.30103) + 1:,} digits"
    if isinstance(value, (int, float)):
        return f"the number {value}"
    if isinstance(value, str):
        return f"the string {shown(value)}"
    if isinstance(value, list):
        return f"a list of {len(value)}"
    if isinstance(value, dict):
        return "a mapping"
    return type(value).__name__


def suggest(name: str, choices: Any) -> str:
    close = difflib.get_close_matches(str(name), [str(c) for c in choices], n=3, cutoff=0.5)
    return f"; did you mean {' or '.join(close)}?" if close else ""


def check_keys(value: Mapping, allowed: Any, ctx: Context) -> None:
    for key in value:
        if key not in allowed:
            raise ctx.child(key).error(f"unknown key{suggest(key, allowed)} (expected one of "
                                       f"{', '.join(allowed)})")


def number(value: Any, ctx: Context, *, positive: bool = False,
           minimum: float | None = None) -> float:
    """A finite number (not a boolean, not a numeric string), optionally > 0 or >= minimum."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ctx.error(f"expected a number, found {kind_of(value)}{_numeric_hint(value)}")
    try:
        result = float(value)
    except OverflowError:
        raise ctx.error(f"expected a finite number, found {kind_of(value)}") from None
    if not math.isfinite(result):
        raise ctx.error(f"expected a finite number, found {value}")
    if abs(result) > MAX_MAGNITUDE:
        raise ctx.error(f"expected a number of magnitude at most {MAX_MAGNITUDE:g}, found "
                        f"{result:g}")
    if positive and result <= 0:
        raise ctx.error(f"expected a number > 0, found {value!r}")
    if minimum is not None and result < minimum:
        raise ctx.error(f"expected a number >= {minimum:g}, found {value!r}")
    return result


def _numeric_hint(value: Any) -> str:
    """Why a string that reads as a number is one anyway (quotes; YAML 1.1 exponents)."""
    if not isinstance(value, str) or len(value) > 40:
        return ""
    try:
        float(value.replace("_", ""))
    except ValueError:
        return ""
    if "e" in value.lower() and not any(s in value.lower() for s in ("e+", "e-")):
        return " (YAML reads an exponent without a sign as text: write 1.0e+12, not 1e12)"
    return " (a quoted number is text: leave out the quotes)"


def integer(value: Any, ctx: Context, *, minimum: int, maximum: int,
            what: str = "an integer") -> int:
    """An integer (not a boolean) in ``minimum..maximum``."""
    if isinstance(value, bool) or not isinstance(value, int) or not minimum <= value <= maximum:
        found = kind_of(value) if not isinstance(value, int) or abs(value) > 1 << 64 else value
        raise ctx.error(f"expected {what} in {minimum}..{maximum}, found {found}")
    return value


def number_list(value: Any, ctx: Context, length: int | None = None, *,
                max_length: int | None = None) -> np.ndarray:
    """A list of finite numbers, of exactly ``length`` or at most ``max_length`` entries."""
    if not isinstance(value, list):
        want = f"a list of {length} numbers" if length is not None else "a list of numbers"
        raise ctx.error(f"expected {want}, found {kind_of(value)}")
    if length is not None and len(value) != length:
        raise ctx.error(f"expected {length} numbers, found {len(value)}")
    if max_length is not None and len(value) > max_length:
        raise ctx.error(f"expected at most {max_length} numbers, found {len(value)}")
    return np.array([number(v, ctx.child(i)) for i, v in enumerate(value)], dtype=np.float64)


def boolean(value: Any, ctx: Context) -> bool:
    if not isinstance(value, bool):
        raise ctx.error(f"expected true or false, found {kind_of(value)}")
    return value


def _quaternion(value: Any, ctx: Context, scalar_first: bool) -> np.ndarray:
    q = number_list(value, ctx, 4)
    norm = float(np.linalg.norm(q))
    if abs(norm - 1.0) > QUAT_TOLERANCE:
        raise ctx.error(f"expected a unit quaternion (norm within {QUAT_TOLERANCE} of 1), "
                        f"found norm {norm:.6g}")
    return quat_to_matrix(q / norm, scalar_first=scalar_first)


def _matrix(value: Any, ctx: Context) -> np.ndarray:
    if not isinstance(value, list) or len(value) != 3:
        raise ctx.error(f"expected 3 rows of 3 numbers, found {kind_of(value)}")
    m = np.stack([number_list(row, ctx.child(i), 3) for i, row in enumerate(value)])
    off = float(np.abs(m.T @ m - np.eye(3)).max())
    det = float(np.linalg.det(m))
    if off > MATRIX_TOLERANCE or det <= 0:
        raise ctx.error(f"expected a rotation matrix (orthonormal, determinant +1), found "
                        f"max |R^T R - I| = {off:.3g} and determinant {det:.6g}")
    u, _, vt = np.linalg.svd(m)  # nearest rotation to a slightly rounded one
    return u @ vt


def _euler_order(value: Any, ctx: Context) -> str:
    ok = (isinstance(value, str) and len(value) == 3 and (value.isupper() or value.islower())
          and set(value.lower()) <= set("xyz") and value[0] != value[1] != value[2])
    if not ok:
        raise ctx.error("expected three axis letters, all upper case (intrinsic, e.g. XYZ) or "
                        f"all lower case (extrinsic, e.g. xyz), no axis twice in a row; found "
                        f"{kind_of(value)}")
    return value


def _radians(angles: np.ndarray, ctx: Context, rotvec: bool) -> np.ndarray:
    """Angles given in radians; beyond 2 pi they are almost certainly degrees: refuse them.

    angles : (3,) an axis-angle vector (its norm is the angle) or three Euler angles
    """
    big = float(np.linalg.norm(angles)) if rotvec else float(np.abs(angles).max())
    if big > 2 * math.pi:
        shown_angle = f"{big:.6g}" if rotvec else f"{angles[np.argmax(np.abs(angles))]:g}"
        what = "an axis-angle of" if rotvec else "the angle"
        raise ctx.error(f"expected radians (at most 2 pi), found {what} {shown_angle}, which "
                        "looks like degrees: add `degrees: true`")
    return angles


ROTATION_KEYS = ("axis_angle", "euler", "quat_xyzw", "quat_wxyz", "matrix")


def parse_rotation(value: Any, ctx: Context, degrees: bool = False) -> np.ndarray:
    """One rotation in any of the spec's notations -> (3, 3) float64 matrix.

    A bare list of 3 numbers is axis-angle; a mapping holds exactly one of ``axis_angle``,
    ``euler`` (with ``order``), ``quat_xyzw``, ``quat_wxyz``, ``matrix``, and may set
    ``degrees`` for itself.
    """
    if isinstance(value, list):
        r = number_list(value, ctx, 3)
        return rotvec_to_matrix(np.radians(r) if degrees else _radians(r, ctx, True))
    if not isinstance(value, dict):
        raise ctx.error(f"expected an axis-angle list [x, y, z] or a mapping with one of "
                        f"{', '.join(ROTATION_KEYS)}; found {kind_of(value)}")
    if "quat" in value:
        raise ctx.child("quat").error("ambiguous component order: write quat_xyzw or quat_wxyz")
    check_keys(value, (*ROTATION_KEYS, "order", "degrees"), ctx)
    given = [k for k in ROTATION_KEYS if k in value]
    if len(given) != 1:
        raise ctx.error(f"expected exactly one of {', '.join(ROTATION_KEYS)}, found "
                        f"{', '.join(given) or 'none'}")
    kind = given[0]
    if "degrees" in value:
        degrees = boolean(value["degrees"], ctx.child("degrees"))
    if "order" in value and kind != "euler":
        raise ctx.child("order").error(f"'order' goes with 'euler', not with '{kind}'")
    sub = ctx.child(kind)
    if kind == "axis_angle":
        r = number_list(value[kind], sub, 3)
        return rotvec_to_matrix(np.radians(r) if degrees else _radians(r, sub, True))
    if kind == "euler":
        if "order" not in value:
            raise ctx.child("order").error("missing: euler angles need an explicit order such "
                                           "as XYZ (intrinsic) or xyz (extrinsic)")
        order = _euler_order(value["order"], ctx.child("order"))
        a = number_list(value[kind], sub, 3)
        return euler_to_matrix(np.radians(a) if degrees else _radians(a, sub, False), order)
    if kind == "matrix":
        return _matrix(value[kind], sub)
    return _quaternion(value[kind], sub, scalar_first=(kind == "quat_wxyz"))


def joint_index(name: Any, model: BodyModel, ctx: Context) -> int:
    """Index of the joint called ``name`` (error with the closest names otherwise)."""
    try:
        return model.joint_names.index(str(name))
    except ValueError:
        raise ctx.error(f"unknown joint {shown(str(name))} for model '{model.name}'"
                        f"{suggest(name, model.joint_names)}") from None


def parse_joint_rotations(value: Any, model: BodyModel, ctx: Context,
                          degrees: bool) -> dict[int, np.ndarray]:
    """``pose:`` mapping -> {joint index: (3, 3) rotation} for the joints it names."""
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise ctx.error(f"expected a mapping of joint names to rotations, found {kind_of(value)}")
    named = {}
    for name, rot in value.items():
        sub = ctx.child(name)
        named[joint_index(name, model, sub)] = parse_rotation(rot, sub, degrees)
    return named


def parse_pose(value: Any, model: BodyModel, ctx: Context, degrees: bool) -> np.ndarray:
    """``pose:`` mapping -> (J, 3, 3) rotations, identity for joints not named."""
    rotations = np.broadcast_to(np.eye(3), (model.num_joints, 3, 3)).copy()
    for j, rot in parse_joint_rotations(value, model, ctx, degrees).items():
        rotations[j] = rot
    return rotations


def parse_betas(doc: Mapping[str, Any], model: BodyModel, ctx: Context) -> np.ndarray:
    """``betas:`` list or ``shape:`` mapping -> (S,) float64, zero-padded."""
    betas = np.zeros(model.num_betas)
    if "betas" in doc and "shape" in doc:
        raise ctx.child("shape").error("give either 'betas' or 'shape', not both")
    if "betas" in doc:
        sub = ctx.child("betas")
        values = number_list(doc["betas"], sub)
        if len(values) > model.num_betas:
            raise sub.error(f"model '{model.name}' has {model.num_betas} shape parameters, "
                            f"found {len(values)} values")
        betas[: len(values)] = values
    if "shape" in doc:
        sub = ctx.child("shape")
        if not isinstance(doc["shape"], dict):
            raise sub.error(f"expected a mapping of shape parameter names to numbers, found "
                            f"{kind_of(doc['shape'])}")
        for name, v in doc["shape"].items():
            if str(name) not in model.shape_names:
                raise sub.child(name).error(
                    f"unknown shape parameter for model '{model.name}'"
                    f"{suggest(name, model.shape_names)} (known: "
                    f"{', '.join(model.shape_names[:12]) or 'none'})")
            betas[model.shape_names.index(str(name))] = number(v, sub.child(name))
    return betas


def parse_pose_spec(doc: Mapping[str, Any], model: BodyModel, source: str = "<spec>",
                    extra_keys: Any = (), *, family: bool = True) -> PoseSpec:
    """Validate a parsed document against ``model``.

    ``extra_keys`` are further top-level keys the caller parses itself (keyframes, ik ...);
    ``family=False`` leaves the family inputs (hand mean, PCA ...) to the caller.
    """
    ctx = Context(source)
    check_keys(doc, (*CORE_KEYS, *FAMILY_KEYS, *extra_keys), ctx)
    degrees = boolean(doc.get("degrees", False), ctx.child("degrees"))
    if "model" in doc and not isinstance(doc["model"], str):
        raise ctx.child("model").error(f"expected a model name, found {kind_of(doc['model'])}")
    transl = (number_list(doc["transl"], ctx.child("transl"), 3) if "transl" in doc
              else np.zeros(3))
    rotations = parse_pose(doc.get("pose"), model, ctx.child("pose"), degrees)
    betas = parse_betas(doc, model, ctx)
    if family:
        rotations, betas = apply_family(doc, model, ctx, rotations, betas)
    return PoseSpec(rotations=rotations, betas=betas, transl=transl, source=source,
                    document=doc)


def apply_family(doc: Mapping[str, Any], model: BodyModel, ctx: Context, rotations: np.ndarray,
                 betas: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Apply the document's family inputs as smplx does: a pose vector, expression, hand PCA
    and (unless ``flat_hand_mean: true``) the model's mean hand pose.

    rotations : (..., J, 3, 3);  betas : (..., S)  ->  the same, resolved
    """
    given = {k: doc[k] for k in FAMILY_KEYS if k in doc}
    if not given and not any(k.startswith("hands_mean") for k in model.extras):
        return rotations, betas  # nothing family-specific: keep the exact matrices
    from posecli.model.families import model_shape_layout, resolve_family_inputs

    values = {k: (boolean(v, ctx.child(k)) if k == "flat_hand_mean"
                  else number_list(v, ctx.child(k))) for k, v in given.items()}
    num_shape = model_shape_layout(model)[0]
    if np.any(betas[..., num_shape:] != 0):
        raise ctx.child("betas").error(f"model '{model.name}' has {num_shape} shape "
                                       "coefficients; give expression coefficients as "
                                       "'expression'")
    try:
        pose, resolved = resolve_family_inputs(
            model, pose=rotations if "pose" in doc or "pose_vector" not in doc else None,
            betas=betas[..., :num_shape], **values)
    except PosecliError as exc:
        raise SpecError(f"{ctx.source}: {exc}") from None
    return rotvec_to_matrix(np.asarray(pose, dtype=np.float64)), np.asarray(resolved, np.float64)
