"""Conventions pinned by known values written out in the test, never derived from posecli's
own constants: the Z-up conversion of motion files, rotation matrices in specs, and the SMPL
family's published tables."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

import posecli
from posecli.model.families import FAMILIES
from posecli.motion.spec import load_document, parse_pose_spec
from posecli.readers.amass import read_motion

import smplx_tables as published

S = float(np.sqrt(0.5))


@pytest.fixture(scope="module")
def tiny():
    return posecli.load_model("tiny", dtype="float64")


def _motion(path, tiny, root_rotvec, trans):
    poses = np.zeros((1, 3 * tiny.num_joints))
    poses[0, :3] = root_rotvec
    np.savez(path, poses=poses, trans=np.array([trans], float), mocap_framerate=30.0)
    return path


# --- --motion-up z ---------------------------------------------------------------------------
# AMASS stores bodies Z-up: the canonical Y-up body turned +90 degrees about X (its up +y goes
# to +z, its facing +z goes to -y). Converted to posecli's Y-up world, (x, y, z) -> (x, z, -y),
# that body must stand upright again, facing +Z, its root at the converted position.

def test_convention_z_up_capture_stands_up_facing_plus_z(tiny, tmp_path):
    trans = (0.5, -2.0, 0.9)
    path = _motion(tmp_path / "m.npz", tiny, (np.pi / 2, 0, 0), trans)
    seq = read_motion(path, tiny, up="z")
    out = tiny.forward(pose=seq.rotations, transl=seq.transl)
    _, rest = tiny.shape()
    names = tiny.joint_names
    joints = out.joints[0]
    # the root joint: at J_root + trans in the capture's Z-up world, i.e. at
    # (jx + 0.5, jy - 2.0, jz + 0.9) there, which is (x, z, -y) in posecli's world
    jx, jy, jz = rest[0]
    np.testing.assert_allclose(joints[0], [jx + 0.5, jz + 0.9, -(jy - 2.0)], atol=1e-9)
    # upright: every joint sits where the rest pose puts it relative to the root
    np.testing.assert_allclose(joints - joints[0], rest - rest[0], atol=1e-9)
    head, pelvis = joints[names.index("head")], joints[names.index("pelvis")]
    assert head[1] - pelvis[1] > 0.4  # head above pelvis along +y
    # facing +Z: the feet point forward from the ankles
    foot, ankle = joints[names.index("left_foot")], joints[names.index("left_ankle")]
    assert foot[2] - ankle[2] > 0.05


def test_convention_z_up_turns_a_capture_that_lies_on_its_back(tiny, tmp_path):
    # No root rotation in a Z-up capture: the Y-up body lies along the capture's +y axis, its
    # head towards +y, its front up (+z). In posecli's world that is: head towards -z, front up.
    path = _motion(tmp_path / "m.npz", tiny, (0, 0, 0), (0, 0, 0))
    seq = read_motion(path, tiny, up="z")
    joints = tiny.forward(pose=seq.rotations, transl=seq.transl).joints[0]
    names = tiny.joint_names
    up = joints[names.index("head")] - joints[names.index("pelvis")]
    assert up[2] < -0.4 and abs(up[1]) < 0.1
    forward = joints[names.index("left_foot")] - joints[names.index("left_ankle")]
    assert forward[1] > 0.05


def test_convention_motion_up_through_the_command(tmp_path, tiny):
    path = _motion(tmp_path / "m.npz", tiny, (np.pi / 2, 0, 0), (0, 0, 0))
    out = tmp_path / "j.json"
    subprocess.run([sys.executable, "-m", "posecli", "pose", "tiny", str(path), "--motion-up",
                    "z", "-o", str(tmp_path / "m.obj"), "--joints", str(out)], check=True)
    points = json.loads(out.read_text())["points"]
    _, rest = tiny.shape()
    # upright, the root joint at J_root (its Z-up position with no translation) taken to Y-up
    jx, jy, jz = rest[0]
    head = rest[tiny.joint_names.index("head")] - rest[0]
    np.testing.assert_allclose(points["head"], head + [jx, jz, -jy], atol=1e-5)


# --- matrix: rotations in specs --------------------------------------------------------------

KNOWN_MATRICES = [
    # (matrix rows, where it sends x, y and z)
    ([[0, -1, 0], [1, 0, 0], [0, 0, 1]], [[0, 1, 0], [-1, 0, 0], [0, 0, 1]]),  # 90 deg about z
    ([[1, 0, 0], [0, -1, 0], [0, 0, -1]], [[1, 0, 0], [0, -1, 0], [0, 0, -1]]),  # 180 about x
    ([[0, 0, 1], [1, 0, 0], [0, 1, 0]], [[0, 1, 0], [0, 0, 1], [1, 0, 0]]),  # 120 about (1,1,1)
    ([[1, 0, 0], [0, S, -S], [0, S, S]], [[1, 0, 0], [0, S, S], [0, -S, S]]),  # 45 about x
]


@pytest.mark.parametrize("rows,images", KNOWN_MATRICES)
def test_convention_matrix_rotations_map_the_axes(tiny, rows, images):
    text = f"pose: {{left_elbow: {{matrix: {rows}}}}}"
    spec = parse_pose_spec(load_document(text, "s.yaml"), tiny, "s.yaml")
    r = spec.rotations[tiny.joint_names.index("left_elbow")]
    np.testing.assert_allclose(r @ np.eye(3), np.array(images).T, atol=1e-12)


@pytest.mark.parametrize("matrix,rotvec", [
    ([[0, -1, 0], [1, 0, 0], [0, 0, 1]], [0, 0, float(np.pi / 2)]),
    ([[0, 0, 1], [1, 0, 0], [0, 1, 0]], [float(2 * np.pi / 3 / np.sqrt(3))] * 3),
    ([[1, 0, 0], [0, S, -S], [0, S, S]], [float(np.pi / 4), 0, 0]),
])
def test_convention_matrix_poses_like_its_axis_angle(tiny, matrix, rotvec):
    def posed(rotation):
        doc = load_document(f"pose: {{left_shoulder: {rotation}}}", "s.yaml")
        spec = parse_pose_spec(doc, tiny, "s.yaml")
        return tiny.forward(pose=spec.rotations, betas=spec.betas).vertices

    np.testing.assert_allclose(posed(f"{{matrix: {matrix}}}"),
                               posed(f"{{axis_angle: {list(rotvec)}}}"), atol=1e-9)


def test_convention_nearly_orthonormal_matrix_is_projected(tiny):
    noisy = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1]]) + 2e-4 * np.array(
        [[1, 0, -1], [0, 1, 0], [1, 0, 0]])
    text = f"pose: {{neck: {{matrix: {noisy.tolist()}}}}}"
    spec = parse_pose_spec(load_document(text, "s.yaml"), tiny, "s.yaml")
    r = spec.rotations[tiny.joint_names.index("neck")]
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(r, [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=5e-4)


# --- the SMPL family's tables against smplx's published ones ----------------------------------

@pytest.mark.parametrize("name", list(published.FAMILY))
def test_family_tables_match_smplx(name):
    vertices, _, names, parents, _ = published.FAMILY[name]
    fam = FAMILIES[name]
    assert fam.num_vertices == vertices
    assert list(fam.parents) == parents
    if names is not None:
        assert list(fam.joint_names) == names


def test_keypoint_vertex_ids_match_smplx():
    assert list(FAMILIES["smpl"].keypoint_ids) == published.SMPLH_EXTRA_IDS
    assert list(FAMILIES["smplh"].keypoint_ids) == published.SMPLH_EXTRA_IDS
    assert list(FAMILIES["smplx"].keypoint_ids) == published.SMPLX_EXTRA_IDS
    assert list(FAMILIES["mano"].keypoint_ids) == published.MANO_TIP_IDS
    for name in ("smpl", "smplh", "smplx"):
        assert list(FAMILIES[name].keypoint_names) == published.EXTRA_NAMES
    # spot values straight from smplx/vertex_ids.py
    assert FAMILIES["smplx"].keypoint_ids[0] == 9120  # nose
    assert FAMILIES["smplh"].keypoint_ids[16] == 6191  # right thumb tip
