"""The SMPL model family: SMPL, SMPL+H, SMPL-X and MANO.

Standard joint names (as the ``smplx`` package names them), kinematic trees, pose-vector
layouts, the split of SMPL-X's ``shapedirs`` into shape and expression components, hand PCA,
the extra keypoints ``smplx`` appends to its joints (vertex picks and SMPL-X face landmarks),
and the conversion of family inputs (pose vectors, expression, hand PCA coefficients) into the
plain ``pose (..., J, 3)`` and ``betas (..., S)`` that :meth:`BodyModel.forward` takes.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from posecli.errors import PosecliError
from posecli.kernels.rotations import matrix_to_rotvec
from posecli.model.smpl_tables import (
    BODY_JOINTS,
    HAND_JOINTS,
    KEYPOINT_NAMES,
    MANO_TIP_IDS,
    MANO_TIP_NAMES,
    SMPL_JOINT_NAMES,
    SMPL_PARENTS,
    SMPLH_KEYPOINT_IDS,
    SMPLX_KEYPOINT_IDS,
    SMPLX_LANDMARK_NAMES,
    hand_parents,
)

__all__ = [
    "FAMILIES", "Family", "describe_family", "detect_family", "family_keypoints", "family_of",
    "model_shape_layout", "resolve_family_inputs", "shape_layout", "shape_names",
]


@dataclass(frozen=True)
class Family:
    """Facts of one model family.

    layout : pose-vector parts as (name, first joint, joint count), in vector order
    hands : (label, extras-key suffix, first joint) of each hand with 15 joints
    keypoint_ids / keypoint_names : the vertices smplx appends to the joints
    """

    name: str
    title: str
    joint_names: tuple[str, ...]
    parents: tuple[int, ...]
    num_vertices: int
    layout: tuple[tuple[str, int, int], ...]
    hands: tuple[tuple[str, str, int], ...]
    keypoint_ids: tuple[int, ...]
    keypoint_names: tuple[str, ...]
    marker_keys: tuple[str, ...]  # keys only files of this family hold

    @property
    def pose_size(self) -> int:
        return 3 * len(self.joint_names)


FAMILIES: dict[str, Family] = {f.name: f for f in (
    Family("smpl", "SMPL", SMPL_JOINT_NAMES, SMPL_PARENTS, 6890,
           (("global_orient", 0, 1), ("body_pose", 1, 23)), (),
           SMPLH_KEYPOINT_IDS, KEYPOINT_NAMES, ()),
    Family("smplh", "SMPL+H",
           BODY_JOINTS + tuple(f"left_{n}" for n in HAND_JOINTS)
           + tuple(f"right_{n}" for n in HAND_JOINTS),
           SMPL_PARENTS[:22] + tuple(hand_parents(20, 22) + hand_parents(21, 37)), 6890,
           (("global_orient", 0, 1), ("body_pose", 1, 21), ("left_hand_pose", 22, 15),
            ("right_hand_pose", 37, 15)),
           (("left", "l", 22), ("right", "r", 37)), SMPLH_KEYPOINT_IDS, KEYPOINT_NAMES,
           ("hands_componentsl", "hands_componentsr")),
    Family("smplx", "SMPL-X",
           BODY_JOINTS + ("jaw", "left_eye_smplhf", "right_eye_smplhf")
           + tuple(f"left_{n}" for n in HAND_JOINTS) + tuple(f"right_{n}" for n in HAND_JOINTS),
           SMPL_PARENTS[:22] + (15, 15, 15) + tuple(hand_parents(20, 25)
                                                    + hand_parents(21, 40)), 10475,
           (("global_orient", 0, 1), ("body_pose", 1, 21), ("jaw_pose", 22, 1),
            ("leye_pose", 23, 1), ("reye_pose", 24, 1), ("left_hand_pose", 25, 15),
            ("right_hand_pose", 40, 15)),
           (("left", "l", 25), ("right", "r", 40)), SMPLX_KEYPOINT_IDS, KEYPOINT_NAMES,
           ("lmk_faces_idx", "lmk_bary_coords")),
    Family("mano", "MANO", ("wrist",) + HAND_JOINTS, (-1,) + tuple(hand_parents(0, 1)), 778,
           (("global_orient", 0, 1), ("hand_pose", 1, 15)), (("hand", "", 1),),
           MANO_TIP_IDS, MANO_TIP_NAMES, ("hands_components",)),
)}
_SMPLX_SHAPE, _SMPLX_EXPRESSION = 300, 100


def detect_family(parents: np.ndarray, keys: Any = (), *, declared: str | None = None,
                  source: str = "model") -> Family | None:
    """The family whose kinematic tree ``parents (J,)`` matches, or None for other models.

    keys : the file's keys; family-specific ones (hand PCA, landmarks) must agree with the tree
    declared : a family name the file's metadata states; it must match the tree
    """
    parents = tuple(int(p) for p in np.asarray(parents).tolist())
    found = next((f for f in FAMILIES.values() if f.parents == parents), None)
    if declared is not None:
        if not isinstance(declared, str) or declared not in FAMILIES:
            found = (repr(declared[:40]) + ("..." if len(declared) > 40 else "")
                     if isinstance(declared, str) else f"a {type(declared).__name__}")
            raise PosecliError(f"{source}: metadata 'family': expected one of "
                               f"{', '.join(FAMILIES)}, found {found}")
        if found is not FAMILIES[declared]:
            want = FAMILIES[declared]
            raise PosecliError(f"{source}: metadata says {want.title}, but the kinematic tree "
                               f"({len(parents)} joints) is not {want.title}'s "
                               f"({len(want.parents)} joints)")
    keys = set(keys)
    for fam in FAMILIES.values():
        marks = [k for k in fam.marker_keys if k in keys]
        if marks and fam is not found and not (fam.name == "smplh" and found is not None
                                                and found.name == "smplx"):
            what = (f"{found.title}'s" if found else "no SMPL family's")
            raise PosecliError(f"{source}: key '{marks[0]}' belongs to a {fam.title} file, but "
                               f"the kinematic tree ({len(parents)} joints) is {what} "
                               f"({fam.title} has {len(fam.parents)} joints); is this the "
                               "right file?")
    return found


def family_of(model: Any) -> Family | None:
    """The model's family: from its metadata, else from its kinematic tree."""
    name = model.metadata.get("family")
    if isinstance(name, str) and name in FAMILIES:
        return FAMILIES[name]
    return detect_family(model.parents)


def shape_layout(family: Family | None, num_components: int) -> tuple[int, int, int]:
    """(number of shape betas, first expression component, number of expression components) of
    a ``shapedirs`` with ``num_components`` columns, split as smplx splits it: SMPL-X files with
    at least 400 components hold 300 shape then 100 expression ones, smaller SMPL-X files 10 and
    10; every other model is all shape."""
    s = num_components
    if family is None or family.name != "smplx":
        return s, s, 0
    if s >= _SMPLX_SHAPE + _SMPLX_EXPRESSION:
        return _SMPLX_SHAPE, _SMPLX_SHAPE, _SMPLX_EXPRESSION
    shape = min(s, 10)
    return shape, shape, min(10, s - shape)


def shape_names(family: Family | None, num_components: int) -> tuple[str, ...]:
    """``beta_i`` for shape components, ``expression_i`` for expression ones, ``unused_i`` for
    components the model does not use."""
    shape, start, expr = shape_layout(family, num_components)
    return (tuple(f"beta_{i}" for i in range(shape))
            + tuple(f"expression_{i}" for i in range(expr))
            + tuple(f"unused_{i}" for i in range(start + expr, num_components)))


def model_shape_layout(model: Any) -> tuple[int, int, int]:
    meta = model.metadata
    if all(k in meta for k in ("num_shape", "expression_start", "num_expression")):
        return int(meta["num_shape"]), int(meta["expression_start"]), int(meta["num_expression"])
    return shape_layout(family_of(model), model.num_betas)


def _coefficients(value: Any, key: str, limit: int, what: str) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 0:
        raise PosecliError(f"{key}: expected a list of numbers, found a single number")
    if not np.all(np.isfinite(arr)):
        raise PosecliError(f"{key}: expected finite numbers, found NaN or infinity")
    if arr.shape[-1] > limit:
        raise PosecliError(f"{key}: the model has {limit} {what}, found {arr.shape[-1]} values")
    return arr


def _place(batch_arrays: list[tuple[np.ndarray, int]], size: int) -> np.ndarray:
    """Zero-padded (..., size) vector holding each (values, start) pair at its offset."""
    batch = np.broadcast_shapes(*(a.shape[:-1] for a, _ in batch_arrays))
    out = np.zeros(batch + (size,))
    for values, start in batch_arrays:
        out[..., start:start + values.shape[-1]] = values
    return out


def _resolve_betas(model: Any, fam: Family | None, betas: Any, expression: Any) -> np.ndarray:
    shape, start, n_expr = model_shape_layout(model)
    parts = [(np.zeros((0,)), 0)]
    if betas is not None:
        extra = f" (and {n_expr} expression components, given as 'expression')" if n_expr else ""
        parts.append((_coefficients(betas, "betas", shape, f"shape coefficients{extra}"), 0))
    if expression is not None:
        if n_expr == 0:
            title = fam.title if fam else "this"
            raise PosecliError(f"expression: the {title} model has no expression components")
        parts.append((_coefficients(expression, "expression", n_expr,
                                    "expression components"), start))
    return _place(parts, model.num_betas)


def _hand_pca(model: Any, coeffs: Any, key: str, suffix: str) -> np.ndarray:
    comps = model.extras.get(f"hands_components{suffix}")
    if comps is None:
        raise PosecliError(f"{key}: the model file holds no hand PCA (key "
                           f"'hands_components{suffix}'); give the hand per joint")
    arr = _coefficients(coeffs, key, comps.shape[0], "hand PCA components")
    # hand[..., d] = sum_c coeffs[..., c] components[c, d] over the first n components
    return arr @ np.asarray(comps[:arr.shape[-1]], dtype=np.float64)


def _axis_angle(model: Any, fam, pose: Any, pose_vector: Any) -> np.ndarray:
    """The per-joint axis-angle (..., J, 3) from ``pose`` or ``pose_vector`` (zeros: none)."""
    j = model.num_joints
    if pose is not None and pose_vector is not None:
        raise PosecliError("pose_vector: give either a whole pose vector or per-joint "
                           "rotations, not both")
    if pose_vector is not None:
        vec = np.asarray(pose_vector, dtype=np.float64)
        if vec.ndim == 0 or vec.shape[-1] != 3 * j:
            found = "a single number" if vec.ndim == 0 else f"{vec.shape[-1]} numbers"
            title = f"{fam.title} " if fam else ""
            raise PosecliError(f"pose_vector: expected {3 * j} numbers (the {title}layout "
                               f"{describe_layout(model)}), found {found}")
        aa = vec.reshape(vec.shape[:-1] + (j, 3))
    elif pose is None:
        aa = np.zeros((j, 3))
    else:
        p = np.asarray(pose, dtype=np.float64)
        if p.ndim >= 3 and p.shape[-3:] == (j, 3, 3):
            aa = matrix_to_rotvec(p)
        elif p.ndim >= 2 and p.shape[-2:] == (j, 3):
            aa = p
        else:
            raise PosecliError(f"pose: expected (..., {j}, 3) axis-angle or (..., {j}, 3, 3) "
                               f"matrices, found shape {p.shape}")
    return aa


def resolve_family_inputs(
    model: Any, *, pose: Any = None, pose_vector: Any = None, betas: Any = None,
    expression: Any = None, left_hand_pca: Any = None, right_hand_pca: Any = None,
    hand_pca: Any = None, flat_hand_mean: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """Turn family inputs into what :meth:`BodyModel.forward` takes, as smplx combines them.

    pose : (..., J, 3) axis-angle radians or (..., J, 3, 3) matrices, per joint (None: zeros)
    pose_vector : (..., 3 J) the family's pose vector (joints in model order: SMPL 72, SMPL+H
        156, SMPL-X 165 = root | body | jaw | eyes | left hand | right hand, MANO 48); give it
        or ``pose``, not both
    betas : (..., <= shape) shape coefficients;  expression : (..., <= E) SMPL-X only, placed at
        the model's expression components (300:400 in 400-component files, 10:20 in 20)
    left_hand_pca, right_hand_pca : (..., <= C) SMPL+H / SMPL-X hand PCA coefficients; hand_pca
        the same for MANO; a hand given by PCA must not also be rotated per joint
    flat_hand_mean : False (smplx's default) adds the file's mean hand pose to every hand's
        axis-angle, whatever way the hand was given; True leaves it out
    -> pose (..., J, 3) axis-angle, betas (..., S), both in the model's dtype
    """
    fam = family_of(model)
    aa = _axis_angle(model, fam, pose, pose_vector)
    if not np.all(np.isfinite(aa)):
        raise PosecliError("pose: expected finite numbers, found NaN or infinity")

    given = {"l": left_hand_pca, "r": right_hand_pca, "": hand_pca}
    names = {"l": "left_hand_pca", "r": "right_hand_pca", "": "hand_pca"}
    hands = fam.hands if fam else ()
    for suffix, key in names.items():
        if given[suffix] is not None and all(h[1] != suffix for h in hands):
            title = fam.title if fam else "this"
            hint = ("; MANO takes 'hand_pca'" if fam and fam.name == "mano" else
                    "; use 'left_hand_pca' / 'right_hand_pca'" if hands else "")
            raise PosecliError(f"{key}: the {title} model has no such hand{hint}")
    add = []
    for label, suffix, first in hands:
        sl = slice(first, first + 15)
        if given[suffix] is not None:
            if np.any(np.abs(aa[..., sl, :]) > 1e-9):
                raise PosecliError(f"{names[suffix]}: the {label} hand is also rotated per "
                                   "joint; give each hand either per joint or as PCA "
                                   "coefficients")
            add.append((sl, _hand_pca(model, given[suffix], names[suffix], suffix)))
        mean = model.extras.get(f"hands_mean{suffix}")
        if not flat_hand_mean and mean is not None:
            add.append((sl, np.asarray(mean, dtype=np.float64)))
    if add:
        batch = np.broadcast_shapes(aa.shape[:-2], *(v.shape[:-1] for _, v in add))
        aa = np.array(np.broadcast_to(aa, batch + aa.shape[-2:]))
        for sl, values in add:
            aa[..., sl, :] += values.reshape(values.shape[:-1] + (15, 3))
    b = _resolve_betas(model, fam, betas, expression)
    return aa.astype(model.dtype), b.astype(model.dtype)


def describe_layout(model: Any) -> str:
    """``"72 = global_orient 3 | body_pose 69"`` for the model's pose vector."""
    fam = family_of(model)
    parts = fam.layout if fam else (("joints", 0, model.num_joints),)
    return f"{3 * model.num_joints} = " + " | ".join(f"{n} {3 * c}" for n, _, c in parts)


def family_keypoints(model: Any, vertices: np.ndarray,
                     joints: np.ndarray) -> tuple[tuple[str, ...], np.ndarray]:
    """The joints followed by the keypoints smplx appends for the model's family: SMPL and
    SMPL+H 21 vertices (face, feet, finger tips), SMPL-X the same 21 on its own mesh then its 51
    face landmarks (barycentric points on faces), MANO its 5 finger tips.

    vertices : (..., V, 3) posed mesh;  joints : (..., J, 3) posed joints, same batch
    -> names (J + K,), points (..., J + K, 3)
    """
    fam = family_of(model)
    if fam is None:
        raise PosecliError("--keypoints smplx: the model is not an SMPL-family model (its tree "
                           "matches none of SMPL, SMPL+H, SMPL-X, MANO)")
    if model.num_vertices != fam.num_vertices:
        raise PosecliError(f"--keypoints smplx: {fam.title} keypoints are vertices of the "
                           f"{fam.num_vertices}-vertex mesh; this model has "
                           f"{model.num_vertices}")
    names = list(model.joint_names) + list(fam.keypoint_names)
    points = [joints, vertices[..., list(fam.keypoint_ids), :]]
    lmk_faces, lmk_bary = model.extras.get("lmk_faces_idx"), model.extras.get("lmk_bary_coords")
    if fam.name == "smplx" and lmk_faces is not None and lmk_bary is not None:
        corners = vertices[..., model.faces[lmk_faces], :]  # (..., L, 3 corners, 3)
        # landmark[..., l, c] = sum_k bary[l, k] corners[..., l, k, c]
        points.append(np.einsum("...lkc,lk->...lc", corners, lmk_bary.astype(vertices.dtype)))
        count = len(lmk_faces)
        names += (list(SMPLX_LANDMARK_NAMES) if count == len(SMPLX_LANDMARK_NAMES)
                  else [f"landmark_{i}" for i in range(count)])
    return tuple(names), np.concatenate(points, axis=-2)


def describe_family(model: Any) -> dict[str, Any]:
    """What ``posecli info`` shows about the model's family and optional parts."""
    fam = family_of(model)
    shape, start, n_expr = model_shape_layout(model)
    title = fam.title if fam else "none (not an SMPL-family tree)"
    if fam and model.num_vertices != fam.num_vertices:
        title += f" kinematic tree (not the {fam.num_vertices}-vertex {fam.title} mesh)"
    info: dict[str, Any] = {"family": title, "pose_vector": describe_layout(model)}
    betas = f"{shape} shape coefficients (betas)"
    if n_expr:
        betas += (f" + {n_expr} expression components (expression; shapedirs components "
                  f"{start}:{start + n_expr})")
    unused = model.num_betas - max(shape, start + n_expr)
    if unused > 0:
        betas += f"; {unused} further components unused"
    info["betas"] = betas
    for label, suffix, _ in (fam.hands if fam else ()):
        comps = model.extras.get(f"hands_components{suffix}")
        mean = model.extras.get(f"hands_mean{suffix}")
        key = {"l": "left_hand_pca", "r": "right_hand_pca", "": "hand_pca"}[suffix]
        pca = f"{comps.shape[0]} PCA components ({key})" if comps is not None else "no PCA"
        info["hand" if label == "hand" else f"{label}_hand"] = (f"15 joints; {pca}; "
                                 + ("mean pose present" if mean is not None
                                    else "no mean pose (flat)"))
    if fam and fam.hands:
        info["flat_hand_mean"] = ("false by default: the file's mean hand pose is added to the "
                                  "hand rotations, as smplx does; set flat_hand_mean: true for "
                                  "flat hands at zero pose")
    if fam and model.num_vertices == fam.num_vertices:
        count = len(fam.keypoint_ids)
        lmk = model.extras.get("lmk_faces_idx")
        extra = f" + {len(lmk)} face landmarks" if fam.name == "smplx" and lmk is not None else ""
        info["keypoints"] = f"--keypoints smplx adds {count} vertex keypoints{extra}"
    info["units"] = model.metadata.get("units", "m")
    info["up_axis"] = (f"{model.metadata.get('up_axis', 'y')} (+Y up; --up z writes Z-up, "
                       "(x, y, z) -> (x, -z, y))")
    return info
