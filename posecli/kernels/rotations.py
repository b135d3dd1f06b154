"""Rotation representations and conversions, batched over leading dimensions.

Conventions (stated once, true everywhere in posecli):

- rotations are right-handed and act on column vectors: ``x' = R @ x``;
- axis-angle ("rotvec") is the axis times the angle in radians, ``(..., 3)``;
- quaternions are Hamilton quaternions stored scalar-last ``(x, y, z, w)``, like
  ``scipy.spatial.transform.Rotation``; ``scalar_first=True`` reads or writes ``(w, x, y, z)``;
- Euler orders follow scipy: upper-case letters are intrinsic axes (``"XYZ"`` means
  ``R = Rx(a) @ Ry(b) @ Rz(c)``), lower-case extrinsic (``"xyz"`` means
  ``R = Rz(c) @ Ry(b) @ Rx(a)``), angles listed in the order of the letters.

Kernels trust their inputs: shape checks happen at the edges (``spec.py``, ``model.py``).
"""

from __future__ import annotations

import numpy as np

from posecli.kernels.ordered import sincos

__all__ = [
    "euler_to_matrix",
    "matrix_to_quat",
    "matrix_to_rotvec",
    "quat_multiply",
    "quat_to_matrix",
    "quat_to_rotvec",
    "rotvec_to_matrix",
    "rotvec_to_quat",
    "skew",
    "slerp",
    "smallest_rotation",
]

# Below this angle (radians) the trigonometric ratios are replaced by their Taylor series, which
# are exact to float64 rounding there and keep R(0) = I exactly.
_SMALL_ANGLE = 1e-4


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrix ``[v]x`` with ``[v]x @ u = v x u``.

    v : (..., 3) float  ->  (..., 3, 3) float
    """
    v = np.asarray(v)
    zero = np.zeros_like(v[..., 0])
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    return np.stack(
        [
            np.stack([zero, -z, y], axis=-1),
            np.stack([z, zero, -x], axis=-1),
            np.stack([-y, x, zero], axis=-1),
        ],
        axis=-2,
    )


def _sinc_and_cosc(theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``sin(t)/t`` and ``(1 - cos t)/t^2``, smooth and exact at ``t = 0``."""
    small = theta < _SMALL_ANGLE
    safe = np.where(small, 1.0, theta)
    t2 = theta * theta
    a = np.where(small, 1.0 - t2 / 6.0 + t2 * t2 / 120.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - t2 / 24.0 + t2 * t2 / 720.0, (1.0 - np.cos(safe)) / (safe * safe))
    return a, b


def rotvec_to_matrix(rotvec: np.ndarray, *, out: np.ndarray | None = None) -> np.ndarray:
    """Rodrigues' formula ``R = I + sin(t) K + (1 - cos t) K^2``, ``K = [r / t]x``, ``t = |r|``,
    in a fixed order of float64 operations (the same bits on every machine, see
    :mod:`posecli.kernels.ordered`), then rounded to the input's dtype; ``R(0) = I`` exactly and
    a Taylor series below ``1e-4`` rad.

    Goes through the unit quaternion ``(w, v) = (cos(t/2), sin(t/2) r / t)``, in which
    ``R = I + 2 w [v]x + 2 [v]x^2`` (no ``1 - cos t`` cancellation):
    ``R_ii = 1 - 2 (v_j^2 + v_k^2)``, ``R_ij = 2 (v_i v_j - w v_k)``, ``R_ji = 2 (v_i v_j + w v_k)``
    for ``(i, j, k)`` cyclic.

    rotvec : (..., 3) float, radians  ->  (..., 3, 3) float, same dtype
    out : C-contiguous (..., 3, 3) array to write into, or None for a new one
    """
    rotvec = np.asarray(rotvec)
    r = rotvec.reshape(-1, 3).astype(np.float64, copy=False)
    x, y, z = r[:, 0], r[:, 1], r[:, 2]
    t2 = (x * x + y * y) + z * z
    theta = np.sqrt(t2)
    small = theta < _SMALL_ANGLE
    safe = np.where(small, 1.0, theta)
    s, w = sincos(0.5 * theta)
    # sin(t/2) / t, by its series near 0
    ratio = np.where(small, (0.5 - t2 / 48.0) + (t2 * t2) / 3840.0, s / safe)
    vx, vy, vz = x * ratio, y * ratio, z * ratio
    if out is None:
        out = np.empty(rotvec.shape + (3,), dtype=rotvec.dtype)
    m = out.reshape(-1, 9)
    xx, yy, zz = vx * vx, vy * vy, vz * vz
    xy, xz, yz = vx * vy, vx * vz, vy * vz
    wx, wy, wz = w * vx, w * vy, w * vz
    entries = (1.0 - 2.0 * (yy + zz), 2.0 * (xy - wz), 2.0 * (xz + wy),
               2.0 * (xy + wz), 1.0 - 2.0 * (xx + zz), 2.0 * (yz - wx),
               2.0 * (xz - wy), 2.0 * (yz + wx), 1.0 - 2.0 * (xx + yy))
    for k, e in enumerate(entries):
        m[:, k] = e + 0.0
    return out


def quat_to_matrix(quat: np.ndarray, *, scalar_first: bool = False) -> np.ndarray:
    """Unit quaternion to rotation matrix.

    quat : (..., 4) float, unit norm, ``(x, y, z, w)`` (or ``(w, x, y, z)``)  ->  (..., 3, 3) float
    """
    q = np.asarray(quat)
    if scalar_first:
        w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    else:
        x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    return np.stack(
        [
            np.stack([1 - 2 * (yy + zz), 2 * (xy - wz), 2 * (xz + wy)], axis=-1),
            np.stack([2 * (xy + wz), 1 - 2 * (xx + zz), 2 * (yz - wx)], axis=-1),
            np.stack([2 * (xz - wy), 2 * (yz + wx), 1 - 2 * (xx + yy)], axis=-1),
        ],
        axis=-2,
    )


def matrix_to_quat(matrix: np.ndarray, *, scalar_first: bool = False) -> np.ndarray:
    """Rotation matrix to unit quaternion with ``w >= 0`` (Shepperd's method: the largest of
    ``w, x, y, z`` is computed from the diagonal, so it is stable for every rotation).

    matrix : (..., 3, 3) float  ->  (..., 4) float
    """
    m = np.asarray(matrix)
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    trace = m00 + m11 + m22
    # Candidates 4*c^2 for c = x, y, z, w.
    decision = np.stack([m00, m11, m22, trace], axis=-1)
    choice = np.argmax(decision, axis=-1)

    # Case w largest.
    qw = np.stack(
        [m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1],
         1 + trace], axis=-1)
    # Case x, y or z largest: i the largest, j, k the others cyclically.
    cands = [qw]
    for i in range(3):
        j, k = (i + 1) % 3, (i + 2) % 3
        c = np.empty_like(qw)
        c[..., i] = 1 - trace + 2 * m[..., i, i]
        c[..., j] = m[..., j, i] + m[..., i, j]
        c[..., k] = m[..., k, i] + m[..., i, k]
        c[..., 3] = m[..., k, j] - m[..., j, k]
        cands.append(c)
    stacked = np.stack(cands, axis=0)  # (4, ..., 4): index 0 for w, 1 + i for axis i
    index = np.where(choice == 3, 0, choice + 1)
    q = np.take_along_axis(stacked, index[None, ..., None], axis=0)[0]
    norm = np.sqrt(((q[..., 0] * q[..., 0] + q[..., 1] * q[..., 1]) + q[..., 2] * q[..., 2])
                   + q[..., 3] * q[..., 3])
    q = q / norm[..., None]
    q = np.where(q[..., 3:4] < 0, -q, q) + 0.0
    if scalar_first:
        q = np.roll(q, 1, axis=-1)
    return q


def quat_to_rotvec(quat: np.ndarray, *, scalar_first: bool = False) -> np.ndarray:
    """Unit quaternion to axis-angle with angle in ``[0, pi]`` (q and -q give the same result).

    quat : (..., 4) float  ->  (..., 3) float
    """
    q = np.asarray(quat)
    if scalar_first:
        q = np.roll(q, -1, axis=-1)
    q = np.where(q[..., 3:4] < 0, -q, q)
    v, w = q[..., :3], q[..., 3]
    s = np.linalg.norm(v, axis=-1)
    angle = 2.0 * np.arctan2(s, w)
    small = s < _SMALL_ANGLE
    safe_s = np.where(small, 1.0, s)
    # angle / s -> 2 / w * (1 + s^2 / (3 w^2)) as s -> 0 (series of 2 atan(s/w) / s).
    ratio = np.where(small, 2.0 / w * (1.0 + s * s / (3.0 * w * w)), angle / safe_s)
    return v * ratio[..., None]


def rotvec_to_quat(rotvec: np.ndarray, *, scalar_first: bool = False) -> np.ndarray:
    """Axis-angle to unit quaternion.

    rotvec : (..., 3) float, radians  ->  (..., 4) float
    """
    r = np.asarray(rotvec)
    theta = np.linalg.norm(r, axis=-1)
    small = theta < _SMALL_ANGLE
    safe = np.where(small, 1.0, theta)
    t2 = theta * theta
    # sin(t/2)/t, with its series near 0.
    half_sinc = np.where(small, 0.5 - t2 / 48.0 + t2 * t2 / 3840.0, np.sin(safe / 2) / safe)
    q = np.concatenate([r * half_sinc[..., None], np.cos(theta / 2)[..., None]], axis=-1)
    if scalar_first:
        q = np.roll(q, 1, axis=-1)
    return q


def matrix_to_rotvec(matrix: np.ndarray) -> np.ndarray:
    """Logarithm map, the inverse of :func:`rotvec_to_matrix`, angle in ``[0, pi]``.

    Goes through the quaternion, so it is stable near 0 and near pi.

    matrix : (..., 3, 3) float  ->  (..., 3) float
    """
    return quat_to_rotvec(matrix_to_quat(matrix))


def quat_multiply(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Hamilton product ``p * q`` (rotation q first, then p), scalar-last.

    p, q : (..., 4) float  ->  (..., 4) float
    """
    p, q = np.broadcast_arrays(np.asarray(p), np.asarray(q))
    pv, pw = p[..., :3], p[..., 3:]
    qv, qw = q[..., :3], q[..., 3:]
    v = pw * qv + qw * pv + np.cross(pv, qv)
    w = pw * qw - np.sum(pv * qv, axis=-1, keepdims=True)
    return np.concatenate([v, w], axis=-1)


_AXES = {"x": 0, "y": 1, "z": 2}


def _axis_rotation(axis: int, angle: np.ndarray) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    one, zero = np.ones_like(angle), np.zeros_like(angle)
    rows = {
        0: [[one, zero, zero], [zero, c, -s], [zero, s, c]],
        1: [[c, zero, s], [zero, one, zero], [-s, zero, c]],
        2: [[c, -s, zero], [s, c, zero], [zero, zero, one]],
    }[axis]
    return np.stack([np.stack(r, axis=-1) for r in rows], axis=-2)


def euler_to_matrix(angles: np.ndarray, order: str) -> np.ndarray:
    """Euler angles (radians) to rotation matrix, scipy's convention for ``order``.

    angles : (..., 3) float, radians, in the order of the letters  ->  (..., 3, 3) float
    order : three letters of ``xyz`` (extrinsic) or ``XYZ`` (intrinsic), consecutive letters differ
    """
    angles = np.asarray(angles)
    mats = [_axis_rotation(_AXES[a.lower()], angles[..., i]) for i, a in enumerate(order)]
    if order.isupper():  # intrinsic: each rotation about the already-rotated axes
        return mats[0] @ mats[1] @ mats[2]
    return mats[2] @ mats[1] @ mats[0]


def slerp(q0: np.ndarray, q1: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Spherical linear interpolation of unit quaternions along the shortest arc.

    q0, q1 : (..., 4) float unit quaternions (either component order, the same for both)
    t : (...) float in [0, 1], broadcast against the quaternions' batch dimensions
    ->  (..., 4) float unit quaternion; ``t = 0`` gives q0 and ``t = 1`` gives q1 (or -q1 when that
    is the nearer of the pair; both are the same rotation).
    """
    q0, q1 = np.asarray(q0), np.asarray(q1)
    t = np.asarray(t, dtype=q0.dtype)[..., None]
    dot = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(dot < 0, -q1, q1)
    dot = np.clip(np.abs(dot), -1.0, 1.0)
    omega = np.arccos(dot)
    sin_omega = np.sin(omega)
    near = sin_omega < 1e-6
    safe = np.where(near, 1.0, sin_omega)
    w0 = np.where(near, 1.0 - t, np.sin((1.0 - t) * omega) / safe)
    w1 = np.where(near, t, np.sin(t * omega) / safe)
    q = w0 * q0 + w1 * q1
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def smallest_rotation(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The rotation by the smallest angle taking direction a to direction b.

    a, b : (..., 3) float, non-zero  ->  (..., 3, 3) float. Opposite directions: a half turn
    about an axis perpendicular to a.
    """
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    k = np.cross(a, b)
    c = np.sum(a * b, axis=-1)
    eye = np.broadcast_to(np.eye(3), a.shape[:-1] + (3, 3))
    kx = np.zeros(a.shape[:-1] + (3, 3))
    kx[..., 0, 1], kx[..., 0, 2], kx[..., 1, 2] = -k[..., 2], k[..., 1], -k[..., 0]
    kx[..., 1, 0], kx[..., 2, 0], kx[..., 2, 1] = k[..., 2], -k[..., 1], k[..., 0]
    near = c < -1.0 + 1e-9
    f = 1.0 / np.where(near, 1.0, 1.0 + c)
    # R = I + [k]x + [k]x^2 / (1 + cos t), k = a x b = sin(t) n
    rot = eye + kx + f[..., None, None] * (kx @ kx)
    if np.any(near):
        helper = np.where(np.abs(a[..., :1]) < 0.9, [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
        n = np.cross(a, helper)
        n /= np.linalg.norm(n, axis=-1, keepdims=True)
        half = 2.0 * n[..., :, None] * n[..., None, :] - eye  # a half turn about n
        rot = np.where(near[..., None, None], half, rot)
    return rot
