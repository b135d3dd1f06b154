"""Built-in human joint ranges for the SMPL family's body joints (SMPL, SMPL+H, SMPL-X and the
``tiny`` built-in share these names and their rest frames: T-pose, +Y up, facing +Z).

Ranges bound each axis-angle component in the parent frame (see :mod:`posecli.ik.core`), in degrees
here. They are approximate envelopes of adult ranges of motion, wide enough for everyday poses,
narrow where a joint is a hinge: knees bend only about +x (the shin swings back), elbows only
about y (the forearm swings forward: -y on the left arm, +y on the right), with a few degrees of
play on the other axes. In these frames positive x bends the spine, neck and head forward and
tips the toes down; on the left side positive z lifts the arm and spreads the leg.

Right-side ranges are the mirror of the left ones through the body's YZ plane: an axis-angle
vector ``(x, y, z)`` mirrors to ``(x, -y, -z)``, so x ranges are kept and y, z ranges negated.
The root (pelvis) and joints not listed (fingers, jaw, eyes) are left free.

Sources: the adult normal ranges of the American Academy of Orthopaedic Surgeons, "Joint
Motion: Method of Measuring and Recording" (AAOS, Chicago, 1965), cross-checked against
Soucie et al., "Range of motion measurements: reference values and a database for comparison
studies", Haemophilia 17(3), 500-507 (2011); see :mod:`posecli.ik.limits_makehuman` for the
per-joint figures.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = ["BODY_NAMES", "HUMAN_RANGES_DEG", "STIFFNESS", "human_limits"]

# The 22 body joints every SMPL-family model names alike (SMPL adds left_hand, right_hand).
BODY_NAMES = (
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2",
    "left_ankle", "right_ankle", "spine3", "left_foot", "right_foot", "neck", "left_collar",
    "right_collar", "head", "left_shoulder", "right_shoulder", "left_elbow", "right_elbow",
    "left_wrist", "right_wrist",
)

# name -> ((min x, max x), (min y, max y), (min z, max z)), degrees; "left_*" entries are
# mirrored to "right_*" below.
_CENTRE_AND_LEFT = {
    "spine1": ((-20, 30), (-20, 20), (-20, 20)),
    "spine2": ((-20, 30), (-20, 20), (-20, 20)),
    "spine3": ((-20, 30), (-20, 20), (-20, 20)),
    "neck": ((-40, 50), (-60, 60), (-40, 40)),
    "head": ((-30, 40), (-45, 45), (-30, 30)),
    "left_hip": ((-125, 30), (-45, 45), (-30, 70)),  # flexion is -x, abduction +z
    "left_knee": ((0, 150), (-10, 10), (-5, 5)),
    "left_ankle": ((-25, 55), (-25, 25), (-25, 25)),  # plantar flexion +x
    "left_foot": ((-50, 30), (-10, 10), (-10, 10)),
    "left_collar": ((-20, 20), (-20, 20), (-15, 30)),
    "left_shoulder": ((-90, 90), (-130, 45), (-100, 90)),  # forward -y, up +z
    "left_elbow": ((-60, 60), (-150, 0), (-10, 10)),
    "left_wrist": ((-60, 60), (-30, 30), (-70, 70)),
    "left_hand": ((-15, 15), (-20, 20), (-90, 30)),  # fingers curl down: -z
}


def _mirror(ranges):
    (x, (y0, y1), (z0, z1)) = ranges
    return (x, (-y1, -y0), (-z1, -z0))


HUMAN_RANGES_DEG = {
    **_CENTRE_AND_LEFT,
    **{name.replace("left_", "right_"): _mirror(r) for name, r in _CENTRE_AND_LEFT.items()
       if name.startswith("left_")},
}


# Default LM stiffness (see posecli.ik.core): the trunk and shoulder girdle resist, the limbs do
# the work, as a person reaching moves the arm before leaning (values as for the makehuman rig,
# see posecli.ik.limits_makehuman).
STIFFNESS = {"pelvis": 100.0, "spine1": 100.0, "spine2": 100.0, "spine3": 100.0, "neck": 4.0,
             "head": 4.0, "left_collar": 4.0, "right_collar": 4.0}


def human_limits(joint_names: Sequence[str]) -> dict[str, tuple[np.ndarray, np.ndarray]] | None:
    """``{joint name: (lower (3,), upper (3,))}`` in radians for the named joints of a model
    whose names include all of :data:`BODY_NAMES`; None for any other model."""
    names = set(joint_names)
    if not names.issuperset(BODY_NAMES):
        return None
    out = {}
    for name, ranges in HUMAN_RANGES_DEG.items():
        if name in names:
            r = np.radians(np.array(ranges, dtype=np.float64))
            out[name] = (r[:, 0], r[:, 1])
    return out
