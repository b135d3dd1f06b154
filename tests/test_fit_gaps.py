"""Fitting's stages, layouts and keypoint files against hand-worked values and plain
implementations written here: behaviours wrong versions got past the rest of the suite with
(tools/mutants.py)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from posecli.errors import PosecliError
from posecli.fit.layouts import KeypointMap, _subtree
from posecli.fit.solve import _add_smoothness, _kabsch, _noise, _robust, _turns
from posecli.readers.keypoints import read_keypoints


def test_geman_mcclure_cost_and_weight_by_hand():
    # rho(d) = d^2 s^2 / (s^2 + d^2); the IRLS weight is (s^2 / (s^2 + d^2))^2
    cost, weight = _robust(np.array([0.0, 0.01, 0.04]), 0.1)
    np.testing.assert_allclose(cost, [0.0, 0.005, 0.008], atol=1e-15)
    np.testing.assert_allclose(weight, [1.0, 0.25, 0.04], atol=1e-15)
    cost, weight = _robust(np.array([0.5]), 0.0)  # no robust scale: plain squares
    assert cost.tolist() == [0.5] and weight.tolist() == [1.0]


def test_kabsch_returns_a_rotation_and_its_shift():
    rng = np.random.default_rng(4)
    p = rng.normal(size=(6, 3))
    rot = Rotation.random(3, random_state=5).as_matrix()
    shift = rng.normal(size=(3, 3))
    q = np.einsum("fij,kj->fki", rot, p) + shift[:, None]
    got_r, got_s = _kabsch(p, q, np.ones((3, 6)))
    np.testing.assert_allclose(got_r, rot, atol=1e-10)
    np.testing.assert_allclose(got_s, shift, atol=1e-10)
    # a mirror image is best matched by a reflection: the rotation must stay a rotation
    mirrored = q * np.array([1.0, 1.0, -1.0])
    got_r, _ = _kabsch(p, mirrored, np.ones((3, 6)))
    np.testing.assert_allclose(np.linalg.det(got_r), 1.0, atol=1e-10)


def test_one_bone_turns_onto_its_observed_direction():
    bone = np.array([[0.0, 0.4, 0.0]])
    seen = np.array([[[0.3, 0.0, 0.0]], [[0.0, 0.0, -2.0]], [[1.0, 1.0, 1.0]]])
    rot = _turns(bone, seen, np.ones((3, 1)))
    np.testing.assert_allclose(rot @ np.swapaxes(rot, 1, 2), np.broadcast_to(np.eye(3), rot.shape),
                               atol=1e-12)
    want = seen[:, 0] / np.linalg.norm(seen[:, 0], axis=1, keepdims=True)
    np.testing.assert_allclose(rot @ [0.0, 1.0, 0.0], want, atol=1e-12)
    # +Y onto +X is a quarter turn about -Z
    np.testing.assert_allclose(rot[0], [[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]],
                               atol=1e-12)


def test_smoothness_blocks_equal_the_dense_second_difference():
    """``lam |D x|^2`` with D the second difference in time, linearised per frame: its
    Gauss-Newton blocks (lam D^T D) and gradient (lam D^T r), built as one dense matrix."""
    rng = np.random.default_rng(6)
    f, j, n, lam = 6, 2, 3, 0.7
    joints = rng.normal(size=(f, j, 3))
    jac = rng.normal(size=(f, j, 3, n))
    h, g = np.zeros((f, n, n)), np.zeros((f, n))
    off1, off2 = _add_smoothness(h, g, joints, jac, lam)
    d = np.zeros(((f - 2) * 3 * j, f * n))
    r = np.zeros((f - 2) * 3 * j)
    p = jac.reshape(f, 3 * j, n)
    for s in range(f - 2):
        rows = slice(s * 3 * j, (s + 1) * 3 * j)
        for k, coef in enumerate((1.0, -2.0, 1.0)):
            d[rows, (s + k) * n:(s + k + 1) * n] = coef * p[s + k]
        r[rows] = (joints[s] - 2 * joints[s + 1] + joints[s + 2]).ravel()
    dense = lam * d.T @ d
    blocks = dense.reshape(f, n, f, n).transpose(0, 2, 1, 3)
    np.testing.assert_allclose(h, [blocks[t, t] for t in range(f)], atol=1e-12)
    np.testing.assert_allclose(off1, [blocks[t, t + 1] for t in range(f - 1)], atol=1e-12)
    np.testing.assert_allclose(off2, [blocks[t, t + 2] for t in range(f - 2)], atol=1e-12)
    np.testing.assert_allclose(g.ravel(), lam * d.T @ r, atol=1e-12)


def test_noise_of_white_noise_is_its_deviation():
    rng = np.random.default_rng(7)
    y = rng.normal(scale=0.01, size=(4000, 6, 3))
    assert 0.0095 < _noise(y, np.ones((4000, 6))) < 0.0105


def test_joint_of_is_one_whole_joint_only():
    kmap = KeypointMap("test", ("a", "half", "two", "v"),
                       (("joint", 3), ("joint", 5), ("vertex", 7)),
                       np.array([[1.0, 0, 0], [0.5, 0, 0], [0.5, 0.5, 0], [0, 0, 1.0]]), ())
    assert [kmap.joint_of(k) for k in range(4)] == [3, None, None, None]


def test_subtree_holds_every_descendant():
    #      0
    #    1   2
    #   3     4
    #         5
    parents = np.array([-1, 0, 0, 1, 2, 4])
    assert np.flatnonzero(_subtree(parents, 2)).tolist() == [2, 4, 5]
    assert np.flatnonzero(_subtree(parents, 1)).tolist() == [1, 3]
    assert _subtree(parents, 0).all()


# Keypoint files ------------------------------------------------------------------------------

def test_z_up_keypoints_become_y_up(tmp_path):
    # Z-up to Y-up: up (z) becomes y, y (forward into the page) becomes -z
    np.save(tmp_path / "k.npy", np.array([[[0.0, 0.0, 1.7], [0.0, 0.3, 0.0], [0.2, 0.0, 0.0]]]))
    got = read_keypoints(str(tmp_path / "k.npy"), up="z").positions[0]
    np.testing.assert_allclose(got, [[0.0, 1.7, 0.0], [0.0, 0.0, -0.3], [0.2, 0.0, 0.0]],
                               atol=1e-15)


def test_units_given_override_the_files_own(tmp_path):
    (tmp_path / "k.json").write_text('{"units": "cm", "points": {"a": [100, 0, 0]}}')
    assert read_keypoints(str(tmp_path / "k.json")).positions[0, 0, 0] == pytest.approx(1.0)
    got = read_keypoints(str(tmp_path / "k.json"), units="mm").positions[0, 0, 0]
    assert got == pytest.approx(0.1)


def test_every_confidence_zero_is_every_keypoint_missing(tmp_path):
    np.save(tmp_path / "k.npy", np.concatenate([np.ones((2, 3, 3)), np.zeros((2, 3, 1))], 2))
    with pytest.raises(PosecliError) as caught:
        read_keypoints(str(tmp_path / "k.npy"))
    assert str(caught.value) == f"{tmp_path / 'k.npy'}: every keypoint is missing (NaN or " \
                                "confidence 0)"


def test_csv_frame_numbers_are_kept_across_a_gap(tmp_path):
    (tmp_path / "k.csv").write_text("frame,name,x,y,z\n0,a,1,2,3\n2,a,4,5,6\n")
    got = read_keypoints(str(tmp_path / "k.csv"))
    assert got.positions.shape == (3, 1, 3)
    np.testing.assert_array_equal(got.positions[[0, 2], 0], [[1, 2, 3], [4, 5, 6]])
    assert np.isnan(got.positions[1]).all() and got.confidence[:, 0].tolist() == [1, 0, 1]
