"""Motion files (AMASS-style NPZ) -> :class:`~posecli.animation.Sequence`.

Keys: ``poses (T, 3 J)`` axis-angle in the model's joint order, ``trans (T, 3)`` metres,
``betas (S',)`` or ``(T, S')``, ``mocap_framerate`` or ``mocap_frame_rate``, optional ``gender``.
Read with ``allow_pickle=False``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .animation import Sequence, frame_times, sample_track
from .errors import PosecliError
from .formats.native import read_npz
from .model import BodyModel
from .rotations import matrix_to_quat, quat_to_matrix, rotvec_to_matrix

__all__ = ["Z_UP_TO_Y_UP", "parse_frames", "read_motion", "resample", "z_up_to_y_up"]

# Rotation taking a Z-up world to posecli's Y-up one: (x, y, z) -> (x, z, -y).
Z_UP_TO_Y_UP = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])


def parse_frames(text: str) -> slice:
    """``START:STOP:STEP`` (each part optional, Python slice rules) -> slice."""
    parts = text.split(":")
    try:
        if len(parts) > 3:
            raise ValueError
        values = [int(p) if p.strip() else None for p in parts]
    except ValueError:
        raise PosecliError(f"--frames: expected START:STOP:STEP with integers, found "
                           f"{text!r}") from None
    if len(values) == 1:  # a single frame number
        start = values[0]
        return slice(start, None if start == -1 else start + 1)
    if len(values) == 3 and values[2] is not None and values[2] <= 0:
        raise PosecliError(f"--frames: expected a positive STEP, found {values[2]}")
    return slice(*values)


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


def resample(seq: Sequence, fps: float) -> Sequence:
    """The sequence at ``fps``: rotations slerped, translation and shape linear."""
    if fps <= 0:
        raise PosecliError(f"--fps: expected a positive number, found {fps:g}")
    times = frame_times(seq.times[-1], fps)
    quats = matrix_to_quat(seq.rotations)  # (F, J, 4)
    rot = np.stack([quat_to_matrix(sample_track(seq.times, quats[:, j], times, mode="slerp"))
                    for j in range(quats.shape[1])], axis=1)
    return Sequence(times, rot, sample_track(seq.times, seq.betas, times, mode="linear"),
                    sample_track(seq.times, seq.transl, times, mode="linear"), fps, True)


def z_up_to_y_up(seq: Sequence, model: BodyModel) -> Sequence:
    """Turn a Z-up capture into posecli's Y-up world.

    The root turns about its own joint, so with ``C`` the change of axes the new root rotation
    is ``C R_root`` and the new translation ``C (J_root + t) - J_root``.
    """
    root = model.levels[0][0]
    _, rest = model.shape(seq.betas.astype(model.dtype))
    j_root = rest[:, root].astype(np.float64)
    rot = seq.rotations.copy()
    rot[:, root] = Z_UP_TO_Y_UP @ rot[:, root]
    transl = (j_root + seq.transl) @ Z_UP_TO_Y_UP.T - j_root
    return Sequence(seq.times, rot, seq.betas, transl, seq.fps, seq.animated)
