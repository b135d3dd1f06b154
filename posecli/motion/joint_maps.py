"""Joint correspondence between skeletons: built-in naming schemes and user maps.

Every scheme is a table from its joint names to one canonical set of body parts
(:data:`PARTS`: ``hips``, ``spine``, ``spine1``, ``chest``, ``neck``, ``head``, then per side
``l_clavicle``, ``l_upperarm``, ``l_forearm``, ``l_hand``, the fingers ``l_thumb1`` ..
``l_pinky3``, ``l_thigh``, ``l_shin``, ``l_foot``, ``l_toe``). Names are compared after
:func:`normalise`: lower case, any namespace up to the last ``:`` or ``|`` dropped
(``mixamorig:Hips``), a prefix every joint shares dropped (``Bip01 ``, ``Character1_``), and
``_``, ``-``, ``.`` and spaces removed. A skeleton's scheme is the table matching the most
distinct parts. The joint where both arm chains branch is the ``chest`` whatever a table
says, since rigs disagree on how many spine joints they have and which one the shoulders hang
from.

A user map (YAML, ``target joint: source joint`` or ``null``) overrides the built-in
correspondence joint by joint; with a source whose scheme is not recognised it is the whole
correspondence.
"""

from __future__ import annotations

import difflib
import re
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from posecli.errors import PosecliError
from posecli.kernels.kinematics import common_ancestor, tree_depths
from posecli.motion.infer import MAIN_PARTS, infer_parts, missing_parts

__all__ = ["PARTS", "SCHEMES", "body_parts", "build_map", "detect_scheme", "foot_joints",
           "normalise", "parse_user_map", "skeleton_parts"]

_FINGERS = [f"{f}{k}" for f in ("thumb", "index", "middle", "ring", "pinky") for k in (1, 2, 3)]
_SIDED = ["clavicle", "upperarm", "forearm", "hand", *_FINGERS, "thigh", "shin", "foot", "toe"]
PARTS = ("hips", "spine", "spine1", "chest", "neck", "head",
         *(f"{s}_{p}" for s in "lr" for p in _SIDED))
MIN_PARTS = 6  # a scheme must name at least this many parts to be recognised


def _sided(table: dict[str, str], left: str, right: str) -> dict[str, str]:
    """Expand ``{name with {s} and {S}: sided part}`` into both sides."""
    out = {}
    for name, part in table.items():
        for side, word in (("l", left), ("r", right)):
            out[name.format(s=word, S=word[:1], side=side)] = f"{side}_{part}"
    return out


def _scheme(central: dict[str, str], sided: dict[str, str], left: str, right: str
            ) -> dict[str, str]:
    table = {normalise_one(k): v for k, v in central.items()}
    table.update({normalise_one(k): v for k, v in _sided(sided, left, right).items()})
    return table


def normalise_one(name: str) -> str:
    """One name without namespace, case or separators."""
    name = re.split(r"[:|]", name)[-1].lower()
    name = re.sub(r"^mixamorig\d*(?=[a-z])", "", name)  # a namespace that lost its colon
    return re.sub(r"^(bip0*1|character\d*)(?=[\s_.\-])|[\s_.\-]", "", name)


def normalise(names: Sequence[str]) -> list[str]:
    """Names as the tables spell them (see the module docstring)."""
    bare = [re.split(r"[:|]", n)[-1] for n in names]
    if len(bare) > 1:
        prefix = _common_prefix(bare)
        cut = max(prefix.rfind(c) for c in "_ .-") + 1 if prefix else 0
        if cut and all(len(b) > cut for b in bare):
            bare = [b[cut:] for b in bare]
    return [normalise_one(b) for b in bare]


def _common_prefix(names: Sequence[str]) -> str:
    first, last = min(names), max(names)
    k = 0
    while k < min(len(first), len(last)) and first[k] == last[k]:
        k += 1
    return first[:k]


_LIMBS_MB = {  # MotionBuilder / Mixamo / HumanIK limb names
    "{s}Shoulder": "clavicle", "{s}Arm": "upperarm", "{s}ForeArm": "forearm", "{s}Hand": "hand",
    "{s}UpLeg": "thigh", "{s}Leg": "shin", "{s}Foot": "foot", "{s}ToeBase": "toe",
    **{f"{{s}}Hand{f.capitalize()}{k}": f"{f}{k}"
       for f in ("thumb", "index", "middle", "ring", "pinky") for k in (1, 2, 3)},
}

SCHEMES: dict[str, dict[str, str]] = {
    # The SMPL family as smplx names its joints (SMPL, SMPL+H, SMPL-X; posecli's tiny). SMPL's
    # hand joint, where SMPL+H has fingers, sits at the knuckles: the middle finger's base.
    "smpl": _scheme(
        {"pelvis": "hips", "spine1": "spine", "spine2": "spine1", "spine3": "chest",
         "neck": "neck", "head": "head"},
        {"{s}_collar": "clavicle", "{s}_shoulder": "upperarm", "{s}_elbow": "forearm",
         "{s}_wrist": "hand", "{s}_hip": "thigh", "{s}_knee": "shin", "{s}_ankle": "foot",
         "{s}_foot": "toe", "{s}_hand": "middle1", **{f"{{s}}_{f}{k}": f"{f}{k}" for f in (
             "thumb", "index", "middle", "ring", "pinky") for k in (1, 2, 3)}},
        "left", "right"),
    # The game-engine rig of the built-in makehuman body (Unreal's mannequin names).
    "makehuman": _scheme(
        {"pelvis": "hips", "spine_01": "spine", "spine_02": "spine1", "spine_03": "chest",
         "neck_01": "neck", "head": "head"},
        {"clavicle_{S}": "clavicle", "upperarm_{S}": "upperarm", "lowerarm_{S}": "forearm",
         "hand_{S}": "hand", "thigh_{S}": "thigh", "calf_{S}": "shin", "foot_{S}": "foot",
         "ball_{S}": "toe", **{f"{f}_0{k}_{{S}}": f"{f}{k}" for f in (
             "thumb", "index", "middle", "ring", "pinky") for k in (1, 2, 3)}},
        "l", "r"),
    # MotionBuilder / HumanIK and Mixamo (the same names behind a ``mixamorig:`` namespace).
    "mixamo": _scheme(
        {"Hips": "hips", "Spine": "spine", "Spine1": "spine1", "Spine2": "chest",
         "Neck": "neck", "Head": "head"}, _LIMBS_MB, "Left", "Right"),
    # CMU mocap converted to MotionBuilder-friendly BVH (LowerBack, LHipJoint, Neck1 ...);
    # its Neck sits on Spine1 (no length), Neck1 at the base of the neck.
    "cmu": _scheme(
        {"Hips": "hips", "LowerBack": "spine", "Spine": "spine1", "Spine1": "chest",
         "Neck1": "neck", "Head": "head", "LThumb": "l_thumb1", "RThumb": "r_thumb1"},
        {**{k: v for k, v in _LIMBS_MB.items() if "Hand" not in k[3:] or k == "{s}Hand"},
         "{s}HandIndex1": "index1"},
        "Left", "Right"),
    # CMU mocap converted to 3dsMax-friendly BVH (lowerback, Chest, Chest2, LeftCollar ...);
    # its lowerneck sits on Chest2 (no length), Neck at the base of the neck.
    "cmu_max": _scheme(
        {"Hips": "hips", "lowerback": "spine", "Chest": "spine1", "Chest2": "chest",
         "Neck": "neck", "Head": "head", "LFingers": "l_middle1", "RFingers": "r_middle1",
         "LThumb": "l_thumb1", "RThumb": "r_thumb1"},
        {"{s}Collar": "clavicle", "{s}Shoulder": "upperarm", "{s}Elbow": "forearm",
         "{s}Wrist": "hand", "{s}Hip": "thigh", "{s}Knee": "shin", "{s}Ankle": "foot",
         "{s}Toe": "toe"},
        "Left", "Right"),
    # CMU's original ASF skeleton as BVH (amc2bvh and the like).
    "cmu_asf": _scheme(
        {"hip": "hips", "root": "hips", "lowerback": "spine", "upperback": "spine1",
         "thorax": "chest", "lowerneck": "neck", "head": "head"},
        {"{S}clavicle": "clavicle", "{S}humerus": "upperarm", "{S}radius": "forearm",
         "{S}wrist": "hand", "{S}thumb": "thumb1", "{S}femur": "thigh", "{S}tibia": "shin",
         "{S}foot": "foot", "{S}toes": "toe"},
        "l", "r"),
    # Bandai Namco's motion sets, Truebones and Unity-style humanoid names.
    "bandai": _scheme(
        {"Hips": "hips", "Spine": "spine", "Spine1": "spine1", "Chest": "chest",
         "UpperChest": "chest", "Neck": "neck", "Head": "head"},
        {"Shoulder_{S}": "clavicle", "UpperArm_{S}": "upperarm", "LowerArm_{S}": "forearm",
         "Hand_{S}": "hand", "UpperLeg_{S}": "thigh", "LowerLeg_{S}": "shin",
         "Foot_{S}": "foot", "Toes_{S}": "toe", "Toe_{S}": "toe"},
        "L", "R"),
    "unity": _scheme(
        {"Hips": "hips", "Spine": "spine", "Chest": "spine1", "UpperChest": "chest",
         "Neck": "neck", "Head": "head"},
        {"{s}Shoulder": "clavicle", "{s}UpperArm": "upperarm", "{s}LowerArm": "forearm",
         "{s}Hand": "hand", "{s}UpperLeg": "thigh", "{s}LowerLeg": "shin", "{s}Foot": "foot",
         "{s}Toes": "toe"},
        "Left", "Right"),
    # Rokoko Studio (Spine1 .. Spine4; Finger1 is the thumb).
    "rokoko": _scheme(
        {"Hips": "hips", "Spine1": "spine", "Spine2": "spine1", "Spine4": "chest",
         "Neck": "neck", "Head": "head"},
        {"{s}Shoulder": "clavicle", "{s}Arm": "upperarm", "{s}ForeArm": "forearm",
         "{s}Hand": "hand", "{s}Thigh": "thigh", "{s}Shin": "shin", "{s}Foot": "foot",
         "{s}Toe": "toe",
         **{f"{{s}}Finger{n}{seg}": f"{f}{k}"
            for n, f in enumerate(("thumb", "index", "middle", "ring", "pinky"), start=1)
            for k, seg in enumerate(("Proximal", "Medial", "Distal"), start=1)}},
        "Left", "Right"),
    # 3ds Max Biped (``Bip01 L Thigh`` once the shared ``Bip01 `` is dropped).
    "biped": _scheme(
        {"Pelvis": "hips", "Spine": "spine", "Spine1": "spine1", "Spine2": "chest",
         "Neck": "neck", "Head": "head"},
        {"{S} Clavicle": "clavicle", "{S} UpperArm": "upperarm", "{S} Forearm": "forearm",
         "{S} Hand": "hand", "{S} Thigh": "thigh", "{S} Calf": "shin", "{S} Foot": "foot",
         "{S} Toe0": "toe", **{f"{{S}} Finger{n}{'' if k == 1 else k - 1}": f"{f}{k}"
                               for n, f in enumerate(("thumb", "index", "middle", "ring",
                                                      "pinky")) for k in (1, 2, 3)}},
        "L", "R"),
    # DAZ Studio and Poser figures (Poser, Genesis 1 and 2, and CMU's Daz-friendly BVH files:
    # hip, abdomen, chest, lCollar, lShldr ...; a buttock joint between hip and thigh), and
    # Genesis 3 and 8 (bend and twist bones: the bend one carries the limb).
    "daz": _scheme(
        {"hip": "hips", "abdomen": "spine", "abdomen2": "spine1", "abdomenLower": "spine",
         "abdomenUpper": "spine1", "chest": "chest", "chestUpper": "chest", "neck": "neck",
         "neckLower": "neck", "head": "head"},
        {"{S}Collar": "clavicle", "{S}Shldr": "upperarm", "{S}ShldrBend": "upperarm",
         "{S}ForeArm": "forearm", "{S}ForearmBend": "forearm", "{S}Hand": "hand",
         "{S}Thigh": "thigh", "{S}ThighBend": "thigh", "{S}Shin": "shin", "{S}Foot": "foot",
         "{S}Toe": "toe", "{S}Thumb1": "thumb1", "{S}Index1": "index1", "{S}Mid1": "middle1",
         "{S}Ring1": "ring1", "{S}Pinky1": "pinky1"},
        "l", "r"),
    # MakeHuman's default skeleton (root, spine05 .. spine01, upperleg01.L ...; its game-engine
    # skeleton is the ``makehuman`` scheme above).
    "makehuman_default": _scheme(
        {"root": "hips", "spine05": "spine", "spine04": "spine1", "spine03": "chest",
         "neck01": "neck", "head": "head"},
        {"clavicle.{s}": "clavicle", "upperarm01.{s}": "upperarm",
         "lowerarm01.{s}": "forearm", "wrist.{s}": "hand", "upperleg01.{s}": "thigh",
         "lowerleg01.{s}": "shin", "foot.{s}": "foot", "toe1-1.{s}": "toe",
         **{f"finger{n}-{k}.{{s}}": f"{f}{k}" for n, f in enumerate(
             ("thumb", "index", "middle", "ring", "pinky"), start=1) for k in (1, 2, 3)}},
        "L", "R"),
    # The BVH files MakeHuman 1.0 ships (Root, Spine1 .. Spine3, UpArm_L, LoLeg_L ...; a helper
    # joint ``__UpLeg_L`` above ``UpLeg_L``, which the same name's deeper joint wins over).
    "makehuman_classic": _scheme(
        {"Root": "hips", "Spine1": "spine", "Spine2": "spine1", "Spine3": "chest",
         "Neck": "neck", "Head": "head"},
        {"Clavicle_{S}": "clavicle", "UpArm_{S}": "upperarm", "LoArm_{S}": "forearm",
         "Hand_{S}": "hand", "UpLeg_{S}": "thigh", "LoLeg_{S}": "shin", "Foot_{S}": "foot",
         "Toe_{S}": "toe", **{f"{f.title()}{k}_{{S}}": f"{f}{k}" for f in (
             "thumb", "index", "middle", "ring", "pinky") for k in (1, 2, 3)}},
        "L", "R"),
    # Biovision's example files (Chest, LeftUpArm, LeftLowArm, LeftUpLeg, LeftLowLeg ...).
    "biovision": _scheme(
        {"Hips": "hips", "Chest": "chest", "Neck": "neck", "Head": "head"},
        {"{s}Collar": "clavicle", "{s}UpArm": "upperarm", "{s}LowArm": "forearm",
         "{s}Hand": "hand", "{s}UpLeg": "thigh", "{s}LowLeg": "shin", "{s}Foot": "foot"},
        "Left", "Right"),
    # Second Life and OpenSim avatars (mPelvis, mTorso, mChest, mHipLeft ...).
    "secondlife": _scheme(
        {"mPelvis": "hips", "mTorso": "spine", "mChest": "chest", "mNeck": "neck",
         "mHead": "head"},
        {"mCollar{s}": "clavicle", "mShoulder{s}": "upperarm", "mElbow{s}": "forearm",
         "mWrist{s}": "hand", "mHip{s}": "thigh", "mKnee{s}": "shin", "mAnkle{s}": "foot",
         "mFoot{s}": "toe", "mHandThumb1{s}": "thumb1", "mHandIndex1{s}": "index1",
         "mHandMiddle1{s}": "middle1", "mHandRing1{s}": "ring1", "mHandPinky1{s}": "pinky1"},
        "Left", "Right"),
    # Kinect v2 (SpineBase, SpineMid, SpineShoulder, HipLeft ...) and Azure Kinect (PELVIS,
    # SPINE_NAVEL, SPINE_CHEST, CLAVICLE_LEFT, HIP_LEFT ...): the same names once normalised.
    "kinect": _scheme(
        {"SpineBase": "hips", "Pelvis": "hips", "SpineMid": "spine", "SpineNavel": "spine",
         "SpineShoulder": "chest", "SpineChest": "chest", "Neck": "neck", "Head": "head"},
        {"Clavicle{s}": "clavicle", "Shoulder{s}": "upperarm", "Elbow{s}": "forearm",
         "Wrist{s}": "hand", "Thumb{s}": "thumb1", "Hip{s}": "thigh", "Knee{s}": "shin",
         "Ankle{s}": "foot", "Foot{s}": "toe"},
        "Left", "Right"),
}


def detect_scheme(names: Sequence[str]) -> tuple[str | None, int]:
    """The scheme naming the most distinct parts of ``names`` -> (scheme or None, parts)."""
    keys = normalise(names)
    best, count = None, 0
    for scheme, table in SCHEMES.items():
        found = len({table[k] for k in keys if k in table})
        if found > count:
            best, count = scheme, found
    return (best, count) if count >= MIN_PARTS else (None, count)


def body_parts(names: Sequence[str], parents: np.ndarray, scheme: str | None = None
               ) -> dict[str, int]:
    """Canonical part -> joint index for a skeleton (empty when no scheme is recognised).

    The joint where the two arm chains meet becomes ``chest`` (see the module docstring). Of a
    joint and its child whose names are the same once normalised (MakeHuman's helper joint
    ``__UpLeg_L`` above ``UpLeg_L``), the child is the part.
    """
    if scheme is None:
        scheme = detect_scheme(names)[0]
        if scheme is None:
            return {}
    table = SCHEMES[scheme]
    parts: dict[str, int] = {}
    for j, key in enumerate(normalise(names)):
        part = table.get(key)
        if part is not None and (part not in parts or parents[j] == parts[part]):
            parts[part] = j
    arms = [parts.get(f"{s}_clavicle", parts.get(f"{s}_upperarm")) for s in "lr"]
    if None not in arms:
        meet = _meeting_joint(parents, arms[0], arms[1])
        if parts.get("chest") != meet:
            parts = {p: j for p, j in parts.items() if j != meet and p != "chest"}
            parts["chest"] = meet
    return parts


def skeleton_parts(names: Sequence[str], parents: np.ndarray, rest: np.ndarray | None = None
                   ) -> tuple[dict[str, int], str | None]:
    """Canonical part -> joint of a skeleton, and how they were found: the scheme its names
    follow, ``"inferred"`` (from its rest pose ``(J, 3)``, when the names follow no scheme or
    leave most main parts out, and the skeleton shows more of them; named parts fill in the
    rest), or None (neither). A skeleton whose names are known but which lacks a part (no
    head) keeps its names: the part is missing, not guessed."""
    scheme = detect_scheme(names)[0]
    parts = body_parts(names, parents, scheme) if scheme else {}
    if rest is None or (scheme and 2 * len(missing_parts(parts)) <= len(MAIN_PARTS)):
        return parts, scheme
    inferred = infer_parts(parents, rest)
    if len(missing_parts(inferred)) >= len(missing_parts(parts)):
        return parts, scheme
    used = set(inferred.values())
    inferred.update({p: j for p, j in parts.items() if p not in inferred and j not in used})
    return inferred, "inferred"


def foot_joints(parts: Mapping[str, int], parents: np.ndarray, rest: np.ndarray, *,
                up: int = 1) -> list[int]:
    """The feet and toes of a skeleton: its ``l_foot``, ``l_toe``, ``r_foot``, ``r_toe`` parts,
    or without those the joints within 5% of its height of its lowest joint at rest whose
    descendants all are too (so not a root bone lying on the floor)."""
    named = [parts[p] for p in ("l_foot", "l_toe", "r_foot", "r_toe") if p in parts]
    if named:
        return named
    height = rest[:, up]
    low = height <= height.min() + 0.05 * np.ptp(height)
    keep = low.copy()
    for j in np.argsort(-tree_depths(parents), kind="stable"):
        if parents[j] >= 0 and not keep[j]:
            keep[parents[j]] = False
    return np.flatnonzero(keep).tolist()


def _meeting_joint(parents: np.ndarray, a: int, b: int) -> int:
    """The deepest common ancestor of a and b, neither of them (-1 when one is the root)."""
    if parents[a] < 0 or parents[b] < 0:
        return -1
    return common_ancestor(parents, [parents[a], parents[b]])


def parse_user_map(doc: Any, source: str) -> dict[str, str | None]:
    """A ``--map`` document (from ``yaml.safe_load``) -> target name -> source name or None."""
    if not isinstance(doc, Mapping) or not doc:
        found = "an empty mapping" if isinstance(doc, Mapping) else type(doc).__name__
        raise PosecliError(f"{source}: expected a mapping target joint: source joint (or "
                           f"null), found {found}")
    out: dict[str, str | None] = {}
    for key, value in doc.items():
        if not isinstance(key, str) or not (value is None or isinstance(value, str)):
            raise PosecliError(f"{source}: {key}: expected a joint name or null, found "
                               f"{type(value).__name__} {value!r}")
        out[key] = value
    return out


def _check_name(name: str, names: Sequence[str], what: str, source: str) -> int:
    if name in names:
        return names.index(name)
    close = difflib.get_close_matches(name, names, n=3, cutoff=0.5)
    listed = f"{', '.join(names[:12])}{' ...' if len(names) > 12 else ''}"
    hint = f"did you mean {', '.join(close)}? " if close else ""
    raise PosecliError(f"{source}: {name}: no such {what} joint; {hint}({len(names)} {what} "
                       f"joints: {listed})")


def build_map(target_names: Sequence[str], target_parents: np.ndarray,
              source_names: Sequence[str], source_parents: np.ndarray,
              user: Mapping[str, str | None] | None = None, *, source: str = "source",
              map_source: str = "--map", target_rest: np.ndarray | None = None,
              source_rest: np.ndarray | None = None) -> np.ndarray:
    """For each target joint, the index of its source joint or -1 -> (J_t,) int.

    Same names (all target names among the source's): joint by joint. Otherwise the parts of
    both skeletons (:func:`skeleton_parts`: by scheme, or inferred from the rest joints where
    given) are matched. ``user`` then overrides.
    """
    target_names, source_names = list(target_names), list(source_names)
    mapping = np.full(len(target_names), -1, dtype=np.int64)
    by_name = {n: i for i, n in enumerate(source_names)}
    if all(n in by_name for n in target_names):
        mapping[:] = [by_name[n] for n in target_names]
    else:
        t_parts = skeleton_parts(target_names, target_parents, target_rest)[0]
        s_parts = skeleton_parts(source_names, source_parents, source_rest)[0]
        if (not t_parts or not s_parts) and not user:
            which = "target" if not t_parts and s_parts else "source"
            names = target_names if which == "target" else source_names
            raise PosecliError(
                f"{source}: the {which} skeleton's joint names ({', '.join(names[:6])} ...) "
                f"follow no known scheme ({', '.join(SCHEMES)}) and its rest pose shows no two "
                "legs: give --map FILE with target joint: source joint")
        for part, t in t_parts.items():
            if part in s_parts:
                mapping[t] = s_parts[part]
    for t_name, s_name in (user or {}).items():
        t = _check_name(t_name, target_names, "target", map_source)
        mapping[t] = -1 if s_name is None else _check_name(s_name, source_names, "source",
                                                           map_source)
    if not np.any(mapping >= 0):
        raise PosecliError(f"{map_source if user else source}: maps no target joint to a "
                           "source joint: expected at least one pair")
    used, counts = np.unique(mapping[mapping >= 0], return_counts=True)
    if np.any(counts > 1):
        s = int(used[np.argmax(counts > 1)])
        twice = [target_names[t] for t in np.flatnonzero(mapping == s)]
        raise PosecliError(f"{map_source if user else source}: source joint "
                           f"{source_names[s]} is mapped to several target joints "
                           f"({', '.join(twice)}): expected one")
    return mapping
