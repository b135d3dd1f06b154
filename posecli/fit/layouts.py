"""Keypoint layouts: which point of a body each keypoint of a pose estimator or dataset is.

A layout is data: an ordered table from keypoint names to a definition on the canonical body
parts of :mod:`posecli.motion.joint_maps` (``hips``, ``l_thigh`` ...), so one table serves every
posecli body whose joints a naming scheme knows (the SMPL family, ``tiny``, ``makehuman``).
A definition is

- a part: the model joint of that part (``l_shin`` is the knee);
- a mean of parts (equal weights);
- a landmark: a point of the surface, a mesh vertex. On an SMPL-family mesh (6,890 or 10,475
  vertices) the face, feet and finger-tip landmarks are the vertices smplx uses for them; on
  any other body, and for the landmarks smplx has no vertex for, the vertex of the anchor
  part's region (the vertices whose largest weight is that part's joint or a joint below it)
  that lies furthest in a fixed direction of the rest pose (+Y up, +Z forward, +X the body's
  left): the nose is the head region's most forward vertex, the top of the head its highest,
  a heel its foot's most backward and lowest, a finger tip its hand's furthest along the
  forearm.

Layouts are resolved against a model into :class:`KeypointMap`: ``atoms`` (joints and vertices
of the model) and a ``(K, A)`` matrix whose rows give each keypoint as a weighted sum of atoms,
used both to write keypoints (``posecli pose --keypoints LAYOUT``) and to fit them
(``posecli fit --layout LAYOUT``), so the two close a loop. A YAML file maps keypoint names to a
model joint name, ``{vertex: index}``, ``{joints: {name: weight}}`` or ``{vertices: {index:
weight}}`` (weights normalised to sum to 1), in the order of the file.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from posecli.errors import PosecliError
from posecli.kernels.kinematics import ancestor_matrix
from posecli.model.smpl_tables import (
    KEYPOINT_NAMES,
    SMPL_JOINT_NAMES,
    SMPLH_KEYPOINT_IDS,
    SMPLX_KEYPOINT_IDS,
)
from posecli.motion.joint_maps import body_parts

__all__ = ["LAYOUTS", "KeypointMap", "describe", "layout_names", "resolve", "resolve_user"]

# The SMPL joints as parts (SMPL's "hand" joint sits at the knuckles: the middle finger's base).
_SMPL_PARTS = {
    "pelvis": "hips", "spine1": "spine", "spine2": "spine1", "spine3": "chest", "neck": "neck",
    "head": "head", **{f"{side}_{name}": f"{s}_{part}" for side, s in (("left", "l"),
                                                                         ("right", "r"))
                       for name, part in (("hip", "thigh"), ("knee", "shin"), ("ankle", "foot"),
                                          ("foot", "toe"), ("collar", "clavicle"),
                                          ("shoulder", "upperarm"), ("elbow", "forearm"),
                                          ("wrist", "hand"), ("hand", "middle1"))},
}
_SIDES = (("left", "l"), ("right", "r"))


def _part(p: str) -> tuple:
    return ("part", p)


def _mark(name: str) -> tuple:
    return ("landmark", name)


def _smpl(count: int) -> tuple[tuple[str, tuple], ...]:
    return tuple((n, _part(_SMPL_PARTS[n])) for n in SMPL_JOINT_NAMES[:count])


def _limbs(style: str) -> dict[str, tuple]:
    """Shoulders to ankles by side, named in ``style`` ("coco": left_shoulder, "h36m":
    LShoulder)."""
    out = {}
    for side, s in _SIDES:
        for name, part in (("shoulder", "upperarm"), ("elbow", "forearm"), ("wrist", "hand"),
                           ("hip", "thigh"), ("knee", "shin"), ("ankle", "foot")):
            key = f"{side}_{name}" if style == "coco" else f"{s.upper()}{name.capitalize()}"
            out[key] = _part(f"{s}_{part}")
    return out


_COCO = _limbs("coco")
_H36M = {**_limbs("h36m"), "RFoot": _part("r_foot"), "LFoot": _part("l_foot")}

LAYOUTS: dict[str, tuple[tuple[str, tuple], ...]] = {
    "smpl24": _smpl(24),
    # HumanML3D and MDM: SMPL's first 22 joints (no hand joints)
    "smpl22": _smpl(22),
    "h36m17": (
        ("Hip", _part("hips")), ("RHip", _part("r_thigh")), ("RKnee", _part("r_shin")),
        ("RFoot", _part("r_foot")), ("LHip", _part("l_thigh")), ("LKnee", _part("l_shin")),
        ("LFoot", _part("l_foot")), ("Spine", _part("spine1")), ("Thorax", _part("neck")),
        ("Neck/Nose", _mark("nose")), ("Head", _mark("head_top")),
        ("LShoulder", _H36M["LShoulder"]), ("LElbow", _H36M["LElbow"]),
        ("LWrist", _H36M["LWrist"]), ("RShoulder", _H36M["RShoulder"]),
        ("RElbow", _H36M["RElbow"]), ("RWrist", _H36M["RWrist"])),
    "coco17": (
        ("nose", _mark("nose")), ("left_eye", _mark("left_eye")), ("right_eye", _mark("right_eye")),
        ("left_ear", _mark("left_ear")), ("right_ear", _mark("right_ear")),
        *((f"{side}_{n}", _COCO[f"{side}_{n}"]) for n in ("shoulder", "elbow", "wrist", "hip",
                                                          "knee", "ankle")
          for side, _ in _SIDES)),
    "mediapipe33": (
        ("nose", _mark("nose")),
        *((f"left_eye{x}", _mark(f"left_eye{x}")) for x in ("_inner", "", "_outer")),
        *((f"right_eye{x}", _mark(f"right_eye{x}")) for x in ("_inner", "", "_outer")),
        ("left_ear", _mark("left_ear")), ("right_ear", _mark("right_ear")),
        ("mouth_left", _mark("mouth_left")), ("mouth_right", _mark("mouth_right")),
        *((f"{side}_{n}", _COCO[f"{side}_{n}"]) for n in ("shoulder", "elbow", "wrist")
          for side, _ in _SIDES),
        *((f"{side}_{n}", _mark(f"{side}_{n}")) for n in ("pinky", "index", "thumb")
          for side, _ in _SIDES),
        *((f"{side}_{n}", _COCO[f"{side}_{n}"]) for n in ("hip", "knee", "ankle")
          for side, _ in _SIDES),
        *((f"{side}_heel", _mark(f"{side}_heel")) for side, _ in _SIDES),
        *((f"{side}_foot_index", _mark(f"{side}_big_toe")) for side, _ in _SIDES)),
    # OpenPose BODY_25, as smplx maps SMPL onto it (Neck: SMPL's neck joint, MidHip: pelvis)
    "openpose25": (
        ("Nose", _mark("nose")), ("Neck", _part("neck")),
        ("RShoulder", _part("r_upperarm")), ("RElbow", _part("r_forearm")),
        ("RWrist", _part("r_hand")), ("LShoulder", _part("l_upperarm")),
        ("LElbow", _part("l_forearm")), ("LWrist", _part("l_hand")), ("MidHip", _part("hips")),
        ("RHip", _part("r_thigh")), ("RKnee", _part("r_shin")), ("RAnkle", _part("r_foot")),
        ("LHip", _part("l_thigh")), ("LKnee", _part("l_shin")), ("LAnkle", _part("l_foot")),
        ("REye", _mark("right_eye")), ("LEye", _mark("left_eye")),
        ("REar", _mark("right_ear")), ("LEar", _mark("left_ear")),
        ("LBigToe", _mark("left_big_toe")), ("LSmallToe", _mark("left_small_toe")),
        ("LHeel", _mark("left_heel")), ("RBigToe", _mark("right_big_toe")),
        ("RSmallToe", _mark("right_small_toe")), ("RHeel", _mark("right_heel"))),
}

# Landmarks: anchor part and direction (x: the body's left, y: up, z: forward), mirrored on the
# right; "forearm" directions are taken along the anchor's forearm (elbow to wrist).
_FACE = {"nose": (0.0, 0.0, 1.0), "head_top": (0.0, 1.0, 0.0),
         "eye": (0.3, 0.35, 0.88), "eye_inner": (0.15, 0.35, 0.92),
         "eye_outer": (0.5, 0.33, 0.8), "ear": (1.0, 0.1, -0.1), "mouth": (0.3, -0.45, 0.85)}
_FOOT = {"heel": (0.0, -0.45, -0.9), "big_toe": (-0.3, -0.1, 1.0),
         "small_toe": (0.5, -0.1, 1.0)}
_HAND = {"thumb": 0.5, "index": 0.25, "middle": 0.0, "ring": -0.15, "pinky": -0.25}


def _landmark_rule(name: str) -> tuple[str, np.ndarray, bool]:
    """(anchor part, direction, along the forearm) of a landmark."""
    for side, s in _SIDES:
        sign = 1.0 if s == "l" else -1.0
        if name in (f"mouth_{side}",):
            x, y, z = _FACE["mouth"]
            return "head", np.array([sign * x, y, z]), False
        if name.startswith(f"{side}_"):
            key = name[len(side) + 1:]
            if key in _FACE:
                x, y, z = _FACE[key]
                return "head", np.array([sign * x, y, z]), False
            if key in _FOOT:
                x, y, z = _FOOT[key]
                return f"{s}_foot", np.array([sign * x, y, z]), False
            if key in _HAND or key == "hand_end":
                return f"{s}_hand", np.array([_HAND.get(key, 0.0)]), True
    if name in _FACE:
        return "head", np.array(_FACE[name]), False
    raise PosecliError(f"unknown landmark {name!r}")


@dataclass(frozen=True)
class KeypointMap:
    """A layout resolved on a model.

    names : K keypoint names;  atoms : A model points, ``("joint", j)`` or ``("vertex", v)``
    matrix : (K, A) float, keypoint k = sum_a matrix[k, a] atom_a;  notes : K descriptions
    """

    layout: str
    names: tuple[str, ...]
    atoms: tuple[tuple[str, int], ...]
    matrix: np.ndarray
    notes: tuple[str, ...]

    def joint_of(self, k: int) -> int | None:
        """The model joint keypoint ``k`` is, if it is exactly one joint."""
        row = np.flatnonzero(self.matrix[k])
        if len(row) == 1 and self.matrix[k, row[0]] == 1 and self.atoms[row[0]][0] == "joint":
            return self.atoms[row[0]][1]
        return None

    def points(self, joints: np.ndarray, vertices: np.ndarray) -> np.ndarray:
        """Keypoints from posed joints (..., J, 3) and vertices (..., V, 3) -> (..., K, 3)."""
        parts = [joints[..., j, :] if kind == "joint" else vertices[..., j, :]
                 for kind, j in self.atoms]
        atoms = np.stack(parts, axis=-2)
        # out[..., k, c] = sum_a matrix[k, a] atoms[..., a, c]
        return np.einsum("ka,...ac->...kc", self.matrix.astype(atoms.dtype), atoms)


def layout_names() -> tuple[str, ...]:
    """The built-in layouts, ``joints`` (the model's own) first."""
    return ("joints", *LAYOUTS)


def resolve(layout: str, model: Any) -> KeypointMap:
    """The built-in ``layout`` (or "joints") on ``model``; an error lists what the model lacks."""
    if layout == "joints":
        n = model.num_joints
        return KeypointMap("joints", tuple(model.joint_names),
                           tuple(("joint", j) for j in range(n)), np.eye(n),
                           tuple(f"joint {name}" for name in model.joint_names))
    if layout not in LAYOUTS:
        raise PosecliError(f"--layout: expected one of {', '.join(layout_names())} or a YAML "
                           f"file, found {layout!r}")
    parts = body_parts(model.joint_names, model.parents)
    ids = _smplx_vertices(model)
    builder = _Builder(model)
    missing = []
    for name, (kind, what) in LAYOUTS[layout]:
        if kind == "part":
            if what in parts:
                builder.add(name, [("joint", parts[what], 1.0)],
                            f"joint {model.joint_names[parts[what]]}")
                continue
            if what.endswith("middle1") and f"{what[0]}_hand" in parts:  # no finger joints
                what, kind = f"{'left' if what[0] == 'l' else 'right'}_hand_end", "landmark"
            else:
                missing.append(f"{name} (part {what})")
                continue
        if what in ids:
            builder.add(name, [("vertex", ids[what], 1.0)], f"vertex {ids[what]} (smplx's)")
            continue
        anchor, direction, along = _landmark_rule(what)
        if anchor not in parts or (along and anchor.replace("hand", "forearm") not in parts):
            missing.append(f"{name} (landmark {what}: needs part {anchor})")
            continue
        v = _extreme_vertex(model, parts, anchor, direction, along)
        builder.add(name, [("vertex", v, 1.0)],
                    f"vertex {v} ({what}: furthest of the {anchor} region)")
    if missing:
        raise PosecliError(f"--layout {layout}: {model.name} has no joint for "
                           f"{', '.join(missing[:6])}{' ...' if len(missing) > 6 else ''}; "
                           "give a YAML layout that maps them")
    return builder.build(layout)


def _smplx_vertices(model: Any) -> dict[str, int]:
    """The landmark vertices smplx uses, on an SMPL-family mesh it knows by its vertex count."""
    table = {6890: SMPLH_KEYPOINT_IDS, 10475: SMPLX_KEYPOINT_IDS}.get(model.num_vertices)
    if table is None or "pelvis" not in model.joint_names:
        return {}
    return dict(zip(KEYPOINT_NAMES, table, strict=True))


def _subtree(parents: np.ndarray, root: int) -> np.ndarray:
    """(J,) bool: ``root`` and every joint below it."""
    return ancestor_matrix(np.asarray(parents))[:, root]


def _extreme_vertex(model: Any, parts: Mapping[str, int], anchor: str, direction: np.ndarray,
                    along_forearm: bool) -> int:
    """The vertex of ``anchor``'s region furthest along ``direction`` at rest (first on ties)."""
    j = parts[anchor]
    region = _subtree(model.parents, j)[np.argmax(model.weights, axis=1)]
    v = np.asarray(model.v_template, dtype=np.float64)
    rest = np.asarray(model.J_template, dtype=np.float64)
    if along_forearm:
        elbow = parts[anchor.replace("hand", "forearm")]
        u = rest[j] - rest[elbow]
        u /= max(np.linalg.norm(u), 1e-12)
        d = u + direction[0] * np.array([0.0, 0.0, 1.0])
    else:
        d = direction
    score = np.where(region, (v - rest[j]) @ d, -np.inf)
    if not np.any(region):
        raise PosecliError(f"{model.name}: no vertex follows the {anchor} joint")
    return int(np.argmax(score))


class _Builder:
    def __init__(self, model: Any) -> None:
        self.model = model
        self.names: list[str] = []
        self.atoms: dict[tuple[str, int], int] = {}
        self.rows: list[dict[int, float]] = []
        self.notes: list[str] = []

    def add(self, name: str, terms: Sequence[tuple[str, int, float]], note: str) -> None:
        if name in self.names:
            raise PosecliError(f"layout: keypoint {name!r} twice")
        row: dict[int, float] = {}
        for kind, index, weight in terms:
            a = self.atoms.setdefault((kind, int(index)), len(self.atoms))
            row[a] = row.get(a, 0.0) + float(weight)
        self.names.append(name)
        self.rows.append(row)
        self.notes.append(note)

    def build(self, layout: str) -> KeypointMap:
        matrix = np.zeros((len(self.rows), len(self.atoms)))
        for k, row in enumerate(self.rows):
            for a, w in row.items():
                matrix[k, a] = w
        atoms = tuple(sorted(self.atoms, key=self.atoms.get))
        return KeypointMap(layout, tuple(self.names), atoms, matrix, tuple(self.notes))


def resolve_user(table: Any, model: Any, source: str) -> KeypointMap:
    """A YAML layout (already parsed): ``{keypoint: definition}`` in order (see the module)."""
    if not isinstance(table, Mapping) or not table:
        raise PosecliError(f"{source}: expected a mapping from keypoint names to joints or "
                           f"vertices, found {type(table).__name__}")
    names = list(model.joint_names)
    builder = _Builder(model)
    for key, value in table.items():
        where = f"{source}: {key}"
        if isinstance(value, str):
            builder.add(str(key), [("joint", _joint(value, names, where), 1.0)],
                        f"joint {value}")
            continue
        if not isinstance(value, Mapping) or len(value) != 1:
            raise PosecliError(f"{where}: expected a joint name, {{vertex: i}}, {{joints: "
                               "{name: weight}}} or {vertices: {i: weight}}, found "
                               f"{value!r:.60}")
        (kind, spec), = value.items()
        if kind == "vertex":
            builder.add(str(key), [("vertex", _vertex(spec, model, where), 1.0)],
                        f"vertex {spec}")
        elif kind in ("joints", "vertices") and isinstance(spec, Mapping) and spec:
            terms = [(("joint", _joint(str(k), names, where)) if kind == "joints"
                      else ("vertex", _vertex(k, model, where))) + (_weight(w, where),)
                     for k, w in spec.items()]
            total = sum(t[2] for t in terms)
            builder.add(str(key), [(a, i, w / total) for a, i, w in terms],
                        f"{kind} {dict(spec)}")
        else:
            raise PosecliError(f"{where}: expected vertex, joints or vertices, found {kind!r}")
    return builder.build(source)


def _joint(name: str, names: list[str], where: str) -> int:
    if name in names:
        return names.index(name)
    import difflib

    close = difflib.get_close_matches(name, names, n=3)
    raise PosecliError(f"{where}: unknown joint {name!r}"
                       + (f" (did you mean {', '.join(close)}?)" if close else ""))


def _vertex(value: Any, model: Any, where: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not \
            0 <= value < model.num_vertices:
        raise PosecliError(f"{where}: expected a vertex index below {model.num_vertices}, "
                           f"found {value!r:.40}")
    return int(value)


def _weight(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not \
            0 < float(value) < 1e9:
        raise PosecliError(f"{where}: expected a positive weight, found {value!r:.40}")
    return float(value)


def describe(kmap: KeypointMap) -> list[str]:
    """One line per keypoint: where it is on the model."""
    return [f"{name}: {note}" for name, note in zip(kmap.names, kmap.notes, strict=True)]
