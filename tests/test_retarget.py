"""Retargeting: the convention's identities, directions, floor, contacts, joint maps, CLI."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from posecli.cli import cli
from posecli.errors import PosecliError
from posecli.ik.contacts import detect_contacts, hold_goals
from posecli.kernels.rotations import matrix_to_rotvec, rotvec_to_matrix
from posecli.motion.joint_maps import SCHEMES, body_parts, build_map, detect_scheme, normalise
from posecli.motion.retarget import plan_retarget, retarget_arrays, smallest_rotation
from posecli.motion.skeleton import SkeletonMotion, from_body_frames
from posecli.readers import load_model
from posecli.readers.amass import read_motion
from posecli.run.inputs import CONTACT_GROUPS, Retarget, read_input, retarget_onto

from smpl_files import family_arrays, write_npz

ROOT = Path(__file__).resolve().parents[1]
WALK = str(ROOT / "configs" / "walk.yaml")
FEET = CONTACT_GROUPS["feet"]


@pytest.fixture(scope="module")
def tiny():
    return load_model("tiny", dtype=np.float64)


@pytest.fixture(scope="module")
def makehuman():
    return load_model("makehuman", dtype=np.float64)


def body_motion(model, seq) -> SkeletonMotion:
    _, rest = model.shape(seq.betas[0])
    return from_body_frames(model.joint_names, model.parents, rest, seq.rotations, seq.transl,
                            seq.fps or 30.0)


def random_motion(model, frames=40, seed=0, scale=0.35):
    """A smooth random motion of ``model`` (rotations about a random pose, a drifting root)."""
    rng = np.random.default_rng(seed)
    j = model.num_joints
    base = rng.normal(scale=scale, size=(j, 3))
    wobble = rng.normal(scale=scale / 2, size=(j, 3))
    t = np.linspace(0, 2 * np.pi, frames)[:, None, None]
    rot = rotvec_to_matrix(base + np.sin(t) * wobble)
    transl = np.stack([0.3 * np.sin(t[:, 0, 0]), 0.05 + 0.02 * np.cos(t[:, 0, 0]),
                       0.5 * t[:, 0, 0]], axis=-1)
    _, rest = model.shape()
    return from_body_frames(model.joint_names, model.parents, rest, rot, transl, 30.0)


def posed_joints(model, seq) -> np.ndarray:
    return model.forward(pose=seq.rotations, betas=seq.betas, transl=seq.transl).joints


def comparable_bones(plan, t_parents, s_parents):
    """(target joint, target child) pairs of unbranched mapped chains, found independently:
    c's nearest mapped ancestor is t, t has no other such c, map[c] descends from map[t], and
    map[t] does not sit at rest on the source joint of t's nearest mapped ancestor (CMU's
    lowerback on the Hips, LeftCollar on Chest2: the source bone from there may span the
    target's bone into t too, test_retarget_bones.py measures those)."""
    mapping = plan.mapping
    s_rest = plan.source_rest
    pairs = []
    for t in np.flatnonzero(mapping >= 0):
        kids = []
        for c in np.flatnonzero(mapping >= 0):
            a = t_parents[c]
            while a >= 0 and mapping[a] < 0:
                a = t_parents[a]
            if a == t:
                kids.append(c)
        if len(kids) != 1:
            continue
        a = s_parents[mapping[kids[0]]]
        while a >= 0 and a != mapping[t]:
            a = s_parents[a]
        if a != mapping[t]:
            continue
        u = t_parents[t]
        while u >= 0 and mapping[u] < 0:
            u = t_parents[u]
        if u < 0 or np.linalg.norm(s_rest[mapping[t]] - s_rest[mapping[u]]) > 1e-9:
            pairs.append((t, kids[0]))
    return pairs


def angles(a, b):
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    return np.degrees(np.arccos(np.clip(np.sum(a * b, axis=-1), -1, 1)))


# --- Synthetic skeletons -------------------------------------------------------------------

MB_JOINTS = [  # MotionBuilder names, a T-pose: (name, parent, world rest position)
    ("Hips", None, (0, 0.95, 0)), ("Spine", "Hips", (0, 1.05, -0.01)),
    ("Spine1", "Spine", (0, 1.2, 0)), ("Spine2", "Spine1", (0, 1.33, 0)),
    ("Neck", "Spine2", (0, 1.5, 0)), ("Head", "Neck", (0, 1.62, 0.02)),
]
for side, x in (("Left", 1), ("Right", -1)):
    MB_JOINTS += [
        (f"{side}Shoulder", "Spine2", (0.04 * x, 1.45, 0)),
        (f"{side}Arm", f"{side}Shoulder", (0.18 * x, 1.45, 0)),
        (f"{side}ForeArm", f"{side}Arm", (0.46 * x, 1.45, 0)),
        (f"{side}Hand", f"{side}ForeArm", (0.72 * x, 1.45, 0)),
        (f"{side}HandMiddle1", f"{side}Hand", (0.8 * x, 1.45, 0)),
        (f"{side}UpLeg", "Hips", (0.1 * x, 0.9, 0)),
        (f"{side}Leg", f"{side}UpLeg", (0.1 * x, 0.5, 0.01)),
        (f"{side}Foot", f"{side}Leg", (0.1 * x, 0.08, -0.02)),
        (f"{side}ToeBase", f"{side}Foot", (0.1 * x, 0.02, 0.12)),
    ]


def skeleton(joints, frames=1, prefix="") -> SkeletonMotion:
    names = [n for n, _, _ in joints]
    parents = np.array([-1 if p is None else names.index(p) for _, p, _ in joints])
    world = np.array([w for _, _, w in joints], dtype=np.float64)
    offsets = world - np.where((parents >= 0)[:, None], world[np.maximum(parents, 0)], 0)
    return SkeletonMotion(tuple(prefix + n for n in names), parents, offsets,
                          np.broadcast_to(np.eye(3), (frames, len(names), 3, 3)).copy(),
                          np.broadcast_to(world[0], (frames, 3)).copy(), 30.0)


def with_motion(base: SkeletonMotion, frames=30, seed=1) -> SkeletonMotion:
    rng = np.random.default_rng(seed)
    j = base.num_joints
    t = np.linspace(0, 2 * np.pi, frames)[:, None, None]
    rot = rotvec_to_matrix(rng.normal(scale=0.3, size=(j, 3)) * np.sin(t)
                           + rng.normal(scale=0.1, size=(j, 3)))
    root = base.offsets[base.root] + np.stack(
        [np.zeros(frames), 0.03 * np.sin(t[:, 0, 0]), np.linspace(0, 1, frames)], axis=-1)
    return SkeletonMotion(base.names, base.parents, base.offsets, rot, root, 30.0)


def plan_between(source: SkeletonMotion, target: SkeletonMotion, mapping=None):
    if mapping is None:
        mapping = build_map(target.names, target.parents, source.names, source.parents)
    tp = body_parts(target.names, target.parents)
    sp = body_parts(source.names, source.parents)
    return plan_retarget(source.parents, source.rest_joints(), target.parents,
                         target.rest_joints(), mapping,
                         target_feet=[tp[p] for p in FEET if p in tp],
                         source_feet=[sp[p] for p in FEET if p in sp])


def baked_tpose(model) -> tuple[SkeletonMotion, np.ndarray]:
    """makehuman with its arms turned up to horizontal (the smallest turn at each upper arm),
    baked as the rest of a new skeleton -> (that skeleton at rest, the local pose used)."""
    names = list(model.joint_names)
    _, rest = model.shape()
    pose = np.broadcast_to(np.eye(3), (model.num_joints, 3, 3)).copy()
    for side, x in (("l", 1.0), ("r", -1.0)):
        up, low = names.index(f"upperarm_{side}"), names.index(f"lowerarm_{side}")
        pose[up] = smallest_rotation(rest[low] - rest[up], np.array([x, 0.0, 0.0]))
    joints = model.forward(pose=pose).joints
    parents = model.parents
    offsets = joints - np.where((parents >= 0)[:, None], joints[np.maximum(parents, 0)], 0)
    root = int(np.flatnonzero(parents < 0)[0])
    return SkeletonMotion(tuple(names), parents, offsets, np.eye(3)[None, None].repeat(
        len(names), axis=1), joints[root][None], 30.0), pose


# --- The convention ------------------------------------------------------------------------

def test_convention_smallest_rotation_properties():
    rng = np.random.default_rng(3)
    for shape in [(3,), (1, 3), (2, 5, 3)]:
        a, b = rng.normal(size=shape), rng.normal(size=shape)
        rot = smallest_rotation(a, b)
        assert rot.shape == shape[:-1] + (3, 3)
        got = (rot @ (a / np.linalg.norm(a, axis=-1, keepdims=True))[..., None])[..., 0]
        np.testing.assert_allclose(got, b / np.linalg.norm(b, axis=-1, keepdims=True),
                                   atol=1e-12)
        np.testing.assert_allclose(rot @ np.swapaxes(rot, -1, -2), np.broadcast_to(
            np.eye(3), rot.shape), atol=1e-12)
        np.testing.assert_allclose(np.linalg.det(rot), 1.0, atol=1e-12)
        # smallest: the axis is perpendicular to both, the angle is the angle between them
        axis_part = rot - np.swapaxes(rot, -1, -2)
        k = np.stack([axis_part[..., 2, 1], axis_part[..., 0, 2], axis_part[..., 1, 0]], -1)
        assert np.allclose(np.sum(k * a, axis=-1), 0, atol=1e-9)
        angle = np.degrees(np.arccos(np.clip((np.trace(rot, axis1=-2, axis2=-1) - 1) / 2,
                                             -1, 1)))
        np.testing.assert_allclose(angle, angles(a, b), atol=1e-6)
    np.testing.assert_array_equal(smallest_rotation(np.array([0, 1.0, 0]),
                                                    np.array([0, 2.0, 0])), np.eye(3))
    flip = smallest_rotation(np.array([0, 1.0, 0]), np.array([0, -1.0, 0]))
    np.testing.assert_allclose(flip @ [0, 1, 0], [0, -1, 0], atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(flip), 1.0)


@pytest.mark.parametrize("name", ["tiny", "makehuman"])
def test_convention_onto_itself_is_exact(name, tiny, makehuman):
    model = tiny if name == "tiny" else makehuman
    if name == "tiny":
        read = read_input(WALK, model)
        source, want = body_motion(model, read.seq), posed_joints(model, read.seq)
    else:
        source = random_motion(model)
        want = source.world()[1]
    # (its feet are where the source's are; planting is left out: it goes by the soles of the
    # mesh, which stand off the foot joints by a few millimetres as a foot tips)
    seq, _ = retarget_onto(source, model, Retarget(plant=False), "test")
    plan = plan_between(source, source)
    np.testing.assert_array_equal(plan.align, np.broadcast_to(np.eye(3), plan.align.shape))
    assert plan.scale == 1.0
    # exact but for the lift that keeps the mesh's soles out of the floor at y = 0 (and the
    # floor's height read off the clip), a few millimetres
    assert np.abs(lifted(posed_joints(model, seq), want)).max() < 0.03


def lifted(got, want, atol=1e-6):
    """``got`` is ``want`` raised as a whole in each frame -> the rise per frame (F,)."""
    np.testing.assert_allclose(got[..., [0, 2]], want[..., [0, 2]], atol=atol)
    rise = got[..., 1] - want[..., 1]
    np.testing.assert_allclose(rise, np.broadcast_to(rise[:, :1], rise.shape), atol=atol)
    return rise[:, 0]


def test_convention_rest_onto_rest_tpose_and_apose(makehuman):
    tpose, _ = baked_tpose(makehuman)
    _, a_rest = makehuman.shape()
    # T-pose source at rest -> makehuman (A-pose rest): the T-pose, to the micrometre
    seq, _ = retarget_onto(tpose, makehuman, Retarget(plant=False), "tpose")
    np.testing.assert_allclose(lifted(posed_joints(makehuman, seq), tpose.rest_joints()[None]),
                               0.0, atol=1e-6)
    # A-pose makehuman at rest -> the T-pose skeleton: the A-pose
    apose = from_body_frames(makehuman.joint_names, makehuman.parents, a_rest,
                             np.eye(3)[None, None].repeat(makehuman.num_joints, 1),
                             np.zeros((1, 3)), 30.0)
    plan = plan_between(apose, tpose)
    local, root = retarget_arrays(plan, *apose.world())
    back = SkeletonMotion(tpose.names, tpose.parents, tpose.offsets, local, root, 30.0)
    # (with no mesh to stand on, its lowest foot joint stands on y = 0)
    feet = [tpose.names.index(n) for n in ("foot_l", "foot_r", "ball_l", "ball_r")]
    np.testing.assert_allclose(lifted(back.world()[1], a_rest[None]),
                               -tpose.rest_joints()[feet, 1].min(), atol=1e-6)
    # a motion on the T-pose skeleton lands on makehuman as the same joint positions
    moving = with_motion(tpose)
    seq, _ = retarget_onto(moving, makehuman, Retarget(plant=False), "tpose")
    # (raised or lowered as a whole so that its soles stand where the source's feet do: a
    # random motion puts them through its floor now and then)
    assert np.abs(lifted(posed_joints(makehuman, seq), moving.world()[1])).max() < 0.05


@pytest.mark.parametrize("prefix", ["", "mixamorig:"])
def test_convention_identities_cmu_tpose_onto_makehuman(prefix, makehuman):
    source = with_motion(skeleton(MB_JOINTS, prefix=prefix))
    _, t_rest = makehuman.shape()
    mapping = build_map(makehuman.joint_names, makehuman.parents, source.names, source.parents)
    plan = plan_retarget(source.parents, source.rest_joints(), makehuman.parents, t_rest,
                         mapping)
    s_rest = source.rest_joints()
    for j in np.flatnonzero(plan.direction_child >= 0):
        c = plan.direction_child[j]
        # A_t d_t is parallel to d_s at rest
        d_t = plan.align[j] @ (t_rest[c] - t_rest[j])
        d_s = s_rest[mapping[c]] - s_rest[mapping[j]]
        assert angles(d_t, d_s) < 1e-4
    seq, _ = retarget_onto(source, makehuman, Retarget(plant=False), "cmu")
    pos_t = posed_joints(makehuman, seq)
    pos_s = source.world()[1]
    kids = np.flatnonzero(plan.direction_child >= 0)
    c = plan.direction_child[kids]
    # Q_t d_t is parallel to Q_s d_s in every frame
    assert np.max(angles(pos_t[:, c] - pos_t[:, kids],
                         pos_s[:, mapping[c]] - pos_s[:, mapping[kids]])) < 1e-4


def plain_retarget(plan, rot_s, pos_s):
    """The convention frame by frame, joint by joint (a source without feet: no floor)."""
    frames, n = rot_s.shape[0], len(plan.parents)
    local = np.zeros((frames, n, 3, 3))
    root = np.zeros((frames, 3))
    order = np.concatenate(plan.levels)
    k = plan.scale
    src_anchors = [plan.mapping[a] for a in plan.anchors]
    for f in range(frames):
        world, rel = {}, {}
        for j in order:
            p = plan.parents[j]
            if plan.mapping[j] >= 0:
                world[j] = rot_s[f, plan.mapping[j]] @ plan.align[j]
            else:
                world[j] = np.eye(3) if p < 0 else world[p]
            local[f, j] = world[j] if p < 0 else world[p].T @ world[j]
            # positions relative to the root joint
            rel[j] = np.zeros(3) if p < 0 else rel[p] + world[p] @ (plan.rest[j] - plan.rest[p])
        a_s = np.mean([pos_s[f, a] for a in src_anchors], axis=0)
        rest_s = np.mean([plan.source_rest[a] for a in src_anchors], axis=0)
        # (without feet, the height follows the anchor as the rest does)
        goal = np.mean([plan.rest[a] for a in plan.anchors], axis=0) + k * (a_s - rest_s)
        root[f] = goal - np.mean([rel[a] for a in plan.anchors], axis=0)
    return local, root


def test_vectorised_retarget_matches_a_plain_loop(makehuman):
    source = with_motion(skeleton(MB_JOINTS), frames=12, seed=5)
    _, t_rest = makehuman.shape()
    mapping = build_map(makehuman.joint_names, makehuman.parents, source.names, source.parents)
    plan = plan_retarget(source.parents, source.rest_joints(), makehuman.parents, t_rest,
                         mapping)  # no feet given: no lift to model here
    plan = type(plan)(**{**plan.__dict__, "feet": np.zeros(0, dtype=np.int64)})
    rot, pos = source.world()
    local, root = retarget_arrays(plan, rot, pos)
    want_local, want_root = plain_retarget(plan, rot, pos)
    np.testing.assert_allclose(local, want_local, atol=1e-12)
    np.testing.assert_allclose(root, want_root, atol=1e-12)
    # the local rotations composed down the tree (parents come first in makehuman's order):
    # Q_t = Q_s A for mapped joints, the parent's for the others
    world = np.empty_like(local)
    for j, p in enumerate(plan.parents):
        world[:, j] = local[:, j] if p < 0 else world[:, p] @ local[:, j]
        want = (rot[:, plan.mapping[j]] @ plan.align[j] if plan.mapping[j] >= 0
                else np.broadcast_to(np.eye(3), world[:, j].shape) if p < 0 else world[:, p])
        np.testing.assert_allclose(world[:, j], want, atol=1e-12)


# --- Realistic motions onto makehuman ------------------------------------------------------

def check_directions(plan, model, seq, source: SkeletonMotion):
    pos_t = posed_joints(model, seq)
    pos_s = source.world()[1]
    pairs = comparable_bones(plan, model.parents, source.parents)
    assert len(pairs) >= 10
    err = np.concatenate([angles(pos_t[:, c] - pos_t[:, t],
                                 pos_s[:, plan.mapping[c]] - pos_s[:, plan.mapping[t]])
                          for t, c in pairs])
    assert np.median(err) < 2.0 and np.max(err) < 10.0, (np.median(err), np.max(err))
    return pos_t


def makehuman_plan(source, model):
    """The plan retarget_onto makes (the target's floor under its rest mesh, its thighs as the
    legs)."""
    v_shaped, t_rest = model.shape()
    tp, sp = body_parts(model.joint_names, model.parents), body_parts(source.names,
                                                                      source.parents)
    mapping = build_map(model.joint_names, model.parents, source.names, source.parents)
    return plan_retarget(source.parents, source.rest_joints(), model.parents, t_rest, mapping,
                         target_feet=[tp[p] for p in FEET], source_feet=[sp[p] for p in FEET],
                         target_floor=v_shaped[:, 1].min(),
                         legs=[[tp[f"{side}_{p}"] for p in ("thigh", "shin", "foot")]
                               for side in "lr"])


def foot_heights(plan, pos, rest_floor=None):
    """Target feet's soles over the output's floor y = 0, per frame: their lowest joint less
    its height over ``rest_floor`` at rest (the rest mesh's lowest point; None: none)."""
    lowest = pos[:, plan.feet, 1].min(axis=1)
    return lowest if rest_floor is None else lowest - (plan.rest[plan.feet, 1].min()
                                                       - rest_floor)


def test_walk_on_tiny_onto_makehuman(tiny, makehuman):
    read = read_input(WALK, makehuman, retarget=Retarget(source_model="tiny"))
    assert read.doc == {} and read.seq.num_frames == 61 and read.seq.animated
    assert "24 of 53 joints mapped" in read.report[0]
    source = body_motion(tiny, read_input(WALK, tiny).seq)
    plan = makehuman_plan(source, makehuman)
    pos = check_directions(plan, makehuman, read.seq, source)
    assert foot_heights(plan, pos, 0.0).min() > -0.01


def smplh_file(path: Path) -> Path:
    """An SMPL+H model file whose joints stand like a person's (tiny's body, fanned fingers)."""
    arrays = family_arrays("smplh", num_betas=10, seed=2)
    tiny = load_model("tiny", dtype=np.float64)
    _, body = tiny.shape()
    names = list(load_model(write_npz(path, arrays), dtype=np.float64).joint_names)
    joints = np.zeros((len(names), 3))
    joints[:22] = body[:22]
    for side, x in (("left", 1.0), ("right", -1.0)):
        wrist = joints[names.index(f"{side}_wrist")]
        for i, finger in enumerate(("index", "middle", "ring", "pinky", "thumb")):
            base = wrist + [0.08 * x, 0.0, 0.03 - 0.015 * i]
            step = [0.025 * x, 0.0, 0.0] if finger != "thumb" else [0.015 * x, 0.0, 0.02]
            if finger == "thumb":
                base = wrist + [0.03 * x, -0.01, 0.04]
            for k in (1, 2, 3):
                joints[names.index(f"{side}_{finger}{k}")] = base + (k - 1) * np.array(step)
    v = arrays["v_template"].copy()
    v[:, 1] = np.maximum(v[:, 1], joints[:, 1].min() - 0.02)  # a mesh standing on its feet
    v[: len(names)] = joints
    regressor = np.zeros_like(arrays["J_regressor"])
    regressor[np.arange(len(names)), np.arange(len(names))] = 1.0
    arrays.update(v_template=v, J_regressor=regressor, J=joints)
    return write_npz(path, arrays)


def test_amass_motion_of_smplh_file_onto_makehuman(tmp_path, makehuman):
    model_file = smplh_file(tmp_path / "smplh.npz")
    smplh = load_model(model_file, dtype=np.float64)
    src = random_motion(smplh, frames=30, seed=4, scale=0.3)
    poses = matrix_to_rotvec(src.rotations).reshape(30, -1)
    motion = tmp_path / "motion.npz"
    np.savez(motion, poses=poses, trans=src.root_positions - src.rest_joints()[0],
             betas=np.zeros(10), mocap_framerate=60.0)
    read = read_input(str(motion), makehuman, retarget=Retarget(source_model=str(model_file)))
    assert read.seq.fps == 60.0
    plan = makehuman_plan(src, makehuman)
    assert plan.mapping[makehuman.joint_names.index("index_02_l")] >= 0  # fingers map
    pos = check_directions(plan, makehuman, read.seq, src)
    assert foot_heights(plan, pos, 0.0).min() > -0.01


def test_floor_lift_keeps_feet_above_the_floor(makehuman):
    # toes pitched down: the source's ankles (its only feet here) stay above its floor, the
    # target's balls would go through: the root is lifted just enough, only in those frames
    base = skeleton(MB_JOINTS, frames=20)
    names = list(base.names)
    rot = base.rotations.copy()
    pitch = np.linspace(0, 0.9, 20)
    for side in ("Left", "Right"):
        rot[:, names.index(f"{side}Foot")] = rotvec_to_matrix(
            np.stack([pitch, 0 * pitch, 0 * pitch], -1))
    source = SkeletonMotion(base.names, base.parents, base.offsets, rot, base.root_positions,
                            30.0)
    _, t_rest = makehuman.shape()
    mapping = build_map(makehuman.joint_names, makehuman.parents, source.names, source.parents)
    tp = body_parts(makehuman.joint_names, makehuman.parents)
    ankles = [names.index("LeftFoot"), names.index("RightFoot")]
    plan = plan_retarget(source.parents, source.rest_joints(), makehuman.parents, t_rest,
                         mapping, target_feet=[tp[p] for p in FEET], source_feet=ankles)
    rot_w, pos_w = source.world()
    local, root = retarget_arrays(plan, rot_w, pos_w)
    moved = SkeletonMotion(tuple(makehuman.joint_names), plan.parents, t_rest - np.where(
        (plan.parents >= 0)[:, None], t_rest[np.maximum(plan.parents, 0)], 0), local, root, 30)
    low = foot_heights(plan, moved.world()[1])
    assert np.all(low >= -1e-9)
    lifted = root[:, 1] - plain_retarget(plan, rot_w, pos_w)[1][:, 1] > 1e-9
    assert lifted[-1] and not lifted[0]
    np.testing.assert_allclose(low[lifted], 0.0, atol=1e-9)


def sliding(x, contacts):
    """Largest distance of a joint from its position at its contact span's start."""
    worst = 0.0
    for c in range(contacts.shape[1]):
        flags = np.diff(np.concatenate([[0], contacts[:, c].astype(int), [0]]))
        for s, e in zip(np.flatnonzero(flags == 1), np.flatnonzero(flags == -1), strict=True):
            worst = max(worst, float(np.linalg.norm(x[s:e, c] - x[s, c], axis=-1).max()))
    return worst


CMU_WALK = str(ROOT / "tests" / "data" / "cmu_131_01_walk.bvh")  # real capture, CMU 131_01


@pytest.mark.parametrize("source_name, planted", [("cmu", 0.5), ("tiny", 0.05)])
def test_contacts_feet_keep_the_feet_planted(source_name, planted, tiny, makehuman):
    if source_name == "cmu":
        from posecli.readers.bvh import read_bvh

        source, spec, retarget = read_bvh(CMU_WALK), CMU_WALK, Retarget
        plan = makehuman_plan(source, makehuman)
    else:  # a keyframed walk whose feet skate in the source already
        source = body_motion(tiny, read_input(WALK, tiny).seq)
        spec, retarget = WALK, lambda **k: Retarget("tiny", **k)
        plan = makehuman_plan(source, makehuman)
    t_parts = body_parts(makehuman.joint_names, makehuman.parents)
    feet = [t_parts[p] for p in FEET]
    pos_s = source.world()[1][:, plan.mapping[feet]]
    size = plan.source_rest[plan.mapping[plan.anchors], 1].mean() - plan.source_floor
    lift = plan.source_rest[plan.mapping[feet], 1] - plan.source_floor
    lowest = source.world()[1][:, plan.source_feet, 1].min()  # the feet's floor level
    contacts = detect_contacts(pos_s, lift, lowest, size, source.fps)
    assert planted < contacts.any(axis=1).mean() < 1.0
    held = read_input(spec, makehuman, retarget=retarget(contacts=("feet",)))
    free = read_input(spec, makehuman, retarget=retarget())
    assert any(line.startswith("contacts:") for line in held.report), held.report
    slide_held = sliding(posed_joints(makehuman, held.seq)[:, feet], contacts)
    slide_free = sliding(posed_joints(makehuman, free.seq)[:, feet], contacts)
    slide_source = sliding(plan.scale * pos_s, contacts)
    assert slide_held <= slide_source + 0.005
    assert slide_held < 0.5 * slide_free
    # joints not on the held chains are untouched
    keep = [makehuman.joint_names.index(n) for n in ("spine_02", "head", "hand_l")]
    np.testing.assert_allclose(held.seq.rotations[:, keep], free.seq.rotations[:, keep])


def test_real_cmu_walk_onto_makehuman(makehuman):
    from posecli.readers.bvh import read_bvh

    source = read_bvh(CMU_WALK)
    read = read_input(CMU_WALK, makehuman)
    assert "cmu_max skeleton (31 joints)" in read.report[0]
    plan = makehuman_plan(source, makehuman)
    check_directions(plan, makehuman, read.seq, source)  # the floor: test_retarget_floor.py


def test_keep_contacts_on_a_single_chain_and_on_the_root():
    from posecli.ik.contacts import keep_contacts

    # a three-joint arm from the root: the held tip drifts in the input, stays in the output
    parents, rest = np.array([-1, 0, 1]), np.array([[0, 0, 0], [0.5, 0, 0], [1.0, 0, 0]])
    frames = 6
    turn = rotvec_to_matrix(np.stack([np.zeros(frames), np.zeros(frames),
                                      np.linspace(0, 0.3, frames)], -1))
    rotations = np.broadcast_to(np.eye(3), (frames, 3, 3, 3)).copy()
    rotations[:, 1] = turn
    held = np.ones((frames, 1), dtype=bool)
    result = keep_contacts(parents, rest, rotations, np.zeros((frames, 3)), np.array([2]), held,
                           30.0)
    motion = SkeletonMotion(("a", "b", "c"), parents, rest - np.r_[[[0, 0, 0]], rest[:2]],
                            result.rotations, np.zeros((frames, 3)), 30.0)
    tip = motion.world()[1][:, 2]
    np.testing.assert_allclose(tip, np.broadcast_to(tip[0], tip.shape), atol=1e-3)
    assert result.solved == frames
    # holding the root itself: nothing can move it, nothing changes
    same = keep_contacts(parents, rest, rotations, np.zeros((frames, 3)), np.array([0]), held,
                         30.0)
    assert same.solved == 0
    np.testing.assert_array_equal(same.rotations, rotations)


def test_detect_contacts_and_hold_goals():
    fps = 10.0
    y = np.array([0.3, 0.1, 0.0, 0.0, 0.0, 0.0, 0.02, 0.4])
    x = np.array([0.0, 0.1, 0.2, 0.2, 0.21, 0.22, 0.23, 0.5])
    pos = np.stack([x, y, np.zeros_like(x)], -1)[:, None]
    flags = detect_contacts(pos, np.zeros(1), 0.0, 1.0, fps, height=0.05, speed=0.6)
    np.testing.assert_array_equal(flags[:, 0], [0, 0, 0, 1, 1, 1, 0, 0])
    goals, active = hold_goals(flags, pos, blend=1)
    np.testing.assert_allclose(goals[3:6, 0], np.broadcast_to(pos[3, 0], (3, 3)))
    np.testing.assert_allclose(goals[6, 0], (pos[3, 0] + pos[6, 0]) / 2)
    np.testing.assert_array_equal(active[:, 0], [0, 0, 0, 1, 1, 1, 1, 0])
    np.testing.assert_allclose(goals[:3], pos[:3])


# --- Joint maps ----------------------------------------------------------------------------

SCHEME_NAMES = {
    "smpl": ["pelvis", "left_hip", "left_knee", "left_ankle", "left_foot", "spine1", "spine2",
             "spine3", "neck", "head", "left_collar", "left_shoulder", "left_elbow"],
    "makehuman": ["pelvis", "spine_01", "spine_02", "spine_03", "neck_01", "head", "thigh_l",
                  "calf_l", "foot_l", "ball_l", "clavicle_l", "upperarm_l", "lowerarm_l"],
    "mixamo": ["mixamorig:Hips", "mixamorig:Spine", "mixamorig:Spine1", "mixamorig:Spine2",
               "mixamorig:Neck", "mixamorig:Head", "mixamorig:LeftUpLeg", "mixamorig:LeftLeg",
               "mixamorig:LeftHandThumb1"],
    "cmu": ["Hips", "LHipJoint", "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToeBase",
            "LowerBack", "Spine", "Spine1", "Neck", "Neck1", "Head", "LThumb"],
    "cmu_max": ["Hips", "LHipJoint", "LeftHip", "LeftKnee", "LeftAnkle", "LeftToe", "lowerback",
                "Chest", "Chest2", "lowerneck", "Neck", "Head", "LeftCollar", "LeftShoulder",
                "LeftElbow", "LeftWrist", "lhand", "LFingers", "LThumb"],
    "cmu_asf": ["hip", "lhipjoint", "lfemur", "ltibia", "lfoot", "ltoes", "lowerback",
                "upperback", "thorax", "lowerneck", "upperneck", "head", "lclavicle",
                "lhumerus", "lradius", "lwrist", "lhand"],
    "bandai": ["Hips", "Spine", "Chest", "Neck", "Head", "Shoulder_L", "UpperArm_L",
               "LowerArm_L", "Hand_L", "UpperLeg_L", "LowerLeg_L", "Foot_L", "Toes_L"],
    "unity": ["Hips", "Spine", "Chest", "UpperChest", "Neck", "Head", "LeftShoulder",
              "LeftUpperArm", "LeftLowerArm", "LeftHand", "LeftUpperLeg", "LeftLowerLeg",
              "LeftFoot", "LeftToes"],
    "rokoko": ["Hips", "Spine1", "Spine2", "Spine3", "Spine4", "Neck", "Head", "LeftThigh",
               "LeftShin", "LeftFoot", "LeftToe", "LeftFinger1Proximal"],
    "biped": ["Bip01", "Bip01 Pelvis", "Bip01 Spine", "Bip01 Spine1", "Bip01 Neck",
              "Bip01 Head", "Bip01 L Thigh", "Bip01 L Calf", "Bip01 L Foot", "Bip01 L Toe0"],
}


@pytest.mark.parametrize("scheme", sorted(SCHEME_NAMES))
def test_detect_scheme_from_names(scheme):
    assert detect_scheme(SCHEME_NAMES[scheme])[0] == scheme
    shouted = [n.upper() for n in SCHEME_NAMES[scheme]]
    assert detect_scheme(shouted)[0] == scheme


def test_every_scheme_names_parts_from_the_canonical_set():
    from posecli.motion.joint_maps import PARTS

    for table in SCHEMES.values():
        assert set(table.values()) <= set(PARTS)
    assert normalise(["Character1_Hips", "Character1_LeftArm"]) == ["hips", "leftarm"]
    assert detect_scheme(["j0", "j1", "j2"]) == (None, 0)


def test_chest_is_where_the_arms_meet():
    # MotionBuilder files with only Spine and Spine1: the shoulders hang from Spine1
    joints = [j for j in MB_JOINTS if j[0] != "Spine2"]
    joints = [(n, "Spine1" if p == "Spine2" else p, w) for n, p, w in joints]
    sk = skeleton(joints)
    parts = body_parts(sk.names, sk.parents)
    assert sk.names[parts["chest"]] == "Spine1" and sk.names[parts["spine"]] == "Spine"
    assert "spine1" not in parts


def test_user_map_overrides_and_unmaps(makehuman):
    source = skeleton(MB_JOINTS)
    names = list(makehuman.joint_names)
    auto = build_map(names, makehuman.parents, source.names, source.parents)
    assert source.names[auto[names.index("upperarm_l")]] == "LeftArm"
    user = build_map(names, makehuman.parents, source.names, source.parents,
                     {"head": None, "Root": "Hips", "pelvis": None})
    assert user[names.index("head")] == -1 and source.names[user[0]] == "Hips"
    # a user map alone carries a source the schemes do not know
    odd = SkeletonMotion(("a", "b"), np.array([-1, 0]), np.array([[0, 1.0, 0], [0, 0.5, 0]]),
                         np.eye(3)[None, None].repeat(2, 1), np.zeros((1, 3)), 30.0)
    only = build_map(names, makehuman.parents, odd.names, odd.parents,
                     {"pelvis": "a", "spine_01": "b"})
    assert sorted(only[only >= 0].tolist()) == [0, 1]


def test_foot_joints_by_name_or_by_height(makehuman):
    from posecli.motion.joint_maps import foot_joints

    _, rest = makehuman.shape()
    names = list(makehuman.joint_names)
    parts = body_parts(names, makehuman.parents)
    feet = ["ball_l", "ball_r", "foot_l", "foot_r"]
    assert sorted(names[j] for j in foot_joints(parts, makehuman.parents, rest)) == feet
    # without names: the joints near the lowest one, not Root (on the floor, but the whole
    # body hangs from it)
    assert sorted(names[j] for j in foot_joints({}, makehuman.parents, rest)) == feet


@pytest.mark.parametrize("user, message", [
    ({"uperarm_l": "LeftArm"}, "uperarm_l: no such target joint; did you mean upperarm_l"),
    ({"upperarm_l": "LeftArmm"}, "LeftArmm: no such source joint; did you mean LeftArm"),
    ({"zzz": "LeftArm"}, r"zzz: no such target joint; \(53 target joints: Root, pelvis, "),
    ({"upperarm_l": "LeftArm", "lowerarm_l": "LeftArm"}, "mapped to several target joints"),
])
def test_bad_user_maps(user, message, makehuman):
    source = skeleton(MB_JOINTS)
    with pytest.raises(PosecliError, match=message):
        build_map(makehuman.joint_names, makehuman.parents, source.names, source.parents, user)


def test_no_scheme_and_no_map_is_an_error(makehuman):
    odd = ("a", "b", "c")
    with pytest.raises(PosecliError, match="source skeleton's joint names .* follow no known"):
        build_map(makehuman.joint_names, makehuman.parents, odd, np.array([-1, 0, 1]))


def test_all_null_map_maps_nothing(makehuman):
    source = skeleton(MB_JOINTS)
    names = list(makehuman.joint_names)
    with pytest.raises(PosecliError, match="maps no target joint"):
        build_map(names, makehuman.parents, source.names, source.parents,
                  {n: None for n in names})


# --- CLI -----------------------------------------------------------------------------------

def write(path: Path, text: str) -> str:
    path.write_text(text)
    return str(path)


def odd_model(path: Path) -> str:
    from posecli.model.synthetic import random_model_arrays

    arrays = random_model_arrays(40, 5, 2, seed=1)
    arrays["joint_names"] = np.array(["alpha", "beta", "gamma", "delta", "epsilon"])
    np.savez(path, **arrays)
    return str(path)


def error_cases(tmp: Path) -> list[tuple[list[str], str]]:
    spec = write(tmp / "still.yaml", "pose: {}\n")
    return [
        (["--map", write(tmp / "bad.yaml", "uperarm_l: left_shoulder\n")],
         "no such target joint; did you mean upperarm_l"),
        (["--map", write(tmp / "bad2.yaml", "upperarm_l: left_shouldr\n")],
         "no such source joint; did you mean left_shoulder"),
        (["--map", write(tmp / "null.yaml", "".join(
            f"{n}: null\n" for n in load_model("makehuman").joint_names))],
         "maps no target joint"),
        (["--map", write(tmp / "list.yaml", "- a\n- b\n")], "expected a mapping"),
        (["--map", write(tmp / "syntax.yaml", "head: [neck\n")], "line 2, column 1: YAML syntax"),
        (["--map", write(tmp / "num.yaml", "head: 3\n")], "expected a joint name or null"),
        (["--map", str(tmp / "missing.yaml")], "missing.yaml"),
        (["--source-model", odd_model(tmp / "odd.npz"), "SPEC", spec],
         "follow no known scheme"),
    ]


@pytest.mark.parametrize("case", range(8))
def test_cli_errors_one_line_exit_1_no_file(case, tmp_path, runner):
    args, message = error_cases(tmp_path)[case]
    spec = WALK
    if "SPEC" in args:
        spec = args[args.index("SPEC") + 1]
        args = args[:args.index("SPEC")]
    if "--source-model" not in args:
        args = [*args, "--source-model", "tiny"]
    out = tmp_path / "out.glb"
    result = runner.invoke(cli, ["pose", "makehuman", spec, "-o", str(out), *args])
    assert result.exit_code == 1, result.output
    lines = result.stderr.strip().splitlines() if hasattr(result, "stderr") else []
    assert len(lines) == 1 and lines[0].startswith("posecli: error: ") and message in lines[0]
    assert result.exception is None or isinstance(result.exception, SystemExit)
    assert not out.exists()


def test_cli_map_and_contacts_need_a_retarget(tmp_path, runner):
    result = runner.invoke(cli, ["pose", "tiny", WALK, "-o", str(tmp_path / "w.glb"),
                                 "--contacts", "feet"])
    assert result.exit_code == 1 and "apply to a retarget" in result.stderr
    result = runner.invoke(cli, ["pose", "tiny", WALK, "-o", str(tmp_path / "w.glb"),
                                 "--contacts", "toes"])
    assert result.exit_code == 2
    assert not (tmp_path / "w.glb").exists()


def test_cli_retarget_subprocess_and_save_motion(tmp_path, makehuman):
    out, motion = tmp_path / "walk.glb", tmp_path / "walk.npz"
    done = subprocess.run(
        [sys.executable, "-m", "posecli", "pose", "makehuman", WALK, "--source-model", "tiny",
         "--contacts", "feet", "-o", str(out), "--save-motion", str(motion),
         "--dtype", "float64"],
        capture_output=True, text=True, cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert "retarget:" in done.stderr and "contacts:" in done.stderr
    assert out.stat().st_size > 1000
    from _gltf import assert_valid

    assert_valid(out)
    with np.load(motion, allow_pickle=False) as data:
        assert set(data.files) == {"poses", "trans", "betas", "mocap_framerate"}
        assert data["poses"].shape == (61, 3 * makehuman.num_joints)
    again = read_motion(motion, makehuman)
    want = read_input(WALK, makehuman, retarget=Retarget("tiny", contacts=("feet",))).seq
    np.testing.assert_allclose(again.rotations, want.rotations, atol=1e-9)
    np.testing.assert_allclose(again.transl, want.transl, atol=1e-12)
    assert again.fps == 30.0
    bad = subprocess.run(
        [sys.executable, "-m", "posecli", "pose", "makehuman", WALK, "--source-model", "tiny",
         "--map", write(tmp_path / "m.yaml", "hed: head\n"), "-o", str(tmp_path / "x.glb")],
        capture_output=True, text=True, cwd=tmp_path)
    assert bad.returncode == 1 and len(bad.stderr.strip().splitlines()) == 1
    assert "did you mean head" in bad.stderr and not (tmp_path / "x.glb").exists()


def test_cli_batch_passes_the_retarget(tmp_path, runner):
    result = runner.invoke(cli, ["batch", "makehuman", WALK, "--source-model", "tiny", "-q",
                                 "-o", str(tmp_path / "{stem}.glb")])
    assert result.exit_code == 0, result.output
    assert (tmp_path / "walk.glb").exists()
    # and --partial: a map that leaves the head out is refused without it, taken with it
    nohead = write(tmp_path / "nohead.yaml", "head: null\n")
    args = ["batch", "makehuman", WALK, "--source-model", "tiny", "-q", "--map", nohead,
            "-o", str(tmp_path / "p_{stem}.glb")]
    result = runner.invoke(cli, args)
    assert result.exit_code == 1 and "head (head)" in result.stderr
    assert not (tmp_path / "p_walk.glb").exists()
    result = runner.invoke(cli, [*args, "--partial"])
    assert result.exit_code == 0, result.output
    assert (tmp_path / "p_walk.glb").exists()


# --- BVH sources ---------------------------------------------------------------------------

def bvh_text(motion: SkeletonMotion, unit: float = 0.01) -> str:
    """A BVH file of ``motion`` (centimetres, ZXY rotation channels), written independently."""
    from posecli.kernels.euler import matrix_to_euler

    names, parents = motion.names, motion.parents
    lines = ["HIERARCHY"]
    order = []

    def emit(j, depth):
        pad = "  " * depth
        kind = "ROOT" if parents[j] < 0 else "JOINT"
        lines.append(f"{pad}{kind} {names[j]}")
        lines.append(f"{pad}{{")
        off = motion.offsets[j] / unit
        lines.append(f"{pad}  OFFSET {off[0]:.9f} {off[1]:.9f} {off[2]:.9f}")
        chans = "Zrotation Xrotation Yrotation"
        if parents[j] < 0:
            lines.append(f"{pad}  CHANNELS 6 Xposition Yposition Zposition {chans}")
        else:
            lines.append(f"{pad}  CHANNELS 3 {chans}")
        order.append(j)
        kids = np.flatnonzero(parents == j)
        for c in kids:
            emit(int(c), depth + 1)
        if not len(kids):
            lines.extend([f"{pad}  End Site", f"{pad}  {{", f"{pad}    OFFSET 0 2 0",
                          f"{pad}  }}"])
        lines.append(f"{pad}}}")

    emit(motion.root, 0)
    lines += ["MOTION", f"Frames: {motion.num_frames}", f"Frame Time: {1 / motion.fps:.9f}"]
    angles_deg = np.degrees(matrix_to_euler(motion.rotations, "ZXY"))
    for f in range(motion.num_frames):
        # the root's position channels are its world position (they replace its offset)
        row = list(motion.root_positions[f] / unit)
        for j in order:
            row += list(angles_deg[f, j])
        lines.append(" ".join(f"{v:.9f}" for v in row))
    return "\n".join(lines) + "\n"


def test_bvh_onto_makehuman_through_the_cli(tmp_path, runner, makehuman):
    source = with_motion(skeleton(MB_JOINTS), frames=24, seed=9)
    path = tmp_path / "walk.bvh"
    path.write_text(bvh_text(source))
    out = tmp_path / "walk.glb"
    result = runner.invoke(cli, ["pose", "makehuman", str(path), "-o", str(out), "--dtype",
                                 "float64", "--save-motion", str(tmp_path / "m.npz")])
    assert result.exit_code == 0, result.output
    assert "retarget:" in result.stderr and "mixamo skeleton" in result.stderr
    assert out.exists()
    saved = read_motion(tmp_path / "m.npz", makehuman)
    want, _ = retarget_onto(source, makehuman, Retarget(), "walk")
    np.testing.assert_allclose(posed_joints(makehuman, saved), posed_joints(makehuman, want),
                               atol=1e-6)
    # --source-model does not go with a BVH file; a map for it does
    result = runner.invoke(cli, ["pose", "makehuman", str(path), "-o", str(tmp_path / "x.glb"),
                                 "--source-model", "tiny"])
    assert result.exit_code == 1 and "carries its own skeleton" in result.stderr
    mapped = tmp_path / "map.yaml"
    mapped.write_text("head: null\nneck_01: Neck\n")
    args = ["pose", "makehuman", str(path), "-o", str(tmp_path / "f.glb"), "--map", str(mapped),
            "--contacts", "feet,hands", "--fps", "15", "--frames", "0:10", "--save-motion",
            str(tmp_path / "f.npz")]
    result = runner.invoke(cli, args)  # the head unmapped: refused unless --partial
    assert result.exit_code == 1 and not (tmp_path / "f.glb").exists()
    assert result.stderr.count("\n") == 1
    assert "leaves main body parts unmapped: head (head); give --map" in result.stderr
    result = runner.invoke(cli, [*args, "--partial"])
    assert result.exit_code == 0, result.output
    assert "unmapped main parts: head" in result.stderr
    assert "contacts:" in result.stderr
    resampled = read_motion(tmp_path / "f.npz", makehuman)
    assert resampled.fps == 15.0 and resampled.num_frames == 10


def test_retarget_skeleton_motion_matches_the_arrays(makehuman):
    from posecli.motion.retarget import retarget

    source = with_motion(skeleton(MB_JOINTS), frames=6)
    plan = makehuman_plan(source, makehuman)
    moved = retarget(source, plan, makehuman.joint_names)
    local, root = retarget_arrays(plan, *source.world())
    np.testing.assert_array_equal(moved.rotations, local)
    np.testing.assert_array_equal(moved.root_positions, root)
    np.testing.assert_allclose(moved.rest_joints(), plan.rest, atol=1e-12)


def test_bvh_with_unknown_names_needs_a_map(tmp_path, runner):
    joints = [(f"bone{i}", None if i == 0 else f"bone{i - 1}", (0, 0.3 * i, 0))
              for i in range(4)]
    path = tmp_path / "odd.bvh"
    path.write_text(bvh_text(with_motion(skeleton(joints), frames=3)))
    out = tmp_path / "odd.glb"
    result = runner.invoke(cli, ["pose", "makehuman", str(path), "-o", str(out)])
    assert result.exit_code == 1
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "follow no known scheme" in lines[0] and "--map" in lines[0]
    assert not out.exists()
    mapped = tmp_path / "map.yaml"
    mapped.write_text("pelvis: bone0\nspine_01: bone1\nspine_02: bone2\n")
    result = runner.invoke(cli, ["pose", "makehuman", str(path), "-o", str(out), "--map",
                                 str(mapped), "--partial"])
    assert result.exit_code == 0, result.output
    assert out.exists()


def cmu_joints():
    """CMU's MotionBuilder-friendly layout: hip, back, neck and shoulder joints of no length
    (LHipJoint, LowerBack and Neck on their parents), Neck1 at the base of the neck."""
    joints = [("Hips", None, (0, 0.95, 0)), ("LowerBack", "Hips", (0, 0.95, 0)),
              ("Spine", "LowerBack", (0, 1.08, -0.01)), ("Spine1", "Spine", (0, 1.22, -0.02)),
              ("Neck", "Spine1", (0, 1.22, -0.02)), ("Neck1", "Neck", (0, 1.45, 0)),
              ("Head", "Neck1", (0, 1.56, 0.02))]
    for side, s, x in (("Left", "L", 1), ("Right", "R", -1)):
        joints += [
            (f"{s}HipJoint", "Hips", (0, 0.95, 0)),
            (f"{side}UpLeg", f"{s}HipJoint", (0.1 * x, 0.86, 0.04)),
            (f"{side}Leg", f"{side}UpLeg", (0.13 * x, 0.49, 0.04)),
            (f"{side}Foot", f"{side}Leg", (0.16 * x, 0.08, 0.04)),
            (f"{side}ToeBase", f"{side}Foot", (0.17 * x, 0.05, 0.15)),
            (f"{side}Shoulder", "Spine1", (0, 1.22, -0.02)),
            (f"{side}Arm", f"{side}Shoulder", (0.18 * x, 1.4, -0.02)),
            (f"{side}ForeArm", f"{side}Arm", (0.46 * x, 1.4, -0.02)),
            (f"{side}Hand", f"{side}ForeArm", (0.65 * x, 1.4, -0.02)),
            (f"{side}FingerBase", f"{side}Hand", (0.65 * x, 1.4, -0.02)),
            (f"{side}HandIndex1", f"{side}FingerBase", (0.7 * x, 1.4, -0.02)),
            (f"{s}Thumb", f"{side}Hand", (0.65 * x, 1.4, -0.02)),
        ]
    return joints


def test_cmu_layout_with_zero_length_bones_onto_makehuman(makehuman):
    source = with_motion(skeleton(cmu_joints()), frames=20, seed=11)
    assert detect_scheme(source.names)[0] == "cmu"
    names = list(makehuman.joint_names)
    plan = makehuman_plan(source, makehuman)
    mapped = {names[t]: source.names[s] for t, s in enumerate(plan.mapping) if s >= 0}
    assert mapped["neck_01"] == "Neck1" and mapped["spine_03"] == "Spine1"
    assert mapped["spine_01"] == "LowerBack" and mapped["index_01_l"] == "LeftHandIndex1"
    # the bone from the pelvis is measured past the LowerBack of no length
    assert names[plan.direction_child[names.index("pelvis")]] == "spine_02"
    # and the pelvis's own bone (to spine_01, leaning 24 degrees back at rest) is turned onto
    # the source's upright spine: LowerBack continues nothing, the chain goes on at Spine
    pelvis, spine_01 = names.index("pelvis"), names.index("spine_01")
    _, t_rest = makehuman.shape()
    s_rest = source.rest_joints()
    own = plan.align[pelvis] @ (t_rest[spine_01] - t_rest[pelvis])
    assert angles(own, s_rest[source.names.index("Spine")] - s_rest[0]) < 1e-6
    pelvis_turn = np.degrees(np.linalg.norm(matrix_to_rotvec(plan.align[pelvis])))
    assert 15.0 < pelvis_turn < 30.0
    seq, _ = retarget_onto(source, makehuman, Retarget(plant=False), "cmu")
    # a bone with no joint between its ends in either skeleton points exactly along; through
    # unmapped source joints that turn (CMU's Neck, FingerBase) it cannot: the target has no
    # joint there to follow them
    pos_t, pos_s = posed_joints(makehuman, seq), source.world()[1]

    def direct(j):
        c, p = plan.direction_child[j], makehuman.parents[j]
        return (c >= 0 and makehuman.parents[c] == j
                and source.parents[plan.mapping[c]] == plan.mapping[j]
                and not (p >= 0 and plan.mapping[p] >= 0  # not a span's second bone
                         and np.allclose(s_rest[plan.mapping[j]], s_rest[plan.mapping[p]])))

    kids = np.array([j for j in range(len(names)) if direct(j)])
    c = plan.direction_child[kids]
    assert len(kids) >= 12
    assert np.max(angles(pos_t[:, c] - pos_t[:, kids],
                         pos_s[:, plan.mapping[c]] - pos_s[:, plan.mapping[kids]])) < 1e-4


def test_source_rest_off_its_floor_lands_on_the_floor(makehuman):
    # CMU's files (and SMPL's template) have the hips at the origin at rest, below the feet
    # of the motion's floor at y = 0: the target stands on that floor all the same
    base = with_motion(skeleton(MB_JOINTS), frames=15, seed=2)
    hips = base.offsets[0].copy()
    offsets = base.offsets.copy()
    offsets[0] = 0.0
    hung = SkeletonMotion(base.names, base.parents, offsets, base.rotations,
                          base.root_positions, 30.0)
    assert hung.rest_joints()[:, 1].min() < -0.9
    seq, _ = retarget_onto(hung, makehuman, Retarget(), "hung")
    same, _ = retarget_onto(base, makehuman, Retarget(), "standing")
    np.testing.assert_allclose(posed_joints(makehuman, seq), posed_joints(makehuman, same),
                               atol=1e-9)
    assert hips[1] > 0.9


def test_an_identity_map_gives_the_motion_back_exactly(runner, tmp_path):
    """tiny's own BVH with a --map of every joint onto itself poses tiny as the BVH alone does
    (shape, floor and root included, byte for byte); a map that changes one joint retargets."""
    walk = str(ROOT / "configs" / "walk.yaml")
    done = runner.invoke(cli, ["pose", "tiny", walk, "-o", str(tmp_path / "t.bvh")])
    assert done.exit_code == 0, done.output
    names = load_model("tiny").joint_names
    (tmp_path / "same.yaml").write_text("".join(f"{n}: {n}\n" for n in names))
    (tmp_path / "other.yaml").write_text("head: null\n")
    out = {}
    for name, extra in (("plain", []), ("same", ["--map", str(tmp_path / "same.yaml")]),
                        ("other", ["--map", str(tmp_path / "other.yaml"), "--partial"])):
        target = tmp_path / name / "walk.glb"  # one name: the glTF names its node by it
        done = runner.invoke(cli, ["pose", "tiny", str(tmp_path / "t.bvh"), "-o", str(target),
                                   *extra])
        assert done.exit_code == 0, done.output
        out[name] = (target.read_bytes(), done.stderr)
    assert out["same"] == out["plain"] and "retarget:" not in out["same"][1]
    assert out["other"][0] != out["plain"][0] and "retarget:" in out["other"][1]
