"""From an input (pose spec, timeline, motion file, pose document) to its frames.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from posecli.errors import PosecliError
from posecli.model.body import BodyModel
from posecli.motion.sequence import Sequence
from posecli.motion.timeline import sequence_from_spec

__all__ = ["Input", "document_input", "has_ik", "read_input"]


@dataclass(frozen=True)
class Input:
    """A read input: its frames, the plain document that reproduces them (``{}`` for motion
    files; IK already solved) and report lines for stderr."""

    seq: Sequence
    doc: dict
    report: list


def read_input(path: str, model: BodyModel, *, fps: float | None = None,
               frames: slice | None = None, motion_up: str = "y") -> Input:
    """Read a pose spec or motion file for ``model``."""
    from posecli.io import read_text
    from posecli.motion.spec import load_document

    if path != "-" and Path(path).suffix.lower() == ".npz":
        from posecli.readers.amass import read_motion

        return Input(read_motion(path, model, fps=fps, frames=frames, up=motion_up), {}, [])
    if motion_up != "y":
        raise PosecliError(f"{path}: --motion-up applies to motion files (.npz), not to pose "
                           "specs")
    text, source = read_text(path, what="pose spec")
    return document_input(load_document(text, source), model, source, fps=fps, frames=frames)


def has_ik(doc: dict) -> bool:
    """Whether a pose document asks for inverse kinematics (top level or in a keyframe)."""
    keys = doc.get("keyframes")
    return "ik" in doc or (isinstance(keys, list)
                           and any(isinstance(k, dict) and "ik" in k for k in keys))


def document_input(doc: dict, model: BodyModel, source: str, *, fps: float | None = None,
                   frames: slice | None = None) -> Input:
    """A parsed pose document -> its frames (solving any IK first)."""
    if fps is not None:
        if "keyframes" not in doc:
            raise PosecliError(f"{source}: --fps needs a timeline ('keyframes') or a motion file")
        doc = {**doc, "fps": fps}
    report: list = []
    if has_ik(doc):
        from posecli.ik.documents import solve_document

        doc, report = solve_document(doc, model, source)
    seq = sequence_from_spec(doc, model, source)
    if frames is not None:
        picked = seq.select(frames)
        if picked.num_frames == 0:
            raise PosecliError(f"{source}: --frames selects no frame of {seq.num_frames}")
        seq = picked
    return Input(seq, doc, report)
