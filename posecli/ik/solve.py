"""The entry points of inverse kinematics: solve one target set, or a sequence of them.
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import numpy as np

from posecli.errors import PosecliError
from posecli.ik.core import IKOptions, IKResult, Skeleton, Targets, effector_positions
from posecli.kernels.parallel import one_blas_thread

__all__ = ["solve", "solve_sequence"]


def solve(skeleton: Skeleton, targets: Targets, pose0: np.ndarray | None = None,
          options: IKOptions | None = None) -> IKResult:
    """Solve for the pose that brings every effector to its target; never raises for an
    unreachable target (the closest pose found is returned, ``converged`` is False).

    pose0 : (J, 3) starting axis-angle pose (None: rest); free joints are first clipped into
    the limits. The result's errors come from a full evaluation at the returned pose.
    """
    from posecli.ik.solvers import solve_ccd, solve_lm

    options = IKOptions() if options is None else options
    n = len(skeleton.parents)
    start = np.zeros((n, 3)) if pose0 is None else np.array(pose0, dtype=np.float64)
    if start.shape != (n, 3) or not np.all(np.isfinite(start)):
        raise PosecliError(f"starting pose: expected finite axis-angle of shape ({n}, 3), found "
                           f"shape {start.shape}" + ("" if start.shape != (n, 3) else
                                                     " with NaN or infinity"))
    start = skeleton.clip(start)
    began = time.perf_counter()
    run = {"lm": solve_lm, "ccd": solve_ccd}[options.solver]
    with one_blas_thread():  # the same sums whatever the machine's thread count
        pose, iterations = run(skeleton, targets, start, options)
    positions = effector_positions(pose, skeleton, targets)
    errors = np.linalg.norm(positions - targets.positions, axis=-1)
    return IKResult(pose=pose, positions=positions, errors=errors, iterations=iterations,
                    converged=bool(np.all(errors <= options.tolerance)),
                    seconds=time.perf_counter() - began, solver=options.solver)


def solve_sequence(skeleton: Skeleton, target_sets: Sequence[Targets],
                   pose0: np.ndarray | None = None,
                   options: IKOptions | None = None) -> list[IKResult]:
    """Solve each target set in turn, starting (and regularising) each from the previous
    solution, so consecutive keyframes stay close. -> one result per target set"""
    results = []
    pose = pose0
    for targets in target_sets:
        result = solve(skeleton, targets, pose, options)
        results.append(result)
        pose = result.pose
    return results
