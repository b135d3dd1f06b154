"""Retargeting from rigs of every naming scheme, and from rigs whose names say nothing.

Each hierarchy below is written out by hand as a BVH file (a T-pose facing +Z, left at +X)
and read back through the BVH reader; the expected correspondence onto makehuman is written
out by hand too, joint by joint.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from posecli.cli import cli
from posecli.errors import PosecliError
from posecli.kernels.rotations import rotvec_to_matrix
from posecli.motion.infer import infer_parts
from posecli.motion.joint_maps import build_map, detect_scheme, skeleton_parts
from posecli.readers import load_model
from posecli.readers.bvh import read_bvh
from posecli.run.inputs import Retarget, retarget_onto

# Where each role sits in the T-pose (metres; left side, x mirrored for the right).
AT = {
    "hips": (0, 0.95, 0), "spine": (0, 1.05, -0.01), "spine1": (0, 1.18, -0.01),
    "chest": (0, 1.3, 0), "neck": (0, 1.5, 0), "head": (0, 1.6, 0.02),
    "collar": (0.03, 1.45, 0), "shoulder": (0.17, 1.45, 0), "elbow": (0.45, 1.45, 0),
    "wrist": (0.7, 1.45, 0), "finger": (0.79, 1.45, 0),
    "hip": (0.1, 0.9, 0), "knee": (0.1, 0.5, 0.01), "ankle": (0.1, 0.08, -0.02),
    "toe": (0.1, 0.02, 0.12),
}
ARM = ("collar", "shoulder", "elbow", "wrist", "finger")
LEG = ("hip", "knee", "ankle", "toe")


def rig(center: list[tuple[str, str | None, str]], arm: list[str], leg: list[str],
        sides: tuple[str, str], arm_parent: str, leg_parent: str):
    """Joints (name, parent, world position): ``center`` as (name, parent, role), each arm's
    names (``{s}`` for the side) along ARM and each leg's along LEG ("" where the rig has no
    joint there; a role name after ``=`` puts a joint of no length on its parent)."""
    out = [(n, p, AT[r]) for n, p, r in center]
    for side, x in zip(sides, (1, -1), strict=True):
        for names, roles, top in ((arm, ARM, arm_parent), (leg, LEG, leg_parent)):
            parent = top
            for name, role in zip(names, roles, strict=True):
                if not name:
                    continue
                here = [w for n, _, w in out if n == parent][0] if "=" in name else (
                    AT[role][0] * x, *AT[role][1:])
                out.append((name.split("=")[0].format(s=side), parent, here))
                parent = name.split("=")[0].format(s=side)
    return out


def bvh(joints, frames=2) -> str:
    """A BVH text of the joints at rest (centimetres, every leaf with an End Site)."""
    names = [n for n, _, _ in joints]
    world = {n: np.array(w, dtype=float) for n, _, w in joints}
    parent = {n: p for n, p, _ in joints}
    lines = ["HIERARCHY"]

    def emit(name, depth):
        pad = "\t" * depth
        up = world[parent[name]] if parent[name] else np.zeros(3)
        off = (world[name] - up) * 100
        lines.extend([f"{pad}{'JOINT' if parent[name] else 'ROOT'} {name}", f"{pad}{{",
                      f"{pad}\tOFFSET {off[0]:.6f} {off[1]:.6f} {off[2]:.6f}",
                      f"{pad}\tCHANNELS " + ("6 Xposition Yposition Zposition " if not
                                             parent[name] else "3 ") +
                      "Zrotation Xrotation Yrotation"])
        kids = [n for n in names if parent[n] == name]
        for k in kids:
            emit(k, depth + 1)
        if not kids:
            lines.extend([f"{pad}\tEnd Site", f"{pad}\t{{", f"{pad}\t\tOFFSET 0 3 0",
                          f"{pad}\t}}"])
        lines.append(f"{pad}}}")

    emit(names[0], 0)
    root = world[names[0]] * 100
    row = " ".join([f"{v:.6f}" for v in root] + ["0"] * (3 * len(names)))
    lines += ["MOTION", f"Frames: {frames}", "Frame Time: 0.033333"] + [row] * frames
    return "\n".join(lines) + "\n"


def with_helpers(joints, helpers: dict[str, tuple]):
    """``joints`` with a helper joint ``__NAME`` at the given position inserted above each
    joint NAME in ``helpers`` (as MakeHuman 1.0's files have above thighs and clavicles)."""
    out = []
    for name, parent, here in joints:
        if name in helpers:
            out.append((f"__{name}", parent, helpers[name]))
            parent = f"__{name}"
        out.append((name, parent, here))
    return out


RIGS = {
    "daz": rig([("hip", None, "hips"), ("abdomen", "hip", "spine"),
                ("chest", "abdomen", "chest"), ("neck", "chest", "neck"),
                ("head", "neck", "head")],
               ["{s}Collar", "{s}Shldr", "{s}ForeArm", "{s}Hand", ""],
               ["{s}Buttock=", "{s}Thigh", "{s}Shin", "{s}Foot"], ("l", "r"), "chest", "hip"),
    "genesis3": rig([("hip", None, "hips"), ("abdomenLower", "hip", "spine"),
                     ("abdomenUpper", "abdomenLower", "spine1"),
                     ("chestUpper", "abdomenUpper", "chest"), ("neckLower", "chestUpper", "neck"),
                     ("head", "neckLower", "head")],
                    ["{s}Collar", "{s}ShldrBend", "{s}ForearmBend", "{s}Hand", ""],
                    ["{s}ThighBend", "{s}Shin", "{s}Foot", "{s}Toe"], ("l", "r"), "chestUpper",
                    "hip"),
    "makehuman_default": rig([("root", None, "hips"), ("spine05", "root", "spine"),
                              ("spine04", "spine05", "spine1"), ("spine03", "spine04", "chest"),
                              ("neck01", "spine03", "neck"), ("head", "neck01", "head")],
                             ["clavicle.{s}", "upperarm01.{s}", "lowerarm01.{s}", "wrist.{s}",
                              "finger3-1.{s}"],
                             ["upperleg01.{s}", "lowerleg01.{s}", "foot.{s}", "toe1-1.{s}"],
                             ("L", "R"), "spine03", "root"),
    "makehuman": rig([("Root", None, "hips"), ("pelvis", "Root", "hips"),
                      ("spine_01", "pelvis", "spine"), ("spine_02", "spine_01", "spine1"),
                      ("spine_03", "spine_02", "chest"), ("neck_01", "spine_03", "neck"),
                      ("head", "neck_01", "head")],
                     ["clavicle_{s}", "upperarm_{s}", "lowerarm_{s}", "hand_{s}", ""],
                     ["thigh_{s}", "calf_{s}", "foot_{s}", "ball_{s}"], ("l", "r"),
                     "spine_03", "pelvis"),
    "makehuman_classic": with_helpers(
        rig([("Root", None, "hips"), ("Spine1", "Root", "spine"), ("Spine2", "Spine1", "spine1"),
             ("Spine3", "Spine2", "chest"), ("Neck", "Spine3", "neck"), ("Head", "Neck", "head"),
             ("Hips", "Root", "spine")],
            ["Clavicle_{s}", "UpArm_{s}", "LoArm_{s}", "Hand_{s}", "Middle1_{s}"],
            ["UpLeg_{s}", "LoLeg_{s}", "Foot_{s}", "Toe_{s}"], ("L", "R"), "Spine3", "Hips"),
        {"Clavicle_L": AT["neck"], "Clavicle_R": AT["neck"], "UpLeg_L": (0, 0.9, 0),
         "UpLeg_R": (0, 0.9, 0)}),
    "biovision": rig([("Hips", None, "hips"), ("Chest", "Hips", "chest"),
                      ("Neck", "Chest", "neck"), ("Head", "Neck", "head")],
                     ["{s}Collar", "{s}UpArm", "{s}LowArm", "{s}Hand", ""],
                     ["{s}UpLeg", "{s}LowLeg", "{s}Foot", ""], ("Left", "Right"), "Chest",
                     "Hips"),
    "secondlife": rig([("mPelvis", None, "hips"), ("mTorso", "mPelvis", "spine"),
                       ("mChest", "mTorso", "chest"), ("mNeck", "mChest", "neck"),
                       ("mHead", "mNeck", "head")],
                      ["mCollar{s}", "mShoulder{s}", "mElbow{s}", "mWrist{s}", ""],
                      ["mHip{s}", "mKnee{s}", "mAnkle{s}", "mFoot{s}"], ("Left", "Right"),
                      "mChest", "mPelvis"),
    "kinect": rig([("SpineBase", None, "hips"), ("SpineMid", "SpineBase", "spine"),
                   ("SpineShoulder", "SpineMid", "chest"), ("Neck", "SpineShoulder", "neck"),
                   ("Head", "Neck", "head")],
                  ["", "Shoulder{s}", "Elbow{s}", "Wrist{s}", "HandTip{s}"],
                  ["Hip{s}", "Knee{s}", "Ankle{s}", "Foot{s}"], ("Left", "Right"),
                  "SpineShoulder", "SpineBase"),
    "azure_kinect": rig([("PELVIS", None, "hips"), ("SPINE_NAVEL", "PELVIS", "spine"),
                         ("SPINE_CHEST", "SPINE_NAVEL", "chest"), ("NECK", "SPINE_CHEST", "neck"),
                         ("HEAD", "NECK", "head")],
                        ["CLAVICLE_{s}", "SHOULDER_{s}", "ELBOW_{s}", "WRIST_{s}", "HAND_{s}"],
                        ["HIP_{s}", "KNEE_{s}", "ANKLE_{s}", "FOOT_{s}"], ("LEFT", "RIGHT"),
                        "SPINE_CHEST", "PELVIS"),
    "mixamo_prefixed": rig([("mixamorig:Hips", None, "hips"),
                            ("mixamorig:Spine", "mixamorig:Hips", "spine"),
                            ("mixamorig:Spine2", "mixamorig:Spine", "chest"),
                            ("mixamorig:Neck", "mixamorig:Spine2", "neck"),
                            ("mixamorig:Head", "mixamorig:Neck", "head")],
                           ["mixamorig:{s}Shoulder", "mixamorig:{s}Arm", "mixamorig:{s}ForeArm",
                            "mixamorig:{s}Hand", ""],
                           ["mixamorig:{s}UpLeg", "mixamorig:{s}Leg", "mixamorig:{s}Foot",
                            "mixamorig:{s}ToeBase"], ("Left", "Right"), "mixamorig:Spine2",
                           "mixamorig:Hips"),
    "biped": rig([("Bip01", None, "hips"), ("Bip01 Pelvis", "Bip01", "hips"),
                  ("Bip01 Spine", "Bip01 Pelvis", "spine"),
                  ("Bip01 Spine2", "Bip01 Spine", "chest"), ("Bip01 Neck", "Bip01 Spine2", "neck"),
                  ("Bip01 Head", "Bip01 Neck", "head")],
                 ["Bip01 {s} Clavicle", "Bip01 {s} UpperArm", "Bip01 {s} Forearm",
                  "Bip01 {s} Hand", ""],
                 ["Bip01 {s} Thigh", "Bip01 {s} Calf", "Bip01 {s} Foot", "Bip01 {s} Toe0"],
                 ("L", "R"), "Bip01 Spine2", "Bip01 Pelvis"),
    "unity": rig([("Hips", None, "hips"), ("Spine", "Hips", "spine"),
                  ("Chest", "Spine", "spine1"), ("UpperChest", "Chest", "chest"),
                  ("Neck", "UpperChest", "neck"), ("Head", "Neck", "head")],
                 ["{s}Shoulder", "{s}UpperArm", "{s}LowerArm", "{s}Hand", ""],
                 ["{s}UpperLeg", "{s}LowerLeg", "{s}Foot", "{s}Toes"], ("Left", "Right"),
                 "UpperChest", "Hips"),
    "bandai": rig([("Hips", None, "hips"), ("Spine", "Hips", "spine"),
                   ("Chest", "Spine", "chest"), ("Neck", "Chest", "neck"),
                   ("Head", "Neck", "head")],
                  ["Shoulder_{s}", "UpperArm_{s}", "LowerArm_{s}", "Hand_{s}", ""],
                  ["UpperLeg_{s}", "LowerLeg_{s}", "Foot_{s}", "Toes_{s}"], ("L", "R"),
                  "Chest", "Hips"),
    "cmu_lower_case": rig([("hips", None, "hips"), ("lowerback", "hips", "hips"),
                           ("spine", "lowerback", "spine1"), ("spine1", "spine", "chest"),
                           ("neck1", "spine1", "neck"), ("head", "neck1", "head")],
                          ["{s}shoulder", "{s}arm", "{s}forearm", "{s}hand", ""],
                          ["{s}upleg", "{s}leg", "{s}foot", "{s}toebase"], ("left", "right"),
                          "spine1", "hips"),
}

# target joint of makehuman -> source joint, by hand; "{s}"/"{S}" the side's word/letter
WANT = {
    "daz": {"pelvis": "hip", "spine_01": "abdomen", "spine_03": "chest", "neck_01": "neck",
            "head": "head", "clavicle_{l}": "{l}Collar", "upperarm_{l}": "{l}Shldr",
            "lowerarm_{l}": "{l}ForeArm", "hand_{l}": "{l}Hand", "thigh_{l}": "{l}Thigh",
            "calf_{l}": "{l}Shin", "foot_{l}": "{l}Foot"},
    "genesis3": {"pelvis": "hip", "spine_01": "abdomenLower", "spine_02": "abdomenUpper",
                 "spine_03": "chestUpper", "neck_01": "neckLower", "head": "head",
                 "upperarm_{l}": "{l}ShldrBend", "lowerarm_{l}": "{l}ForearmBend",
                 "thigh_{l}": "{l}ThighBend", "calf_{l}": "{l}Shin", "foot_{l}": "{l}Foot",
                 "ball_{l}": "{l}Toe"},
    "makehuman_default": {"pelvis": "root", "spine_01": "spine05", "spine_02": "spine04",
                          "spine_03": "spine03", "neck_01": "neck01", "head": "head",
                          "clavicle_{l}": "clavicle.{L}", "upperarm_{l}": "upperarm01.{L}",
                          "lowerarm_{l}": "lowerarm01.{L}", "hand_{l}": "wrist.{L}",
                          "middle_01_{l}": "finger3-1.{L}", "thigh_{l}": "upperleg01.{L}",
                          "calf_{l}": "lowerleg01.{L}", "foot_{l}": "foot.{L}",
                          "ball_{l}": "toe1-1.{L}"},
    "makehuman": {"pelvis": "pelvis", "spine_02": "spine_02",
                  "upperarm_{l}": "upperarm_{l}", "calf_{l}": "calf_{l}", "head": "head"},
    "makehuman_classic": {"pelvis": "Root", "spine_01": "Spine1", "spine_02": "Spine2",
                          "spine_03": "Spine3", "neck_01": "Neck", "head": "Head",
                          "clavicle_{l}": "Clavicle_{L}", "upperarm_{l}": "UpArm_{L}",
                          "lowerarm_{l}": "LoArm_{L}", "hand_{l}": "Hand_{L}",
                          "middle_01_{l}": "Middle1_{L}", "thigh_{l}": "UpLeg_{L}",
                          "calf_{l}": "LoLeg_{L}", "foot_{l}": "Foot_{L}",
                          "ball_{l}": "Toe_{L}"},
    "biovision": {"pelvis": "Hips", "spine_03": "Chest", "neck_01": "Neck", "head": "Head",
                  "clavicle_{l}": "{Left}Collar", "upperarm_{l}": "{Left}UpArm",
                  "lowerarm_{l}": "{Left}LowArm", "hand_{l}": "{Left}Hand",
                  "thigh_{l}": "{Left}UpLeg", "calf_{l}": "{Left}LowLeg",
                  "foot_{l}": "{Left}Foot"},
    "secondlife": {"pelvis": "mPelvis", "spine_01": "mTorso", "spine_03": "mChest",
                   "neck_01": "mNeck", "head": "mHead", "clavicle_{l}": "mCollar{Left}",
                   "upperarm_{l}": "mShoulder{Left}", "lowerarm_{l}": "mElbow{Left}",
                   "hand_{l}": "mWrist{Left}", "thigh_{l}": "mHip{Left}",
                   "calf_{l}": "mKnee{Left}", "foot_{l}": "mAnkle{Left}",
                   "ball_{l}": "mFoot{Left}"},
    "kinect": {"pelvis": "SpineBase", "spine_01": "SpineMid", "spine_03": "SpineShoulder",
               "neck_01": "Neck", "head": "Head", "upperarm_{l}": "Shoulder{Left}",
               "lowerarm_{l}": "Elbow{Left}", "hand_{l}": "Wrist{Left}",
               "thigh_{l}": "Hip{Left}", "calf_{l}": "Knee{Left}", "foot_{l}": "Ankle{Left}",
               "ball_{l}": "Foot{Left}"},
    "azure_kinect": {"pelvis": "PELVIS", "spine_01": "SPINE_NAVEL", "spine_03": "SPINE_CHEST",
                     "neck_01": "NECK", "head": "HEAD", "clavicle_{l}": "CLAVICLE_{LEFT}",
                     "upperarm_{l}": "SHOULDER_{LEFT}", "lowerarm_{l}": "ELBOW_{LEFT}",
                     "hand_{l}": "WRIST_{LEFT}", "thigh_{l}": "HIP_{LEFT}",
                     "calf_{l}": "KNEE_{LEFT}", "foot_{l}": "ANKLE_{LEFT}",
                     "ball_{l}": "FOOT_{LEFT}"},
    "mixamo_prefixed": {"pelvis": "mixamorig:Hips", "spine_01": "mixamorig:Spine",
                        "spine_03": "mixamorig:Spine2", "head": "mixamorig:Head",
                        "upperarm_{l}": "mixamorig:{Left}Arm",
                        "lowerarm_{l}": "mixamorig:{Left}ForeArm",
                        "thigh_{l}": "mixamorig:{Left}UpLeg", "calf_{l}": "mixamorig:{Left}Leg",
                        "ball_{l}": "mixamorig:{Left}ToeBase"},
    "biped": {"pelvis": "Bip01 Pelvis", "spine_01": "Bip01 Spine", "spine_03": "Bip01 Spine2",
              "head": "Bip01 Head", "clavicle_{l}": "Bip01 {L} Clavicle",
              "upperarm_{l}": "Bip01 {L} UpperArm", "lowerarm_{l}": "Bip01 {L} Forearm",
              "thigh_{l}": "Bip01 {L} Thigh", "calf_{l}": "Bip01 {L} Calf",
              "ball_{l}": "Bip01 {L} Toe0"},
    "unity": {"pelvis": "Hips", "spine_01": "Spine", "spine_02": "Chest",
              "spine_03": "UpperChest", "head": "Head", "clavicle_{l}": "{Left}Shoulder",
              "upperarm_{l}": "{Left}UpperArm", "lowerarm_{l}": "{Left}LowerArm",
              "thigh_{l}": "{Left}UpperLeg", "calf_{l}": "{Left}LowerLeg",
              "ball_{l}": "{Left}Toes"},
    "bandai": {"pelvis": "Hips", "spine_01": "Spine", "spine_03": "Chest", "head": "Head",
               "clavicle_{l}": "Shoulder_{L}", "upperarm_{l}": "UpperArm_{L}",
               "lowerarm_{l}": "LowerArm_{L}", "thigh_{l}": "UpperLeg_{L}",
               "calf_{l}": "LowerLeg_{L}", "ball_{l}": "Toes_{L}"},
    "cmu_lower_case": {"pelvis": "hips", "spine_01": "lowerback", "spine_02": "spine",
                       "spine_03": "spine1", "neck_01": "neck1", "head": "head",
                       "clavicle_{l}": "{left}shoulder", "upperarm_{l}": "{left}arm",
                       "lowerarm_{l}": "{left}forearm", "thigh_{l}": "{left}upleg",
                       "calf_{l}": "{left}leg", "ball_{l}": "{left}toebase"},
}
SIDES = {"l": "lr", "L": "LR", "Left": ("Left", "Right"), "LEFT": ("LEFT", "RIGHT"),
         "left": ("left", "right")}


def expected(want: dict[str, str]) -> dict[str, str]:
    """Both sides of a hand-written correspondence: ``{l}`` in a target name is the side
    letter, in a source name the side's word in that rig's spelling."""
    out = {}
    for t, s in want.items():
        for k in (0, 1):
            words = {key: SIDES[key][k] for key in SIDES}
            out[t.format(**{"l": "lr"[k]})] = s.format(**words)
    return out


@pytest.fixture(scope="module")
def makehuman():
    return load_model("makehuman", dtype=np.float64)


def read_rig(tmp_path, name):
    path = tmp_path / f"{name}.bvh"
    path.write_text(bvh(RIGS[name]))
    return read_bvh(str(path), scale=0.01)


@pytest.mark.parametrize("name", sorted(RIGS))
def test_every_scheme_maps_what_was_written_by_hand(name, tmp_path, makehuman):
    source = read_rig(tmp_path, name)
    t_names = list(makehuman.joint_names)
    mapping = build_map(t_names, makehuman.parents, source.names, source.parents)
    got = {t_names[t]: source.names[s] for t, s in enumerate(mapping) if s >= 0}
    want = expected(WANT[name])
    assert {t: got.get(t) for t in want} == want
    # and the whole retarget goes through: no main part left out
    _, report = retarget_onto(source, makehuman, Retarget(), name)
    assert "unmapped" not in report[0] and "inferred" not in report[0]


@pytest.mark.parametrize("name", ["daz", "genesis3", "makehuman_default", "makehuman_classic",
                                  "biovision",
                                  "secondlife", "kinect", "azure_kinect"])
def test_new_schemes_are_detected(name):
    names = [n for n, _, _ in RIGS[name]]
    scheme = detect_scheme(names)[0]
    assert scheme == {"genesis3": "daz", "azure_kinect": "kinect"}.get(name, name)


def anonymous(joints, order_seed=0, yaw=0.0):
    """The joints renamed j0, j1 ... in a shuffled order (the root first), the body turned by
    ``yaw`` about +Y -> (names, parents, rest, {anonymous name: original name})."""
    rng = np.random.default_rng(order_seed)
    order = [0, *(1 + rng.permutation(len(joints) - 1))]
    names = [joints[i][0] for i in order]
    parents = np.array([-1 if joints[i][1] is None else names.index(joints[i][1])
                        for i in order])
    turn = rotvec_to_matrix(np.array([0.0, yaw, 0.0]))
    rest = np.array([joints[i][2] for i in order], dtype=float) @ turn.T
    # a parent after its child is fine for the tree, but keep the file's order sane
    return [f"j{k}" for k in range(len(names))], parents, rest, dict(
        zip((f"j{k}" for k in range(len(names))), names, strict=True))


@pytest.mark.parametrize("name", ["secondlife", "genesis3", "kinect", "cmu_lower_case"])
@pytest.mark.parametrize("yaw", [0.0, np.pi / 2, np.pi, -2.0])
def test_parts_inferred_from_the_skeleton(name, yaw, makehuman):
    names, parents, rest, real = anonymous(RIGS[name], order_seed=len(name), yaw=yaw)
    t_names = list(makehuman.joint_names)
    assert skeleton_parts(names, parents, rest)[1] == "inferred"
    mapping = build_map(t_names, makehuman.parents, names, parents, source_rest=rest,
                        target_rest=makehuman.shape()[1])
    got = {t_names[t]: real[names[s]] for t, s in enumerate(mapping) if s >= 0}
    main = ("pelvis", "head", "upperarm_{l}", "lowerarm_{l}", "thigh_{l}", "calf_{l}",
            "foot_{l}", "spine_03")
    want = {t: s for t, s in expected(WANT[name]).items()
            if any(t == m.format(l=k) for m in main for k in "lr")}
    assert {t: got.get(t) for t in want} == want


def test_inference_on_a_real_capture_matches_its_names():
    source = read_bvh("tests/data/cmu_131_01_walk.bvh")
    parts = infer_parts(source.parents, source.rest_joints())
    names = source.names
    got = {p: names[j] for p, j in parts.items()}
    # by hand from the file: LeftHip is the thigh (LHipJoint sits on Hips), LeftWrist forks
    # into lhand and LThumb at one place, the deepest joint there (lhand) carries the hand
    assert got == {
        "hips": "Hips", "spine": "lowerback", "spine1": "Chest", "chest": "Chest2",
        "neck": "Neck", "head": "Head",
        "l_thigh": "LeftHip", "l_shin": "LeftKnee", "l_foot": "LeftAnkle", "l_toe": "LeftToe",
        "r_thigh": "RightHip", "r_shin": "RightKnee", "r_foot": "RightAnkle",
        "r_toe": "RightToe",
        "l_clavicle": "LeftCollar", "l_upperarm": "LeftShoulder", "l_forearm": "LeftElbow",
        "l_hand": "lhand", "r_clavicle": "RightCollar", "r_upperarm": "RightShoulder",
        "r_forearm": "RightElbow", "r_hand": "rhand"}


def test_no_legs_no_inference():
    # a straight chain, and every joint at one point: nothing to infer
    parents = np.array([-1, 0, 1, 2])
    assert infer_parts(parents, np.array([[0, 0.3 * i, 0] for i in range(4)])) == {}
    assert infer_parts(parents, np.zeros((4, 3))) == {}


def without(joints, *drop):
    return [j for j in joints if not any(j[0].startswith(d) for d in drop)]


def test_missing_main_parts_are_an_error_unless_partial(tmp_path, runner, makehuman):
    # no arms: both arms' parts are named in the one error line, with how to map them
    legs_only = without(RIGS["secondlife"], "mCollar", "mShoulder", "mElbow", "mWrist")
    path = tmp_path / "legs.bvh"
    path.write_text(bvh(legs_only))
    out = tmp_path / "legs.glb"
    result = runner.invoke(cli, ["pose", "makehuman", str(path), "-o", str(out)])
    assert result.exit_code == 1 and not out.exists()
    line = result.stderr.strip()
    assert "\n" not in line and "Traceback" not in result.output
    assert line.startswith("posecli: error: ")
    assert ("leaves main body parts unmapped: l_upperarm (upperarm_l), r_upperarm "
            "(upperarm_r), l_forearm (lowerarm_l), r_forearm (lowerarm_r); give --map FILE"
            in line) and "--partial" in line
    result = runner.invoke(cli, ["pose", "makehuman", str(path), "-o", str(out), "--partial"])
    assert result.exit_code == 0, result.output
    assert "unmapped main parts: l_upperarm, r_upperarm, l_forearm, r_forearm" in result.stderr
    assert out.exists()


def test_missing_parts_in_a_real_process(tmp_path):
    headless = without(RIGS["kinect"], "Head")
    path = tmp_path / "headless.bvh"
    path.write_text(bvh(headless))
    out = tmp_path / "x.obj"
    done = subprocess.run([sys.executable, "-m", "posecli", "pose", "makehuman", str(path),
                           "-o", str(out)], capture_output=True, text=True, timeout=300)
    assert done.returncode == 1 and not out.exists()
    assert done.stderr.count("\n") == 1 and "head (head)" in done.stderr
    assert "Traceback" not in done.stderr


def test_inferred_parts_are_reported(tmp_path, runner, makehuman):
    names, parents, rest, _ = anonymous(RIGS["kinect"], order_seed=3)
    renamed = [(n, None if p < 0 else names[p], tuple(rest[k]))
               for k, (n, p) in enumerate(zip(names, parents, strict=True))]
    path = tmp_path / "anon.bvh"
    path.write_text(bvh(renamed))
    result = runner.invoke(cli, ["pose", "makehuman", str(path), "-o", str(tmp_path / "a.glb")])
    assert result.exit_code == 0, result.output
    assert "unnamed skeleton (21 joints, parts inferred from its rest pose)" in result.stderr


def test_zero_length_source_is_refused(makehuman):
    joints = [(n, p, (0.0, 0.0, 0.0)) for n, p, _ in RIGS["unity"]]
    names = [n for n, _, _ in joints]
    from posecli.motion.skeleton import SkeletonMotion

    parents = np.array([-1 if p is None else names.index(p) for _, p, _ in joints])
    flat = SkeletonMotion(tuple(names), parents, np.zeros((len(names), 3)),
                          np.broadcast_to(np.eye(3), (2, len(names), 3, 3)).copy(),
                          np.zeros((2, 3)), 30.0)
    with pytest.raises(PosecliError, match="legs' bone lengths are 0 m .* found none"):
        retarget_onto(flat, makehuman, Retarget(), "flat.bvh")
