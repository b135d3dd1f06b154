"""Motion files (AMASS-style NPZ) -> :class:`~posecli.motion.sequence.Sequence`.

Keys: ``poses (T, 3 J)`` axis-angle in the model's joint order, ``trans (T, 3)`` metres,
``betas (S',)`` or ``(T, S')``, ``mocap_framerate`` or ``mocap_frame_rate``, optional ``gender``.
Read with ``allow_pickle=False``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from posecli import limits
from posecli.errors import PosecliError
from posecli.kernels.rotations import rotvec_to_matrix
from posecli.model.body import BodyModel
from posecli.motion.sequence import (
    Sequence,
    check_frames_memory,
    resample,
    sequence_bytes,
    z_up_to_y_up,
)
from posecli.readers.native import listed, read_npz, shown

__all__ = ["MAX_FPS", "MIN_FPS", "MOTION_KEYS", "read_motion"]


# Frame rates a motion file (or --fps) may give, frames per second: beyond them the frame times
# or a resampled frame count stop making sense (1e-30 fps, a billion fps).
MIN_FPS, MAX_FPS = 1e-3, 1e6
# The keys a motion file is read for; its other members (AMASS's dmpls, a junk key) stay unread.
MOTION_KEYS = ("poses", "trans", "betas", "mocap_framerate", "mocap_frame_rate", "fps")
# Largest magnitude of a pose, translation or shape value: far beyond real data (radians, metres,
# standard deviations), small enough that float32 arithmetic on it cannot overflow.
MAX_VALUE = 1e9


def read_motion(path: str | Path, model: BodyModel, *, fps: float | None = None,
                frames: slice | None = None, up: str = "y") -> Sequence:
    """Read a motion NPZ for ``model``; resample to ``fps``, select ``frames``, and convert a
    Z-up capture (``up="z"``) to Y-up. Frame counts are checked against ``FRAMES`` (and the
    arrays they imply against ``ARRAY_BYTES``) before anything is allocated for them."""
    path = Path(path)
    src = str(path)
    if fps is not None:
        fps = _rate(fps, "--fps")
    arrays = read_npz(path, keys=MOTION_KEYS)
    if "poses" not in arrays:
        raise PosecliError(f"{src}: missing key 'poses' (keys found: {listed(arrays)})")
    poses = _floats(arrays, "poses", src)
    n_j = model.num_joints
    if poses.ndim != 2 or poses.shape[0] == 0:
        raise PosecliError(f"{src}: key 'poses': expected shape (T, {3 * n_j}) with T >= 1, "
                           f"found {poses.shape}")
    if poses.shape[1] != 3 * n_j:
        raise PosecliError(f"{src}: key 'poses': {poses.shape[1]} values per frame do not fit "
                           f"model '{shown(model.name)}' with {n_j} joints (expected {3 * n_j})")
    count = poses.shape[0]
    _check_frames(count, model, f"{src}: key 'poses'")
    trans = _per_frame(arrays, "trans", (count, 3), src, np.zeros((count, 3)))
    betas = _betas(arrays, count, model, src)
    rate = _frame_rate(arrays, src)
    if fps is not None and fps != rate:
        resampled = int(np.floor((count - 1) / rate * fps + 1e-9)) + 1
        _check_frames(resampled, model, f"{src}: --fps {fps:g} resamples {count:,} frames at "
                                        f"{rate:g} fps into {resampled:,} frames")
    seq = Sequence(times=np.arange(count) / rate,
                   rotations=rotvec_to_matrix(poses.reshape(count, n_j, 3)),
                   betas=betas, transl=trans, fps=rate, animated=True)
    if up == "z":  # the axis change shapes the rest mesh of every frame
        meshes = count * model.num_vertices * 3 * model.dtype.itemsize
        limits.check("ARRAY_BYTES", meshes,
                     f"{src}: --motion-up z: the shaped rest meshes of {count:,} frames")
        limits.check_memory(meshes + sequence_bytes(count, n_j, model.num_betas),
                            f"{src}: --motion-up z: the shaped rest meshes of {count:,} frames")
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


def _check_frames(count: int, model: BodyModel, what: str) -> None:
    check_frames_memory(count, model.num_joints, model.num_betas, what)
    # the rotations (F, J, 3, 3) float64 that the frames become
    limits.check("ARRAY_BYTES", count * model.num_joints * 72, f"{what}: rotation matrices")


def _floats(arrays, key, src) -> np.ndarray:
    """``arrays[key]`` as float64, refusing what is not a real number array (text, complex,
    objects, booleans) and values that are not finite or beyond :data:`MAX_VALUE`; checked in
    the stored type, so no cast overflows."""
    value = np.asarray(arrays[key])
    if value.dtype.kind not in "fiu":
        raise PosecliError(f"{src}: key '{key}': expected a float array, found "
                           f"{shown(value.dtype)}")
    if value.dtype.kind == "f" and not np.all(np.isfinite(value)):
        raise PosecliError(f"{src}: key '{key}': expected finite values, found NaN or infinity")
    if value.size:
        big = np.abs(value).max() if value.dtype.kind == "f" else max(
            abs(int(value.min())), abs(int(value.max())))
        if big > MAX_VALUE:
            raise PosecliError(f"{src}: key '{key}': expected values of magnitude at most "
                               f"{MAX_VALUE:g}, found {float(big):.3g} (a corrupted file?)")
    return value.astype(np.float64)


def _per_frame(arrays, key, shape, src, default):
    if key not in arrays:
        return default
    value = _floats(arrays, key, src)
    if value.shape != shape:
        raise PosecliError(f"{src}: key '{key}': expected shape {shape} to match 'poses', "
                           f"found {value.shape}")
    return value


def _betas(arrays, count, model, src) -> np.ndarray:
    if "betas" not in arrays:
        return np.zeros((count, model.num_betas))
    b = _floats(arrays, "betas", src)
    if b.ndim == 1:
        b = np.broadcast_to(b, (count, b.shape[0]))
    if b.ndim != 2 or b.shape[0] != count:
        raise PosecliError(f"{src}: key 'betas': expected shape (S,) or ({count}, S), found "
                           f"{np.shape(arrays['betas'])}")
    if b.shape[1] > model.num_betas:
        raise PosecliError(f"{src}: key 'betas': {b.shape[1]} values, but model "
                           f"'{shown(model.name)}' has {model.num_betas} shape parameters")
    return np.pad(b, [(0, 0), (0, model.num_betas - b.shape[1])])


def _rate(value, what: str) -> float:
    """A frame rate in [MIN_FPS, MAX_FPS], else one line naming ``what``."""
    arr = np.asarray(value)
    ok = arr.size == 1 and arr.dtype.kind in "fiu"
    number = float(arr.reshape(-1)[0]) if ok else None
    if number is None or not MIN_FPS <= number <= MAX_FPS:  # also refuses NaN
        found = shown(number if number is not None else f"dtype {arr.dtype}" if arr.size != 1
                      else repr(arr.reshape(-1)[0].item()), 40)
        raise PosecliError(f"{what}: expected a frame rate from {MIN_FPS:g} to {MAX_FPS:g} "
                           f"frames per second, found {found}")
    return number


def _frame_rate(arrays, src) -> float:
    for key in ("mocap_framerate", "mocap_frame_rate", "fps"):
        if key in arrays:
            return _rate(arrays[key], f"{src}: key '{key}'")
    raise PosecliError(f"{src}: missing key 'mocap_framerate' (or 'mocap_frame_rate'): the "
                       "frame rate of the capture")
