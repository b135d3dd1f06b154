"""Retargeted bones follow the source's, measured from world joint positions and rotations
computed here (plain loops over the trees), not from the retarget's plan."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from test_retarget import angles, cmu_joints, skeleton, with_motion

from posecli.readers import load_model
from posecli.readers.bvh import read_bvh
from posecli.run.inputs import Retarget, read_input, retarget_onto

DATA = Path(__file__).resolve().parent / "data"
CLIPS = [DATA / "cmu_131_01_walk.bvh", DATA / "cmu_131_03_hop.bvh"]

# (target joint, target joint its bone ends at, source joint, source joint), by hand: every
# bone of the mapped chains of makehuman, the chest's to the neck included (CMU's chest has a
# joint of no length, lowerneck or Neck, where the neck's bone starts)
BONES_MAX = [  # the 3dsMax-friendly CMU files in tests/data
    # lowerback sits on the Hips: its bone to the Chest spans pelvis-spine_01-spine_02
    ("pelvis", "spine_02", "Hips", "Chest"), ("spine_02", "spine_03", "Chest", "Chest2"),
    ("spine_03", "neck_01", "Chest2", "Neck"), ("neck_01", "head", "Neck", "Head"),
    *[(f"{t}_{s}", f"{u}_{s}", f"{S}{a}", f"{S}{b}")
      for s, S in (("l", "Left"), ("r", "Right"))
      for t, u, a, b in (("clavicle", "upperarm", "Collar", "Shoulder"),
                         ("upperarm", "lowerarm", "Shoulder", "Elbow"),
                         ("lowerarm", "hand", "Elbow", "Wrist"),
                         ("thigh", "calf", "Hip", "Knee"), ("calf", "foot", "Knee", "Ankle"),
                         ("foot", "ball", "Ankle", "Toe"))],
]
BONES_MB = [  # CMU's MotionBuilder-friendly layout (Neck on Spine1, Neck1 at the neck)
    ("spine_03", "neck_01", "Spine1", "Neck1"), ("neck_01", "head", "Neck1", "Head"),
    ("spine_02", "spine_03", "Spine", "Spine1"),
    *[(f"{t}_{s}", f"{u}_{s}", f"{S}{a}", f"{S}{b}")
      for s, S in (("l", "Left"), ("r", "Right"))
      for t, u, a, b in (("upperarm", "lowerarm", "Arm", "ForeArm"),
                         ("lowerarm", "hand", "ForeArm", "Hand"),
                         ("thigh", "calf", "UpLeg", "Leg"), ("calf", "foot", "Leg", "Foot"),
                         ("foot", "ball", "Foot", "ToeBase"))],
]


@pytest.fixture(scope="module")
def makehuman():
    return load_model("makehuman", dtype=np.float64)


def world_rotations(parents, local):
    """(F, J, 3, 3) world rotations from local ones, a joint at a time."""
    out = np.empty_like(local)
    done = set()
    while len(done) < len(parents):
        for j, p in enumerate(parents):
            if j in done or (p >= 0 and p not in done):
                continue
            out[:, j] = local[:, j] if p < 0 else out[:, p] @ local[:, j]
            done.add(j)
    return out


def bone_errors(model, seq, source, bones):
    """Per bone, per frame: degrees between the target's posed bone and the source's."""
    pos_t = model.forward(pose=seq.rotations, betas=seq.betas, transl=seq.transl).joints
    pos_s = source.world()[1]
    t, s = list(model.joint_names), list(source.names)
    return {(a, b): angles(pos_t[:, t.index(b)] - pos_t[:, t.index(a)],
                           pos_s[:, s.index(d)] - pos_s[:, s.index(c)])
            for a, b, c, d in bones}


@pytest.mark.parametrize("clip", CLIPS, ids=lambda p: p.stem)
def test_every_bone_of_a_real_capture_follows_the_source(clip, makehuman):
    source = read_bvh(str(clip))
    seq = read_input(str(clip), makehuman, retarget=Retarget(plant=False)).seq
    errors = bone_errors(makehuman, seq, source, BONES_MAX)
    worst = {bone: float(e.max()) for bone, e in errors.items()}
    assert max(worst.values()) < 1e-3, worst
    # with the feet planted (the default) the thighs and shins turn by up to 8 degrees where
    # a foot is near the floor, and only they: the feet keep their world directions
    planted = bone_errors(makehuman, read_input(str(clip), makehuman).seq, source, BONES_MAX)
    legs = [bone for bone in planted if bone[0].startswith(("thigh", "calf"))]
    assert len(legs) == 4
    assert max(float(planted[b].max()) for b in legs) <= 8.0 + 1e-6
    assert max(float(e.max()) for b, e in planted.items() if b not in legs) < 1e-3
    # the torso as a whole (pelvis to neck against Hips to Neck): the bones between differ
    # in their proportions, so only close: within a median of 2 and at most 5 degrees
    torso = bone_errors(makehuman, seq, source, [("pelvis", "neck_01", "Hips", "Neck")])
    torso = torso[("pelvis", "neck_01")]
    assert np.median(torso) < 2.0 and torso.max() < 5.0, (np.median(torso), torso.max())
    # the hips turn with the source's Hips (not with its lowerback, which sits on them): the
    # line between the thighs keeps its angle to the source's, that of their rest poses
    hips = bone_errors(makehuman, seq, source, [("thigh_l", "thigh_r", "LeftHip", "RightHip")])
    hips = hips[("thigh_l", "thigh_r")]
    assert np.ptp(hips) < 1e-6 and hips.max() < 1.0


def test_a_chest_with_a_joint_of_no_length_on_it(makehuman):
    # the MotionBuilder layout, every joint turning (Neck too, which sits on Spine1)
    source = with_motion(skeleton(cmu_joints()), frames=25, seed=4)
    neck = source.names.index("Neck")
    assert np.all(source.offsets[neck] == 0)
    assert np.degrees(np.arccos((np.trace(source.rotations[:, neck], axis1=1, axis2=2) - 1)
                                / 2)).max() > 5
    seq, _ = retarget_onto(source, makehuman, Retarget(plant=False), "mb")  # legs as well
    errors = bone_errors(makehuman, seq, source, BONES_MB)
    worst = {bone: float(e.max()) for bone, e in errors.items()}
    assert max(worst.values()) < 1e-3, worst


@pytest.mark.parametrize("clip", CLIPS, ids=lambda p: p.stem)
def test_leaf_joints_turn_with_their_parent_as_in_the_source(clip, makehuman):
    # a mapped joint with no mapped joint below (the head, the toes) keeps the turn between it
    # and its parent that the source has: R_t(leaf) R_t(parent)^T = R_s(leaf) R_s(parent)^T
    source = read_bvh(str(clip))
    seq = read_input(str(clip), makehuman).seq
    q_t = world_rotations(makehuman.parents, seq.rotations)
    q_s = world_rotations(source.parents, source.rotations)
    t, s = list(makehuman.joint_names), list(source.names)
    for leaf, parent, s_leaf, s_parent in [("head", "neck_01", "Head", "Neck"),
                                           ("ball_l", "foot_l", "LeftToe", "LeftAnkle"),
                                           ("ball_r", "foot_r", "RightToe", "RightAnkle")]:
        rel_t = q_t[:, t.index(leaf)] @ np.swapaxes(q_t[:, t.index(parent)], -1, -2)
        rel_s = q_s[:, s.index(s_leaf)] @ np.swapaxes(q_s[:, s.index(s_parent)], -1, -2)
        np.testing.assert_allclose(rel_t, rel_s, atol=1e-6)
        # and they do turn, so that this says something
        assert np.abs(rel_s - np.eye(3)).max() > 0.05


@pytest.mark.parametrize("yaw", [np.pi / 2, np.pi, -2.0])
def test_a_source_facing_elsewhere_gives_the_same_pose(yaw, makehuman):
    # the same motion captured facing +X (as Rokoko's rest pose does), -Z ...: every joint's
    # rotation relative to its parent comes out the same, the root's turned by the yaw. Bone
    # directions alone cannot tell: an upright spine leaves the turn about it open, and a
    # torso left facing +Z while the arms follow the source twists the shoulders 90 degrees
    from test_retarget import MB_JOINTS

    from posecli.kernels.rotations import rotvec_to_matrix
    from posecli.motion.skeleton import SkeletonMotion

    base = with_motion(skeleton(MB_JOINTS), frames=15, seed=8)
    turn = rotvec_to_matrix(np.array([0.0, yaw, 0.0]))
    # R'_j = Y R_j Y^T for every joint, offsets and root positions turned by Y
    turned = SkeletonMotion(base.names, base.parents, base.offsets @ turn.T,
                            turn @ base.rotations @ turn.T, base.root_positions @ turn.T,
                            base.fps)
    seq, _ = retarget_onto(base, makehuman, Retarget(), "facing +Z")
    seq_t, _ = retarget_onto(turned, makehuman, Retarget(), "turned")
    hips = makehuman.joint_names.index("pelvis")  # the root-most mapped joint (Root is not)
    rest = [j for j in range(makehuman.num_joints) if j != hips]
    np.testing.assert_allclose(seq_t.rotations[:, rest], seq.rotations[:, rest], atol=1e-6)
    np.testing.assert_allclose(seq_t.rotations[:, hips], turn @ seq.rotations[:, hips],
                               atol=1e-6)


def test_one_source_bone_spanning_two_target_bones():
    # source: Hips, lowerback on it (no length), chest 1 m above; target: pelvis, spine_01
    # 0.5 up and 0.2 back, spine_02 1 m above the pelvis. The lowerback bends 30 degrees
    # forward (about +X), the Hips stay. By hand: the pelvis's own bone a is turned onto the
    # source's spine, |a| = |b| = sqrt(0.29); spine_02 goes on the line u = (0, cos 30, sin 30)
    # from the pelvis where |s u - a| = |b|: s = 2 u.a = 2 sqrt(0.29) cos 30
    from posecli.kernels.rotations import rotvec_to_matrix
    from posecli.motion.retarget import plan_retarget, retarget_arrays

    s_par, t_par = np.array([-1, 0, 1]), np.array([-1, 0, 1])
    s_rest = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    t_rest = np.array([[0.0, 0.0, 0.0], [0.0, 0.5, -0.2], [0.0, 1.0, 0.0]])
    plan = plan_retarget(s_par, s_rest, t_par, t_rest, np.array([0, 1, 2]))
    bend = rotvec_to_matrix(np.array([np.radians(30.0), 0.0, 0.0]))
    rot = np.stack([np.eye(3), bend, bend])[None]  # world rotations, one frame
    pos = np.array([[[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], bend @ [0.0, 1.0, 0.0]]])
    local, _ = retarget_arrays(plan, rot, pos)
    q0, q1 = local[0, 0], local[0, 0] @ local[0, 1]
    spine_01 = q0 @ t_rest[1]
    spine_02 = spine_01 + q1 @ (t_rest[2] - t_rest[1])
    s = 2.0 * np.sqrt(0.29) * np.cos(np.radians(30.0))
    np.testing.assert_allclose(spine_02, s * np.array([0.0, np.cos(np.radians(30.0)), 0.5]),
                               atol=1e-12)
    # the pelvis's bone points up the source's spine at rest, and the pelvis does not bend
    np.testing.assert_allclose(spine_01, [0.0, np.sqrt(0.29), 0.0], atol=1e-12)


def test_a_source_joint_between_a_bones_ends_bends_it():
    # source: hips, thigh at the hips, a twist joint half way down, the knee; the twist joint
    # bends 30 degrees about +X, the thigh does not turn. The target's thigh has no joint
    # there: it points from the hip to where the source's knee is, by hand
    # (0, -0.25, 0) + Rx(30) (0, -0.25, 0) = (0, -0.25 (1 + cos 30), -0.25 sin 30)
    from posecli.kernels.rotations import rotvec_to_matrix
    from posecli.motion.retarget import plan_retarget, retarget_arrays

    s_par = np.array([-1, 0, 1, 2])
    s_rest = np.array([[0.0, 1.0, 0.0], [0.1, 0.9, 0.0], [0.1, 0.65, 0.0], [0.1, 0.4, 0.0]])
    t_par = np.array([-1, 0, 1])
    t_rest = np.array([[0.0, 1.0, 0.0], [0.1, 0.9, 0.0], [0.1, 0.4, 0.0]])
    plan = plan_retarget(s_par, s_rest, t_par, t_rest, np.array([0, 1, 3]))
    bend = rotvec_to_matrix(np.array([np.radians(30.0), 0.0, 0.0]))
    rot = np.stack([np.eye(3), np.eye(3), bend, bend])[None]
    pos = np.array([[s_rest[0], s_rest[1], s_rest[2], s_rest[2] + bend @ [0.0, -0.25, 0.0]]])
    local, _ = retarget_arrays(plan, rot, pos)
    bone = local[0, 0] @ local[0, 1] @ (t_rest[2] - t_rest[1])
    c = np.cos(np.radians(30.0))
    want = np.array([0.0, -0.25 * (1.0 + c), -0.125])
    np.testing.assert_allclose(bone / np.linalg.norm(bone), want / np.linalg.norm(want),
                               atol=1e-12)
