"""Inverse kinematics: analytic Jacobians against central differences, both solvers on targets
made by forward kinematics, limits, fixed joints, unreachable targets, the ``ik:`` spec."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from posecli import load_model
from posecli.errors import PosecliError
from posecli.ik.core import (
    IKOptions,
    Skeleton,
    Targets,
    effector_jacobian,
    effector_positions,
    left_jacobian,
)
from posecli.ik.limits import HUMAN_RANGES_DEG, human_limits
from posecli.ik.solve import solve, solve_sequence
from posecli.ik.solvers import best_rotation
from posecli.ik.spec import format_report, parse_ik, solve_keyframes, solved_pose_spec
from posecli.kernels.rotations import rotvec_to_matrix
from posecli.model.synthetic import random_model_arrays
from posecli.readers.native import model_from_arrays

from reference import rodrigues, world_transforms

ENDS = ("left_wrist", "right_wrist", "left_ankle", "right_ankle")


@pytest.fixture(scope="module")
def tiny():
    return load_model("tiny", dtype=np.float64)


@pytest.fixture(scope="module")
def shuffled():
    """A random model whose tree is not in topological order."""
    arrays = random_model_arrays(120, 15, 4, seed=3)
    return model_from_arrays(arrays, source="test", dtype=np.float64)


def skeleton_of(model, betas=None, free=None, limits=None):
    rest = model.shape(betas)[1]
    sk = Skeleton.unlimited(model.parents, model.levels, rest)
    if free is not None or limits is not None:
        lo, hi = limits if limits is not None else (sk.lower, sk.upper)
        sk = Skeleton(sk.parents, sk.levels, rest, sk.free if free is None else free, lo, hi)
    return sk


def vertex_targets(model, vertices, betas=None):
    """Vertex effectors built independently of ik_spec (dense influences, zero weights kept)."""
    v_shaped = model.shape(betas)[0]
    n = len(vertices)
    joints = np.broadcast_to(np.arange(model.num_joints), (n, model.num_joints))
    return Targets(np.zeros((n, 3)), np.ones(n), joints.copy(), model.weights[vertices],
                   v_shaped[vertices], model.posedirs[vertices])


def central_jacobian(pose, sk, targets, h=1e-6):
    out = np.zeros(targets.positions.shape + pose.shape)
    for j in range(pose.shape[0]):
        for b in range(3):
            plus, minus = pose.copy(), pose.copy()
            plus[j, b] += h
            minus[j, b] -= h
            out[:, :, j, b] = (effector_positions(plus, sk, targets)
                               - effector_positions(minus, sk, targets)) / (2 * h)
    return out


def small_angle_pose(num_joints, seed):
    pose = np.random.default_rng(seed).normal(scale=0.6, size=(num_joints, 3))
    pose[1] = 0.0
    pose[2] = [1e-8, 0.0, -1e-8]
    pose[3] = [3e-5, -2e-5, 1e-5]  # inside the series branch
    return pose


# Jacobians -----------------------------------------------------------------------------------

@pytest.mark.parametrize("r", [[0, 0, 0], [1e-9, 0, 0], [2e-5, -1e-5, 3e-5], [0.3, -0.5, 0.2],
                               [0, 3.0, 0.1]])
def test_left_jacobian_is_derivative_of_exp(r):
    r = np.array(r, dtype=np.float64)
    h = 1e-6
    jl = left_jacobian(r)
    base_t = rotvec_to_matrix(r).T
    for a in range(3):
        e = np.eye(3)[a] * h
        # d/de exp([r + e]x) exp([r]x)^T = [J_l e]x
        d = (rotvec_to_matrix(r + e) - rotvec_to_matrix(r - e)) @ base_t / (2 * h)
        w = jl[:, a]
        expected = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
        np.testing.assert_allclose(d, expected, atol=1e-8)


@pytest.mark.parametrize("which", ["tiny", "shuffled"])
def test_joint_jacobian_matches_central_differences(which, tiny, shuffled):
    model = tiny if which == "tiny" else shuffled
    sk = skeleton_of(model, betas=[0.4, -0.3])
    targets = Targets.at_joints(range(model.num_joints), np.zeros((model.num_joints, 3)),
                                sk.rest_joints)
    for seed in range(2):
        pose = small_angle_pose(model.num_joints, seed)
        e, jac = effector_jacobian(pose, sk, targets)
        np.testing.assert_allclose(e, model.forward(pose, [0.4, -0.3]).joints, atol=1e-12)
        assert np.max(np.abs(jac - central_jacobian(pose, sk, targets))) < 1e-6
        # d p_k / d r_j vanishes unless j is k's ancestor (k itself included, where it is 0).
        blocks = np.abs(jac).sum(axis=(1, 3))
        assert np.all(blocks[~sk.ancestors] == 0)


def test_vertex_jacobian_with_correctives_matches_model_forward(tiny):
    betas = [0.3, 0.1, -0.2, 0.4]
    sk = skeleton_of(tiny, betas)
    vertices = [0, 77, 640, 1010, tiny.num_vertices - 1]
    targets = vertex_targets(tiny, vertices, betas)
    assert np.abs(targets.correctives).max() > 0
    pose = small_angle_pose(tiny.num_joints, 5)
    e, jac = effector_jacobian(pose, sk, targets)
    np.testing.assert_allclose(e, tiny.forward(pose, betas).vertices[vertices], atol=1e-12)
    # Differences of the model's own forward pass: an independent path to the same numbers.
    h = 1e-6
    for j in (0, 4, 18, 20):
        for b in range(3):
            plus, minus = pose.copy(), pose.copy()
            plus[j, b] += h
            minus[j, b] -= h
            num = (tiny.forward(plus, betas).vertices[vertices]
                   - tiny.forward(minus, betas).vertices[vertices]) / (2 * h)
            assert np.max(np.abs(jac[:, :, j, b] - num)) < 1e-6


def test_jacobian_batches_over_leading_dimensions(shuffled):
    sk = skeleton_of(shuffled)
    targets = vertex_targets(shuffled, [3, 50])
    poses = np.random.default_rng(2).normal(scale=0.5, size=(2, 3, shuffled.num_joints, 3))
    e, jac = effector_jacobian(poses, sk, targets)
    assert e.shape == (2, 3, 2, 3) and jac.shape == (2, 3, 2, 3, shuffled.num_joints, 3)
    e1, jac1 = effector_jacobian(poses[1, 2], sk, targets)
    np.testing.assert_allclose(jac[1, 2], jac1, atol=1e-14)
    np.testing.assert_allclose(e[1, 2], e1, atol=1e-14)


# Solvers -------------------------------------------------------------------------------------

def fk_targets(model, sk, seed, names=ENDS, scale=0.5, pose=None):
    idx = [model.joint_names.index(n) for n in names]
    if pose is None:
        pose = np.random.default_rng(seed).normal(scale=scale, size=(model.num_joints, 3))
    probe = Targets.at_joints(idx, np.zeros((len(idx), 3)), sk.rest_joints)
    return probe.moved_to(effector_positions(pose, sk, probe))


@pytest.mark.parametrize("seed", range(4))
def test_lm_reaches_targets_of_random_poses(tiny, seed):
    sk = skeleton_of(tiny, betas=[0.2, 0.5])
    targets = fk_targets(tiny, sk, seed)
    result = solve(sk, targets, None, IKOptions(solver="lm", tolerance=1e-4))
    assert result.converged and np.all(result.errors <= 1e-4)
    true = tiny.forward(result.pose, [0.2, 0.5]).joints[targets.joints[:, 0]]
    np.testing.assert_allclose(np.linalg.norm(true - targets.positions, axis=1), result.errors,
                               atol=1e-12)


@pytest.mark.parametrize("seed", range(3))
def test_ccd_reaches_targets_of_random_poses(tiny, seed):
    sk = skeleton_of(tiny)
    targets = fk_targets(tiny, sk, seed)
    result = solve(sk, targets, None, IKOptions(solver="ccd", tolerance=1e-3,
                                                max_iterations=300))
    assert result.converged and np.all(result.errors <= 1e-3)


def test_lm_reaches_vertex_targets_with_correctives(tiny):
    sk = skeleton_of(tiny)
    vertices = [1040, 990, 230]  # on the left forearm, right upper arm and left shin
    pose = np.random.default_rng(7).normal(scale=0.4, size=(tiny.num_joints, 3))
    targets = vertex_targets(tiny, vertices).moved_to(tiny.forward(pose).vertices[vertices])
    result = solve(sk, targets, None, IKOptions(tolerance=1e-5))
    true = tiny.forward(result.pose).vertices[vertices]
    assert result.converged
    assert np.all(np.linalg.norm(true - targets.positions, axis=1) <= 1e-5)


def test_plain_ccd_step_puts_effector_on_line_to_target(tiny):
    lw, elbow = tiny.joint_names.index("left_wrist"), tiny.joint_names.index("left_elbow")
    free = np.zeros(tiny.num_joints, dtype=bool)
    free[elbow] = True
    sk = skeleton_of(tiny, free=free)
    goal = np.array([[0.5, 1.6, 0.3]])
    options = IKOptions(solver="ccd", max_iterations=1, ccd_extrapolation=False)
    result = solve(sk, Targets.at_joints([lw], goal, sk.rest_joints), None, options)
    to_effector = result.positions[0] - sk.rest_joints[elbow]
    to_goal = goal[0] - sk.rest_joints[elbow]
    assert result.iterations == 1
    np.testing.assert_allclose(np.cross(to_effector, to_goal), 0, atol=1e-12)
    assert to_effector @ to_goal > 0


def test_plain_ccd_converges_without_extrapolation(tiny):
    sk = skeleton_of(tiny)
    targets = fk_targets(tiny, sk, 3)
    result = solve(sk, targets, None, IKOptions(solver="ccd", tolerance=1e-3,
                                                max_iterations=400, ccd_extrapolation=False))
    assert result.converged


def test_best_rotation_agrees_with_scipy():
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(0)
    for _ in range(5):
        u, v, w = rng.normal(size=(4, 3)), rng.normal(size=(4, 3)), rng.random(4) + 0.1
        expected = Rotation.align_vectors(v, u, weights=w)[0].as_matrix()
        np.testing.assert_allclose(best_rotation(u, v, w), expected, atol=1e-10)
    u, v = rng.normal(size=(1, 3)), rng.normal(size=(1, 3))
    r = best_rotation(u, v, np.ones(1))
    np.testing.assert_allclose(np.cross(r @ u[0], v[0]), 0, atol=1e-12)
    np.testing.assert_allclose(best_rotation(u, -u, np.ones(1)) @ u[0], -u[0], atol=1e-12)
    assert best_rotation(np.zeros((1, 3)), v, np.ones(1)) is None


@pytest.mark.parametrize("solver", ["lm", "ccd"])
def test_limits_are_respected(tiny, solver):
    table = human_limits(tiny.joint_names)
    lo, hi = np.full((24, 3), -np.inf), np.full((24, 3), np.inf)
    for name, (a, b) in table.items():
        lo[tiny.joint_names.index(name)], hi[tiny.joint_names.index(name)] = a, b
    sk = skeleton_of(tiny, limits=(lo, hi))
    rng = np.random.default_rng(11)
    box_lo, box_hi = np.maximum(lo, -0.6), np.minimum(hi, 0.6)
    pose = box_lo + rng.random((24, 3)) * (box_hi - box_lo)  # a target pose inside the limits
    targets = fk_targets(tiny, sk, 0, pose=pose)
    tol = 1e-4 if solver == "lm" else 1e-3
    result = solve(sk, targets, None, IKOptions(solver=solver, tolerance=tol,
                                                max_iterations=300))
    assert np.all(result.pose >= lo - 1e-12) and np.all(result.pose <= hi + 1e-12)
    assert result.converged
    # An ankle target in front of the knee would need the knee to bend forwards: not allowed.
    knee = tiny.joint_names.index("left_knee")
    ankle = sk.rest_joints[tiny.joint_names.index("left_ankle")]
    forward = Targets.at_joints([tiny.joint_names.index("left_ankle")],
                                [ankle + [0.0, 0.15, 0.3]], sk.rest_joints)
    free = np.zeros(24, dtype=bool)
    free[knee] = True
    only_knee = Skeleton(sk.parents, sk.levels, sk.rest_joints, free, lo, hi)
    bent = solve(only_knee, forward, None, IKOptions(solver=solver))
    assert bent.pose[knee, 0] >= 0 and not bent.converged and bent.errors[0] > 0.05


def test_fixed_joints_keep_their_start(tiny):
    free = np.ones(24, dtype=bool)
    free[[0, 16, 4]] = False
    sk = skeleton_of(tiny, free=free)
    start = np.random.default_rng(4).normal(scale=0.3, size=(24, 3))
    result = solve(sk, fk_targets(tiny, sk, 1, scale=0.3), start, IKOptions())
    np.testing.assert_array_equal(result.pose[~free], start[~free])


def test_unrelated_joints_stay_at_start_and_met_targets_need_no_iterations(tiny):
    sk = skeleton_of(tiny)
    start = np.random.default_rng(9).normal(scale=0.3, size=(24, 3))
    targets = fk_targets(tiny, sk, 0, names=("left_wrist",), pose=start)
    met = solve(sk, targets, start, IKOptions())
    assert met.iterations == 0 and met.converged
    np.testing.assert_array_equal(met.pose, start)
    moved = solve(sk, targets.moved_to(targets.positions + [0.05, -0.1, 0.08]), start)
    chain = sk.ancestors[tiny.joint_names.index("left_wrist")]
    assert moved.converged
    np.testing.assert_array_equal(moved.pose[~chain], start[~chain])


@pytest.mark.parametrize("solver", ["lm", "ccd"])
def test_unreachable_target_ends_at_closest_point_along_chain(tiny, solver):
    names = tiny.joint_names
    lw, spine1 = names.index("left_wrist"), names.index("spine1")
    free = np.ones(24, dtype=bool)
    free[0] = False  # the pelvis holds still, so the chain starts at spine1
    sk = skeleton_of(tiny, free=free)
    reach, j = 0.0, lw
    while j != spine1:
        reach += np.linalg.norm(sk.rest_joints[j] - sk.rest_joints[sk.parents[j]])
        j = sk.parents[j]
    base = sk.rest_joints[spine1]
    goal = np.array([2.5, 1.8, 0.7])
    distance = np.linalg.norm(goal - base)
    closest = base + reach * (goal - base) / distance
    result = solve(sk, Targets.at_joints([lw], [goal], sk.rest_joints), None,
                   IKOptions(solver=solver))
    assert not result.converged
    assert abs(result.errors[0] - (distance - reach)) < 1e-5
    assert np.linalg.norm(result.positions[0] - closest) < 1e-3


def test_sequence_warm_starts_from_previous_solution(tiny):
    sk = skeleton_of(tiny)
    poses = np.linspace(0.0, 1.0, 5)[:, None, None] * np.random.default_rng(2).normal(
        scale=0.5, size=(1, 24, 3))
    sets = [fk_targets(tiny, sk, 0, pose=p) for p in poses]
    warm = solve_sequence(sk, sets, None, IKOptions())
    cold = [solve(sk, t, None, IKOptions()) for t in sets]
    assert all(r.converged for r in warm)
    assert sum(r.iterations for r in warm[1:]) < sum(r.iterations for r in cold[1:])
    steps = [np.abs(b.pose - a.pose).max() for a, b in zip(warm, warm[1:], strict=False)]
    assert max(steps) < 0.5


def test_ranges_mirror_left_to_right(tiny):
    """Posing a left joint at any bound of its range and mirroring the body (x -> -x, left and
    right swapped) gives a pose the right joint reaches at one of its own bounds."""
    names = list(tiny.joint_names)
    swap = [names.index(n.replace("left_", "@").replace("right_", "left_").replace("@", "right_"))
            for n in names]
    _, rest = tiny.shape()
    rest = np.asarray(rest, np.float64)
    flip = np.array([-1.0, 1.0, 1.0])
    rest = (rest + rest[swap] * flip) / 2  # exactly symmetric

    def joints(name, axis, angle):
        rot = np.stack([np.eye(3)] * len(names))
        rv = np.zeros(3)
        rv[axis] = np.radians(angle)
        rot[names.index(name)] = rodrigues(rv)
        return np.stack([g[:3, 3] for g in world_transforms(rot, rest, tiny.parents)])

    for name, ranges in HUMAN_RANGES_DEG.items():
        assert all(a <= 0 <= b for a, b in ranges)  # the rest pose is allowed
        if not name.startswith("left_"):
            continue
        right = name.replace("left_", "right_")
        for axis in range(3):
            for bound in ranges[axis]:
                mirrored = joints(name, axis, bound)[swap] * flip
                assert any(np.allclose(joints(right, axis, b), mirrored, atol=1e-9)
                           for b in HUMAN_RANGES_DEG[right][axis]), (name, axis, bound)


# The ik: spec --------------------------------------------------------------------------------

SPEC = """
ik:
  solver: lm
  targets:
    left_wrist: [0.45, 1.30, 0.25]
    right_ankle: {position: [-0.1, 0.08, 0.0], weight: 2.0}
    tip: {vertex: 1045, position: [0.6, 1.2, 0.3]}
    hand: {joint: right_wrist, position: [-0.5, 1.2, 0.2]}
  fixed: [pelvis]
  limits: human
  max_iterations: 80
  tolerance: 1.0e-4
"""


def test_parse_ik_builds_the_problem(tiny):
    ik = yaml.safe_load(SPEC)["ik"]
    problem = parse_ik(ik, tiny, betas=[0.5], transl=[0.0, 0.1, 0.0])
    names = tiny.joint_names
    assert problem.labels == ("left_wrist", "right_ankle", "tip (vertex 1045)",
                              "hand (right_wrist)")
    assert problem.limits == "human" and problem.options.max_iterations == 80
    np.testing.assert_allclose(problem.targets.positions[0], [0.45, 1.20, 0.25])
    np.testing.assert_allclose(problem.targets.weights, [1, 2, 1, 1])
    assert not problem.skeleton.free[names.index("pelvis")] and problem.skeleton.free.sum() == 23
    np.testing.assert_allclose(problem.skeleton.rest_joints, tiny.shape([0.5])[1])
    knee = names.index("left_knee")
    np.testing.assert_allclose(problem.skeleton.lower[knee, 0], 0.0)
    # The vertex effector sits where the model puts the vertex, for any pose.
    pose = np.random.default_rng(0).normal(scale=0.4, size=(24, 3))
    out = tiny.forward(pose, [0.5])
    e = effector_positions(pose, problem.skeleton, problem.targets)
    np.testing.assert_allclose(e[2], out.vertices[1045], atol=1e-12)
    np.testing.assert_allclose(e[3], out.joints[names.index("right_wrist")], atol=1e-12)


def test_limits_default_to_human_only_for_known_names(tiny, shuffled):
    targets = {"targets": {"left_wrist": [0.5, 1.3, 0.2]}}
    assert parse_ik(targets, tiny).limits == "human"
    other = {"targets": {"joint_3": [0.1, 0.2, 0.3]}}
    assert parse_ik(other, shuffled).limits == "none"
    custom = parse_ik({**targets, "limits": {"left_knee": {"min": [0, None, -5], "max":
                                                           [150, None, 5], "degrees": True}}},
                      tiny)
    knee = tiny.joint_names.index("left_knee")
    assert custom.limits == "custom"
    np.testing.assert_allclose(custom.skeleton.lower[knee], [0, -np.inf, -np.radians(5)])
    np.testing.assert_allclose(custom.skeleton.upper[knee], np.radians([150, np.inf, 5]))
    assert np.all(np.isinf(custom.skeleton.lower[0]))


BAD = [
    ([], "ik: expected a mapping, found a list of 0"),
    ({"solver": "newton", "targets": {"head": [0, 1, 0]}}, "ik.solver: expected one of lm, ccd"),
    ({}, "ik.targets: expected a mapping of targets"),
    ({"targets": {}}, "ik.targets: expected a mapping of targets (joint: [x, y, z]), found an "
                      "empty mapping"),
    ({"targets": {"left_wristt": [0, 1, 0]}},
     "ik.targets.left_wristt: unknown joint 'left_wristt' for model 'tiny'; did you mean "
     "left_wrist"),
    ({"targets": {"head": [0, 1]}}, "ik.targets.head: expected [x, y, z] in metres, found 2"),
    ({"targets": {"head": [0, "a", 1]}},
     "ik.targets.head[1]: expected a number, found the string 'a'"),
    ({"targets": {"head": [0, float("nan"), 1]}}, "ik.targets.head[1]: expected a finite"),
    ({"targets": {"head": {"weight": 2}}}, "ik.targets.head: missing key 'position'"),
    ({"targets": {"head": {"position": [0, 1, 0], "weight": -1}}},
     "ik.targets.head.weight: expected a number > 0"),
    ({"targets": {"head": {"position": [0, 1, 0], "wieght": 1}}},
     "ik.targets.head.wieght: unknown key; did you mean weight?"),
    ({"targets": {"tip": {"position": [0, 1, 0], "vertex": 10 ** 6}}},
     "ik.targets.tip.vertex: expected a vertex index in 0.."),
    ({"targets": {"tip": {"position": [0, 1, 0], "vertex": True}}},
     "ik.targets.tip.vertex: expected a vertex index"),
    ({"targets": {"tip": {"position": [0, 1, 0], "vertex": 3, "joint": "head"}}},
     "ik.targets.tip: expected either 'vertex' or 'joint', found both"),
    ({"targets": {"tip": {"position": [0, 1, 0], "joint": "haed"}}},
     "ik.targets.tip.joint: unknown joint 'haed' for model 'tiny'; did you mean head"),
    ({"targets": {"head": [0, 1, 0]}, "fixed": ["pelvs"]},
     "ik.fixed[0]: unknown joint 'pelvs' for model 'tiny'; did you mean pelvis"),
    ({"targets": {"head": [0, 1, 0]}, "fixed": "pelvis"}, "ik.fixed: expected a list"),
    ({"targets": {"head": [0, 1, 0]}, "limits": "loose"}, "ik.limits: expected human, none"),
    ({"targets": {"head": [0, 1, 0]}, "limits": {"left_knee": {"min": [1, 0, 0],
                                                               "max": [0, 0, 0]}}},
     "ik.limits.left_knee: expected min <= max"),
    ({"targets": {"head": [0, 1, 0]}, "limits": {"left_knee": {"min": [0, 0]}}},
     "ik.limits.left_knee.min: expected 3 axis-angle components"),
    ({"targets": {"head": [0, 1, 0]}, "limits": {"knee": {"min": [0, 0, 0]}}},
     "ik.limits.knee: unknown joint"),
    ({"targets": {"head": [0, 1, 0]}, "max_iterations": 0}, "ik.max_iterations: expected an"),
    ({"targets": {"head": [0, 1, 0]}, "max_iterations": True}, "ik.max_iterations: expected"),
    ({"targets": {"head": [0, 1, 0]}, "tolerance": -1e-3}, "ik.tolerance: expected a number > 0"),
    ({"targets": {"head": [0, 1, 0]}, "regularization": -1}, "ik.regularization: expected a"),
    ({"targets": {"head": [0, 1, 0]}, "tolerence": 1e-3},
     "ik.tolerence: unknown key; did you mean tolerance"),
]


@pytest.mark.parametrize(("ik", "message"), BAD)
def test_bad_ik_mappings_name_the_key(tiny, ik, message):
    with pytest.raises(PosecliError) as err:
        parse_ik(ik, tiny)
    assert message in str(err.value)
    assert "\n" not in str(err.value)


def test_human_limits_need_the_smpl_names(shuffled):
    with pytest.raises(PosecliError, match="ik.limits: no built-in human limits for model "
                                           "'model'"):
        parse_ik({"targets": {"joint_1": [0, 0, 0]}, "limits": "human"}, shuffled)


def test_report_and_saved_spec_reproduce_the_solution(tiny):
    ik = yaml.safe_load(SPEC)["ik"]
    ik["targets"]["far"] = {"joint": "head", "position": [0.0, 3.5, 0.0]}
    problem = parse_ik(ik, tiny, betas=[0.5, 0.2], transl=[0.0, 0.1, 0.0])
    result = problem.solve()
    lines = format_report(problem, result)
    assert len(lines) == 1 + 5 and lines[0].startswith("ik: lm, 5 targets, ")
    assert "not reached within 0.0001 m" in lines[0]
    assert lines[-1].startswith("ik:   far (head)") and lines[-1].endswith("not reached")
    world = tiny.forward(result.pose, [0.5, 0.2], [0.0, 0.1, 0.0])
    np.testing.assert_allclose(result.positions[4], world.joints[tiny.joint_names.index("head")],
                               atol=1e-12)
    doc = solved_pose_spec(tiny.joint_names, result.pose, [0.5, 0.2], [0.0, 0.1, 0.0])
    loaded = yaml.safe_load(yaml.safe_dump(doc, sort_keys=False))
    assert loaded["betas"] == [0.5, 0.2] and loaded["transl"] == [0.0, 0.1, 0.0]
    pose = np.array([loaded["pose"][n] for n in tiny.joint_names])
    np.testing.assert_array_equal(pose, result.pose)
    again = tiny.forward(pose, loaded["betas"], loaded["transl"])
    np.testing.assert_array_equal(again.vertices, world.vertices)


def test_keyframes_solve_in_turn(tiny):
    first = parse_ik({"targets": {"left_wrist": [0.6, 1.2, 0.2]}, "limits": "none"}, tiny)
    second = parse_ik({"targets": {"left_wrist": [0.6, 1.1, 0.25]}, "limits": "none"}, tiny)
    results = solve_keyframes([first, second])
    assert all(r.converged for r in results)
    alone = second.solve(None)
    assert results[1].iterations <= alone.iterations


@pytest.mark.parametrize("tilt", [0.0, 1e-7, 0.05])
def test_smallest_rotation_near_opposite_directions(tilt):
    u = np.array([[0.3, -0.8, 0.5]])
    v = -u + tilt * np.array([[0.8, 0.3, 0.0]])
    r = best_rotation(u, v, np.ones(1))
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
    turned = r @ u[0]
    np.testing.assert_allclose(turned / np.linalg.norm(turned), v[0] / np.linalg.norm(v[0]),
                               atol=1e-9)


@pytest.mark.parametrize("solver", ["lm", "ccd"])
def test_nothing_free_returns_the_start_without_error(tiny, solver):
    sk = skeleton_of(tiny, free=np.zeros(24, dtype=bool))
    start = np.random.default_rng(1).normal(scale=0.2, size=(24, 3))
    targets = fk_targets(tiny, sk, 2)
    result = solve(sk, targets, start, IKOptions(solver=solver))
    np.testing.assert_array_equal(result.pose, start)
    assert not result.converged and result.errors.shape == (4,) and np.all(result.errors > 0)


def test_options_are_checked():
    with pytest.raises(PosecliError, match="solver: expected one of lm, ccd, found 'gd'"):
        IKOptions(solver="gd")
    with pytest.raises(PosecliError, match="out of range"):
        IKOptions(tolerance=0.0)


def test_saved_spec_can_nest_rotations():
    doc = solved_pose_spec(("a", "b"), np.array([[0.1, 0.2, 0.3], [0.0, -0.0, 1e-300]]),
                           rotation_key="axis_angle")
    assert doc["pose"] == {"a": {"axis_angle": [0.1, 0.2, 0.3]},
                           "b": {"axis_angle": [0.0, -0.0, 1e-300]}}
    assert "betas" not in doc and doc["transl"] == [0.0, 0.0, 0.0]


def test_ccd_reaches_vertex_targets(tiny):
    sk = skeleton_of(tiny)
    vertices = [1040, 990, 230]
    pose = np.random.default_rng(8).normal(scale=0.4, size=(tiny.num_joints, 3))
    targets = vertex_targets(tiny, vertices).moved_to(tiny.forward(pose).vertices[vertices])
    result = solve(sk, targets, None, IKOptions(solver="ccd", tolerance=1e-3,
                                                max_iterations=300))
    true = tiny.forward(result.pose).vertices[vertices]
    assert result.converged
    assert np.all(np.linalg.norm(true - targets.positions, axis=1) <= 1e-3)


@pytest.mark.parametrize("stiffness", [1.0, 1e-30, {"left_elbow": 1e-300, "default": 1.0},
                                       {"left_elbow": 1e-300}])
def test_a_tiny_stiffness_is_a_free_joint(tiny, stiffness):
    """Reachable targets (joints of a posed body) are reached whatever the stiffness: a
    stiffness of 1e-30 means a joint that turns freely, not a solve that stops at once."""
    rng = np.random.default_rng(11)
    pose = rng.normal(size=(tiny.num_joints, 3)) * 0.15
    joints = tiny.forward(pose[None]).joints[0]
    names = ("left_wrist", "right_wrist", "left_ankle")
    targets = {n: joints[tiny.joint_names.index(n)].tolist() for n in names}
    solved = parse_ik({"targets": targets, "stiffness": stiffness, "limits": "none"},
                      tiny).solve()
    assert solved.converged, solved.errors
    assert solved.iterations > 1
    assert np.max(solved.errors) <= 1e-4
