"""Frames of a model as a reusable motion file: AMASS-style NPZ bytes.

Keys: ``poses (F, 3 J)`` axis-angle in the model's joint order (radians), ``trans (F, 3)``
metres, ``betas (S,)`` (``(F, S)`` when the shape changes over the frames),
``mocap_framerate``. :mod:`posecli.readers.amass` reads it back for the same model.
"""

from __future__ import annotations

import io

import numpy as np

from posecli.kernels.rotations import matrix_to_rotvec
from posecli.motion.sequence import Sequence

__all__ = ["motion_npz"]


def motion_npz(seq: Sequence, *, default_fps: float = 30.0) -> bytes:
    """The NPZ bytes of ``seq`` (float64; a single pose is one frame at ``default_fps``)."""
    frames = seq.num_frames
    rot = np.asarray(seq.rotations, dtype=np.float64)
    betas = np.asarray(seq.betas, dtype=np.float64)
    if frames and np.all(betas == betas[:1]):
        betas = betas[0]
    buffer = io.BytesIO()
    np.savez(buffer, poses=matrix_to_rotvec(rot).reshape(frames, -1),
             trans=np.asarray(seq.transl, dtype=np.float64), betas=betas,
             mocap_framerate=np.float64(seq.fps or default_fps))
    return buffer.getvalue()
