"""Euler angles from rotation matrices, robust at gimbal lock, batched over leading dimensions.

The inverse of :func:`posecli.kernels.rotations.euler_to_matrix` for the six Tait-Bryan orders,
in the same (scipy's) convention: upper-case letters are intrinsic (``"ZXY"`` means
``R = Rz(a) Rx(b) Ry(c)``, which is also what a BVH ``Zrotation Xrotation Yrotation`` channel
list means), lower-case extrinsic (``"zxy"`` means ``R = Ry(c) Rx(b) Rz(a)``).

For the intrinsic order ``(i, j, k)`` and ``s = +1`` when it is a cyclic permutation of
``xyz`` (``s = -1`` otherwise): ``R[i, k] = s sin b``, so ``b = atan2(s R[i, k], cos b)`` with
``cos b = hypot(R[i, i], R[i, j]) >= 0`` (``b`` in ``[-90, 90]`` degrees); ``a`` comes from
column ``k`` (``a = atan2(-s R[j, k], R[k, k])``) and ``c`` from what is left,
``Rk(c) = Rj(b)^T Ri(a)^T R``. Taking ``c`` from the remainder instead of from row ``i`` is what
keeps the reconstruction exact near gimbal lock (``cos b -> 0``), where ``a`` alone is badly
conditioned but ``a`` and ``c`` together are not; at the lock itself ``a`` takes the whole turn
about the shared axis.
"""

from __future__ import annotations

import numpy as np

__all__ = ["TAIT_BRYAN", "axes_to_matrix", "axis_matrix", "matrix_to_euler"]

TAIT_BRYAN = ("XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX")
_AXES = {"X": 0, "Y": 1, "Z": 2}
_LOCK = 1e-14  # below this |cos b| the first angle is taken from the locked column instead


def axis_matrix(axis: int, angle: np.ndarray) -> np.ndarray:
    """Rotation by ``angle`` about axis 0, 1 or 2 (x, y, z).

    angle : (...) float, radians  ->  (..., 3, 3) float
    """
    angle = np.asarray(angle)
    c, s = np.cos(angle), np.sin(angle)
    out = np.zeros(angle.shape + (3, 3), dtype=np.result_type(angle.dtype, np.float32))
    p, q = (axis + 1) % 3, (axis + 2) % 3
    out[..., axis, axis] = 1.0
    out[..., p, p], out[..., q, q] = c, c
    out[..., q, p], out[..., p, q] = s, -s
    return out


def matrix_to_euler(matrix: np.ndarray, order: str) -> np.ndarray:
    """Euler angles (radians) whose :func:`euler_to_matrix` is ``matrix``.

    matrix : (..., 3, 3) float rotation  ->  (..., 3) float, radians, in the order of the letters
    order : one of the six Tait-Bryan orders, upper case (intrinsic) or lower case (extrinsic)
    """
    if order.upper() not in TAIT_BRYAN or not (order.isupper() or order.islower()):
        raise ValueError(f"order: expected one of {', '.join(TAIT_BRYAN)} (or lower case), "
                         f"found {order!r}")
    if order.islower():  # Rz(c) Ry(b) Rx(a) for "xyz" is intrinsic "ZYX" with angles (c, b, a)
        return matrix_to_euler(matrix, order[::-1].upper())[..., ::-1]
    r = np.asarray(matrix)
    i, j, k = (_AXES[a] for a in order)
    s = 1.0 if (j - i) % 3 == 1 else -1.0
    cos_b = np.hypot(r[..., i, i], r[..., i, j])
    b = np.arctan2(s * r[..., i, k], cos_b)
    locked = cos_b < _LOCK
    a = np.where(locked, np.arctan2(s * r[..., k, j], r[..., j, j]),
                 np.arctan2(-s * r[..., j, k], r[..., k, k]))
    # the rest is a turn about axis k: Rk(c) = Rj(b)^T Ri(a)^T R
    rest = np.swapaxes(axis_matrix(j, b), -1, -2) @ np.swapaxes(axis_matrix(i, a), -1, -2) @ r
    p, q = (k + 1) % 3, (k + 2) % 3
    c = np.arctan2(rest[..., q, p], rest[..., p, p])
    return np.stack([a, b, c], axis=-1)


def _times(x, y):
    """``x * y`` where ``x`` may be the exact scalars 0 or 1 (entries of a product so far)."""
    if isinstance(x, float):
        return 0.0 if x == 0.0 else y if x == 1.0 else x * y
    return x * y


def _plus(x, y):
    if isinstance(x, float) and x == 0.0:
        return y
    if isinstance(y, float) and y == 0.0:
        return x
    return x + y


def axes_to_matrix(angles: np.ndarray, axes: tuple[int, ...]) -> np.ndarray:
    """The product ``R_axes[0](angles[..., 0]) @ R_axes[1](angles[..., 1]) @ ...`` of turns
    about the coordinate axes (any number, any axes: a BVH joint's rotation channels).

    Kept as nine entries, each a scalar 0 or 1 until a turn touches it: right-multiplying by a
    turn about axis k mixes only columns p, q = k+1, k+2 (mod 3), ``p' = p cos t + q sin t``,
    ``q' = q cos t - p sin t``, so three turns cost a dozen elementwise products instead of two
    batched 3x3 matrix products.

    angles : (..., M) float, radians;  axes : M of 0, 1, 2  ->  (..., 3, 3) float
    """
    angles = np.asarray(angles)
    m: list[list] = [[1.0 if i == j else 0.0 for j in range(3)] for i in range(3)]
    for k, axis in enumerate(axes):
        cos, sin = np.cos(angles[..., k]), np.sin(angles[..., k])
        p, q = (axis + 1) % 3, (axis + 2) % 3
        for row in m:
            a, b = row[p], row[q]
            row[p] = _plus(_times(a, cos), _times(b, sin))
            row[q] = _plus(_times(b, cos), _times(a, -sin))
    out = np.empty(angles.shape[:-1] + (3, 3), dtype=np.result_type(angles.dtype, np.float32))
    for i in range(3):
        for j in range(3):
            out[..., i, j] = m[i][j]
    return out
