"""Planted feet (posecli.motion.planting): legs of two bones bent by hand-worked amounts, the
hold's weights as literals, the body brought down between two held legs, and the switch on
the command line."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from posecli.kernels.kinematics import tree_levels
from posecli.kernels.rotations import rotvec_to_matrix
from posecli.motion.planting import FREE, MOST, NEAR, SLACK, holding, plant_feet, sole_heights

# a pelvis and two legs of 0.4 m bones (thigh, shin) and a foot whose sole is a point 5 cm
# under the ankle; the pelvis is the root at y = 1, the hips 0.1 under it and 0.1 aside
REST = np.array([[0.0, 1.0, 0.0],
                 [0.1, 0.9, 0.0], [0.1, 0.5, 0.0], [0.1, 0.1, 0.0],
                 [-0.1, 0.9, 0.0], [-0.1, 0.5, 0.0], [-0.1, 0.1, 0.0]])
PARENTS = np.array([-1, 0, 1, 2, 0, 4, 5])
LEVELS = tree_levels(PARENTS)
LEGS = np.array([[1, 2, 3], [4, 5, 6]])
SOLES = [(np.array([[foot]]), np.ones((1, 1)), REST[[foot]] - [0.0, 0.05, 0.0])
         for foot in (3, 6)]
TREE = (REST, PARENTS, LEVELS)


def bent(*thetas):
    """Local rotations with each leg's thigh turned forward by theta (degrees) about +X and
    its knee back by 2 theta: the ankle straight under the hip, 0.8 cos(theta) under it, the
    foot turned by -theta."""
    local = np.broadcast_to(np.eye(3), (1, 7, 3, 3)).copy()
    for (thigh, shin, _), t in zip(LEGS, thetas, strict=True):
        local[0, thigh] = rotvec_to_matrix(np.array([np.radians(t), 0.0, 0.0]))
        local[0, shin] = rotvec_to_matrix(np.array([-2.0 * np.radians(t), 0.0, 0.0]))
    return local


def from_vertical(local, root, bone):
    """Degrees between a leg bone (thigh 0, shin 1 of the first leg) and straight down."""
    from posecli.kernels.kinematics import forward_kinematics

    _, pos = forward_kinematics(local, REST, PARENTS, LEVELS)
    a, b = [(1, 2), (2, 3)][bone]
    d = pos[0, b] - pos[0, a]
    return np.degrees(np.arccos(-d[1] / np.linalg.norm(d)))


ROOT = np.array([[0.0, 1.0, 0.0]])


def test_holding_weights_by_hand():
    # 1 up to 5 mm, 0 from 30 mm, smoothstep between: at 10 mm x = 0.8, 0.64 (3 - 1.6)
    got = holding(np.array([-0.01, 0.0, 0.005, 0.01, 0.0175, 0.03, 0.2]))
    np.testing.assert_allclose(got, [1.0, 1.0, 1.0, 0.896, 0.5, 0.0, 0.0], atol=1e-12)


def test_a_bent_leg_stretches_its_sole_down_to_its_height():
    # knee at 30 degrees: the ankle at 0.9 - 0.8 cos 30 = 0.207180, the sole 0.05 cos 30
    # under it (the foot tips by -30): 0.163879. Wanted at 0.15 and held fully, it goes to
    # 0.15 + SLACK = 0.152: the ankle to 0.195301, the thighs at arccos(0.704699 / 0.8)
    local = bent(30.0, 30.0)
    sole = 0.9 - 0.8 * np.cos(np.radians(30)) - 0.05 * np.cos(np.radians(30))
    np.testing.assert_allclose(sole_heights(local, ROOT, *TREE, SOLES)[0], [sole, sole],
                               atol=1e-12)
    wanted, hold = np.array([[0.15, sole]]), np.array([[1.0, 0.0]])
    out, root = plant_feet(local, ROOT, *TREE, LEGS, SOLES, wanted, hold, move_body=False)
    np.testing.assert_array_equal(root, ROOT)
    np.testing.assert_allclose(sole_heights(out, root, *TREE, SOLES)[0], [0.152, sole],
                               atol=1e-9)
    ankle = 0.152 + 0.05 * np.cos(np.radians(30))
    theta = np.degrees(np.arccos((0.9 - ankle) / 0.8))
    assert 28.0 < theta < 28.5
    np.testing.assert_allclose(from_vertical(out, root, 0), theta, atol=1e-7)
    np.testing.assert_allclose(from_vertical(out, root, 1), theta, atol=1e-7)
    # the foot keeps its world rotation (-30 about +X), the other leg is untouched
    from posecli.kernels.kinematics import forward_kinematics

    world, pos = forward_kinematics(out, REST, PARENTS, LEVELS)
    np.testing.assert_allclose(world[0, 3], rotvec_to_matrix(np.array([-np.pi / 6, 0, 0])),
                               atol=1e-12)
    np.testing.assert_allclose(pos[0, 3, [0, 2]], [0.1, 0.0], atol=1e-12)
    np.testing.assert_array_equal(out[:, 4:], local[:, 4:])


def test_the_bones_turn_by_at_most_8_degrees():
    # wanted 11 cm lower: the thigh and shin would turn by more than MOST, so they stop at
    # 30 - 8 = 22 degrees from straight down, the sole at 0.9 - 0.8 cos 22 - 0.05 cos 30
    assert np.isclose(np.degrees(MOST), 8.0)
    local = bent(30.0, 30.0)
    out, _ = plant_feet(local, ROOT, *TREE, LEGS, SOLES, np.array([[0.05, 0.2]]),
                        np.array([[1.0, 0.0]]), move_body=False)
    np.testing.assert_allclose(from_vertical(out, ROOT, 0), 22.0, atol=1e-2)
    np.testing.assert_allclose(from_vertical(out, ROOT, 1), 22.0, atol=1e-2)
    want = 0.9 - 0.8 * np.cos(np.radians(22)) - 0.05 * np.cos(np.radians(30))
    assert abs(sole_heights(out, ROOT, *TREE, SOLES)[0, 0] - want) < 2e-4


def test_two_held_legs_share_the_difference_through_the_body():
    # both legs bent 30 degrees and held; the first sole wanted 2 cm under where it is, the
    # second where it is: the first moves 2 cm - SLACK = 18 mm, the body goes down half of
    # it (9 mm), the first leg stretches 9 mm and the second bends 9 mm
    local = bent(30.0, 30.0)
    h = sole_heights(local, ROOT, *TREE, SOLES)[0]
    wanted = np.array([[h[0] - 0.02, h[1]]])
    out, root = plant_feet(local, ROOT, *TREE, LEGS, SOLES, wanted, np.ones((1, 2)))
    np.testing.assert_allclose(root, [[0.0, 1.0 - 0.009, 0.0]], atol=1e-12)
    np.testing.assert_allclose(sole_heights(out, root, *TREE, SOLES)[0],
                               [h[0] - 0.018, h[1]], atol=1e-9)


def test_a_straight_leg_brings_the_move_body():
    # the first leg straight (it cannot stretch), its sole wanted 1 cm lower; the second
    # bent 30 degrees and free: the body goes down 1 cm - SLACK = 8 mm, the second leg bends
    # to keep its sole where it was, the first's reaches its goal
    local = bent(0.0, 30.0)
    h = sole_heights(local, ROOT, *TREE, SOLES)[0]
    np.testing.assert_allclose(h[0], 0.05, atol=1e-12)
    out, root = plant_feet(local, ROOT, *TREE, LEGS, SOLES, np.array([[0.04, 0.0]]),
                           np.array([[1.0, 0.0]]))
    np.testing.assert_allclose(root, [[0.0, 1.0 - 0.008, 0.0]], atol=1e-9)
    np.testing.assert_allclose(sole_heights(out, root, *TREE, SOLES)[0], [0.042, h[1]],
                               atol=1e-9)
    # and without move_body it stays where it is
    out, root = plant_feet(local, ROOT, *TREE, LEGS, SOLES, np.array([[0.04, 0.0]]),
                           np.array([[1.0, 0.0]]), move_body=False)
    np.testing.assert_array_equal(root, ROOT)
    np.testing.assert_allclose(sole_heights(out, root, *TREE, SOLES)[0], h, atol=1e-9)


@pytest.mark.parametrize("wanted, hold", [
    ([[0.0, 0.0]], [[0.0, 0.0]]),  # free: nothing held
    ("slack", [[1.0, 1.0]]),  # held, and within the slack of where they are
])
def test_nothing_moves_where_nothing_is_asked(wanted, hold):
    local = bent(20.0, 35.0)
    h = sole_heights(local, ROOT, *TREE, SOLES)
    if wanted == "slack":
        wanted = h + np.array([[SLACK, -SLACK]]) * 0.99
    out, root = plant_feet(local, ROOT, *TREE, LEGS, SOLES, np.asarray(wanted),
                           np.asarray(hold))
    np.testing.assert_array_equal(out, local)
    np.testing.assert_array_equal(root, ROOT)


def test_a_sole_is_never_left_under_the_floor():
    # a free sole 1 mm under y = 0 (within the slack of a wanted 0) comes up onto it
    local = bent(30.0, 30.0)
    h = sole_heights(local, ROOT, *TREE, SOLES)[0]
    root = ROOT - [0.0, h[0] + 0.001, 0.0]
    out, root = plant_feet(local, root, *TREE, LEGS, SOLES, np.zeros((1, 2)),
                           np.zeros((1, 2)), move_body=False)
    np.testing.assert_allclose(sole_heights(out, root, *TREE, SOLES)[0], [0.0, 0.0],
                               atol=1e-9)


def test_cli_no_plant_keeps_the_bones_exact(tmp_path):
    # --no-plant reaches the retarget from the command line; the default plants the feet
    from click.testing import CliRunner

    from posecli.cli import cli
    from posecli.readers import load_model
    from posecli.readers.amass import read_motion
    from posecli.run.inputs import Retarget, read_input

    walk = str(Path(__file__).parent / "data" / "cmu_131_01_walk.bvh")
    model = load_model("makehuman", dtype=np.float64)
    runner = CliRunner()
    got = {}
    for flag in ("--plant", "--no-plant"):
        motion = tmp_path / f"{flag}.npz"
        result = runner.invoke(cli, ["pose", "makehuman", walk, "-o", str(tmp_path / "w.glb"),
                                     "--frames", "0:40", "--save-motion", str(motion),
                                     "--dtype", "float64", flag])
        assert result.exit_code == 0, result.output
        got[flag] = read_motion(motion, model).rotations
    want = read_input(walk, model, frames=slice(0, 40), retarget=Retarget(plant=False)).seq
    np.testing.assert_allclose(got["--no-plant"], want.rotations, atol=1e-9)
    assert np.abs(got["--plant"] - want.rotations).max() > 1e-3
    # on a pose spec (no retarget) the switch is an error of one line, exit 1
    wave = str(Path(__file__).parent.parent / "configs" / "wave.yaml")
    result = runner.invoke(cli, ["pose", "tiny", wave, "-o",
                                 str(tmp_path / "x.obj"), "--no-plant"])
    assert result.exit_code == 1 and "--no-plant" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1 and not (tmp_path / "x.obj").exists()


def test_the_ankle_moves_straight_down():
    # a leg reaching forward (thigh 40 degrees forward, knee 20 back): its sole lowered by
    # 6 mm - SLACK keeps the ankle over the same point of the floor
    from posecli.kernels.kinematics import forward_kinematics

    local = bent(0.0, 30.0)
    local[0, 1] = rotvec_to_matrix(np.array([np.radians(40.0), 0.0, 0.0]))
    local[0, 2] = rotvec_to_matrix(np.array([-np.radians(20.0), 0.0, 0.0]))
    h = sole_heights(local, ROOT, *TREE, SOLES)[0]
    out, root = plant_feet(local, ROOT, *TREE, LEGS, SOLES, np.array([[h[0] - 0.006, h[1]]]),
                           np.array([[1.0, 0.0]]), move_body=False)
    np.testing.assert_allclose(sole_heights(out, root, *TREE, SOLES)[0],
                               [h[0] - 0.004, h[1]], atol=1e-9)
    before = forward_kinematics(local, REST, PARENTS, LEVELS)[1][0, 3]
    after = forward_kinematics(out, REST, PARENTS, LEVELS)[1][0, 3]
    np.testing.assert_allclose(after - before, [0.0, -0.004, 0.0], atol=1e-9)


def test_the_body_stays_where_going_down_would_sink_a_held_sole():
    # both legs straight and held, the first sole wanted 1 cm lower: the body goes down half
    # of 1 cm - SLACK (4 mm) and the second leg bends up 4 mm (5.7 degrees); going down the
    # other 4 mm would take it 8.1 degrees, more than it may turn, its sole would sink, so the
    # body stays there and the first sole 4 mm over its goal
    local = bent(0.0, 0.0)
    h = sole_heights(local, ROOT, *TREE, SOLES)[0]
    out, root = plant_feet(local, ROOT, *TREE, LEGS, SOLES, np.array([[h[0] - 0.01, h[1]]]),
                           np.ones((1, 2)))
    np.testing.assert_allclose(root, [[0.0, 1.0 - 0.004, 0.0]], atol=1e-12)
    np.testing.assert_allclose(sole_heights(out, root, *TREE, SOLES)[0],
                               [h[0] - 0.004, h[1]], atol=1e-9)


RAISE = 0.02
RAISED = slice(0, 16)


def test_legs_stretch_back_down_after_the_body_is_raised(monkeypatch):
    # the body raised 2 cm in the CMU walk's first 16 frames (as for a hand on the floor;
    # the planting already bends the legs by up to 8 degrees in frames 10 to 14): the root
    # stays raised, the planted feet stretch back down towards the floor, no thigh or shin
    # further than 8 degrees from the source's; the frames after are as they were
    import posecli.run.inputs as inputs
    from posecli.readers import load_model
    from posecli.readers.bvh import read_bvh
    from posecli.run.inputs import Retarget, retarget_onto

    walk = read_bvh(str(Path(__file__).parent / "data" / "cmu_131_01_walk.bvh"))
    model = load_model("makehuman", dtype=np.float64)
    base, report = retarget_onto(walk, model, Retarget(), "walk")
    assert not any(line.startswith("floor:") for line in report)
    calls = []
    real = inputs._above_floor

    def raised(*args):
        root, line = real(*args)
        calls.append(1)
        if len(calls) == 1:
            root = root.copy()
            root[RAISED, 1] += RAISE
            return root, "floor: 10 frames raised"
        return root, line

    monkeypatch.setattr(inputs, "_above_floor", raised)
    seq, _ = retarget_onto(walk, model, Retarget(), "walk")
    assert len(calls) == 2
    np.testing.assert_allclose(seq.transl[RAISED], base.transl[RAISED] + [0.0, RAISE, 0.0],
                               atol=1e-12)
    np.testing.assert_array_equal(seq.rotations[16:], base.rotations[16:])
    feet = np.flatnonzero((np.asarray(model.weights)[:, [model.joint_names.index(n) for n in
                           ("foot_l", "foot_r", "ball_l", "ball_r")]] > 0).any(axis=1))

    def lowest_foot(s):
        out = model.forward(s.rotations[RAISED], s.betas[RAISED], s.transl[RAISED], skinning="lbs")
        return np.asarray(out.vertices)[:, feet, 1].min(axis=1)

    before, after = lowest_foot(base), lowest_foot(seq)
    down = before < 1e-3  # frames where a foot stood on the floor
    assert down.sum() >= 5
    # back down by as much as 8 degrees of thigh and shin take them (a leg near straight, as
    # in a stance, cannot stretch): at least 6 mm in most of those frames
    assert np.all(after[down] <= before[down] + RAISE + 5e-4), after[down] - before[down]
    assert np.sum(after[down] <= before[down] + RAISE - 0.006) >= 5, after[down] - before[down]
    assert not np.allclose(seq.rotations[RAISED], base.rotations[RAISED])
    # the thighs and shins still within 8 degrees of the source's directions in all
    exact, _ = retarget_onto(walk, model, Retarget(plant=False), "walk")
    legs = [[model.joint_names.index(f"{p}_{s}") for p in ("thigh", "calf", "foot")]
            for s in "lr"]
    tree = (model.J_template.astype(np.float64), model.parents, model.levels)
    from posecli.motion.planting import _directions

    turned = np.degrees(np.arccos(np.clip(np.sum(
        _directions(seq.rotations[RAISED], tree, legs) * _directions(exact.rotations[RAISED], tree,
                                                                  legs), axis=-1), -1, 1)))
    assert turned.max() <= 8.0 + 1e-6 and turned.max() > 1.0, turned.max()


def test_the_turn_is_counted_from_the_reference_pose():
    # the legs bent 30 degrees, the pose the bones followed 24: lowering the sole a long way
    # turns them through 24 on to 24 - 8 = 16 degrees from straight down (from 30 alone they
    # would stop at 22)
    out, _ = plant_feet(bent(30.0, 30.0), ROOT, *TREE, LEGS, SOLES, np.array([[0.0, 0.5]]),
                        np.array([[1.0, 0.0]]), move_body=False, reference=bent(24.0, 24.0))
    np.testing.assert_allclose(from_vertical(out, ROOT, 0), 16.0, atol=1e-2)
    np.testing.assert_allclose(from_vertical(out, ROOT, 1), 16.0, atol=1e-2)


def test_a_leg_that_cannot_bend_up_so_far_lifts_the_body():
    # the first leg bent 30 degrees, its sole wanted 4 cm lower, the second straight and held
    # where it is: half way would take the body down 19 mm and the second knee up 19 mm, 12.8
    # degrees; it bends 8 (0.8 (1 - cos 8) = 7.79 mm up), so the body goes down only that far
    # and the first leg stretches the rest (38 - 7.79 mm, to 25.4 degrees)
    local = bent(30.0, 0.0)
    h = sole_heights(local, ROOT, *TREE, SOLES)[0]
    out, root = plant_feet(local, ROOT, *TREE, LEGS, SOLES, np.array([[h[0] - 0.04, h[1]]]),
                           np.ones((1, 2)))
    up = 0.8 * (1.0 - np.cos(np.radians(8.0)))
    np.testing.assert_allclose(root[0, 1], 1.0 - up, atol=1e-5)
    np.testing.assert_allclose(sole_heights(out, root, *TREE, SOLES)[0],
                               [h[0] - 0.038, h[1]], atol=1e-5)
    theta = np.degrees(np.arccos((0.8 * np.cos(np.radians(30)) + 0.038 - up) / 0.8))
    np.testing.assert_allclose(from_vertical(out, root, 0), theta, atol=1e-2)


def test_a_knee_is_not_stretched_straighter_than_3_degrees():
    # thigh and shin 5 degrees off straight down (the knee bent 10), the sole wanted a long
    # way lower: the leg stretches until the knee is bent 3 degrees, each bone 1.5 off
    local = bent(5.0, 5.0)
    out, _ = plant_feet(local, ROOT, *TREE, LEGS, SOLES, np.array([[0.0, 0.5]]),
                        np.array([[1.0, 0.0]]), move_body=False)
    np.testing.assert_allclose(from_vertical(out, ROOT, 0), 1.5, atol=1e-6)
    np.testing.assert_allclose(from_vertical(out, ROOT, 1), 1.5, atol=1e-6)


def test_the_sole_s_pose_correctives_are_planted_with_it():
    # the sole point also moves 2 cm times (R_shin[1, 1] - 1) along the foot's own y (a pose
    # corrective of the shin's local rotation): at 30 degrees R_shin[1, 1] = cos 60 = 0.5,
    # the sole 0.9 - 0.8 cos 30 - 0.06 cos 30 = 0.155218 high; held by half towards 0.15 it
    # goes half way to 0.15 + SLACK, that counted by hand from the posed joints
    from posecli.kernels.kinematics import forward_kinematics

    correctives = np.zeros((1, 3, 9 * 6))
    correctives[0, 1, 9 * (2 - 1) + 4] = 0.02  # joint 2 (the first shin), entry [1, 1]
    soles = [(*SOLES[0], correctives), SOLES[1]]
    local = bent(30.0, 30.0)
    out, root = plant_feet(local, ROOT, *TREE, LEGS, soles, np.array([[0.15, 0.5]]),
                           np.array([[0.5, 0.0]]), move_body=False)
    before = 0.9 - 0.86 * np.cos(np.radians(30))
    world, pos = forward_kinematics(out, REST, PARENTS, LEVELS)
    offset = np.array([0.0, -0.05 + 0.02 * (out[0, 2, 1, 1] - 1.0), 0.0])
    sole = pos[0, 3] + world[0, 3] @ offset
    np.testing.assert_allclose(sole[1], 0.5 * before + 0.5 * (0.15 + SLACK),
                               atol=1e-6)  # three passes
    assert abs(out[0, 2, 1, 1] - 1.0) > 0.3  # the corrective is a centimetre here


def test_a_source_foot_within_5_mm_of_its_floor_is_wanted_on_it(monkeypatch):
    # the CMU walk: where a leg is held fully (its source foot within NEAR of its floor) its
    # sole is wanted at y = 0; where it is held in part, NEAR under the source's scaled height
    # (that height read back from the hold's smoothstep)
    import posecli.motion.planting as planting
    from posecli.readers import load_model
    from posecli.readers.bvh import read_bvh
    from posecli.run.inputs import Retarget, retarget_onto

    calls = []
    real = planting.plant_feet

    def spy(*args, **kwargs):
        calls.append((args[7], args[8]))
        return real(*args, **kwargs)

    monkeypatch.setattr(planting, "plant_feet", spy)
    walk = read_bvh(str(Path(__file__).parent / "data" / "cmu_131_01_walk.bvh"))
    retarget_onto(walk, load_model("makehuman", dtype=np.float64), Retarget(), "walk")
    wanted, hold = calls[0]
    full, part = hold == 1.0, (hold > 0.0) & (hold < 1.0)
    assert full.sum() > 50 and part.sum() > 10
    np.testing.assert_array_equal(wanted[full], 0.0)
    # x^2 (3 - 2 x) = hold, x = (FREE - h) / (FREE - NEAR)
    x = np.array([min(np.roots([-2.0, 3.0, 0.0, -w]), key=lambda r: abs(r - 0.5)).real
                  for w in hold[part]])
    height = FREE - x * (FREE - NEAR)
    np.testing.assert_allclose(wanted[part], np.maximum(height - NEAR, 0.0), atol=1e-9)
