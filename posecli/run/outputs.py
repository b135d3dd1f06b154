"""From input files to written outputs: what ``posecli pose`` (and ``batch``) do, without click.

An input is a pose spec (YAML/JSON; a timeline when it has ``keyframes``) or a motion file
(``.npz``); it becomes a :class:`~posecli.motion.sequence.Sequence`. Outputs are one mesh per frame
(a template with ``{frame}``), one mesh for a single pose, or one animated glTF.
"""

from __future__ import annotations

import string
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from posecli.errors import PosecliError
from posecli.model.body import BodyModel
from posecli.motion.sequence import Sequence
from posecli.writers.images import IMAGE_FORMATS

__all__ = [ "OutputPlan", "frames_forward", "template_fields",
    "write_frames", "write_sequence",
]

FRAME_CHUNK = 64  # frames posed at once: bounded memory, still one GEMM per chunk


def template_fields(template: str) -> set[str]:
    """Names of the ``{fields}`` in an output template (error on a malformed one)."""
    try:
        return {name.split(".")[0].split("[")[0]
                for _, name, _, _ in string.Formatter().parse(template) if name is not None}
    except ValueError as exc:
        raise PosecliError(f"{template}: malformed output template ({exc})") from None


@dataclass(frozen=True)
class OutputPlan:
    """Where and how to write: ``template`` may hold ``{frame}`` (any format spec, such as
    ``{frame:04d}``); ``fmt`` is the mesh format; ``options`` go to the exporter; ``up`` is the
    up axis of written meshes and points; ``keypoints`` is what a joints file holds ("joints"
    or "smplx": the family's extra keypoints too)."""

    template: str
    fmt: str
    options: dict = field(default_factory=dict)
    skinned: bool = False
    correctives: bool = True
    up: str = "y"
    keypoints: str = "joints"

    @property
    def per_frame(self) -> bool:
        return "frame" in template_fields(self.template)

    def path(self, **fields: Any) -> str:
        return self.template.format(**fields) if fields else self.template


def frames_forward(model: BodyModel, seq: Sequence, chunk: int = FRAME_CHUNK
                   ) -> Iterator[tuple[int, Any]]:
    """Pose the frames ``chunk`` at a time -> (index of the chunk's first frame, output)."""
    for start in range(0, seq.num_frames, chunk):
        part = seq.select(slice(start, start + chunk))
        yield start, model.forward(pose=part.rotations.astype(model.dtype),
                                   betas=part.betas, transl=part.transl)


def write_sequence(model: BodyModel, seq: Sequence, plan: OutputPlan, *,
                   joints_file: str | None = None) -> list[str]:
    """Pose every frame and write the outputs the plan asks for; returns the files written."""
    if plan.fmt in IMAGE_FORMATS:  # pictures: the camera is framed on the whole sequence
        from posecli.writers.images import write_pictures

        names, points, written = write_pictures(model, seq, plan)
        if joints_file:
            _write_joints(names, points, joints_file)
        return written
    if plan.fmt in ("glb", "gltf") and not plan.per_frame and (seq.animated or plan.skinned):
        return _write_rig(model, seq, plan)
    if seq.num_frames > 1 and not plan.per_frame:
        raise PosecliError(f"{plan.template}: {seq.num_frames} frames need '{{frame}}' in the "
                           "output name (e.g. out/frame_{frame:04d}.obj), or a .glb/.gltf "
                           "output for one animated file")
    targets = ([plan.path(frame=k) for k in range(seq.num_frames)] if plan.per_frame
               else [plan.template])
    names, points = write_frames(model, seq, targets, plan)
    if joints_file:
        _write_joints(names, points, joints_file)
    return [t for t in targets if t != "-"]


def write_frames(model: BodyModel, seq: Sequence, targets: list[str], plan: OutputPlan
                 ) -> tuple[tuple[str, ...], np.ndarray]:
    """Pose the frames in chunks and write frame k as a ``plan.fmt`` mesh to ``targets[k]``
    ('-' is standard output) -> the names and posed positions (F, K, 3) of the plan's points."""
    from posecli.io import write_files, write_stdout
    from posecli.writers import Mesh, serialize

    if plan.fmt in IMAGE_FORMATS:
        from posecli.writers.images import write_picture_frames

        return write_picture_frames(model, seq, targets, plan)
    names: tuple[str, ...] = model.joint_names
    all_points = []
    for start, out in frames_forward(model, seq):
        vertices, points = out.vertices, out.joints
        if plan.keypoints == "smplx":
            from posecli.model.families import family_keypoints

            names, points = family_keypoints(model, vertices, points)
        if plan.up != "y":
            from posecli.kernels.axes import up_axis_convert

            vertices, points = up_axis_convert(vertices, plan.up), up_axis_convert(points, plan.up)
        for k in range(vertices.shape[0]):
            target = targets[start + k]
            name = "-" if target == "-" else Path(target).name
            files = serialize(Mesh(vertices[k], model.faces), plan.fmt, name, **plan.options)
            if target == "-":
                write_stdout(next(iter(files.values())))
            else:
                write_files(Path(target).parent, files)
        all_points.append(points)
    return tuple(names), np.concatenate(all_points)


def _write_joints(names: tuple[str, ...], points: np.ndarray, joints_file: str) -> None:
    from posecli.io import atomic_write
    from posecli.writers.points import export_points

    fmt = Path(joints_file).suffix.lower().lstrip(".")
    if "frame" in template_fields(joints_file):
        for index, frame_points in enumerate(points):
            atomic_write(joints_file.format(frame=index), export_points(names, frame_points, fmt))
    elif len(points) == 1:
        atomic_write(joints_file, export_points(names, points[0], fmt))
    else:
        raise PosecliError(f"{joints_file}: {len(points)} frames need '{{frame}}' in the joints "
                           "file name")


def _write_rig(model: BodyModel, seq: Sequence, plan: OutputPlan) -> list[str]:
    """One skinned (and, for a timeline, animated) glTF of the whole sequence."""
    from posecli.io import write_files, write_stdout
    from posecli.writers.gltf_skin import skinned_gltf

    betas = seq.betas[0]
    if seq.num_frames > 1 and not np.allclose(seq.betas, betas):
        raise PosecliError(f"{plan.template}: an animated glTF has one body shape, but the "
                           "shape changes over the frames; write frame files instead")
    name = "-" if plan.template == "-" else Path(plan.template).name
    stem = name[: -len(plan.fmt) - 1] if name.lower().endswith("." + plan.fmt) else name
    data = skinned_gltf(model, betas=betas, rotations=seq.rotations, transl=seq.transl,
                        times=seq.times, correctives=plan.correctives,
                        binary=plan.fmt == "glb", name=stem)
    files = {name: data} if isinstance(data, bytes) else data
    if plan.template == "-":
        write_stdout(next(iter(files.values())))
        return []
    write_files(Path(plan.template).parent, files)
    return [plan.template]
