"""Levenberg-Marquardt IK with the analytic Jacobian against the same solver with a
finite-difference Jacobian, run in this process on the same frames.

SMPL-sized random model (6890 vertices, 24 joints in SMPL's tree, 10 betas), 4 joint targets
(both wrists, both ankles) taken from random poses, every free joint solved from the rest pose.
The baselines differ from the analytic run only in how the Jacobian is made: each column by
evaluating the forward pass of the joints again with one parameter nudged (one evaluation per
parameter plus one for forward differences, two per parameter for central ones), the way an
optimisation-based IK that treats the body model as a black box does.

Then the built-in makehuman body under ``limits: human``: a hand target 20 cm in front of the
shoulder solved with the default stiffness and with none (every joint 1), the trunk's turn
(Root, pelvis, spine_01..03, degrees summed) beside the time, the unweighted run the baseline.

    python benchmarks/ik.py [--frames 10] [--repeat 3]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
from _common import ROOT  # noqa: F401  (puts the project on the path)

from posecli.ik.core import IKOptions, Skeleton, Targets, effector_jacobian, effector_positions
from posecli.ik.solvers import solve_lm
from posecli.model.smpl_tables import SMPL_JOINT_NAMES
from posecli.model.synthetic import random_model_arrays
from posecli.readers.native import model_from_arrays

ENDS = ("left_wrist", "right_wrist", "left_ankle", "right_ankle")


def finite_difference_jacobian(central: bool, step: float):
    """The Jacobian by differences of the joints' forward pass, ``(T, 3, J, 3)``."""

    def jacobian(pose, skeleton, targets):
        e = effector_positions(pose, skeleton, targets)
        jac = np.zeros(e.shape + pose.shape)
        for j in np.flatnonzero(skeleton.free):
            for b in range(3):
                plus = pose.copy()
                plus[j, b] += step
                if central:
                    minus = pose.copy()
                    minus[j, b] -= step
                    jac[:, :, j, b] = (effector_positions(plus, skeleton, targets)
                                       - effector_positions(minus, skeleton, targets)) / (2 * step)
                else:
                    jac[:, :, j, b] = (effector_positions(plus, skeleton, targets) - e) / step
        return jac

    return jacobian


def run(frames, skeleton, options, jacobian, repeat):
    """Per-frame seconds (best of ``repeat``: the machine may be shared), iterations and
    largest remaining error (metres)."""
    times, iterations, errors = [], [], []
    start = np.zeros((len(skeleton.parents), 3))
    for targets in frames:
        best = np.inf
        for _ in range(repeat):
            began = time.perf_counter()
            pose, its = solve_lm(skeleton, targets, start, options, jacobian)
            best = min(best, time.perf_counter() - began)
        times.append(best)
        iterations.append(its)
        reached = effector_positions(pose, skeleton, targets)
        errors.append(float(np.linalg.norm(reached - targets.positions, axis=1).max()))
    return times, iterations, errors


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=10)
    parser.add_argument("--repeat", type=int, default=3, help="best of this many runs a frame")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    model = model_from_arrays(random_model_arrays(6890, 24, 10, seed=args.seed),
                              source="random", dtype=np.float64)
    rest = model.shape(None)[1]
    skeleton = Skeleton.unlimited(model.parents, model.levels, rest)
    idx = [SMPL_JOINT_NAMES.index(n) for n in ENDS]
    probe = Targets.at_joints(idx, np.zeros((len(idx), 3)), rest)
    rng = np.random.default_rng(args.seed)
    frames = [probe.moved_to(effector_positions(rng.normal(scale=0.5, size=(24, 3)), skeleton,
                                                probe)) for _ in range(args.frames)]
    options = IKOptions(tolerance=1e-4)

    print(f"model: {model.num_vertices} vertices, {model.num_joints} joints (SMPL tree), "
          f"{len(idx)} joint targets, {3 * int(skeleton.free.sum())} parameters, "
          f"{args.frames} frames (best of {args.repeat} runs each), float64, tolerance "
          f"{options.tolerance:g} m")
    run(frames[:2], skeleton, options, None, 1)  # warm-up
    runs = {
        "LM, analytic Jacobian": None,
        "LM, forward-difference Jacobian": finite_difference_jacobian(False, 1e-7),
        "LM, central-difference Jacobian": finite_difference_jacobian(True, 1e-6),
    }
    medians = {}
    for name, jac in runs.items():
        times, its, errs = run(frames, skeleton, options, jac, args.repeat)
        medians[name] = statistics.median(times)
        print(f"{name:<34} median {medians[name] * 1e3:8.2f} ms/frame  (mean "
              f"{statistics.mean(times) * 1e3:.2f}), iterations median "
              f"{statistics.median(its):.0f}, worst error {max(errs):.1e} m, reached "
              f"{sum(e <= options.tolerance for e in errs)}/{len(errs)}")
    analytic = medians["LM, analytic Jacobian"]
    for name in list(runs)[1:]:
        print(f"speed-up of the analytic Jacobian over {name.split(', ')[1]}: "
              f"{medians[name] / analytic:.1f}x")

    # One Jacobian evaluation alone, and what it costs through the full mesh forward pass.
    pose = rng.normal(scale=0.5, size=(24, 3))
    one = np.inf
    for _ in range(20):
        t0 = time.perf_counter()
        effector_jacobian(pose, skeleton, frames[0])
        one = min(one, time.perf_counter() - t0)
    t0 = time.perf_counter()
    for j in range(24):
        for b in range(3):
            nudged = pose.copy()
            nudged[j, b] += 1e-7
            model.forward(nudged)
    mesh = time.perf_counter() - t0
    print(f"one analytic Jacobian {one * 1e6:.0f} us; one forward-difference Jacobian through "
          f"BodyModel.forward (mesh and correctives, 72 passes) {mesh * 1e3:.1f} ms "
          f"({mesh / one:.0f}x)")
    makehuman_reach(args.repeat)


def makehuman_reach(repeat: int) -> None:
    from posecli import load_model
    from posecli.ik.spec import parse_ik

    model = load_model("makehuman", dtype=np.float64)
    names = model.joint_names
    shoulder = model.shape(None)[1][names.index("upperarm_l")]
    ik = {"targets": {"hand_l": (shoulder + [0.0, 0.0, 0.20]).tolist()}, "limits": "human"}
    figures = {}
    for label, extra in (("stiffness none", {"stiffness": "none"}), ("default stiffness", {})):
        problem = parse_ik({**ik, **extra}, model)
        best = np.inf
        for _ in range(repeat):
            began = time.perf_counter()
            result = problem.solve()
            best = min(best, time.perf_counter() - began)
        trunk = sum(np.degrees(np.linalg.norm(result.pose[names.index(n)]))
                    for n in ("Root", "pelvis", "spine_01", "spine_02", "spine_03"))
        figures[label] = (best, trunk)
        print(f"makehuman reach, limits human, {label:<17} {best * 1e3:7.2f} ms, "
              f"{result.iterations} iterations, error {result.errors[0]:.1e} m, trunk turn "
              f"{trunk:.1f} deg")
    (t0, a0), (t1, a1) = figures["stiffness none"], figures["default stiffness"]
    print(f"default stiffness against none: trunk turn {a1 / a0:.2f}x, time {t1 / t0:.2f}x")


if __name__ == "__main__":
    main()
