"""From input files to written outputs: what ``posecli pose`` (and ``batch``) do, without click.

An input is a pose spec (YAML/JSON; a timeline when it has ``keyframes``) or a motion file
(``.npz``); it becomes a :class:`~posecli.animation.Sequence`. Outputs are one mesh per frame
(a template with ``{frame}``), one mesh for a single pose, or one animated glTF.
"""

from __future__ import annotations

import string
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .animation import Sequence, sequence_from_spec
from .errors import PosecliError
from .model import BodyModel

__all__ = [
    "OutputPlan", "frames_forward", "read_input", "template_fields", "write_frames",
    "write_sequence",
]

FRAME_CHUNK = 64  # frames posed at once: bounded memory, still one GEMM per chunk


def read_input(path: str, model: BodyModel, *, fps: float | None = None,
               frames: slice | None = None, motion_up: str = "y",
               extra_keys: Any = ()) -> tuple[Sequence, dict]:
    """Read a pose spec or motion file for ``model`` -> (frames, parsed document or {})."""
    from .io import read_text
    from .spec import load_document

    if path != "-" and Path(path).suffix.lower() == ".npz":
        from .motion import read_motion

        return read_motion(path, model, fps=fps, frames=frames, up=motion_up), {}
    if motion_up != "y":
        raise PosecliError(f"{path}: --motion-up applies to motion files (.npz), not to pose "
                           "specs")
    text, source = read_text(path, what="pose spec")
    doc = load_document(text, source)
    if fps is not None:
        if "keyframes" not in doc:
            raise PosecliError(f"{source}: --fps needs a timeline ('keyframes') or a motion file")
        doc = {**doc, "fps": fps}
    seq = sequence_from_spec(doc, model, source, extra_keys=extra_keys)
    if frames is not None:
        picked = seq.select(frames)
        if picked.num_frames == 0:
            raise PosecliError(f"{source}: --frames selects no frame of {seq.num_frames}")
        seq = picked
    return seq, doc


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
    ``{frame:04d}``); ``fmt`` is the mesh format; ``options`` go to the exporter."""

    template: str
    fmt: str
    options: dict = field(default_factory=dict)
    skinned: bool = False
    correctives: bool = True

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
    if plan.fmt in ("glb", "gltf") and not plan.per_frame and (seq.animated or plan.skinned):
        return _write_rig(model, seq, plan)
    if seq.num_frames > 1 and not plan.per_frame:
        raise PosecliError(f"{plan.template}: {seq.num_frames} frames need '{{frame}}' in the "
                           "output name (e.g. out/frame_{frame:04d}.obj), or a .glb/.gltf "
                           "output for one animated file")
    targets = ([plan.path(frame=k) for k in range(seq.num_frames)] if plan.per_frame
               else [plan.template])
    joints = write_frames(model, seq, targets, plan.fmt, plan.options)
    if joints_file:
        _write_joints(model, joints, joints_file)
    return [t for t in targets if t != "-"]


def write_frames(model: BodyModel, seq: Sequence, targets: list[str], fmt: str,
                 options: dict) -> np.ndarray:
    """Pose the frames in chunks and write frame k as a ``fmt`` mesh to ``targets[k]`` ('-' is
    standard output) -> the posed joints (F, J, 3)."""
    from .exchange import Mesh, serialize
    from .io import write_files, write_stdout

    all_joints = []
    for start, out in frames_forward(model, seq):
        for k in range(out.vertices.shape[0]):
            target = targets[start + k]
            name = "-" if target == "-" else Path(target).name
            files = serialize(Mesh(out.vertices[k], model.faces), fmt, name, **options)
            if target == "-":
                write_stdout(next(iter(files.values())))
            else:
                write_files(Path(target).parent, files)
        all_joints.append(out.joints)
    return np.concatenate(all_joints)


def _write_joints(model: BodyModel, joints: np.ndarray, joints_file: str) -> None:
    from .exchange.points import export_points
    from .io import atomic_write

    fmt = Path(joints_file).suffix.lower().lstrip(".")
    if "frame" in template_fields(joints_file):
        for index, points in enumerate(joints):
            atomic_write(joints_file.format(frame=index),
                         export_points(model.joint_names, points, fmt))
    elif len(joints) == 1:
        atomic_write(joints_file, export_points(model.joint_names, joints[0], fmt))
    else:
        raise PosecliError(f"{joints_file}: {len(joints)} frames need '{{frame}}' in the joints "
                           "file name")


def _write_rig(model: BodyModel, seq: Sequence, plan: OutputPlan) -> list[str]:
    """One skinned (and, for a timeline, animated) glTF of the whole sequence."""
    from .exchange.gltf_skin import skinned_gltf
    from .io import write_files, write_stdout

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
