"""The retargeted body stands on the floor y = 0: no vertex of the skinned mesh below it by
more than 5 mm in any frame, with every skinning method, and touching it (within 5 mm) where
the source's feet are lowest."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from posecli.motion.skeleton import SkeletonMotion
from posecli.readers import load_model
from posecli.readers.bvh import read_bvh
from posecli.run.inputs import Retarget, read_input, retarget_onto

DATA = Path(__file__).resolve().parent / "data"
CLIPS = [DATA / "cmu_131_01_walk.bvh", DATA / "cmu_131_03_hop.bvh"]
MM5 = 0.005


@pytest.fixture(scope="module")
def makehuman():
    return load_model("makehuman", dtype=np.float64)


def lowest_vertex(model, seq, method):
    """(F,) the lowest vertex of the skinned mesh in each frame, metres."""
    out = model.forward(pose=seq.rotations, betas=seq.betas, transl=seq.transl,
                        skinning=method)
    return out.vertices[..., 1].min(axis=1)


def without_toes(source: SkeletonMotion) -> SkeletonMotion:
    """The same motion, its feet ending at the ankle (the toe joints dropped)."""
    keep = [j for j, n in enumerate(source.names) if "toe" not in n.lower()]
    index = {j: k for k, j in enumerate(keep)}
    parents = np.array([index[source.parents[j]] if source.parents[j] >= 0 else -1
                        for j in keep])
    return SkeletonMotion(tuple(source.names[j] for j in keep), parents, source.offsets[keep],
                          source.rotations[:, keep], source.root_positions, source.fps)


def feet_over_their_floor(source: SkeletonMotion, names) -> np.ndarray:
    """(F,) the source's feet over their floor, a joint at a time: each foot joint's height
    less its rest height over the lowest of them (standing flat), the lowest per frame, less
    the least of that over the clip."""
    pos, rest = source.world()[1], source.rest_joints()
    feet = [source.names.index(n) for n in names]
    base = min(rest[j, 1] for j in feet)
    over = np.array([min(pos[f, j, 1] - (rest[j, 1] - base) for j in feet)
                     for f in range(source.num_frames)])
    return over - over.min()


CMU_FEET = ("LeftAnkle", "LeftToe", "RightAnkle", "RightToe")


@pytest.mark.parametrize("method", ["lbs", "dqs", "cor"])
@pytest.mark.parametrize("clip", CLIPS, ids=lambda p: p.stem)
@pytest.mark.parametrize("name", ["makehuman", "tiny"])  # tiny: an SMPL-named body
def test_no_vertex_below_the_floor_and_the_feet_on_it(name, clip, method, makehuman):
    model = makehuman if name == "makehuman" else load_model("tiny", dtype=np.float64)
    read = read_input(str(clip), model)
    low = lowest_vertex(model, read.seq, method)
    assert low.min() >= -MM5, low.min()
    if method == "lbs":
        # the feet's vertices, pose correctives and all (tiny has them), are blended as the
        # retarget blends them: none below the floor at all
        assert low.min() >= -1e-9, low.min()
    # as high over the floor as the source's feet are over theirs (k = 1.001 here), within
    # 5 mm, and on it (5 mm) in most frames: one foot or the other is down in these clips
    k = float(read.report[0].rsplit("scale ", 1)[1])
    over = feet_over_their_floor(read_bvh(str(clip)), CMU_FEET)
    assert np.all(low <= k * over + MM5), np.max(low - k * over)
    assert np.mean(low <= MM5) > 0.8


@pytest.mark.parametrize("clip", CLIPS, ids=lambda p: p.stem)
@pytest.mark.parametrize("name", ["makehuman", "tiny"])  # tiny: its soles' pose correctives
def test_contacts_do_not_push_the_feet_through_the_floor(name, clip, makehuman):
    # the contacts' solver holds planted feet where the source plants them; where it would
    # leave a sole more than 1 mm under the floor, the body is raised onto it
    model = makehuman if name == "makehuman" else load_model("tiny", dtype=np.float64)
    read = read_input(str(clip), model, retarget=Retarget(contacts=("feet",),
                                                          skinning=model.default_skinning))
    assert any(line.startswith("contacts:") for line in read.report)
    for method in ("lbs", "dqs", "cor"):  # tiny's bulge more: within 5 mm when not asked for
        bound = 0.001 if name == "makehuman" or method == "lbs" else MM5
        assert lowest_vertex(model, read.seq, method).min() >= -bound


@pytest.mark.parametrize("clip", CLIPS, ids=lambda p: p.stem)
def test_feet_ending_at_the_ankle_land_the_sole_on_the_floor(clip, makehuman):
    source = without_toes(read_bvh(str(clip)))
    assert not any("toe" in n.lower() for n in source.names)
    seq, _ = retarget_onto(source, makehuman, Retarget(), clip.name)
    low = lowest_vertex(makehuman, seq, "lbs")
    assert low.min() >= -MM5
    # where the source's ankles are lowest, the target's sole (not its ankle or ball joint)
    # is on the floor
    ankles = [source.names.index(n) for n in ("LeftAnkle", "RightAnkle")]
    frame = int(np.argmin(source.world()[1][:, ankles, 1].min(axis=1)))
    assert abs(low[frame]) <= MM5, low[frame]


def test_a_body_lying_on_the_floor_is_raised_onto_it(makehuman, monkeypatch):
    # the CMU walk's first 20 frames turned to lie face down (a quarter turn about +X) 5 cm
    # over its floor, the knees bent 126 degrees: the feet stand no higher than that, the
    # chest, face, hands and knees lie lower, so the body is raised just enough that they
    # touch the floor, by linear blending and by makehuman's default skinning (cor), which
    # goes 19 mm lower than linear blending at the bent knees; dqs within 5 mm of it.
    # The frames after are left as they were
    bent = lying_face_down()
    # (the legs as the source has them: planting would stretch them back down after the
    # raise; test_planting.py)
    seq, report = retarget_onto(bent, makehuman, Retarget(plant=False), "bent")
    import posecli.run.inputs as inputs

    monkeypatch.setattr(inputs, "_above_floor", lambda *args: (args[5], ""))  # the root
    plain, _ = retarget_onto(bent, makehuman, Retarget(plant=False), "bent")  # not raised
    assert lowest_vertex(makehuman, plain, "lbs")[:20].min() < -0.05
    assert any(line.startswith("floor: ") and "raised" in line for line in report), report
    assert makehuman.default_skinning == "cor"
    for method, bound in (("lbs", 1e-5), ("cor", 1e-5), ("dqs", MM5)):
        low = lowest_vertex(makehuman, seq, method)
        assert low.min() > -bound, (method, low.min())
    # raised in frames that lie low, touching the floor there (by the method that reaches
    # lowest), the root moved up only
    lows = np.min([lowest_vertex(makehuman, seq, m) for m in ("lbs", "cor")], 0)
    raised = seq.transl[:, 1] > plain.transl[:, 1]
    assert raised[:20].sum() >= 5 and not raised[20:].any()
    np.testing.assert_allclose(lows[raised], 0.0, atol=1e-5)
    np.testing.assert_array_equal(seq.transl[:, [0, 2]], plain.transl[:, [0, 2]])
    np.testing.assert_array_equal(seq.transl[20:], plain.transl[20:])
    np.testing.assert_array_equal(seq.rotations, plain.rotations)


def test_the_bound_on_how_low_a_vertex_goes():
    # by hand: joint 0 at y = 1 moves v1, 0.3 m from it; joint 1 at y = 0.5 moves v0, 0.1 m
    # from it, whose pose corrective can move it by 2 x 0.01 more (an entry of R - I is at
    # most 2): reaches 0.3 and 0.12, the bound min(1 - 0.3, 0.5 - 0.12) = 0.38; v2 on joint 1
    # is a sole's (skipped), 0.45 m from it, and joint 2 moves nothing
    from posecli.motion.floor import lowest_bound, reaches

    rest = np.array([[0.0, 1.0, 0.0], [0.0, 0.5, 0.0], [0.0, 0.1, 0.0]])
    vertices = np.array([[0.0, 0.4, 0.0], [0.3, 1.0, 0.0], [0.0, 0.05, 0.0]])
    weights = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    posedirs = np.zeros((3, 3, 1))
    posedirs[0, 1, 0] = -0.01
    reach = reaches(weights, vertices, rest, np.array([False, False, True]), posedirs)
    np.testing.assert_allclose(reach[:2], [0.3, 0.12], atol=1e-15)
    assert reach[2] == -np.inf
    joints = np.array([rest, rest + [0.0, 0.2, 0.0]])  # two frames, the second 0.2 m up
    np.testing.assert_allclose(lowest_bound(joints, reach), [0.38, 0.58], atol=1e-15)


def test_lowest_sole_blends_linearly():
    # one point at (1, 0, 0), half on joint 0 (at the origin, not turned, raised 0.2) and half
    # on joint 1 (at rest at (1, 1, 0), turned a quarter about +Z, left in place): by hand
    # 0.5 (0 + 0.2) + 0.5 (1 + Rz(90) ((1, 0, 0) - (1, 1, 0))).y = 0.1 + 0.5 (1 + 0) = 0.6;
    # a second point at (0, -1, 0) on joint 0 alone: -1 + 0.2 = -0.8, the lowest
    from posecli.kernels.rotations import rotvec_to_matrix
    from posecli.motion.floor import lowest_sole

    rest = np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 0.0]])
    rot = np.stack([np.eye(3), rotvec_to_matrix(np.array([0.0, 0.0, np.pi / 2]))])[None]
    pos = np.array([[[0.0, 0.2, 0.0], [1.0, 1.0, 0.0]]])
    one = (np.array([[0, 1]]), np.array([[0.5, 0.5]]), np.array([[1.0, 0.0, 0.0]]))
    np.testing.assert_allclose(lowest_sole(rot, pos, rest, one), [0.6], atol=1e-15)
    two = (np.array([[0, 1], [0, 0]]), np.array([[0.5, 0.5], [1.0, 0.0]]),
           np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]))
    np.testing.assert_allclose(lowest_sole(rot, pos, rest, two), [-0.8], atol=1e-15)
    # with pose correctives: joint 1 turned a quarter about +Z locally, vec(R - I) is
    # (-1, -1, 0, 1, -1, 0, 0, 0, 0); the second point's y takes 0.05 of its fifth entry (-1):
    # 5 cm lower, -0.85; without the local rotations the correctives are left out
    correctives = np.zeros((2, 3, 9))
    correctives[1, 1, 4] = 0.05
    local = np.stack([np.eye(3), rotvec_to_matrix(np.array([0.0, 0.0, np.pi / 2]))])[None]
    np.testing.assert_allclose(lowest_sole(rot, pos, rest, (*two, correctives), local),
                               [-0.85], atol=1e-15)
    np.testing.assert_allclose(lowest_sole(rot, pos, rest, (*two, correctives)), [-0.8],
                               atol=1e-15)


def test_sole_points_carry_the_pose_correctives():
    # tiny's feet: the vertices its ankles and toes move, each with its rows of posedirs
    from posecli.motion.floor import sole_points

    tiny = load_model("tiny", dtype=np.float64)
    names = list(tiny.joint_names)
    ankles = [names.index("left_ankle"), names.index("right_ankle")]
    below = ankles + [names.index("left_foot"), names.index("right_foot")]
    v_shaped = np.asarray(tiny.shape()[0], dtype=np.float64)
    joints, weights, points, correctives = sole_points(tiny.weights, v_shaped, tiny.parents,
                                                       ankles, tiny.posedirs)
    moved = np.flatnonzero((np.asarray(tiny.weights)[:, below] > 0).any(axis=1))
    assert 0 < len(moved) < len(v_shaped)
    np.testing.assert_array_equal(points, v_shaped[moved])
    np.testing.assert_array_equal(correctives, np.asarray(tiny.posedirs)[moved])
    np.testing.assert_allclose(weights.sum(axis=1), 1.0, atol=1e-6)
    assert sole_points(tiny.weights, v_shaped, tiny.parents, ankles)[3] is None


def test_lowest_sole_is_the_plain_sum_the_same_in_any_chunk(monkeypatch):
    # random rotations, positions, weights and correctives: a plain loop over frames, points
    # and influences gives the same heights (to rounding), and chunks of 7 frames give the
    # same bits as chunks of 256
    from posecli.kernels.blendshapes import pose_feature
    from posecli.kernels.rotations import rotvec_to_matrix
    from posecli.motion import floor

    rng = np.random.default_rng(5)
    frames, joints, points = 20, 5, 30
    rest = rng.normal(size=(joints, 3))
    local = rotvec_to_matrix(rng.normal(size=(frames, joints, 3)))
    rot = rotvec_to_matrix(rng.normal(size=(frames, joints, 3)))
    pos = rng.normal(size=(frames, joints, 3))
    idx = np.stack([rng.permutation(joints)[:3] for _ in range(points)])
    w = rng.random((points, 3))
    w /= w.sum(axis=1, keepdims=True)
    w[::4, 2] = 0.0  # some points with fewer influences
    x = rng.normal(size=(points, 3))
    correctives = rng.normal(size=(points, 3, 9 * (joints - 1))) * 0.01
    sole = (idx, w, x, correctives)
    want = np.empty(frames)
    for f in range(frames):
        feat = pose_feature(local[f])
        heights = []
        for p in range(points):
            xp = x[p] + correctives[p] @ feat
            heights.append(sum(w[p, k] * (rot[f, j, 1] @ (xp - rest[j]) + pos[f, j, 1])
                               for k, j in enumerate(idx[p])))
        want[f] = min(heights)
    got = floor.lowest_sole(rot, pos, rest, sole, local)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    monkeypatch.setattr(floor, "_CHUNK", 7)
    np.testing.assert_array_equal(floor.lowest_sole(rot, pos, rest, sole, local), got)



def lying_face_down(frames: int = 20) -> SkeletonMotion:
    """The CMU walk's first 40 frames, the first ``frames`` turned to lie face down (a quarter
    turn about +X) 5 cm over its floor with the knees bent 126 degrees."""
    from posecli.kernels.rotations import rotvec_to_matrix

    source = read_bvh(str(CLIPS[0])).select(slice(0, 40))
    rotations, root = source.rotations.copy(), source.root_positions.copy()
    rotations[:frames, 0] = (rotvec_to_matrix(np.array([np.pi / 2, 0.0, 0.0]))
                             @ rotations[:frames, 0])
    for knee in ("LeftKnee", "RightKnee"):
        rotations[:frames, source.names.index(knee)] = rotvec_to_matrix(
            np.array([2.2, 0.0, 0.0]))
    root[:frames, 1] = 0.05
    return dataclasses.replace(source, rotations=rotations, root_positions=root)


@pytest.mark.parametrize("method", ["dqs", "cor"])
def test_the_output_s_skinning_is_kept_off_the_floor_too(method):
    # tiny lying face down: skinned by its default (linear blending) it lies on the floor,
    # but dual quaternions and centres of rotation bulge its bent knees 3.4 and 3.2 cm
    # through it; told the output's method, the retarget keeps that one off the floor too
    tiny = load_model("tiny", dtype=np.float64)
    assert tiny.default_skinning == "lbs"
    lying = lying_face_down()
    plain, _ = retarget_onto(lying, tiny, Retarget(), "lying")
    assert lowest_vertex(tiny, plain, "lbs").min() > -1e-5
    assert lowest_vertex(tiny, plain, method).min() < -0.03
    seq, report = retarget_onto(lying, tiny, Retarget(skinning=method), "lying")
    assert lowest_vertex(tiny, seq, method).min() > -1e-5
    assert lowest_vertex(tiny, seq, "lbs").min() > -1e-5
    assert any(line.startswith("floor: 20 frames raised") for line in report), report


@pytest.mark.parametrize("command", ["pose", "batch"])
def test_the_cli_tells_the_retarget_its_skinning(command, tmp_path, monkeypatch):
    from click.testing import CliRunner

    import posecli.run.inputs as inputs
    from posecli.cli import cli

    seen = []
    real = inputs.retarget_onto

    def spy(source, model, retarget, *args, **kwargs):
        seen.append(retarget.skinning)
        return real(source, model, retarget, *args, **kwargs)

    monkeypatch.setattr(inputs, "retarget_onto", spy)
    out = tmp_path / ("w.glb" if command == "pose" else "{stem}_{frame:03d}.obj")
    result = CliRunner().invoke(cli, [command, "tiny", str(CLIPS[0]), "-o", str(out),
                                      "--frames", "0:2", "--skinning", "dqs"])
    assert result.exit_code == 0, result.output
    assert seen == ["dqs"]
