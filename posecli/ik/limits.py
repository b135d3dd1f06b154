"""Built-in human joint limits and default stiffness, for the models whose joint names a table
knows: the SMPL family's (:mod:`posecli.ik.limits_smpl`: SMPL, SMPL+H, SMPL-X, ``tiny``) and the
``makehuman`` body's game-engine rig (:mod:`posecli.ik.limits_makehuman`). A model matching
neither has no built-in limits (``human_joint_limits`` returns None) and unit stiffness.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from posecli.ik import limits_makehuman, limits_smpl
from posecli.ik.limits_smpl import BODY_NAMES, HUMAN_RANGES_DEG, human_limits

__all__ = ["BODY_NAMES", "HUMAN_RANGES_DEG", "default_stiffness", "human_joint_limits",
           "human_limits", "rig_of"]


def rig_of(joint_names: Sequence[str]) -> str | None:
    """"smpl", "makehuman" or None: which built-in table the names match."""
    names = set(joint_names)
    if names.issuperset(BODY_NAMES):
        return "smpl"
    if names.issuperset(limits_makehuman.MAKEHUMAN_NAMES):
        return "makehuman"
    return None


def human_joint_limits(joint_names: Sequence[str], rest_joints: np.ndarray
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Built-in limits for every joint: (lower (J, 3), upper (J, 3) radians, +-inf for free
    joints, along the limit frames (J, 3, 3)); None for a model no table knows.

    rest_joints : (J, 3) float, the shaped rest joints (the makehuman frames follow them)
    """
    names = list(joint_names)
    rig = rig_of(names)
    if rig == "makehuman":
        return limits_makehuman.makehuman_limits(names, rest_joints)
    if rig is None:
        return None
    n = len(names)
    lower, upper = np.full((n, 3), -np.inf), np.full((n, 3), np.inf)
    for name, (lo, hi) in human_limits(names).items():
        lower[names.index(name)], upper[names.index(name)] = lo, hi
    return lower, upper, np.broadcast_to(np.eye(3), (n, 3, 3)).copy()


def default_stiffness(joint_names: Sequence[str]) -> np.ndarray:
    """(J,) the built-in LM stiffness of the model's rig (trunk 10, neck, head and clavicles 4,
    the rest 1); all 1 for a model no table knows."""
    table = {"smpl": limits_smpl.STIFFNESS,
             "makehuman": limits_makehuman.STIFFNESS}.get(rig_of(joint_names), {})
    return np.array([table.get(name, 1.0) for name in joint_names])
