"""From input files to written outputs: what ``posecli pose`` (and ``batch``) do, without click.

An input is a pose spec (YAML/JSON; a timeline when it has ``keyframes``) or a motion file
(``.npz``); it becomes a :class:`~posecli.motion.sequence.Sequence`. Outputs are one mesh per frame
(a template with ``{frame}``), one mesh for a single pose, one animated glTF, or one motion file
of the model's skeleton (``.bvh``, any number of frames).
"""

from __future__ import annotations

import os
import re
import string
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from posecli.errors import PosecliError
from posecli.model.body import BodyModel
from posecli.motion.sequence import FRAME_CHUNK, Sequence
from posecli.progress import counted
from posecli.writers.images import IMAGE_FORMATS

__all__ = [
    "OutputPlan", "bvh_units", "check_distinct", "check_sequence", "frames_forward",
    "motion_bytes", "motion_file", "output_files", "template_fields", "whole_file", "write_frames",
    "write_sequence",
]


# Template fields posecli fills, with a sample value of each field's type: a format spec is
# tried on it once, so that a spec the value cannot take ({stem:d}) fails before any work.
FIELD_SAMPLES: dict[str, Any] = {"frame": 0, "index": 0, "stem": "stem", "ext": "obj"}
MAX_FIELD_WIDTH = 32  # {frame:100000000d} would build a 100 MB name
_SPEC = re.compile(r"(?:.?[<>=^])?[-+ ]?z?#?0?(?P<width>[0-9]*)[,_]?(?:\.(?P<precision>[0-9]+))?"
                   r"[bcdeEfFgGnosxX%]?")


def template_fields(template: str) -> set[str]:
    """Names of the ``{fields}`` in an output template.

    Only plain ``{field}`` and ``{field:format-spec}`` are accepted (``{{`` and ``}}`` are
    literal braces): attribute or index access (``{stem.__class__}``, ``{frame[0]}``),
    conversions (``{stem!r}``), nested fields (``{frame:{x}}``) and widths over
    :data:`MAX_FIELD_WIDTH` are refused with one line, never evaluated. Whether a name is known
    is the caller's check (the fields differ between ``pose`` and ``batch``).
    """
    from posecli.textdocs import cut

    def bad(why: str) -> PosecliError:
        return PosecliError(f"{cut(template, 200)}: {why} in the output template "
                            "(plain {field} or {field:format} only)")

    try:
        parsed = list(string.Formatter().parse(template))
    except ValueError as exc:
        raise bad(f"malformed field ({exc})") from None
    names = set()
    for _, name, spec, conversion in parsed:
        if name is None:
            continue
        shown_field = cut("{" + name + (f"!{conversion}" if conversion else "")
                          + (f":{spec}" if spec else "") + "}", 60)
        if not name.isidentifier():
            if "." in name or "[" in name:
                raise bad(f"attribute or index access {shown_field} is refused")
            raise bad(f"expected a field name, found {shown_field}")
        if conversion is not None:
            raise bad(f"the conversion {shown_field} is refused")
        if "{" in spec or "}" in spec:
            raise bad(f"the nested field {shown_field} is refused")
        match = _SPEC.fullmatch(spec)
        if match is None:
            raise bad(f"the format {shown_field} is not a format spec")
        for part in ("width", "precision"):
            if match[part] and (len(match[part]) > 3 or int(match[part]) > MAX_FIELD_WIDTH):
                raise bad(f"the {part} in {shown_field} exceeds {MAX_FIELD_WIDTH}")
        if name in FIELD_SAMPLES:
            try:
                format(FIELD_SAMPLES[name], spec)
            except ValueError:
                kind = "an integer" if isinstance(FIELD_SAMPLES[name], int) else "text"
                raise bad(f"{{{name}}} is {kind}: the format {shown_field} does not "
                          "apply") from None
        names.add(name)
    return names


@dataclass(frozen=True)
class OutputPlan:
    """Where and how to write: ``template`` may hold ``{frame}`` (any format spec, such as
    ``{frame:04d}``); ``fmt`` is the mesh format; ``options`` go to the exporter; ``up`` is the
    up axis of written meshes and points; ``keypoints`` is what a joints file holds ("joints"
    or "smplx": the family's extra keypoints too); ``bvh_order`` and ``bvh_scale`` are the
    rotation order and the metres per file unit of a BVH output (None: those of the BVH file
    the frames were read from, else 1, metres); ``rig_options`` go to the exporter of a rig
    format (an FBX's ``units``)."""

    template: str
    fmt: str
    options: dict = field(default_factory=dict)
    skinned: bool = False
    correctives: bool = True
    up: str = "y"
    keypoints: str = "joints"
    bvh_order: str = "ZXY"
    bvh_scale: float | None = None
    skinning: str | None = None  # None: the model's default
    rig_options: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        from posecli.writers import RIG_EXPORTERS, SEQUENCE_EXPORTERS

        if (self.fmt in SEQUENCE_EXPORTERS or self.fmt in RIG_EXPORTERS) and self.per_frame:
            raise PosecliError(f"{self.template}: a .{self.fmt} file holds the whole motion: "
                               "expected an output name without {frame}")

    @property
    def per_frame(self) -> bool:
        return "frame" in template_fields(self.template)

    def path(self, **fields: Any) -> str:
        return self.template.format(**fields) if fields else self.template


def frames_forward(model: BodyModel, seq: Sequence, chunk: int = FRAME_CHUNK,
                   skinning: str | None = None) -> Iterator[tuple[int, Any]]:
    """Pose the frames ``chunk`` at a time -> (index of the chunk's first frame, output)."""
    for start in range(0, seq.num_frames, chunk):
        part = seq.select(slice(start, start + chunk))
        with np.errstate(over="ignore", invalid="ignore"):  # found by _check_posed, one line
            out = model.forward(pose=part.rotations.astype(model.dtype), betas=part.betas,
                                transl=part.transl, skinning=skinning)
        yield start, out


# Written coordinates stay within this many metres: float32 holds them with room for the
# normals' cross products (edges squared), so no output carries inf or nan.
COORDINATE_BOUND = 1e18


def check_sequence(model: BodyModel, seq: Sequence, source: str) -> None:
    """Refuse frames whose numbers cannot make a finite output (1e39 is inf in float32, a
    translation beyond :data:`COORDINATE_BOUND`), before anything is posed or written."""
    top = float(np.finfo(np.float32).max)  # what PLY, glTF and OBJ's digits hold
    for key, values, bound, unit in (("transl", seq.transl, COORDINATE_BOUND, " m"),
                                     ("betas", seq.betas, top, ""),
                                     ("pose", seq.rotations, top, "")):
        values = np.asarray(values, dtype=np.float64)
        with np.errstate(invalid="ignore"):
            bad = ~np.isfinite(values) | (np.abs(values) > bound)
        if bad.any():
            at = np.unravel_index(int(np.argmax(bad)), values.shape)
            raise PosecliError(f"{source}: {key}: expected finite numbers within "
                               f"+-{bound:.4g}{unit}, found {values[at]:g} at frame {at[0]}")


def _check_posed(source: str, start: int, vertices: np.ndarray, points: np.ndarray,
                 targets: list[str] | None = None) -> None:
    """Refuse posed coordinates that are not finite or beyond :data:`COORDINATE_BOUND`,
    before they are serialised (``targets``: the chunk's outputs, named in the message)."""
    for what, values in (("vertices", vertices), ("joints", points)):
        with np.errstate(invalid="ignore"):
            ok = np.isfinite(values) & (np.abs(values) <= COORDINATE_BOUND)
        finite = ok.reshape(values.shape[0], -1).all(axis=1)
        if not finite.all():
            k = int(np.argmin(finite))
            found = values[k][~ok[k]].flat[0]
            where = (f"frame {start + k}" if not targets or targets[k] == "-"
                     else f"output {targets[k]}")
            raise PosecliError(f"{source}: {where}: expected posed {what} within "
                               f"+-{COORDINATE_BOUND:g} m, found {found:g} (transl, betas or "
                               "pose too large)")


def check_distinct(targets: list[str], source: str) -> None:
    """Refuse two frames of one input landing on the same file (links and '..' resolved)."""
    seen: dict[str, int] = {}
    for k, target in enumerate(targets):
        if target == "-":
            continue
        real = os.path.realpath(target)
        if real in seen:
            raise PosecliError(f"{source}: frames {seen[real]} and {k} would both be written "
                               f"to '{target}'")
        seen[real] = k


def output_files(target: str, fmt: str) -> list[str]:
    """The files one mesh output ``target`` consists of (a .gltf has its .bin beside it)."""
    if fmt != "gltf" or target == "-":
        return [target]
    folder, name = os.path.split(target)
    stem = name[: -len(".gltf")] if name.lower().endswith(".gltf") else name
    return [target, os.path.join(folder, stem + ".bin")]


def whole_file(plan: OutputPlan, seq: Sequence) -> bool:
    """Whether the plan writes the whole sequence as one file (a glTF, USD or FBX rig, a BVH
    motion)."""
    from posecli.writers import RIG_EXPORTERS, SEQUENCE_EXPORTERS

    if plan.fmt in SEQUENCE_EXPORTERS or plan.fmt in RIG_EXPORTERS:
        return True
    return (plan.fmt in IMAGE_FORMATS and not plan.per_frame) or (
        plan.fmt in ("glb", "gltf") and not plan.per_frame and (seq.animated or plan.skinned))


def write_sequence(model: BodyModel, seq: Sequence, plan: OutputPlan, *,
                   joints_file: str | None = None, source: str | None = None,
                   extra: dict[str, bytes] | None = None) -> list[str]:
    """Pose every frame and write the outputs the plan asks for (then the ``extra`` files,
    ``{path: bytes}``); returns the mesh files written. Everything that can be checked
    (numbers, frame names, joints names, output kinds) is checked before the first file is
    written; a failure later removes the files this call created and puts back those it
    replaced (:func:`posecli.io.keep_replaced`)."""
    from posecli.io import check_output, keep_replaced
    from posecli.run.budget import check_output_memory
    from posecli.writers import SEQUENCE_EXPORTERS

    source = source or plan.template
    check_sequence(model, seq, source)
    motion = plan.fmt in SEQUENCE_EXPORTERS
    picture = plan.fmt in IMAGE_FORMATS  # the camera is framed on the whole sequence
    rig = not (motion or picture) and whole_file(plan, seq)
    check_output_memory(model, seq, plan, source, rig=rig, joints_file=bool(joints_file))
    if seq.num_frames > 1 and not plan.per_frame and not (rig or motion or picture):
        raise PosecliError(f"{plan.template}: {seq.num_frames} frames need '{{frame}}' in the "
                           "output name (e.g. out/frame_{frame:04d}.obj), or a .glb/.gltf "
                           "output for one animated file")
    targets = ([plan.path(frame=k) for k in range(seq.num_frames)] if plan.per_frame
               else [plan.template])
    joints = _joints_targets(joints_file, seq.num_frames) if joints_file else []
    check_distinct(targets, source)
    check_distinct(joints, source)
    extra = extra or {}
    for name in [f for t in targets for f in output_files(t, plan.fmt)] + joints + [*extra]:
        check_output(name)
    with keep_replaced():  # a failure puts back the files replaced so far
        return _write_checked(model, seq, plan, targets, joints, extra, source,
                              rig=rig, motion=motion, picture=picture)


def _write_checked(model, seq, plan, targets, joints, extra, source, *, rig, motion, picture):
    """The outputs, then the ``extra`` files (so that the checks made while writing the
    outputs come first); a failure removes what was written (puts back what was replaced)."""
    from posecli.io import atomic_write, remove_outputs

    written: list[str] = []
    try:
        files = _write_outputs(model, seq, plan, targets, joints, source, written,
                               rig=rig, motion=motion, picture=picture)
        for path, data in extra.items():
            atomic_write(path, data)
            written.append(path)
    except BaseException:
        remove_outputs(written)
        raise
    return files


def _write_outputs(model, seq, plan, targets, joints, source, written, *, rig, motion,
                   picture) -> list[str]:
    if rig:
        files = _write_rig(model, seq, plan, source, written)
        if joints:
            _write_joints(*_rig_points(model, seq, plan), joints, written, seq.fps)
        return files
    if motion:
        return _write_motion(model, seq, plan, joints, written)
    if picture:
        from posecli.writers.images import write_pictures

        names, points, files = write_pictures(model, seq, plan, written=written)
    else:
        names, points = write_frames(model, seq, targets, plan, source=source,
                                     written=written)
        files = [t for t in targets if t != "-"]
    if joints:
        _write_joints(names, points, joints, written, seq.fps)
    return files


def write_frames(model: BodyModel, seq: Sequence, targets: list[str], plan: OutputPlan, *,
                 source: str | None = None, written: list | None = None
                 ) -> tuple[tuple[str, ...], np.ndarray]:
    """Pose the frames in chunks and write frame k as a ``plan.fmt`` mesh to ``targets[k]``
    ('-' is standard output) -> the names and posed positions (F, K, 3) of the plan's points.
    Posed numbers are checked before they are serialised; on a failure the files this call
    wrote are removed, or put back where they replaced files within a
    :func:`posecli.io.keep_replaced` block (they are also appended to ``written`` as they are
    written)."""
    from posecli.io import remove_outputs, write_files, write_stdout
    from posecli.writers import Mesh, serialize

    source = source or plan.template
    done: list = [] if written is None else written
    mark = len(done)
    if plan.fmt in IMAGE_FORMATS:
        from posecli.writers.images import write_picture_frames

        try:
            return write_picture_frames(model, seq, targets, plan, written=done)
        except BaseException:
            remove_outputs(done[mark:])
            raise
    names: tuple[str, ...] = model.joint_names
    all_points = []
    try:
        chunks = frames_forward(model, seq, skinning=plan.skinning)
        steps = -(-seq.num_frames // FRAME_CHUNK)
        for start, out in counted(chunks, "meshes", steps):
            names, vertices, points = _plan_points(model, out, plan)
            chunk = targets[start:start + vertices.shape[0]]
            _check_posed(source, start, vertices, points, chunk)
            for k in range(vertices.shape[0]):
                target = targets[start + k]
                name = "-" if target == "-" else Path(target).name
                files = serialize(Mesh(vertices[k], model.faces), plan.fmt, name,
                                  **plan.options)
                if target == "-":
                    write_stdout(next(iter(files.values())))
                else:
                    done.extend(write_files(Path(target).parent, files))
            all_points.append(points)
    except BaseException:
        remove_outputs(done[mark:])
        raise
    return tuple(names), np.concatenate(all_points)


def _plan_points(model: BodyModel, out, plan: OutputPlan):
    """A chunk of posed frames -> the names of the plan's points (joints, the family's
    keypoints or a layout's), the vertices and the points, both in the plan's up axis."""
    vertices, points = out.vertices, out.joints
    names: tuple[str, ...] = model.joint_names
    if plan.keypoints == "smplx":
        from posecli.model.families import family_keypoints

        names, points = family_keypoints(model, vertices, points)
    elif plan.keypoints != "joints":  # a keypoint layout (posecli.fit.layouts)
        from posecli.fit.layouts import resolve

        kmap = resolve(plan.keypoints, model)
        names, points = kmap.names, kmap.points(points, vertices)
    if plan.up != "y":
        from posecli.kernels.axes import up_axis_convert

        vertices = up_axis_convert(vertices, plan.up)
        points = up_axis_convert(points, plan.up)
    return tuple(names), vertices, points


def _rig_points(model: BodyModel, seq: Sequence, plan: OutputPlan):
    """The plan's points of every frame of a rig output (which poses no mesh frames itself)."""
    names, chunks = model.joint_names, []
    for _, out in frames_forward(model, seq, skinning=plan.skinning):
        names, _, points = _plan_points(model, out, plan)
        chunks.append(points)
    return names, np.concatenate(chunks)


def _joints_targets(joints_file: str, frames: int) -> list[str]:
    """One points file per frame with '{frame}' in the name, else one file for all frames."""
    if "frame" in template_fields(joints_file):
        return [joints_file.format(frame=index) for index in range(frames)]
    return [joints_file]


def _write_joints(names: tuple[str, ...], points: np.ndarray, targets: list[str],
                  written: list, fps: float | None = None) -> None:
    from posecli.io import atomic_write
    from posecli.writers.points import export_point_frames, export_points

    if len(targets) == 1 and len(points) > 1:  # every frame in one file
        fmt = Path(targets[0]).suffix.lower().lstrip(".")
        atomic_write(targets[0], export_point_frames(names, points, fmt, fps))
        written.append(targets[0])
        return
    for target, frame_points in zip(targets, points, strict=True):
        fmt = Path(target).suffix.lower().lstrip(".")
        atomic_write(target, export_points(names, frame_points, fmt))
        written.append(target)


def _write_rig(model: BodyModel, seq: Sequence, plan: OutputPlan, source: str,
               written: list) -> list[str]:
    """One skinned (and, for a timeline, animated) glTF, USD or FBX file of the whole sequence
    (the files written are appended to ``written``)."""
    from posecli.io import write_files, write_stdout
    from posecli.writers import RIG_EXPORTERS
    from posecli.writers.gltf_skin import skinned_gltf

    betas = seq.betas[0]
    if seq.num_frames > 1 and not np.allclose(seq.betas, betas):
        raise PosecliError(f"{plan.template}: an animated .{plan.fmt} has one body shape, but "
                           "the shape changes over the frames; write frame files instead")
    with np.errstate(over="ignore", invalid="ignore"):
        v_shaped, joints = (np.asarray(a, dtype=np.float64) for a in model.shape(betas))
        root = joints[None, :, :] + np.asarray(seq.transl, dtype=np.float64)[:, None, :]
    _check_posed(source, 0, v_shaped[None], root[:1])
    _check_posed(source, 0, root, root)
    name = "-" if plan.template == "-" else Path(plan.template).name
    stem = name[: -len(plan.fmt) - 1] if name.lower().endswith("." + plan.fmt) else name
    try:
        if plan.fmt in RIG_EXPORTERS:
            data = RIG_EXPORTERS[plan.fmt](
                model, fmt=plan.fmt, betas=betas, rotations=seq.rotations, transl=seq.transl,
                times=seq.times, fps=seq.fps, correctives=plan.correctives,
                skinning=plan.skinning, up=plan.up, name=stem if stem != "-" else "body",
                **plan.rig_options)
        else:
            data = skinned_gltf(model, betas=betas, rotations=seq.rotations, transl=seq.transl,
                                times=seq.times, correctives=plan.correctives,
                                binary=plan.fmt == "glb", name=stem, skinning=plan.skinning)
    except PosecliError as exc:  # name the file its arrays were meant for
        raise PosecliError(f"{plan.template}: {exc}") from None
    files = {name: data} if isinstance(data, bytes) else data
    if plan.template == "-":
        write_stdout(next(iter(files.values())))
        return []
    written.extend(write_files(Path(plan.template).parent, files))
    return [plan.template]


def motion_file(model: BodyModel, seq: Sequence, fmt: str, target: str, *,
                order: str = "ZXY", scale: float = 1.0, up: str = "y"):
    """The sequence as a motion file of the model's skeleton (``fmt`` a sequence exporter's,
    "bvh") -> (the motion, the file's bytes): rest offsets from the shaped joints, End Sites
    reaching the ends of the leaf joints' parts of the mesh."""
    from posecli.motion.skeleton import from_body_frames
    from posecli.writers import SEQUENCE_EXPORTERS
    from posecli.writers.bvh import leaf_end_sites

    betas = seq.betas[0]
    if seq.num_frames > 1 and not np.allclose(seq.betas, betas):
        raise PosecliError(f"{target}: a .{fmt} file has one skeleton, but the shape changes "
                           "over the frames; write frame files instead")
    vertices, rest = (a.astype(np.float64) for a in model.shape(betas.astype(model.dtype)))
    motion = from_body_frames(model.joint_names, model.parents, rest, seq.rotations, seq.transl,
                              seq.fps or 30.0)
    ends = leaf_end_sites(rest, model.parents, vertices, model.weights)
    return motion, SEQUENCE_EXPORTERS[fmt](motion, order=order, scale=scale, end_sites=ends,
                                           up=up)


def bvh_units(plan: OutputPlan, seq: Sequence) -> float:
    """File units per metre of a BVH output of ``seq``: ``--bvh-scale``'s (metres per unit),
    else those of the BVH file the frames came from, else 1 (metres)."""
    metres = plan.bvh_scale if plan.bvh_scale is not None else seq.units
    return 1.0 if metres is None else 1.0 / metres


def motion_bytes(model: BodyModel, seq: Sequence, fmt: str, target: str, **bvh) -> bytes:
    """The sequence as a motion file ``fmt``: "npz" (AMASS style: poses, trans, betas,
    mocap_framerate) or "bvh" (the model's skeleton; ``bvh``: order, scale, up)."""
    if fmt == "npz":
        from posecli.writers.motion import motion_npz

        return motion_npz(seq)
    return motion_file(model, seq, fmt, target, **bvh)[1]


def _write_motion(model: BodyModel, seq: Sequence, plan: OutputPlan, joints: list[str],
                  written: list) -> list[str]:
    """The sequence as one motion file of the model's skeleton (BVH), and its joints file."""
    from posecli.io import atomic_write, write_stdout

    motion, data = motion_file(model, seq, plan.fmt, plan.template, order=plan.bvh_order,
                               scale=bvh_units(plan, seq), up=plan.up)
    if joints and plan.keypoints != "joints":
        raise PosecliError(f"{joints[0]}: --keypoints {plan.keypoints} needs the mesh; a "
                           f".{plan.fmt} output has the joints only")
    if plan.template == "-":
        write_stdout(data)
    else:
        atomic_write(plan.template, data)
        written.append(plan.template)
    if joints:
        points = motion.world()[1]
        if plan.up != "y":
            from posecli.kernels.axes import up_axis_convert

            points = up_axis_convert(points, plan.up)
        _write_joints(model.joint_names, points, joints, written, seq.fps)
    return [] if plan.template == "-" else [plan.template]
