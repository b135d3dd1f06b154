"""Motion files (AMASS-style NPZ) -> :class:`~posecli.motion.sequence.Sequence`.

Keys: ``poses (T, 3 J)`` axis-angle in the model's joint order, ``trans (T, 3)`` metres,
``betas (S',)`` or ``(T, S')``, ``mocap_framerate`` or ``mocap_frame_rate``, optional ``gender``.
Read with ``allow_pickle=False``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from posecli.errors import PosecliError
from posecli.kernels.rotations import rotvec_to_matrix
from posecli.model.body import BodyModel
from posecli.motion.sequence import Sequence, resample, z_up_to_y_up
from posecli.readers.native import read_npz

__all__ = [ "read_motion"]


def read_motion(path: str | Path, model: BodyModel, *, fps: float | None = None,
                frames: slice | None = None, up: str = "y") -> Sequence:
    """Read a motion NPZ for ``model``; resample to ``fps``, select ``frames``, and convert a
    Z-up capture (``up="z"``) to Y-up."""
    path = Path(path)
    arrays = read_npz(path)
    src = str(path)
    if "poses" not in arrays:
        raise PosecliError(f"{src}: missing key 'poses' (keys found: {', '.join(sorted(arrays))})")
    poses = np.asarray(arrays["poses"], dtype=np.float64)
    n_j = model.num_joints
    if poses.ndim != 2 or poses.shape[0] == 0:
        raise PosecliError(f"{src}: key 'poses': expected shape (T, {3 * n_j}) with T >= 1, "
                           f"found {poses.shape}")
    if poses.shape[1] != 3 * n_j:
        raise PosecliError(f"{src}: key 'poses': {poses.shape[1]} values per frame do not fit "
                           f"model '{model.name}' with {n_j} joints (expected {3 * n_j})")
    count = poses.shape[0]
    trans = _per_frame(arrays, "trans", (count, 3), src, np.zeros((count, 3)))
    betas = _betas(arrays, count, model, src)
    rate = _frame_rate(arrays, src)
    for key, value in (("poses", poses), ("trans", trans), ("betas", betas)):
        if not np.all(np.isfinite(value)):
            raise PosecliError(f"{src}: key '{key}': expected finite values, found NaN or "
                               "infinity")
    seq = Sequence(times=np.arange(count) / rate,
                   rotations=rotvec_to_matrix(poses.reshape(count, n_j, 3)),
                   betas=betas, transl=trans, fps=rate, animated=True)
    if up == "z":
        seq = z_up_to_y_up(seq, model)
    if fps is not None and fps != rate:
        seq = resample(seq, fps)
    if frames is not None:
        picked = seq.select(frames)
        if picked.num_frames == 0:
            raise PosecliError(f"{src}: --frames {frames.start}:{frames.stop}:{frames.step} "
                               f"selects no frame of {seq.num_frames}")
        seq = picked
    return seq


def _per_frame(arrays, key, shape, src, default):
    if key not in arrays:
        return default
    value = np.asarray(arrays[key], dtype=np.float64)
    if value.shape != shape:
        raise PosecliError(f"{src}: key '{key}': expected shape {shape} to match 'poses', "
                           f"found {value.shape}")
    return value


def _betas(arrays, count, model, src) -> np.ndarray:
    if "betas" not in arrays:
        return np.zeros((count, model.num_betas))
    b = np.asarray(arrays["betas"], dtype=np.float64)
    if b.ndim == 1:
        b = np.broadcast_to(b, (count, b.shape[0]))
    if b.ndim != 2 or b.shape[0] != count:
        raise PosecliError(f"{src}: key 'betas': expected shape (S,) or ({count}, S), found "
                           f"{np.shape(arrays['betas'])}")
    if b.shape[1] > model.num_betas:
        raise PosecliError(f"{src}: key 'betas': {b.shape[1]} values, but model '{model.name}' "
                           f"has {model.num_betas} shape parameters")
    return np.pad(b, [(0, 0), (0, model.num_betas - b.shape[1])])


def _frame_rate(arrays, src) -> float:
    for key in ("mocap_framerate", "mocap_frame_rate", "fps"):
        if key in arrays:
            value = np.asarray(arrays[key])
            if value.size != 1 or value.dtype.kind not in "fiu" or not float(value) > 0:
                raise PosecliError(f"{src}: key '{key}': expected a positive number, found "
                                   f"{value!r}")
            return float(value)
    raise PosecliError(f"{src}: missing key 'mocap_framerate' (or 'mocap_frame_rate'): the "
                       "frame rate of the capture")


