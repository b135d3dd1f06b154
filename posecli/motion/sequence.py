"""Frame sequences: what every input (spec, timeline, motion file) becomes before posing.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from dataclasses import dataclass
from typing import Any

import numpy as np

from posecli import limits
from posecli.errors import PosecliError
from posecli.kernels.axes import Z_UP_TO_Y_UP
from posecli.kernels.rotations import matrix_to_quat, quat_to_matrix, slerp
from posecli.model.body import BodyModel
from posecli.motion.spec import PoseSpec
from posecli.textdocs import shown

__all__ = ["FRAME_CHUNK", "Sequence", "check_frames_memory", "frame_count", "frame_times",
           "outputs_cost", "sample_track", "sequence_bytes"]

FRAME_CHUNK = 64  # frames posed at once: bounded memory, still one GEMM per chunk

# A sequence is built beside copies of its rotations (sampled or resampled joint tracks,
# quaternions, the stacked result): building it holds about this many times its own bytes.
BUILD_FACTOR = 2
# Bytes the outputs of the run will keep for a given frame count (set by the command around
# reading its input, see :func:`outputs_cost`): a sequence whose outputs would not fit the
# budget is refused before it is built, not after.
_OUTPUTS: ContextVar[Callable[[int], int] | None] = ContextVar("outputs", default=None)


@dataclass(frozen=True)
class Sequence:
    """Frames to pose: F frames (F = 1 for a single pose).

    times : (F,) seconds;  rotations : (F, J, 3, 3);  betas : (F, S);  transl : (F, 3) metres
    fps : frames per second (None for a single pose);  animated : whether this is a timeline
    units : metres per unit of the BVH file the frames were read from (a BVH output keeps
    them), None for any other input
    """

    times: np.ndarray
    rotations: np.ndarray
    betas: np.ndarray
    transl: np.ndarray
    fps: float | None = None
    animated: bool = False
    units: float | None = None

    @property
    def num_frames(self) -> int:
        return self.times.shape[0]

    @classmethod
    def single(cls, spec: PoseSpec) -> Sequence:
        return cls(times=np.zeros(1), rotations=spec.rotations[None], betas=spec.betas[None],
                   transl=spec.transl[None])

    def select(self, index: Any) -> Sequence:
        """The frames at ``index`` (a slice or an index array)."""
        return Sequence(self.times[index], self.rotations[index], self.betas[index],
                        self.transl[index], self.fps, self.animated, self.units)


def sequence_bytes(frames: int, joints: int, betas: int) -> int:
    """Bytes of a :class:`Sequence` of ``frames`` frames (float64 times, (J, 3, 3) rotations,
    (S,) betas and (3,) translations per frame)."""
    return frames * 8 * (1 + 9 * joints + betas + 3)


@contextmanager
def outputs_cost(cost: Callable[[int], int]) -> Iterator[None]:
    """Within this block, :func:`check_frames_memory` adds ``cost(frames)``: the bytes the
    run's outputs will keep for that many frames."""
    token = _OUTPUTS.set(cost)
    try:
        yield
    finally:
        _OUTPUTS.reset(token)


def check_frames_memory(frames: int, joints: int, betas: int, what: str) -> None:
    """Before building a sequence of ``frames`` frames: the frame bound, and what building it
    holds (:data:`BUILD_FACTOR` times its bytes, and what the outputs will keep, see
    :func:`outputs_cost`) against the memory budget."""
    limits.check("FRAMES", frames, what)
    outputs = _OUTPUTS.get()
    need = BUILD_FACTOR * sequence_bytes(frames, joints, betas)
    limits.check_memory(need + (outputs(frames) if outputs else 0),
                        f"{what}: {frames:,} frames of {joints} joints")


def frame_count(end: float, fps: float) -> int:
    """How many frames ``k / fps`` fall in ``0 .. end`` (within 1e-9 s), counted without
    allocating (a count past any bound stays finite)."""
    span = end * fps + 1e-9
    return int(np.floor(span)) + 1 if span < 1e18 else 10**18


def frame_times(end: float, fps: float) -> np.ndarray:
    """``k / fps`` for ``k = 0 .. floor(end fps)`` (a time within 1e-9 s of a frame counts)."""
    return np.arange(frame_count(end, fps)) / fps


def sample_track(key_times: np.ndarray, key_values: np.ndarray, times: np.ndarray, *,
                 mode: str) -> np.ndarray:
    """Interpolate one track at ``times``, holding its first and last keys outside them.

    key_times : (K,) increasing;  key_values : (K, D) (quaternions when mode is "slerp")
    times : (F,);  mode : "slerp", "linear" or "step"  ->  (F, D)
    """
    if len(key_times) == 1:
        return np.repeat(key_values, len(times), axis=0)
    t = np.clip(times, key_times[0], key_times[-1])
    if mode == "step":
        return key_values[np.searchsorted(key_times, t, side="right") - 1]
    hi = np.clip(np.searchsorted(key_times, t, side="right"), 1, len(key_times) - 1)
    lo = hi - 1
    u = (t - key_times[lo]) / (key_times[hi] - key_times[lo])
    if mode == "slerp":
        return slerp(key_values[lo], key_values[hi], u)
    return key_values[lo] + u[:, None] * (key_values[hi] - key_values[lo])


_FRAME_PART = re.compile(r"[+-]?[0-9]{1,18}")


def parse_frames(text: str) -> slice:
    """``START:STOP:STEP`` (each part optional, Python slice rules; a lone number is that one
    frame) -> slice. Parts are ASCII integers of at most 18 digits."""
    parts = [p.strip() for p in text.split(":")]
    if len(parts) > 3 or not "".join(parts) and len(parts) == 1 or not all(
            not p or _FRAME_PART.fullmatch(p) for p in parts):
        raise PosecliError(f"--frames: expected START:STOP:STEP with integers (each optional) "
                           f"or one frame number, found {shown(text)}")
    values = [int(p) if p else None for p in parts]
    if len(values) == 1:  # a single frame number
        start = values[0]
        return slice(start, None if start == -1 else start + 1)
    if len(values) == 3 and values[2] is not None and values[2] <= 0:
        raise PosecliError(f"--frames: expected a positive STEP, found {values[2]}")
    return slice(*values)


def resample(seq: Sequence, fps: float) -> Sequence:
    """The sequence at ``fps``: rotations slerped, translation and shape linear."""
    if fps <= 0:
        raise PosecliError(f"--fps: expected a positive number, found {fps:g}")
    joints, betas = seq.rotations.shape[1], seq.betas.shape[1]
    check_frames_memory(frame_count(seq.times[-1], fps), joints, betas,
                        f"--fps {fps:g}: {seq.num_frames:,} frames resampled")
    times = frame_times(seq.times[-1], fps)
    quats = matrix_to_quat(seq.rotations)  # (F, J, 4)
    rot = np.stack([quat_to_matrix(sample_track(seq.times, quats[:, j], times, mode="slerp"))
                    for j in range(quats.shape[1])], axis=1)
    return Sequence(times, rot, sample_track(seq.times, seq.betas, times, mode="linear"),
                    sample_track(seq.times, seq.transl, times, mode="linear"), fps, True,
                    seq.units)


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
    return Sequence(seq.times, rot, seq.betas, transl, seq.fps, seq.animated, seq.units)
