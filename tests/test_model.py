import numpy as np
import pytest

import posecli
from posecli.errors import PosecliError
from posecli.kernels.rotations import rotvec_to_matrix
from posecli.model.synthetic import random_model_arrays
from posecli.readers.native import model_from_arrays

from reference import forward as reference_forward


def build(arrays, dtype=np.float64):
    return model_from_arrays(arrays, source="synthetic", dtype=dtype)


CASES = {
    "smpl-tree": dict(num_vertices=80, num_joints=24, num_betas=10),
    "unsorted-parents": dict(num_vertices=50, num_joints=9, num_betas=4, seed=3),
    "single-joint": dict(num_vertices=20, num_joints=1, num_betas=2),
    "chain-50": dict(num_vertices=120, num_joints=50, num_betas=3,
                     parents=np.arange(-1, 49)),
    "no-correctives": dict(num_vertices=40, num_joints=6, num_betas=0, pose_correctives=False),
}


@pytest.mark.parametrize("case", CASES)
def test_matches_reference_implementation(case):
    arrays = random_model_arrays(**CASES[case])
    if case == "unsorted-parents":
        parents = arrays["parents"]
        assert any(p > j for j, p in enumerate(parents)), "the case must have unsorted parents"
    model = build(arrays)
    rng = np.random.default_rng(1)
    n_j = model.num_joints
    for _ in range(3):
        pose = rng.normal(scale=0.7, size=(n_j, 3))
        betas = rng.normal(size=model.num_betas)
        transl = rng.normal(size=3)
        out = model.forward(pose=pose, betas=betas, transl=transl)
        v, j, _ = reference_forward(model.astype(np.float64), pose, betas, transl)
        np.testing.assert_allclose(out.vertices, v, atol=1e-6, rtol=0)
        np.testing.assert_allclose(out.joints, j, atol=1e-6, rtol=0)
        np.testing.assert_allclose(out.transforms[:, :3, 3], j, atol=1e-6, rtol=0)


def test_batched_equals_loop_and_shapes():
    arrays = random_model_arrays(60, 7, 4, seed=5)
    model = build(arrays)
    rng = np.random.default_rng(2)
    pose = rng.normal(size=(2, 3, 7, 3))
    betas = rng.normal(size=(2, 1, 4))
    transl = rng.normal(size=(3, 3))
    out = model.forward(pose=pose, betas=betas, transl=transl)
    assert out.vertices.shape == (2, 3, 60, 3)
    assert out.joints.shape == (2, 3, 7, 3)
    assert out.transforms.shape == (2, 3, 7, 4, 4)
    for a in range(2):
        for b in range(3):
            single = model.forward(pose=pose[a, b], betas=betas[a, 0], transl=transl[b])
            np.testing.assert_allclose(out.vertices[a, b], single.vertices, atol=1e-12)


def test_unbatched_in_unbatched_out(small_model):
    out = small_model.forward(pose=np.zeros((5, 3)), betas=np.zeros(3), transl=np.zeros(3))
    assert out.vertices.shape == (60, 3)
    one = small_model.forward(pose=np.zeros((1, 5, 3)))
    assert one.vertices.shape == (1, 60, 3)


def test_pose_notations_agree(small_model):
    rng = np.random.default_rng(0)
    aa = rng.normal(size=(4, 5, 3))
    a = small_model.forward(pose=aa).vertices
    b = small_model.forward(pose=aa.reshape(4, 15)).vertices
    c = small_model.forward(pose=rotvec_to_matrix(aa)).vertices
    np.testing.assert_allclose(a, b, atol=1e-14)
    np.testing.assert_allclose(a, c, atol=1e-14)


def test_rest_pose_returns_shaped_mesh(small_model):
    betas = np.array([0.3, -0.2, 1.0])
    out = small_model.forward(betas=betas)
    v_shaped, joints = small_model.shape(betas)
    np.testing.assert_allclose(out.vertices, v_shaped, atol=1e-12)
    np.testing.assert_allclose(out.joints, joints, atol=1e-12)
    np.testing.assert_allclose(joints, small_model.J_regressor @ v_shaped, atol=1e-12)


def test_root_rotation_is_rigid_about_root_joint():
    arrays = random_model_arrays(70, 6, 2, seed=7)
    model = build(arrays)
    rest = model.forward()
    pose = np.zeros((6, 3))
    pose[0] = [0.4, -1.1, 0.25]
    moved = model.forward(pose=pose)
    r = rotvec_to_matrix(pose[0])
    root = rest.joints[0]
    # Pose correctives exclude the root, so the whole mesh turns rigidly about the root joint.
    np.testing.assert_allclose(moved.vertices, (rest.vertices - root) @ r.T + root, atol=1e-12)


def test_betas_zero_padded_and_too_many_refused(small_model):
    a = small_model.forward(betas=[0.5]).vertices
    b = small_model.forward(betas=[0.5, 0, 0]).vertices
    np.testing.assert_array_equal(a, b)
    with pytest.raises(PosecliError, match="3 shape parameters, found 4"):
        small_model.forward(betas=[0, 0, 0, 1])


def test_bad_pose_shape(small_model):
    with pytest.raises(PosecliError, match=r"expected \(\.\.\., 5, 3\)"):
        small_model.forward(pose=np.zeros((4, 3)))


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_dtype_follows_model(dtype):
    model = posecli.load_model("tiny", dtype=dtype)
    out = model.forward(pose=np.zeros((24, 3)))
    assert out.vertices.dtype == dtype
    assert out.joints.dtype == dtype


def test_float32_close_to_float64():
    arrays = random_model_arrays(200, 24, 10, seed=9)
    m32, m64 = build(arrays, np.float32), build(arrays, np.float64)
    pose = np.random.default_rng(3).normal(scale=0.5, size=(24, 3))
    np.testing.assert_allclose(m32.forward(pose=pose).vertices, m64.forward(pose=pose).vertices,
                               atol=1e-5)


def test_model_is_read_only(small_model):
    with pytest.raises(ValueError):
        small_model.v_template[0, 0] = 1.0
