"""Keyframe timelines and frame sequences.

A timeline in a pose spec::

    fps: 30
    interpolation: slerp        # slerp (rotations) + linear (translation, shape), or step
    keyframes:
      - {time: 0.0, pose: {...}, transl: [...]}
      - {time: 1.5, pose: {...}}

Frames fall at ``t = k / fps`` for ``k = 0 .. floor(T fps)``, T the last keyframe's time. Every
joint is its own track: keyed only where a keyframe names it, slerped along the shortest arc
between its own keys and held before the first and after the last. Translation and shape are
tracks too, interpolated linearly. A joint no keyframe names keeps the document's top-level
``pose`` (rest if none); likewise ``transl`` and ``betas``/``shape``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from posecli.kernels.rotations import matrix_to_quat, quat_to_matrix
from posecli.model.body import BodyModel
from posecli.motion.sequence import (
    Sequence,
    check_frames_memory,
    frame_count,
    frame_times,
    sample_track,
)
from posecli.motion.spec import (
    Context,
    apply_family,
    boolean,
    check_keys,
    kind_of,
    number,
    number_list,
    parse_betas,
    parse_joint_rotations,
    parse_pose_spec,
)

__all__ = [ "TIMELINE_KEYS", "parse_timeline", "sequence_from_spec"]

TIMELINE_KEYS = ("fps", "keyframes", "interpolation")
KEYFRAME_KEYS = ("time", "pose", "transl", "betas", "shape", "degrees")
DEFAULT_FPS = 30.0
MIN_FPS, MAX_FPS = 1e-3, 1e6  # a frame every 17 minutes .. a million a second


def parse_timeline(doc: Mapping[str, Any], model: BodyModel, source: str,
                   extra_keys: Any = ()) -> Sequence:
    """A document with ``keyframes`` -> the frames it describes."""
    ctx = Context(source)
    base = parse_pose_spec(doc, model, source, extra_keys=(*TIMELINE_KEYS, *extra_keys),
                           family=False)
    fps = number(doc.get("fps", DEFAULT_FPS), ctx.child("fps"))
    if not MIN_FPS <= fps <= MAX_FPS:
        raise ctx.child("fps").error(f"expected frames per second in {MIN_FPS:g}..{MAX_FPS:g}, "
                                     f"found {fps:g}")
    mode = doc.get("interpolation", "slerp")
    if mode not in ("slerp", "step"):
        raise ctx.child("interpolation").error(f"expected slerp or step, found {kind_of(mode)}")
    keys = doc["keyframes"]
    kctx = ctx.child("keyframes")
    if not isinstance(keys, list) or not keys:
        raise kctx.error("expected a non-empty list of keyframes, found "
                         + ("an empty list" if isinstance(keys, list) else type(keys).__name__))
    default_degrees = boolean(doc.get("degrees", False), ctx.child("degrees"))
    times, poses, transl, betas = [], [], [], []
    for i, key in enumerate(keys):
        c = kctx.child(i)
        if not isinstance(key, dict):
            raise c.error(f"expected a mapping with 'time' and 'pose', found {kind_of(key)}")
        check_keys(key, KEYFRAME_KEYS, c)
        if "time" not in key:
            raise c.child("time").error("missing: every keyframe needs a time in seconds")
        time = number(key["time"], c.child("time"))
        if times and time <= times[-1]:
            raise c.child("time").error(f"expected times to increase, found {time:g} after "
                                        f"{times[-1]:g}")
        times.append(time)
        degrees = boolean(key.get("degrees", default_degrees), c.child("degrees"))
        poses.append(parse_joint_rotations(key.get("pose"), model, c.child("pose"), degrees))
        if "transl" in key:
            transl.append((time, number_list(key["transl"], c.child("transl"), 3)))
        if "betas" in key or "shape" in key:
            betas.append((time, parse_betas(key, model, c)))
    if times[0] < 0:
        raise kctx.child(0).child("time").error(f"expected a time >= 0, found {times[0]:g}")
    count = frame_count(times[-1], fps)  # counted before allocating
    check_frames_memory(count, model.num_joints, model.num_betas,
                        f"{source}: keyframes[{len(times) - 1}].time: {times[-1]:g} s at "
                        f"{fps:g} fps")
    out_times = frame_times(times[-1], fps)
    rotations = np.broadcast_to(base.rotations, (len(out_times),) + base.rotations.shape).copy()
    rot_mode = "slerp" if mode == "slerp" else "step"
    lin_mode = "linear" if mode == "slerp" else "step"
    for j in range(model.num_joints):
        keyed = [(t, p[j]) for t, p in zip(times, poses, strict=True) if j in p]
        if keyed:
            kt = np.array([t for t, _ in keyed])
            kq = matrix_to_quat(np.stack([r for _, r in keyed]))
            rotations[:, j] = quat_to_matrix(sample_track(kt, kq, out_times, mode=rot_mode))
    betas = _linear_track(betas, base.betas, out_times, lin_mode)
    rotations, betas = apply_family(doc, model, ctx, rotations, betas)
    return Sequence(
        times=out_times,
        rotations=rotations,
        betas=betas,
        transl=_linear_track(transl, base.transl, out_times, lin_mode),
        fps=fps,
        animated=True,
    )


def _linear_track(keys: list, default: np.ndarray, times: np.ndarray, mode: str) -> np.ndarray:
    if not keys:
        return np.broadcast_to(default, (len(times),) + default.shape).copy()
    kt = np.array([t for t, _ in keys])
    kv = np.stack([v for _, v in keys])
    return sample_track(kt, kv, times, mode=mode)


def sequence_from_spec(doc: Mapping[str, Any], model: BodyModel, source: str,
                       extra_keys: Any = ()) -> Sequence:
    """Any pose document -> frames: a timeline when it has ``keyframes``, else one pose."""
    if "keyframes" in doc:
        return parse_timeline(doc, model, source, extra_keys)
    stray = [k for k in ("fps", "interpolation") if k in doc]
    if stray:
        raise Context(source).child(stray[0]).error("goes with 'keyframes', which this spec "
                                                    "does not have")
    return Sequence.single(parse_pose_spec(doc, model, source, extra_keys=extra_keys))
