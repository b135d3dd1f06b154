"""Built-in human joint ranges for the ``makehuman`` body's game-engine rig (53 joints: ``Root``,
``pelvis``, ``spine_01``..``spine_03``, ``neck_01``, ``head``, and per side ``clavicle``,
``upperarm``, ``lowerarm``, ``hand``, three joints per finger, ``thigh``, ``calf``, ``foot``,
``ball``, suffixed ``_l`` / ``_r``). Rest pose: A-pose facing +Z, +Y up, elbows bent about 40
degrees, palms facing the thighs.

Frames. posecli's joint rotations are axis-angle vectors in the parent frame, which is
world-aligned at rest (see :mod:`posecli.ik.core`). In the A-pose an elbow's hinge axis is a
diagonal of that frame, so each limb joint gets a limit frame ``B = [flex, twist, spread]``
built from the rest joints (and so following the body's shape):

- ``twist``: the joint's bone, unit vector from the joint to the next one down the limb;
- ``flex``: normal to the bone, chosen so that a positive rotation about it moves the bone
  towards a hint: forwards (+Z) for the hip and shoulder, backwards (-Z) for the knee, down
  (-Y) for the ankle and toes, back towards the shoulder for the elbow, towards the palm for the
  wrist and fingers (palm normal from the knuckles and the hand's axis), towards the palm and
  across it for the thumb's MCP and IP joints; so positive ``flex`` is flexion everywhere
  (plantar flexion at the ankle, toe curl at the ball);
- ``spread = flex x twist``: positive moves the bone away from the flex hint's side by a
  quarter turn, which is abduction at the hip and shoulder, radial deviation (towards the thumb)
  at the wrist and the knuckles, adduction of the forefoot at the ankle.

Trunk, neck, head and clavicles keep the parent frame: x (positive bends forwards; for the
clavicle, its axial roll), y (axial rotation; the left clavicle's retraction), z (side bend;
the left clavicle's elevation). A right-side frame is the mirror of the left one through the
body's YZ plane as axial vectors (``B_r = -M B_l``, ``M = diag(-1, 1, 1)``, computed on the
mirrored right-side rest joints), so a left and a right joint share their ranges and mirrored
poses have equal components.

Ranges, degrees: adult normal active ranges of the American Academy of Orthopaedic Surgeons,
"Joint Motion: Method of Measuring and Recording" (AAOS, Chicago, 1965), cross-checked with
Soucie et al., "Range of motion measurements: reference values and a database for comparison
studies", Haemophilia 17(3), 500-507 (2011). Per joint (AAOS unless said):

- spine (thoracolumbar; flexion 80, extension 30, side bend 35, rotation 45) shared over
  spine_01..03; cervical (flexion 45, extension 45, side bend 45, rotation 60) over neck_01 and
  head; pelvis and Root stay free (they place the body);
- clavicle: the shoulder girdle's elevation, retraction and axial roll during arm elevation
  (Ludewig et al., "Motion of the shoulder complex during multiplanar humeral elevation",
  J Bone Joint Surg Am 91(2), 378-389, 2009), widened to an envelope;
- shoulder: flexion 180, extension 60, abduction 180 (measured from the arm at the side: the
  rest pose's abduction is subtracted), adduction 40 past the side (in front of the body),
  internal rotation 70, external 90;
- elbow: flexion 150, hyperextension 5 (Soucie: 0-5), measured from the straight arm (the rest
  bend is subtracted); forearm pronation 80 and supination 80 on the elbow's twist (the rig has
  no twist bones); carrying-angle play 5;
- wrist: flexion 80, extension 70, radial deviation 20, ulnar 30;
- fingers: MCP flexion 90, hyperextension 20 (AAOS gives 45 passive), abduction 20 (index,
  pinky) or 15 (middle, ring); PIP flexion 100; DIP flexion 90, hyperextension 10; flexion
  measured from the straight finger (the rest curl is subtracted at MCP and PIP);
- thumb: CMC palmar abduction 70 and flexion 15 / extension 20 (in the palm's plane), MCP
  flexion 50, IP flexion 80, hyperextension 20;
- hip: flexion 120, extension 30, abduction 45, adduction 30, internal and external rotation 45;
- knee: flexion 140 (AAOS 135, Soucie about 140), hyperextension 5, from the straight leg;
  axial play 10;
- ankle: plantar flexion 50, dorsiflexion 20, inversion 35, eversion 15, forefoot adduction and
  abduction 20; toes (MTP): flexion 45, extension 70.

A few degrees of play stand on axes a joint barely moves about, so that a solve is not pinned
to a measure-zero set. The box is an envelope on the axis-angle components, exact to enforce;
for large rotations about several axes at once the components are not anatomical angles.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = ["MAKEHUMAN_NAMES", "RANGES_DEG", "STIFFNESS", "makehuman_limits"]

_FINGERS = ("index", "middle", "ring", "pinky")
_LEFT = (
    "clavicle_l", "upperarm_l", "lowerarm_l", "hand_l",
    *(f"{f}_0{i}_l" for f in _FINGERS for i in (1, 2, 3)),
    "thumb_01_l", "thumb_02_l", "thumb_03_l", "thigh_l", "calf_l", "foot_l", "ball_l",
)
_CENTRE = ("Root", "pelvis", "spine_01", "spine_02", "spine_03", "neck_01", "head")
MAKEHUMAN_NAMES = (*_CENTRE, *_LEFT, *(n[:-2] + "_r" for n in _LEFT))

_SPINE = ((-10, 27), (-15, 15), (-12, 12))
_MCP_SIDE = {"index": 20, "middle": 15, "ring": 15, "pinky": 20}

# name -> ((flex or x), (twist or y), (spread or z)) in degrees; left and centre joints.
RANGES_DEG = {
    "spine_01": _SPINE, "spine_02": _SPINE, "spine_03": _SPINE,
    "neck_01": ((-25, 25), (-35, 35), (-25, 25)),
    "head": ((-20, 20), (-25, 25), (-20, 20)),
    "clavicle_l": ((-30, 30), (-15, 25), (-10, 30)),
    "upperarm_l": ((-60, 180), (-90, 70), (-40, 180)),
    "lowerarm_l": ((-5, 150), (-80, 80), (-5, 5)),
    "hand_l": ((-70, 80), (-10, 10), (-30, 20)),
    **{f"{f}_01_l": ((-20, 90), (-10, 10), (-_MCP_SIDE[f], _MCP_SIDE[f])) for f in _FINGERS},
    **{f"{f}_02_l": ((0, 100), (-5, 5), (-5, 5)) for f in _FINGERS},
    **{f"{f}_03_l": ((-10, 90), (-5, 5), (-5, 5)) for f in _FINGERS},
    "thumb_01_l": ((-10, 70), (-20, 20), (-20, 15)),
    "thumb_02_l": ((-10, 50), (-10, 10), (-10, 10)),
    "thumb_03_l": ((-20, 80), (-5, 5), (-5, 5)),
    "thigh_l": ((-30, 120), (-45, 45), (-30, 45)),
    "calf_l": ((-5, 140), (-10, 10), (-5, 5)),
    "foot_l": ((-20, 50), (-35, 15), (-20, 20)),
    "ball_l": ((-70, 45), (-5, 5), (-10, 10)),
}

# Limb frames: joint -> (bone (from, to), flex hint, parent bone whose line is flexion 0 or
# None where the rest pose is the anatomical zero). Flex hints are resolved in _hint.
_BONES = {
    "upperarm_l": (("upperarm_l", "lowerarm_l"), "forward", None),
    "lowerarm_l": (("lowerarm_l", "hand_l"), "shoulder", ("upperarm_l", "lowerarm_l")),
    "hand_l": (("hand_l", "middle_01_l"), "palm", None),
    **{f"{f}_01_l": ((f"{f}_01_l", f"{f}_02_l"), "palm", ("hand_l", f"{f}_01_l"))
       for f in _FINGERS},
    **{f"{f}_02_l": ((f"{f}_02_l", f"{f}_03_l"), "palm", (f"{f}_01_l", f"{f}_02_l"))
       for f in _FINGERS},
    **{f"{f}_03_l": ((f"{f}_02_l", f"{f}_03_l"), "palm", None) for f in _FINGERS},
    "thumb_01_l": (("thumb_01_l", "thumb_02_l"), "palm", None),
    "thumb_02_l": (("thumb_02_l", "thumb_03_l"), "thumb", ("thumb_01_l", "thumb_02_l")),
    "thumb_03_l": (("thumb_02_l", "thumb_03_l"), "thumb", None),
    "thigh_l": (("thigh_l", "calf_l"), "forward", None),
    "calf_l": (("calf_l", "foot_l"), "back", ("thigh_l", "calf_l")),
    "foot_l": (("foot_l", "ball_l"), "down", None),
    "ball_l": (("foot_l", "ball_l"), "down", None),
}

# Default LM stiffness (see posecli.ik.core): the trunk and shoulder girdle resist, the limbs do
# the work, as a person reaching moves the arm before leaning.
# A joint's share of a step goes as its lever arm squared over its stiffness, and the trunk's
# levers to a hand are two to five times the elbow's: these values keep the trunk's turn under a
# few degrees on a reach in front of the shoulder (tests/test_ik_human.py measures it).
STIFFNESS = {"Root": 300.0, "pelvis": 100.0, "spine_01": 100.0, "spine_02": 100.0,
             "spine_03": 100.0, "neck_01": 4.0, "head": 4.0, "clavicle_l": 4.0,
             "clavicle_r": 4.0}

_MIRROR = np.diag([-1.0, 1.0, 1.0])


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def _hint(kind: str, at: dict[str, np.ndarray]) -> np.ndarray:
    """A left-side flex hint (world direction) from the rest joints ``at``."""
    if kind in ("forward", "back", "down"):
        return {"forward": np.array([0.0, 0.0, 1.0]), "back": np.array([0.0, 0.0, -1.0]),
                "down": np.array([0.0, -1.0, 0.0])}[kind]
    if kind == "shoulder":
        return -_unit(at["lowerarm_l"] - at["upperarm_l"])
    across = _unit(at["pinky_01_l"] - at["index_01_l"])  # from the index side to the pinky's
    # The left palm's normal: (index -> pinky) x (wrist -> middle knuckle).
    palm = _unit(np.cross(across, at["middle_01_l"] - at["hand_l"]))
    return palm if kind == "palm" else _unit(palm + across)


def _left_frame(name: str, at: dict[str, np.ndarray]) -> tuple[np.ndarray, float, float]:
    """-> (frame (3, 3) with columns flex, twist, spread; the rest flexion to subtract from
    the flex range, degrees; the rest abduction to subtract from the spread range, degrees)."""
    if name not in _BONES:
        return np.eye(3), 0.0, 0.0
    (a, b), hint, parent = _BONES[name]
    twist = _unit(at[b] - at[a])
    flex = _unit(np.cross(twist, _hint(hint, at)))
    frame = np.stack([flex, twist, np.cross(flex, twist)], axis=1)
    rest_flex = 0.0
    if parent is not None:
        q = _unit(at[parent[1]] - at[parent[0]])
        rest_flex = float(np.degrees(np.arctan2(flex @ np.cross(q, twist), q @ twist)))
    rest_abduction = 0.0
    if name == "upperarm_l":  # the A-pose: the arm hangs this far from the side
        rest_abduction = float(np.degrees(np.arccos(np.clip(-twist[1], -1.0, 1.0))))
    return frame, rest_flex, rest_abduction


def makehuman_limits(joint_names: Sequence[str], rest_joints: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Limits for a model with the game-engine names, from its (shaped) rest joints.

    joint_names : (J,) names;  rest_joints : (J, 3) float, metres
    -> (lower (J, 3), upper (J, 3) radians along each joint's limit frame, +-inf for free
    joints; frames (J, 3, 3)), or None when the names are not all there
    """
    names = list(joint_names)
    if not set(names).issuperset(MAKEHUMAN_NAMES):
        return None
    rest = np.asarray(rest_joints, dtype=np.float64)
    n = len(names)
    lower, upper = np.full((n, 3), -np.inf), np.full((n, 3), np.inf)
    frames = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
    left = {m: rest[names.index(m)] for m in names}
    # The right side seen in a mirror: its joints under their left names.
    right = {m[:-2] + "_l" if m.endswith("_r") else m: _MIRROR @ rest[names.index(m)]
             for m in names}
    for name, ranges in RANGES_DEG.items():
        sides = [(name, left, np.eye(3))]
        if name.endswith("_l"):
            sides.append((name[:-2] + "_r", right, -_MIRROR))
        for joint, at, mirror in sides:
            frame, rest_flex, rest_abduction = _left_frame(name, at)
            box = np.array(ranges, dtype=np.float64)
            box[0] -= rest_flex
            box[2] -= rest_abduction
            j = names.index(joint)
            frames[j] = mirror @ frame
            lower[j], upper[j] = np.radians(box[:, 0]), np.radians(box[:, 1])
    return lower, upper, frames
