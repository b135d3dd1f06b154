"""Picture outputs: ``.png``, ``.jpg``/``.jpeg``, ``.webp``, ``.gif`` and ``.mp4``.

A single pose becomes one picture; a timeline, a motion or a turntable becomes an animation
(``.gif``, ``.webp``, ``.mp4``) or, with ``{frame}`` in the name, one picture per frame. The
camera and the floor are planned once for the whole sequence. Rendering lives in
:mod:`posecli.render`; this module poses the frames, encodes them and hands the bytes to
:mod:`posecli.io`.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np

from posecli.errors import PosecliError
from posecli.model.body import BodyModel
from posecli.motion.sequence import Sequence
from posecli.progress import counted
from posecli.writers.mesh import Mesh

__all__ = ["EXPORTERS", "IMAGE_FORMATS", "picture_options", "write_picture_frames",
           "write_pictures"]

IMAGE_FORMATS = ("png", "jpg", "jpeg", "webp", "gif", "mp4")
ANIMATED = ("gif", "webp", "mp4")
CHUNK = 64  # frames posed at once


def picture_options(plan):
    """The plan's picture options (the defaults when it gives none)."""
    from posecli.render.options import RenderOptions

    return plan.options.get("render") or RenderOptions()


def _export(fmt: str):
    def export(mesh: Mesh, *, render=None, **_: object) -> bytes:
        """One picture of ``mesh`` (Y up, counter-clockwise faces) with ``render`` options."""
        from posecli.render.encode import encode_still, require
        from posecli.render.frames import render_sequence
        from posecli.render.options import RenderOptions

        require(fmt, f".{fmt}")
        options = render or RenderOptions()
        if options.turntable:
            raise PosecliError(f"--view turntable makes an animation: not a single .{fmt} mesh "
                               "picture")
        image = next(render_sequence(lambda: [(np.asarray(mesh.vertices), None)], 1,
                                     np.asarray(mesh.faces), options))
        return encode_still(image, fmt)

    return export


EXPORTERS = {fmt: _export(fmt) for fmt in IMAGE_FORMATS}


def _pictures(model: BodyModel, seq: Sequence, options, count: int, joints: list,
              skinning: str | None = None) -> Iterator[np.ndarray]:
    """The pictures; the posed joints of every frame are appended to ``joints`` (chunks)."""
    from posecli.render.frames import render_sequence

    kept: list = []  # a sequence of one chunk is posed once, not once per pass

    def posed() -> Iterator[tuple[np.ndarray, np.ndarray]]:
        fresh = not joints
        for start in range(0, seq.num_frames, CHUNK):
            if kept:
                out = kept[0]
            else:
                part = seq.select(slice(start, start + CHUNK))
                out = model.forward(pose=part.rotations.astype(model.dtype), betas=part.betas,
                                    transl=part.transl, skinning=skinning)
                if seq.num_frames <= CHUNK:
                    kept.append(out)
            if fresh:
                joints.append(out.joints)
            yield from zip(out.vertices, out.joints, strict=True)

    return render_sequence(posed, count, model.faces, options, parents=model.parents,
                           names=model.joint_names)


def write_pictures(model: BodyModel, seq: Sequence, plan, *, written: list | None = None
                   ) -> tuple[tuple, np.ndarray, list]:
    """Render the sequence to ``plan.template`` -> (joint names, posed joints (F, J, 3), files
    written). Everything is checked before the first file is written; each file written is
    also appended to ``written`` as it is written."""
    done = [] if written is None else written
    from posecli import limits
    from posecli.io import atomic_write, write_stdout
    from posecli.render.encode import check_frame_rate, encode_animation, encode_still, require
    from posecli.render.options import TURNTABLE_FPS, TURNTABLE_FRAMES

    target, fmt = plan.template, plan.fmt
    options = picture_options(plan)
    require(fmt, target)
    if plan.up != "y":
        raise PosecliError(f"{target}: pictures are drawn Y-up: --up z applies to OBJ and PLY")
    count, fps = seq.num_frames, seq.fps or TURNTABLE_FPS
    if options.turntable and count == 1:
        count = TURNTABLE_FRAMES
    if count > 1 and not plan.per_frame and fmt not in ANIMATED:
        what = "a turntable" if seq.num_frames == 1 else "this input"
        raise PosecliError(f"{target}: a .{fmt} holds one picture, and {what} has {count} "
                           "frames: "
                           "use an animated .gif, .webp or .mp4, or '{frame}' in the name "
                           "(e.g. frames/f_{frame:04d}.png)")
    if fmt == "mp4" and (options.width % 2 or options.height % 2):
        raise PosecliError(f"{target}: MP4 (yuv420p) needs an even width and height, found "
                           f"{options.width}x{options.height}")
    if not plan.per_frame:
        check_frame_rate(fmt, fps, count, target)
    if fmt in ("gif", "webp") and count > 1 and not plan.per_frame:
        limits.check("ANIMATION_BYTES", count * options.width * options.height * 3,
                     f"{target}: {count} frames of {options.width}x{options.height}")
    joints: list = []
    pictures = counted(_pictures(model, seq, options, count, joints, plan.skinning),
                       "rendering", count)
    if plan.per_frame:
        files = [plan.path(frame=k) for k in range(count)]
        for path, image in zip(files, pictures, strict=True):
            atomic_write(path, encode_still(image, fmt))
            done.append(path)
        return model.joint_names, np.concatenate(joints), files
    data = (encode_animation(pictures, fmt, fps, target=target) if count > 1
            else encode_still(next(pictures), fmt))
    files = []
    if target == "-":
        write_stdout(data)
    else:
        atomic_write(target, data)
        files = [target]
        done.append(target)
    return model.joint_names, np.concatenate(joints), files


def write_picture_frames(model: BodyModel, seq: Sequence, targets: list[str], plan, *,
                         written: list | None = None) -> tuple[tuple, np.ndarray]:
    """Frame k of ``seq`` as a picture to ``targets[k]`` (the camera framed on these frames)
    -> the joint names and posed joints (F, J, 3); each file written is appended to
    ``written``."""
    from posecli.io import atomic_write, write_stdout
    from posecli.render.encode import encode_still, require

    require(plan.fmt, targets[0] if targets else plan.template)
    options = picture_options(plan)
    if options.turntable:
        raise PosecliError(f"{plan.template}: --view turntable needs one animated output per "
                           "input")
    joints: list = []
    pictures = _pictures(model, seq, options, seq.num_frames, joints, plan.skinning)
    for target, image in zip(targets, counted(pictures, "rendering", len(targets)),
                             strict=True):
        data = encode_still(image, plan.fmt)
        if target == "-":
            write_stdout(data)
        else:
            atomic_write(Path(target), data)
            if written is not None:
                written.append(target)
    return model.joint_names, np.concatenate(joints)
