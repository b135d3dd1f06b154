import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial.transform import Rotation

from posecli.kernels import rotations as rot

RNG = np.random.default_rng(42)


def random_rotvecs(shape, max_angle=np.pi):
    axis = RNG.normal(size=shape + (3,))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    return axis * RNG.uniform(0, max_angle, size=shape + (1,))


@pytest.mark.parametrize("shape", [(), (1,), (7,), (2, 5), (2, 1, 3), (1, 2, 1, 2, 2)])
def test_batch_shapes(shape):
    r = random_rotvecs(shape)
    m = rot.rotvec_to_matrix(r)
    assert m.shape == shape + (3, 3)
    assert rot.matrix_to_rotvec(m).shape == shape + (3,)
    assert rot.matrix_to_quat(m).shape == shape + (4,)
    flat = rot.rotvec_to_matrix(r.reshape(-1, 3)).reshape(shape + (3, 3))
    np.testing.assert_array_equal(m, flat)


def test_rodrigues_formula_matches_scipy():
    r = random_rotvecs((200,))
    np.testing.assert_allclose(rot.rotvec_to_matrix(r), Rotation.from_rotvec(r).as_matrix(),
                               atol=1e-14)


def test_rodrigues_is_the_stated_formula():
    r = random_rotvecs((50,))
    t = np.linalg.norm(r, axis=-1)[:, None, None]
    k = rot.skew(r / t[..., 0])
    expected = np.eye(3) + np.sin(t) * k + (1 - np.cos(t)) * (k @ k)
    np.testing.assert_allclose(rot.rotvec_to_matrix(r), expected, atol=1e-14)


@pytest.mark.parametrize("angle", [0.0, 1e-12, 1e-8, 1e-5, 1e-4, 1.00001e-4, 0.3, np.pi - 1e-6,
                                   np.pi])
def test_round_trip_edge_angles(angle):
    axes = RNG.normal(size=(20, 3))
    axes /= np.linalg.norm(axes, axis=-1, keepdims=True)
    r = axes * angle
    m = rot.rotvec_to_matrix(r)
    np.testing.assert_allclose(m @ np.swapaxes(m, -1, -2), np.broadcast_to(np.eye(3), m.shape),
                               atol=1e-14)
    np.testing.assert_allclose(np.linalg.det(m), 1.0, atol=1e-14)
    back = rot.matrix_to_rotvec(m)
    np.testing.assert_allclose(rot.rotvec_to_matrix(back), m, atol=1e-12)
    if angle < np.pi - 1e-3:  # at pi, r and -r are the same rotation
        np.testing.assert_allclose(back, r, atol=1e-12, rtol=1e-8)


def test_zero_is_exact_identity():
    assert np.array_equal(rot.rotvec_to_matrix(np.zeros(3)), np.eye(3))
    assert np.array_equal(rot.matrix_to_rotvec(np.eye(3)), np.zeros(3))
    assert rot.rotvec_to_matrix(np.zeros(3, np.float32)).dtype == np.float32


def test_smooth_through_series_threshold():
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    t = np.linspace(0.5e-4, 2e-4, 301)
    m = rot.rotvec_to_matrix(axis * t[:, None])
    exact = Rotation.from_rotvec(axis * t[:, None]).as_matrix()
    np.testing.assert_allclose(m, exact, atol=1e-16 * 10)


def test_log_near_pi_is_stable():
    r = random_rotvecs((100,))
    r = r / np.linalg.norm(r, axis=-1, keepdims=True) * (np.pi - RNG.uniform(0, 1e-7, (100, 1)))
    back = rot.matrix_to_rotvec(rot.rotvec_to_matrix(r))
    np.testing.assert_allclose(np.linalg.norm(back, axis=-1), np.linalg.norm(r, axis=-1),
                               atol=1e-9)
    np.testing.assert_allclose(rot.rotvec_to_matrix(back), rot.rotvec_to_matrix(r), atol=1e-12)


def test_quaternion_round_trip_and_sign():
    q = RNG.normal(size=(100, 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    m = rot.quat_to_matrix(q)
    np.testing.assert_allclose(m, rot.quat_to_matrix(-q), atol=1e-15)
    np.testing.assert_allclose(m, Rotation.from_quat(q).as_matrix(), atol=1e-14)
    back = rot.matrix_to_quat(m)
    assert np.all(back[:, 3] >= 0)
    np.testing.assert_allclose(np.abs(np.sum(back * q, axis=-1)), 1.0, atol=1e-12)


def test_convention_scalar_first():
    q_xyzw = np.array([0.0, 0.0, np.sin(0.25), np.cos(0.25)])
    q_wxyz = np.roll(q_xyzw, 1)
    np.testing.assert_allclose(rot.quat_to_matrix(q_wxyz, scalar_first=True),
                               rot.quat_to_matrix(q_xyzw), atol=1e-15)
    np.testing.assert_allclose(rot.rotvec_to_quat([0, 0, 0.5], scalar_first=True), q_wxyz,
                               atol=1e-15)


def test_rotvec_quat_round_trip():
    r = random_rotvecs((100,), max_angle=np.pi - 1e-3)
    np.testing.assert_allclose(rot.quat_to_rotvec(rot.rotvec_to_quat(r)), r, atol=1e-12)
    np.testing.assert_allclose(rot.rotvec_to_quat(r), Rotation.from_rotvec(r).as_quat(),
                               atol=1e-14)
    np.testing.assert_allclose(rot.quat_to_rotvec(rot.rotvec_to_quat(r * 1e-9)), r * 1e-9,
                               rtol=1e-12)


@pytest.mark.parametrize("order", ["XYZ", "ZYX", "YXZ", "xyz", "zyx", "ZXZ", "xzx", "YZY"])
def test_convention_euler_matches_scipy(order):
    angles = RNG.uniform(-np.pi, np.pi, size=(30, 3))
    np.testing.assert_allclose(rot.euler_to_matrix(angles, order),
                               Rotation.from_euler(order, angles).as_matrix(), atol=1e-14)


def test_convention_right_handed_column_vectors():
    m = rot.rotvec_to_matrix([0, 0, np.pi / 2])  # +90 degrees about z takes x to y
    np.testing.assert_allclose(m @ [1, 0, 0], [0, 1, 0], atol=1e-15)


def test_quat_multiply_composes_like_matrices():
    a, b = random_rotvecs((20,)), random_rotvecs((20,))
    qa, qb = rot.rotvec_to_quat(a), rot.rotvec_to_quat(b)
    np.testing.assert_allclose(rot.quat_to_matrix(rot.quat_multiply(qa, qb)),
                               rot.rotvec_to_matrix(a) @ rot.rotvec_to_matrix(b), atol=1e-14)


class TestSlerp:
    def test_endpoints_exact(self):
        q0 = rot.rotvec_to_quat(random_rotvecs((10,)))
        q1 = rot.rotvec_to_quat(random_rotvecs((10,)))
        np.testing.assert_allclose(rot.slerp(q0, q1, 0.0), q0, atol=1e-15)
        end = rot.slerp(q0, q1, 1.0)
        np.testing.assert_allclose(np.abs(np.sum(end * q1, axis=-1)), 1, atol=1e-15)

    def test_constant_angular_speed(self):
        q0 = rot.rotvec_to_quat([0.1, 0.2, 0.3])
        q1 = rot.rotvec_to_quat([-1.0, 0.5, 0.9])
        t = np.linspace(0, 1, 11)
        qs = rot.slerp(q0, q1, t)
        steps = [np.linalg.norm(rot.matrix_to_rotvec(
            rot.quat_to_matrix(qs[i]).T @ rot.quat_to_matrix(qs[i + 1]))) for i in range(10)]
        np.testing.assert_allclose(steps, steps[0], rtol=1e-9)

    def test_shortest_arc_across_sign_flip(self):
        q0 = rot.rotvec_to_quat([0, 0, 0.2])
        q1 = -rot.rotvec_to_quat([0, 0, 0.4])  # same rotation as +q1, opposite hemisphere
        mid = rot.slerp(q0, q1, 0.5)
        np.testing.assert_allclose(rot.quat_to_rotvec(mid), [0, 0, 0.3], atol=1e-12)

    def test_identical_inputs(self):
        q = rot.rotvec_to_quat([0.3, 0, 0])
        np.testing.assert_allclose(rot.slerp(q, q, 0.37), q, atol=1e-15)


# Property tests over generated inputs (hypothesis) --------------------------------------------

FINITE = st.floats(-1.0, 1.0, allow_nan=False, width=64)
UNIT_AXES = arrays(np.float64, 3, elements=FINITE).filter(lambda a: np.linalg.norm(a) > 1e-3)
ANGLES = st.one_of(st.floats(0.0, np.pi - 1e-6), st.sampled_from([0.0, 1e-12, 1e-8, 1e-4]))


def _rotvec(axis, angle):
    return axis / np.linalg.norm(axis) * angle


@settings(max_examples=300, deadline=None)
@given(UNIT_AXES, ANGLES)
def test_property_rotvec_round_trip(axis, angle):
    r = _rotvec(axis, angle)
    m = rot.rotvec_to_matrix(r)
    np.testing.assert_allclose(m @ m.T, np.eye(3), atol=1e-14)
    assert np.linalg.det(m) == pytest.approx(1.0, abs=1e-14)
    np.testing.assert_allclose(rot.matrix_to_rotvec(m), r, atol=1e-10)
    # the axis is fixed, and the formula R = I + sin t K + (1 - cos t) K^2 holds
    np.testing.assert_allclose(m @ r, r, atol=1e-14)
    if angle > 0:
        k = rot.skew(r / angle)
        want = np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k
        np.testing.assert_allclose(m, want, atol=1e-14)


@settings(max_examples=300, deadline=None)
@given(UNIT_AXES, ANGLES)
def test_property_quaternion_double_cover(axis, angle):
    r = _rotvec(axis, angle)
    q = rot.rotvec_to_quat(r)
    assert np.linalg.norm(q) == pytest.approx(1.0, abs=1e-14)
    np.testing.assert_allclose(rot.quat_to_matrix(q), rot.quat_to_matrix(-q), atol=1e-15)
    np.testing.assert_allclose(rot.quat_to_matrix(q), rot.rotvec_to_matrix(r), atol=1e-14)
    np.testing.assert_allclose(rot.quat_to_rotvec(-q), r, atol=1e-10)


@settings(max_examples=200, deadline=None)
@given(arrays(np.float64, 3, elements=st.floats(-3.0, 3.0)),
       st.sampled_from(["XYZ", "ZXY", "yzx", "zyx", "XZY", "xzy"]))
def test_property_euler_is_the_product_of_axis_rotations(angles, order):
    basis = {"x": [1, 0, 0], "y": [0, 1, 0], "z": [0, 0, 1]}
    mats = [rot.rotvec_to_matrix(np.array(basis[c.lower()], float) * a)
            for c, a in zip(order, angles, strict=True)]
    # intrinsic (upper case): R = R1 R2 R3; extrinsic (lower case): R = R3 R2 R1
    want = mats[0] @ mats[1] @ mats[2] if order.isupper() else mats[2] @ mats[1] @ mats[0]
    np.testing.assert_allclose(rot.euler_to_matrix(angles, order), want, atol=1e-13)
