"""Behaviours that wrong implementations got past the rest of the suite with (see
tools/mutants.py): each test states its expected values literally or computes them
independently."""

import json
import struct

import numpy as np
import pytest

import posecli
from posecli.errors import PosecliError
from posecli.kernels.axes import up_axis_convert, up_axis_rotation
from posecli.model.families import FAMILIES
from posecli.model.synthetic import random_model_arrays
from posecli.motion.sequence import Sequence, parse_frames, resample
from posecli.motion.skeleton import SkeletonMotion
from posecli.motion.spec import load_document, parse_pose_spec
from posecli.readers.bvh import bvh_motion, parse_bvh
from posecli.readers.native import load_native
from posecli.writers.bvh import export_bvh
from posecli.writers.gltf import Document
from posecli.writers.mesh import Mesh
from posecli.writers.obj import export_obj
from posecli.writers.ply import export_ply

import smplx_tables


def test_up_axis_rotation_z_is_plus_90_about_x():
    r = up_axis_rotation("z")
    # +Y (posecli's up) becomes +Z, +Z becomes -Y, X stays
    np.testing.assert_array_equal(r @ [0.0, 1.0, 0.0], [0.0, 0.0, 1.0])
    np.testing.assert_array_equal(r @ [0.0, 0.0, 1.0], [0.0, -1.0, 0.0])
    np.testing.assert_array_equal(r @ [1.0, 0.0, 0.0], [1.0, 0.0, 0.0])
    p = np.array([[0.3, -1.2, 2.5]])
    np.testing.assert_array_equal(up_axis_convert(p, "z"), p @ r.T)
    np.testing.assert_array_equal(up_axis_rotation("y"), np.eye(3))


def _chain_motion():
    rng = np.random.default_rng(3)
    frames = 4
    offsets = np.array([[0.0, 0.9, 0.0], [0.0, 0.3, 0.1], [0.2, 0.25, 0.0]])
    angles = rng.uniform(-0.6, 0.6, (frames, 3, 3))
    from scipy.spatial.transform import Rotation
    rotations = Rotation.from_rotvec(angles.reshape(-1, 3)).as_matrix().reshape(frames, 3, 3, 3)
    roots = np.array([[0.0, 0.9, 0.0], [0.1, 0.95, 0.0], [0.2, 1.0, -0.1], [0.3, 0.9, -0.2]])
    translations = np.broadcast_to(offsets, (frames, 3, 3)).copy()
    translations[:, 1] += [[0.0, 0.0, 0.0], [0.05, 0.0, 0.0], [0.1, -0.02, 0.0],
                           [0.0, 0.04, 0.03]]
    return SkeletonMotion(("hips", "spine", "head"), np.array([-1, 0, 1]), offsets, rotations,
                          roots, 30.0, translations=translations)


def test_bvh_round_trip_of_moving_joint_positions():
    motion = _chain_motion()
    back = bvh_motion(parse_bvh(export_bvh(motion, order="XYZ"), "m.bvh"), scale=1.0)
    # the written position channels of the moving joint are its translation (they replace
    # the offset, as Blender's importer reads them)
    text = export_bvh(motion, order="XYZ").decode()
    assert text.count("CHANNELS 6") == 2
    np.testing.assert_allclose(back.world()[1], motion.world()[1], atol=1e-6)
    np.testing.assert_allclose(back.translations[:, 1], motion.translations[:, 1], atol=1e-7)


def test_bvh_z_up_writes_the_y_up_skeleton_upright_in_z():
    motion = _chain_motion()
    text = export_bvh(motion, order="ZXY", up="z").decode()
    # the spine's rest offset (0, 0.3, 0.1) in a Z-up frame is (0, -0.1, 0.3)
    assert "OFFSET 0 -0.1 0.3" in text
    back = bvh_motion(parse_bvh(text.encode(), "z.bvh"), scale=1.0, up="z")
    np.testing.assert_allclose(back.world()[1], motion.world()[1], atol=1e-6)


@pytest.fixture(scope="module")
def tiny():
    return posecli.load_model("tiny")


def test_matrix_rotation_is_read_row_by_row(tiny):
    joint = tiny.joint_names[1]
    text = f"pose:\n  {joint}:\n    matrix: [[0, -1, 0], [1, 0, 0], [0, 0, 1]]\n"
    spec = parse_pose_spec(load_document(text, "s.yaml"), tiny, "s.yaml")
    # +90 degrees about Z: x -> y
    expected = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(spec.rotations[1], expected, atol=1e-12)
    np.testing.assert_allclose(spec.rotations[1] @ [1.0, 0, 0], [0.0, 1.0, 0.0], atol=1e-12)


@pytest.mark.parametrize("text,expected", [
    ("-1", slice(-1, None)), ("0", slice(0, 1)), ("3", slice(3, 4)), ("-2", slice(-2, -1)),
    ("1:5", slice(1, 5)), ("::2", slice(None, None, 2)),
])
def test_parse_frames_literal(text, expected):
    assert parse_frames(text) == expected
    frames = list(range(10))
    assert frames[parse_frames(text)] == frames[expected]
    assert frames[parse_frames("-1")] == [9]


def test_resample_interpolates_translation_and_betas():
    eye = np.broadcast_to(np.eye(3), (2, 2, 3, 3)).copy()
    seq = Sequence(np.array([0.0, 1.0]), eye, np.array([[0.0, 0.0], [2.0, -4.0]]),
                   np.array([[0.0, 0.0, 0.0], [1.0, 2.0, -3.0]]), 1.0, True)
    out = resample(seq, 4.0)
    np.testing.assert_allclose(out.times, [0.0, 0.25, 0.5, 0.75, 1.0])
    np.testing.assert_allclose(out.transl[:, 0], [0.0, 0.25, 0.5, 0.75, 1.0])
    np.testing.assert_allclose(out.transl[2], [0.5, 1.0, -1.5])
    np.testing.assert_allclose(out.betas[1], [0.5, -1.0])


def test_weights_summing_below_one_are_refused(tmp_path):
    arrays = random_model_arrays(30, 4, 2, seed=1)
    arrays["weights"] = arrays["weights"] * 0.9
    path = tmp_path / "low.npz"
    np.savez(path, **arrays)
    with pytest.raises(PosecliError, match="sum to 1, found 0.9"):
        load_native(path)


def test_family_keypoint_vertices_are_smplx_s():
    # independent copies of smplx's vertex ids (tests/smplx_tables.py)
    assert FAMILIES["mano"].keypoint_ids == tuple(smplx_tables.MANO_TIP_IDS)
    assert FAMILIES["mano"].keypoint_ids == (744, 320, 443, 554, 671)
    assert FAMILIES["smplh"].keypoint_ids == tuple(smplx_tables.SMPLH_EXTRA_IDS)
    assert FAMILIES["smplx"].keypoint_ids[:21] == tuple(smplx_tables.SMPLX_EXTRA_IDS)


_MESH = Mesh(vertices=np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0],
                                [0.0, 0.0, 1.0]]),
             faces=np.array([[0, 1, 2], [0, 3, 1]]))


@pytest.mark.parametrize("normals", [False, True])
def test_obj_faces_are_one_based(normals):
    text = export_obj(_MESH, normals=normals).decode()
    faces = [ln for ln in text.splitlines() if ln.startswith("f ")]
    expected = (["f 1//1 2//2 3//3", "f 1//1 4//4 2//2"] if normals
                else ["f 1 2 3", "f 1 4 2"])
    assert faces == expected


def test_binary_ply_is_little_endian():
    data = export_ply(_MESH)
    head, body = data.split(b"end_header\n", 1)
    assert b"format binary_little_endian 1.0" in head
    verts = struct.unpack("<12f", body[:48])
    assert verts == (0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
    faces = body[48:]
    assert len(faces) == 2 * 13
    assert struct.unpack("<B3i", faces[:13]) == (3, 0, 1, 2)
    assert struct.unpack("<B3i", faces[13:]) == (3, 0, 3, 1)


def test_sparse_accessor_bounds_count_the_implicit_zeros():
    doc = Document()
    array = np.zeros((10, 3), dtype=np.float32)
    array[2] = [0.5, -0.25, 1.0]
    array[7] = [1.5, -0.75, 2.0]  # every moved value of y is negative, of x and z positive
    index = doc.sparse_accessor(array, bounds=True)
    accessor = doc.json["accessors"][index]
    assert "sparse" in accessor
    assert accessor["min"] == [0.0, -0.75, 0.0]
    assert accessor["max"] == [1.5, 0.0, 2.0]
    json.dumps(accessor)


def test_up_axis_error_names_the_argument():
    with pytest.raises(PosecliError) as caught:
        up_axis_rotation("x")
    assert str(caught.value) == "up: expected 'y' or 'z', found 'x'"
