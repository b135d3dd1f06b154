"""From an input (pose spec, timeline, motion file, pose document) to its frames.

A BVH file drives a model directly when its joints are the model's: the same names in the same
tree (a file posecli wrote for that model, for instance); its local rotations become the
model's, its root positions the translation, and its rest offsets pick the shape that fits them
best. Any other skeleton needs a retarget map.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from posecli.errors import PosecliError
from posecli.model.body import BodyModel
from posecli.motion.sequence import Sequence
from posecli.motion.skeleton import SkeletonMotion
from posecli.motion.timeline import sequence_from_spec

__all__ = ["Input", "bvh_input", "document_input", "has_ik", "read_input"]


@dataclass(frozen=True)
class Input:
    """A read input: its frames, the plain document that reproduces them (``{}`` for motion
    files; IK already solved) and report lines for stderr."""

    seq: Sequence
    doc: dict
    report: list


def read_input(path: str, model: BodyModel, *, fps: float | None = None,
               frames: slice | None = None, motion_up: str = "y",
               bvh_scale: float | None = None) -> Input:
    """Read a pose spec or motion file (AMASS ``.npz``, ``.bvh``) for ``model``;
    ``bvh_scale`` (metres per unit of a BVH file, None to guess) matters to BVH files only."""
    from posecli.io import read_text
    from posecli.motion.spec import load_document

    suffix = "" if path == "-" else Path(path).suffix.lower()
    if suffix == ".npz":
        from posecli.readers.amass import read_motion

        return Input(read_motion(path, model, fps=fps, frames=frames, up=motion_up), {}, [])
    if suffix == ".bvh":
        from posecli.readers.bvh import read_bvh

        motion = read_bvh(path, scale=bvh_scale, up=motion_up)
        return bvh_input(motion, model, path, fps=fps, frames=frames)
    if motion_up != "y":
        raise PosecliError(f"{path}: --motion-up applies to motion files (.npz, .bvh), not to "
                           "pose specs")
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


def bvh_input(motion: SkeletonMotion, model: BodyModel, source: str, *, fps: float | None = None,
              frames: slice | None = None) -> Input:
    """A skeleton motion (from a BVH file) whose joints are ``model``'s -> its frames."""
    from posecli.motion.sequence import resample

    index = {name: j for j, name in enumerate(motion.names)}
    same = sorted(index) == sorted(model.joint_names) and all(
        (motion.names[motion.parents[index[name]]] if motion.parents[index[name]] >= 0
         else None) == (model.joint_names[p] if p >= 0 else None)
        for name, p in zip(model.joint_names, model.parents, strict=True))
    if not same:
        raise PosecliError(f"{source}: its skeleton ({motion.num_joints} joints, root "
                           f"{motion.names[motion.root]!r}) is not the one of model "
                           f"'{model.name}' ({model.num_joints} joints, root "
                           f"{model.joint_names[model.levels[0][0]]!r}): a retarget map is "
                           "needed to drive one with the other")
    moving = [] if motion.translations is None else [
        n for j, n in enumerate(motion.names)
        if not np.allclose(motion.translations[:, j], motion.offsets[j])]
    if moving:
        raise PosecliError(f"{source}: joint {moving[0]!r} has position channels that move it; "
                           f"model '{model.name}' keeps its bones' lengths")
    order = np.array([index[name] for name in model.joint_names])
    betas, misfit = _fit_shape(model, motion.rest_joints()[order])
    _, rest = model.shape(betas.astype(model.dtype))
    root = model.levels[0][0]
    count = motion.num_frames
    seq = Sequence(times=np.arange(count) / motion.fps, rotations=motion.rotations[:, order],
                   betas=np.broadcast_to(betas, (count, betas.shape[0])).copy(),
                   transl=motion.root_positions - rest[root].astype(np.float64),
                   fps=motion.fps, animated=True)
    report = []
    if misfit > 1e-4:
        report.append(f"{source}: its rest skeleton differs from the best fitting shape of "
                      f"model '{model.name}' by up to {misfit:.3g} m; the joint rotations are "
                      "kept as they are")
    if fps is not None and fps != seq.fps:
        seq = resample(seq, fps)
    if frames is not None:
        picked = seq.select(frames)
        if picked.num_frames == 0:
            raise PosecliError(f"{source}: --frames selects no frame of {seq.num_frames}")
        seq = picked
    return Input(seq, {}, report)


def _fit_shape(model: BodyModel, rest: np.ndarray) -> tuple[np.ndarray, float]:
    """The shape coefficients whose rest joints best match ``rest`` (J, 3) relative to the root
    (least squares; the joints are linear in them) -> (betas (S,), largest joint misfit, m)."""
    root = model.levels[0][0]
    template = model.J_template.astype(np.float64)
    dirs = model.J_shapedirs.astype(np.float64)  # (J, 3, S)
    target = (rest - rest[root]) - (template - template[root])
    basis = (dirs - dirs[root]).reshape(-1, dirs.shape[2])
    betas = np.zeros(basis.shape[1])
    if basis.shape[1] and np.abs(target).max() > 1e-6:  # beyond float32 rounding of the joints
        betas = np.linalg.lstsq(basis, target.ravel(), rcond=None)[0]
    misfit = (basis @ betas - target.ravel()).reshape(-1, 3)
    return betas, float(np.linalg.norm(misfit, axis=1).max())
