"""Changes of up axis: posecli's world is +Y up; Z-up captures and consumers are common.
"""

from __future__ import annotations

import numpy as np

from posecli.errors import PosecliError

__all__ = ["UP", "up_axis_convert", "up_axis_rotation"]

UP = 1  # the index of posecli's vertical axis (+Y up)

_TO_Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


def up_axis_rotation(up: str = "z") -> np.ndarray:
    """The (3, 3) rotation from posecli's +Y-up frame to a frame with ``up`` ("y" or "z") up:
    for "z" it is +90 degrees about X, (x, y, z) -> (x, -z, y)."""
    if up == "y":
        return np.eye(3)
    if up == "z":
        return _TO_Z_UP.copy()
    raise PosecliError(f"up: expected 'y' or 'z', found {up!r}")


def up_axis_convert(points: np.ndarray, up: str = "z") -> np.ndarray:
    """Points in posecli's +Y-up frame expressed for a consumer with ``up`` up.

    points : (..., 3) float, metres  ->  (..., 3) float, same dtype ("z": (x, y, z) -> (x, -z, y))
    """
    up_axis_rotation(up)  # validates ``up``
    p = np.asarray(points)
    if up == "y":
        return p.copy()
    return np.stack([p[..., 0], -p[..., 2], p[..., 1]], axis=-1)


# Rotation taking a Z-up world to posecli's Y-up one: (x, y, z) -> (x, z, -y).
Z_UP_TO_Y_UP = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])
