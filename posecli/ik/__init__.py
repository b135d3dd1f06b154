"""Inverse kinematics: the problem (skeleton, targets, options), its Jacobians, the LM and CCD
solvers, human joint limits, and the ``ik:`` section of a pose spec."""

from posecli.ik.core import (
    IKOptions,
    IKResult,
    Skeleton,
    Targets,
    effector_jacobian,
    effector_positions,
    left_jacobian,
)
from posecli.ik.solve import solve, solve_sequence

__all__ = [
    "IKOptions", "IKResult", "Skeleton", "Targets", "effector_jacobian", "effector_positions",
    "left_jacobian", "solve", "solve_sequence",
]
