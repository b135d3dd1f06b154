"""Human limits and stiffness on the ``makehuman`` rig: every limit axis posed at its bounds
moves the body the way the anatomy says (checked with a plain forward pass and facts stated in
world terms), hinges bend one way under IK, fingers stay in range, a reach in front of the
shoulder moves the arm and not the trunk, and the stiffness Jacobian and the ``stiffness:`` key."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from posecli import load_model
from posecli.cli import cli
from posecli.errors import PosecliError
from posecli.ik.core import Coordinates, IKOptions, Skeleton, Targets, effector_positions
from posecli.ik.limits import default_stiffness, human_joint_limits, rig_of
from posecli.ik.limits_makehuman import MAKEHUMAN_NAMES, RANGES_DEG, makehuman_limits
from posecli.ik.solve import solve
from posecli.ik.spec import parse_ik

from reference import rodrigues, world_transforms

MIRROR = np.array([-1.0, 1.0, 1.0])
FINGERS = ("index", "middle", "ring", "pinky")
TRUNK = ("Root", "pelvis", "spine_01", "spine_02", "spine_03")


@pytest.fixture(scope="module")
def mh():
    return load_model("makehuman", dtype=np.float64)


@pytest.fixture(scope="module")
def rest(mh):
    return np.asarray(mh.shape(None)[1], dtype=np.float64)


@pytest.fixture(scope="module")
def table(mh, rest):
    return human_joint_limits(mh.joint_names, rest)


def posed_points(mh, rest, pose):
    """World joints by the plain reference forward pass, and the mesh's vertices."""
    rot = np.stack([rodrigues(r) for r in pose])
    joints = np.stack([g[:3, 3] for g in world_transforms(rot, rest, mh.parents)])
    return joints, mh.forward(pose).vertices


def tip_vertex(mh, joint, direction):
    """The vertex bound mostly to ``joint`` farthest along ``direction`` (a fingertip, a toe,
    the nose)."""
    j = mh.joint_names.index(joint)
    own = np.flatnonzero(np.argmax(mh.weights, axis=1) == j)
    return int(own[np.argmax(mh.v_template[own] @ np.asarray(direction, dtype=np.float64))])


def test_names_pick_the_table(mh, table):
    assert rig_of(mh.joint_names) == "makehuman" and set(MAKEHUMAN_NAMES) == set(mh.joint_names)
    assert rig_of(load_model("tiny").joint_names) == "smpl"
    assert rig_of(["a", "b"]) is None and human_joint_limits(["a", "b"], np.zeros((2, 3))) is None
    lower, upper, frames = table
    # Every frame a rotation; every range holds the rest pose (0) except where the rest pose is
    # bent past the anatomical range (nothing in the makehuman rest pose is).
    np.testing.assert_allclose(frames @ np.swapaxes(frames, 1, 2), np.broadcast_to(np.eye(3),
                               frames.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(frames), 1.0, atol=1e-12)
    assert np.all(lower <= 0) and np.all(upper >= 0)
    free = [mh.joint_names.index(n) for n in ("Root", "pelvis")]
    assert np.all(np.isinf(lower[free])) and np.sum(np.isfinite(lower).all(axis=1)) == 51
    stiff = default_stiffness(mh.joint_names)
    idx = {n: i for i, n in enumerate(mh.joint_names)}
    assert stiff[idx["spine_02"]] > stiff[idx["clavicle_l"]] > stiff[idx["upperarm_l"]] == 1.0


# Each check: (left joint, axis 0 flex / 1 twist / 2 spread, bound "hi" or "lo", point, the
# direction the point moves (left side; mirrored for the right), the published angle of that
# motion in degrees or None where the rest pose offsets it (checked by angle elsewhere)).
# Points: a joint name, or ("tip", joint, direction) for a vertex.
FORWARD, UP, OUT = np.array([0, 0, 1.0]), np.array([0, 1.0, 0]), np.array([1.0, 0, 0])
SIGN_CHECKS = [
    ("spine_01", 0, "hi", "head", FORWARD, 27), ("spine_01", 0, "lo", "head", -FORWARD, 10),
    ("spine_03", 0, "hi", "head", FORWARD, 27), ("neck_01", 0, "hi", "head", FORWARD, 25),
    ("head", 0, "hi", ("tip", "head", FORWARD), -UP, 20),
    ("head", 0, "lo", ("tip", "head", FORWARD), UP, 20),
    ("clavicle_l", 2, "hi", "upperarm_l", UP, 30), ("clavicle_l", 2, "lo", "upperarm_l", -UP, 10),
    ("clavicle_l", 1, "hi", "upperarm_l", -FORWARD, 25),  # retraction
    ("upperarm_l", 0, "hi", "lowerarm_l", UP, 180),  # forward flexion: the arm overhead
    ("upperarm_l", 0, "lo", "lowerarm_l", -FORWARD, 60),
    ("upperarm_l", 2, "hi", "lowerarm_l", UP, None),  # abduction to 180: overhead too
    ("upperarm_l", 2, "lo", "lowerarm_l", -OUT, None),
    ("upperarm_l", 1, "hi", "hand_l", -OUT, 70),  # internal rotation swings the hand inwards
    ("upperarm_l", 1, "lo", "hand_l", OUT, 90),
    ("lowerarm_l", 0, "hi", "hand_l", UP, None),
    ("thigh_l", 0, "hi", "calf_l", FORWARD, 120), ("thigh_l", 0, "lo", "calf_l", -FORWARD, 30),
    ("thigh_l", 2, "hi", "calf_l", OUT, 45), ("thigh_l", 2, "lo", "calf_l", -OUT, 30),
    ("thigh_l", 1, "hi", "ball_l", -OUT, 45), ("thigh_l", 1, "lo", "ball_l", OUT, 45),
    ("calf_l", 0, "hi", "foot_l", -FORWARD, None), ("calf_l", 0, "hi", "foot_l", UP, None),
    ("foot_l", 0, "hi", "ball_l", -UP, 50), ("foot_l", 0, "lo", "ball_l", UP, 20),
    ("foot_l", 1, "lo", ("tip", "foot_l", OUT), -UP, 35),  # inversion drops the outer edge
    ("foot_l", 2, "hi", "ball_l", -OUT, 20),  # forefoot adduction
    ("ball_l", 0, "hi", ("tip", "ball_l", FORWARD), -UP, 45),
    ("ball_l", 0, "lo", ("tip", "ball_l", FORWARD), UP, 70),
]


def pose_at_bound(mh, table, joint, axis, bound):
    lower, upper, frames = table
    j = mh.joint_names.index(joint)
    angle = (upper if bound == "hi" else lower)[j, axis]
    pose = np.zeros((mh.num_joints, 3))
    pose[j] = frames[j][:, axis] * angle
    return pose, float(np.degrees(angle))


def point_of(mh, joints, vertices, point):
    if isinstance(point, tuple):
        return vertices[tip_vertex(mh, point[1], point[2])]
    return joints[mh.joint_names.index(point)]


def right_point(point):
    if isinstance(point, tuple):
        return ("tip", point[1].replace("_l", "_r"), point[2] * MIRROR)
    return point.replace("_l", "_r")


@pytest.mark.parametrize(("side", "joint", "axis", "bound", "point", "direction", "published"),
                         [(side, *check) for check in SIGN_CHECKS for side in "lr"
                          if side == "l" or check[0].endswith("_l")])
def test_each_limit_axis_moves_the_body_the_anatomical_way(mh, rest, table, side, joint, axis,
                                                           bound, point, direction, published):
    if side == "r":
        joint, point, direction = joint[:-2] + "_r", right_point(point), direction * MIRROR
    pose, degrees = pose_at_bound(mh, table, joint, axis, bound)
    assert abs(degrees) >= 10  # a real excursion, not play
    if published is not None:
        assert abs(abs(degrees) - published) < 1e-9
    before = point_of(mh, *posed_points(mh, rest, np.zeros_like(pose)), point)
    after = point_of(mh, *posed_points(mh, rest, pose), point)
    move = after - before
    assert move @ direction > 0.3 * np.linalg.norm(move) > 0, (joint, axis, bound, move)


def bone(points, a, b):
    v = points[b] - points[a]
    return v / np.linalg.norm(v)


def hinge_angle(points, names, top, mid, low, normal):
    """Signed angle (degrees) between the bone top->mid and mid->low about ``normal``: positive
    bends the way ``normal`` says, negative hyperextends."""
    i = [names.index(n) for n in (top, mid, low)]
    u, f = bone(points, i[0], i[1]), bone(points, i[1], i[2])
    return float(np.degrees(np.arctan2(np.cross(u, f) @ normal, u @ f)))


@pytest.mark.parametrize("side", ["l", "r"])
def test_elbow_and_knee_ranges_are_anatomical_angles(mh, rest, table, side):
    """At the bounds of the flex axis the limb's own angle (measured between the bones) is the
    published flexion and hyperextension, whatever bend the rest pose has."""
    names = mh.joint_names
    s = f"_{side}"
    zero = posed_points(mh, rest, np.zeros((mh.num_joints, 3)))[0]
    # Elbow: bending brings the hand towards the shoulder; the normal of the bend at rest.
    ui, li, hi = (names.index(n + s) for n in ("upperarm", "lowerarm", "hand"))
    elbow_normal = np.cross(zero[li] - zero[ui], zero[hi] - zero[li])
    elbow_normal /= np.linalg.norm(elbow_normal)
    # Knee: thigh down (-y), shin swinging back (-z): (-y) x (-z) = +x on both sides.
    knee_normal = np.array([1.0, 0.0, 0.0])
    for joint, chain, normal, (flex, hyper) in (
            ("lowerarm", ("upperarm", "lowerarm", "hand"), elbow_normal, (150, 5)),
            ("calf", ("thigh", "calf", "foot"), knee_normal, (140, 5))):
        for bound, expected in (("hi", flex), ("lo", -hyper)):
            pose, _ = pose_at_bound(mh, table, joint + s, 0, bound)
            points = posed_points(mh, rest, pose)[0]
            angle = hinge_angle(points, names, *(c + s for c in chain), normal)
            assert abs(angle - expected) < 1.0, (joint, bound, angle)
    # Knee flexion moves the ankle back and up (the hinge's sign, measured independently).
    pose, _ = pose_at_bound(mh, table, "calf" + s, 0, "hi")
    move = posed_points(mh, rest, pose)[0][names.index("foot" + s)] - zero[names.index("foot" + s)]
    assert move[2] < -0.2 and move[1] > 0.2


def palm_side(points, names, s):
    """Unit vector out of the palm, from the thumb: the thumb tip lies on the palm's side of
    the plane through the wrist and the index and pinky knuckles."""
    h, i, p, t = (points[names.index(n + s)] for n in ("hand", "index_01", "pinky_01", "thumb_03"))
    normal = np.cross(i - h, p - h)
    normal /= np.linalg.norm(normal)
    return normal * np.sign((t - h) @ normal)


@pytest.mark.parametrize("side", ["l", "r"])
def test_fingers_and_wrist_flex_towards_the_palm(mh, rest, table, side):
    names, s = mh.joint_names, f"_{side}"
    zero_joints, zero_vertices = posed_points(mh, rest, np.zeros((mh.num_joints, 3)))
    palm = palm_side(zero_joints, names, s)
    checks = [(f"{f}_0{k}", ("tip", f"{f}_03" + s, None)) for f in FINGERS for k in (1, 2, 3)]
    checks += [("thumb_01", ("tip", "thumb_03" + s, None)), ("hand", "middle_03" + s)]
    for joint, point in checks:
        if isinstance(point, tuple):  # the vertex of the end phalanx farthest from its joint
            j = names.index(point[1])
            point = ("tip", point[1], bone(zero_joints, mh.parents[j], j))
        pose, degrees = pose_at_bound(mh, table, joint + s, 0, "hi")
        assert degrees >= 45  # flexion: the large range
        for bound, sign in (("hi", 1.0), ("lo", -1.0)):
            pose, degrees = pose_at_bound(mh, table, joint + s, 0, bound)
            if abs(degrees) < 3:
                continue  # no hyperextension to speak of
            # 15 degrees towards the bound: the tip's move is then nearly its tangent, along
            # the palm's normal for a joint that curls straight in
            pose *= min(1.0, 15.0 / abs(degrees))
            joints, vertices = posed_points(mh, rest, pose)
            move = point_of(mh, joints, vertices, point) - point_of(mh, zero_joints,
                                                                    zero_vertices, point)
            assert sign * (move @ palm) > 0.6 * np.linalg.norm(move), (joint, bound)
    # MCP flexion 90 and PIP flexion 100 from the straight finger, whatever the rest curl:
    # the angle between the bones, measured about the axis that turns the bone to the palm.
    for f in FINGERS:
        for joint, chain, published in ((f"{f}_01", ("hand", f"{f}_01", f"{f}_02"), 90),
                                        (f"{f}_02", (f"{f}_01", f"{f}_02", f"{f}_03"), 100)):
            pose, _ = pose_at_bound(mh, table, joint + s, 0, "hi")
            points = posed_points(mh, rest, pose)[0]
            i = [names.index(c + s) for c in chain]
            normal = np.cross(bone(zero_joints, i[0], i[1]), palm)
            angle = hinge_angle(points, names, *(c + s for c in chain),
                                normal / np.linalg.norm(normal))
            assert abs(angle - published) < 3.0, (joint, angle)
    # The thumb's MCP and IP flexion bring its tip towards the little finger's knuckle.
    pinky = zero_joints[names.index("pinky_01" + s)]
    tip = ("tip", "thumb_03" + s, bone(zero_joints, names.index("thumb_02" + s),
                                       names.index("thumb_03" + s)))
    start = np.linalg.norm(point_of(mh, zero_joints, zero_vertices, tip) - pinky)
    for joint in ("thumb_02", "thumb_03"):
        pose, _ = pose_at_bound(mh, table, joint + s, 0, "hi")
        joints, vertices = posed_points(mh, rest, pose)
        assert np.linalg.norm(point_of(mh, joints, vertices, tip) - pinky) < start - 0.005
    # Wrist: flexion 80, extension 70, radial deviation 20, ulnar 30 (the rest is neutral).
    j = names.index("hand" + s)
    assert np.allclose(np.degrees([table[0][j, 0], table[1][j, 0], table[0][j, 2],
                                   table[1][j, 2]]), [-70, 80, -30, 20])
    # Radial deviation (spread > 0) turns the hand towards the thumb's side, ulnar away.
    h, t = (zero_joints[names.index(n + s)] for n in ("hand", "thumb_01"))
    axis = bone(zero_joints, names.index("hand" + s), names.index("middle_01" + s))
    thumb_side = (t - h) - ((t - h) @ axis) * axis
    for bound, sign in (("hi", 1.0), ("lo", -1.0)):
        pose, _ = pose_at_bound(mh, table, "hand" + s, 2, bound)
        move = (posed_points(mh, rest, pose)[0] - zero_joints)[names.index("middle_03" + s)]
        assert sign * (move @ thumb_side) > 0


def test_left_and_right_share_ranges_as_mirror_images(mh, rest):
    """On a mirror-symmetric rest skeleton, equal components on a left and a right joint give
    mirrored bodies."""
    names = list(mh.joint_names)
    swap = [names.index(n[:-2] + ("_r" if n.endswith("_l") else "_l"))
            if n.endswith(("_l", "_r")) else i for i, n in enumerate(names)]
    sym = (rest + rest[swap] * MIRROR) / 2
    _, _, frames = makehuman_limits(names, sym)
    rng = np.random.default_rng(5)
    for name in RANGES_DEG:
        if not name.endswith("_l"):
            continue
        c = rng.normal(scale=0.4, size=3)
        left, right = np.zeros((len(names), 3)), np.zeros((len(names), 3))
        left[names.index(name)] = frames[names.index(name)] @ c
        right[names.index(name[:-2] + "_r")] = frames[names.index(name[:-2] + "_r")] @ c

        def joints(pose):
            rot = np.stack([rodrigues(r) for r in pose])
            return np.stack([g[:3, 3] for g in world_transforms(rot, sym, mh.parents)])

        np.testing.assert_allclose(joints(right)[swap] * MIRROR, joints(left), atol=1e-12)


# IK under the limits ---------------------------------------------------------------------

def human_skeleton(mh, rest, table, free_names=None, stiffness=None):
    free = np.ones(mh.num_joints, dtype=bool)
    if free_names is not None:
        free[:] = False
        free[[mh.joint_names.index(n) for n in free_names]] = True
    return Skeleton(mh.parents, mh.levels, rest, free, *table,
                    default_stiffness(mh.joint_names) if stiffness is None else stiffness)


def within(skeleton, pose, slack=1e-9):
    c = skeleton.components(pose)
    return np.all(c >= skeleton.lower - slack) & np.all(c <= skeleton.upper + slack)


@pytest.mark.parametrize("solver", ["lm", "ccd"])
def test_knee_and_elbow_do_not_bend_the_wrong_way(mh, rest, table, solver):
    names = mh.joint_names
    cases = [  # effector, the hinge alone or the whole limb free, target offset from rest
        ("foot_l", ["calf_l"], [0.0, 0.15, 0.3]),
        ("foot_r", ["thigh_r", "calf_r", "foot_r"], [0.0, 0.1, 0.35]),
        ("hand_l", ["lowerarm_l"], [0.15, -0.15, -0.15]),
        ("hand_r", ["lowerarm_r"], [-0.15, -0.15, -0.15]),
    ]
    lower, upper, _ = table
    for effector, free, offset in cases:
        sk = human_skeleton(mh, rest, table, free)
        e = names.index(effector)
        goal = rest[e] + offset
        result = solve(sk, Targets.at_joints([e], [goal], rest), None,
                       IKOptions(solver=solver, max_iterations=200))
        assert within(sk, result.pose)
        hinge = names.index(free[1] if len(free) == 3 else free[0])
        flex = sk.components(result.pose)[hinge, 0]
        assert lower[hinge, 0] - 1e-9 <= flex <= upper[hinge, 0] + 1e-9
        if len(free) == 1:
            assert not result.converged and result.errors[0] > 0.05


def test_finger_targets_keep_every_finger_joint_in_range(mh, rest, table):
    names = mh.joint_names
    fingers = [n for n in names if n.startswith(("thumb", *FINGERS))]
    hand_l, hand_r = names.index("hand_l"), names.index("hand_r")
    sk = human_skeleton(mh, rest, table, fingers)
    tips = [names.index(f"{f}_03_{s}") for f in ("thumb", *FINGERS) for s in "lr"]
    rng = np.random.default_rng(3)
    for _ in range(4):
        goal = rest[tips] + rng.normal(scale=0.04, size=(len(tips), 3))
        result = solve(sk, Targets.at_joints(tips, goal, rest), None, IKOptions(max_iterations=60))
        assert within(sk, result.pose)
        assert np.all(result.pose[[hand_l, hand_r]] == 0)
        c = sk.components(result.pose)[[names.index(n) for n in fingers]]
        assert np.any(np.isclose(c, sk.lower[[names.index(n) for n in fingers]]) |
                      np.isclose(c, sk.upper[[names.index(n) for n in fingers]]))  # bound hit


def trunk_turn(mh, pose):
    return sum(np.degrees(np.linalg.norm(pose[mh.joint_names.index(n)])) for n in TRUNK)


def test_reach_in_front_of_the_shoulder_moves_the_arm_not_the_trunk(mh, rest):
    shoulder = rest[mh.joint_names.index("upperarm_l")]
    ik = {"targets": {"hand_l": (shoulder + [0.0, 0.0, 0.20]).tolist()}, "limits": "human"}
    natural = parse_ik(ik, mh)
    assert natural.limits == "human"
    person = natural.solve()
    plain = parse_ik({**ik, "stiffness": "none"}, mh).solve()
    assert person.converged and plain.converged
    # Root, pelvis and the three spine joints, all summed: far under 15 degrees with the
    # default stiffness (about 6); without it the trunk leans about 30.
    assert trunk_turn(mh, person.pose) < 15 < trunk_turn(mh, plain.pose)
    assert within(natural.skeleton, person.pose)
    elbow = natural.skeleton.components(person.pose)[mh.joint_names.index("lowerarm_l"), 0]
    assert np.degrees(elbow) > 30  # the elbow bends to bring the hand in


def test_stiffness_changes_the_solution_and_a_scalar_is_uniform(mh, rest):
    shoulder = rest[mh.joint_names.index("upperarm_l")]
    ik = {"targets": {"hand_l": (shoulder + [0.05, -0.05, 0.25]).tolist()}, "limits": "human"}
    default, none, uniform, local = (
        parse_ik({**ik, **extra}, mh) for extra in
        ({}, {"stiffness": "none"}, {"stiffness": 3}, {"stiffness": {"spine_01": 1000,
                                                                     "upperarm_l": 0.5}}))
    np.testing.assert_array_equal(none.skeleton.stiffness, 1.0)
    np.testing.assert_array_equal(uniform.skeleton.stiffness, 3.0)
    idx = mh.joint_names.index
    assert local.skeleton.stiffness[idx("spine_01")] == 1000
    assert local.skeleton.stiffness[idx("upperarm_l")] == 0.5
    assert local.skeleton.stiffness[idx("spine_02")] == default.skeleton.stiffness[idx("spine_02")]
    reset = parse_ik({**ik, "stiffness": {"default": 2, "spine_01": 5}}, mh).skeleton.stiffness
    assert reset[idx("spine_01")] == 5 and np.all(np.delete(reset, idx("spine_01")) == 2)
    a, b = default.solve(), none.solve()
    assert a.converged and b.converged and np.max(np.abs(a.pose - b.pose)) > 0.05
    spine = idx("spine_01")
    assert np.linalg.norm(local.solve().pose[spine]) < np.linalg.norm(a.pose[spine])


def test_jacobian_in_stiffness_coordinates_matches_central_differences(mh, rest, table):
    rng = np.random.default_rng(0)
    stiffness = rng.uniform(0.2, 50.0, mh.num_joints)
    sk = human_skeleton(mh, rest, table, stiffness=stiffness)
    coords = Coordinates.of(sk)
    assert not coords.plain
    effectors = [mh.joint_names.index(n) for n in ("hand_l", "index_03_r", "foot_l", "head")]
    targets = Targets.at_joints(effectors, np.zeros((4, 3)), rest)
    pose = rng.normal(scale=0.3, size=(mh.num_joints, 3))
    y = coords.from_pose(pose)
    np.testing.assert_allclose(coords.to_pose(y, np.zeros_like(pose)), pose, atol=1e-14)
    from posecli.ik.core import effector_jacobian

    analytic = coords.jacobian(effector_jacobian(pose, sk, targets)[1])
    h = 1e-6
    numeric = np.zeros_like(analytic)
    for k in range(y.size):
        plus, minus = y.copy(), y.copy()
        plus[k] += h
        minus[k] -= h
        numeric[:, k] = (effector_positions(coords.to_pose(plus, pose), sk, targets)
                         - effector_positions(coords.to_pose(minus, pose), sk, targets)
                         ).ravel() / (2 * h)
    assert np.max(np.abs(analytic - numeric)) < 1e-7
    # The box in y is the limits' box: clipping y is clipping the components.
    lo, hi = coords.lower.reshape(-1, 3), coords.upper.reshape(-1, 3)
    np.testing.assert_allclose(lo / np.sqrt(stiffness)[:, None], sk.lower[coords.free])
    assert np.all(np.isinf(hi[:2]))


def test_stiffness_is_checked_at_the_skeleton():
    with pytest.raises(PosecliError, match="stiffness: expected 2 finite numbers > 0"):
        Skeleton(np.array([-1, 0]), (np.array([0]), np.array([1])), np.zeros((2, 3)),
                 np.ones(2, bool), np.full((2, 3), -np.inf), np.full((2, 3), np.inf),
                 None, np.array([1.0, 0.0]))


BAD_STIFFNESS = [
    (-1, "ik.stiffness: expected a number > 0, found -1"),
    (0, "ik.stiffness: expected a number > 0, found 0"),
    (float("nan"), "ik.stiffness: expected a finite number, found nan"),
    ("stiff", "ik.stiffness: expected a number > 0, none or a mapping joint -> number, found "
              "the string 'stiff'"),
    ([1, 2], "ik.stiffness: expected a number, found a list of 2"),
    ({"spine_01": -2}, "ik.stiffness.spine_01: expected a number > 0, found -2"),
    ({"spine_01": "x"}, "ik.stiffness.spine_01: expected a number, found the string 'x'"),
    ({"spine_01": float("inf")}, "ik.stiffness.spine_01: expected a finite number"),
    ({"spine01": 3}, "ik.stiffness.spine01: unknown joint 'spine01' for model 'makehuman'; did "
                     "you mean spine_01"),
    ({"default": True}, "ik.stiffness.default: expected a number, found the boolean True"),
]


@pytest.mark.parametrize(("value", "message"), BAD_STIFFNESS)
def test_bad_stiffness_names_the_key(mh, value, message):
    with pytest.raises(PosecliError) as err:
        parse_ik({"targets": {"hand_l": [0.2, 1.3, 0.3]}, "stiffness": value}, mh)
    assert message in str(err.value) and "\n" not in str(err.value)


def test_human_limits_default_on_makehuman_and_reach_the_cli(runner, tmp_path):
    spec = tmp_path / "reach.yaml"
    spec.write_text("ik:\n  targets: {hand_l: [0.17, 1.32, 0.22]}\n  stiffness: {spine_01: 20}\n")
    out = tmp_path / "reach.obj"
    result = runner.invoke(cli, ["pose", "makehuman", str(spec), "-o", str(out)])
    assert result.exit_code == 0, result.output
    assert "limits human: all targets within" in result.stderr and out.stat().st_size > 0
    spec.write_text("ik:\n  targets: {hand_l: [0.17, 1.32, 0.22]}\n  stiffness: {spine_01: -1}\n")
    bad = tmp_path / "bad.obj"
    proc = subprocess.run([sys.executable, "-m", "posecli", "pose", "makehuman", str(spec), "-o",
                           str(bad)], capture_output=True, text=True, check=False)
    assert proc.returncode == 1 and not bad.exists()
    lines = proc.stderr.strip().splitlines()
    assert lines == [f"posecli: error: {spec}: ik.stiffness.spine_01: expected a number > 0, "
                     "found -1"]


def test_clip_keeps_an_in_range_framed_pose(mh, rest, table):
    """Components drawn strictly inside every framed joint's box: ``r = B c`` is in range, so
    clipping must give ``r`` back (a clip in the wrong frame turns it)."""
    sk = human_skeleton(mh, rest, table)
    assert np.count_nonzero(sk.framed) > 20
    rng = np.random.default_rng(21)
    lo = np.where(np.isfinite(sk.lower), sk.lower, -1.0)
    hi = np.where(np.isfinite(sk.upper), sk.upper, 1.0)
    c = lo + (hi - lo) * rng.uniform(0.1, 0.9, lo.shape)
    r = np.einsum("jab,jb->ja", sk.frames, c)  # r[j] = B_j c[j]
    np.testing.assert_allclose(sk.components(r), c, atol=1e-12)
    np.testing.assert_allclose(sk.clip(r), r, atol=1e-12)
    outside = r.copy()
    j = mh.joint_names.index("lowerarm_r")
    outside[j] = sk.frames[j] @ [sk.upper[j, 0] + 0.3, 0.0, 0.0]
    np.testing.assert_allclose(sk.clip(outside)[j], sk.frames[j] @ [sk.upper[j, 0], 0.0, 0.0],
                               atol=1e-12)


@pytest.mark.parametrize("solver", ["lm", "ccd"])
def test_a_bent_right_elbow_stays_bent_while_the_left_hand_reaches(mh, rest, solver):
    """The start bends the right elbow 60 degrees on its hinge; a target for the left hand
    does not concern the right arm, so the elbow comes back at 60 degrees, 0 and 0."""
    shoulder = rest[mh.joint_names.index("upperarm_l")]
    problem = parse_ik({"targets": {"hand_l": (shoulder + [0.05, -0.1, 0.25]).tolist()},
                        "limits": "human", "solver": solver}, mh)
    j = mh.joint_names.index("lowerarm_r")
    pose0 = np.zeros((mh.num_joints, 3))
    pose0[j] = problem.skeleton.frames[j] @ [np.radians(60.0), 0.0, 0.0]
    result = problem.solve(pose0)
    assert result.converged
    np.testing.assert_allclose(np.degrees(problem.skeleton.components(result.pose)[j]),
                               [60.0, 0.0, 0.0], atol=1e-9)
