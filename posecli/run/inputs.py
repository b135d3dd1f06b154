"""From an input (pose spec, timeline, motion file, BVH or FBX, pose document) to its frames.

A BVH file or binary FBX animation drives a model directly when its joints are the model's:
the same names in the same tree (a file posecli wrote for that model, for instance); its local
rotations become the model's, its root positions the translation, and its rest offsets pick the
shape that fits them best. An input whose skeleton is not the model's is retargeted onto it: a
BVH or FBX file of another skeleton, a motion file or pose spec when ``--source-model`` names
the body it was made for (see :mod:`posecli.motion.retarget` and :mod:`posecli.motion.joint_maps`).
"""

from __future__ import annotations

import difflib
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from posecli.errors import PosecliError
from posecli.model.body import BodyModel
from posecli.motion.sequence import Sequence
from posecli.motion.skeleton import SkeletonMotion
from posecli.motion.timeline import sequence_from_spec

__all__ = ["SKELETON_SUFFIXES", "Input", "Retarget", "bvh_input", "document_input", "has_ik",
           "read_input", "read_skeleton_file", "read_skeleton_motion", "retarget_onto"]

SKELETON_SUFFIXES = (".bvh", ".fbx")  # motion files that carry their own skeleton
CONTACT_GROUPS = {"feet": ("l_foot", "l_toe", "r_foot", "r_toe"), "hands": ("l_hand", "r_hand")}


@dataclass(frozen=True)
class Input:
    """A read input: its frames, the plain document that reproduces them (``{}`` for motion
    files; IK already solved) and report lines for stderr."""

    seq: Sequence
    doc: dict
    report: list


@dataclass(frozen=True)
class Retarget:
    """How to bring an input made for another skeleton onto the model.

    source_model : the model (name or file) a motion file or pose spec was made for, or None
    joint_map : a YAML file ``target joint: source joint`` (or null), or None
    contacts : groups to hold where the source is in contact: "feet", "hands"
    partial : allow main body parts of the target to stay unmapped (else an error)
    plant : bend the target's legs to put its soles where the source has its feet while they
        are near the floor (:mod:`posecli.motion.planting`); False: every mapped bone follows
        the source's direction exactly
    fit : the inputs are keypoint files (joint positions): the model is fitted to them as
        this :class:`posecli.run.fitting.FitRequest` says, or None
    skinning : the skinning method the output uses (kept off the floor with linear blending),
        or None: the model's default
    """

    source_model: str | None = None
    joint_map: str | None = None
    contacts: tuple[str, ...] = ()
    partial: bool = False
    fit: object | None = None
    plant: bool = True
    skinning: str | None = None

    @property
    def asked(self) -> bool:
        return bool(self.source_model or self.joint_map or self.contacts or self.partial
                    or not self.plant)


def read_input(path: str, model: BodyModel, *, fps: float | None = None,
               frames: slice | None = None, motion_up: str = "y",
               bvh_scale: float | None = None, retarget: Retarget | None = None) -> Input:
    """Read a pose spec or motion file (AMASS ``.npz``, ``.bvh``, ``.fbx``) for ``model``,
    retargeting where needed; ``bvh_scale`` (metres per unit of a BVH file, None to guess)
    matters to BVH files only; ``motion_up`` "auto" is a BVH file's guessed up axis
    (:func:`posecli.readers.bvh.guess_up`) and "y" for any other input."""
    from posecli.io import read_text
    from posecli.motion.spec import load_document

    retarget = retarget or Retarget()
    suffix = "" if path == "-" else Path(path).suffix.lower()
    if motion_up == "auto" and suffix != ".bvh":
        motion_up = "y"
    if retarget.fit is not None:
        return _fitted(path, model, retarget, fps=fps, frames=frames, motion_up=motion_up)
    if retarget.source_model:
        if suffix in SKELETON_SUFFIXES:
            raise PosecliError(f"{path}: a {suffix[1:].upper()} file carries its own skeleton: "
                               "--source-model applies to motion files and pose specs")
        return _on_source_model(path, model, fps=fps, frames=frames, motion_up=motion_up,
                                retarget=retarget)
    if suffix in SKELETON_SUFFIXES:
        motion, notes = read_skeleton_file(path, bvh_scale=bvh_scale, motion_up=motion_up)
        if _same_skeleton(motion, model) and _drives_directly(retarget):
            read = bvh_input(motion, model, path, fps=fps, frames=frames)
        else:
            read = _bvh_retargeted(motion, model, path, fps=fps, frames=frames,
                                   retarget=retarget)
        return Input(read.seq, read.doc, notes + read.report)
    if retarget.asked:
        raise PosecliError(f"{path}: --map, --contacts, --partial and --no-plant apply to a "
                           "retarget: a .bvh or .fbx input, or --source-model for a motion "
                           "file or pose spec")
    if suffix == ".npz":
        from posecli.readers.amass import read_motion

        return Input(read_motion(path, model, fps=fps, frames=frames, up=motion_up), {}, [])
    if motion_up != "y":
        raise PosecliError(f"{path}: --motion-up applies to motion files (.npz, .bvh), not to "
                           "pose specs")
    text, source = read_text(path, what="pose spec")
    return document_input(load_document(text, source), model, source, fps=fps, frames=frames)


def _fitted(path: str, model: BodyModel, retarget: Retarget, *, fps, frames,
            motion_up) -> Input:
    """A keypoint file -> the frames of the model fitted to it (``frames`` picks keypoint
    frames before the fit; ``fps`` and ``motion_up`` are the keypoints')."""
    from posecli.run.fitting import prepare, solve

    if retarget.asked:
        raise PosecliError(f"{path}: --fit fits the model to keypoints: --source-model, --map, "
                           "--contacts and --no-plant apply to motions")
    request = replace(retarget.fit, fps=fps or retarget.fit.fps, up=motion_up)
    prepared = prepare(path, model, request)
    if frames is not None:
        prepared = replace(prepared, positions=prepared.positions[frames],
                           confidence=prepared.confidence[frames])
        if not prepared.num_frames:
            raise PosecliError(f"{path}: --frames selects none of its "
                               f"{len(prepared.positions)} frames")
    return Input(solve(prepared, request.options).seq, {}, [])


def read_skeleton_motion(path: str, *, bvh_scale: float | None = None,
                         motion_up: str = "y") -> SkeletonMotion:
    """A BVH file (``bvh_scale`` metres per unit, None to guess; ``motion_up`` its up axis,
    "auto" to guess) or a binary FBX file (whose GlobalSettings state both) as a skeleton
    motion."""
    return read_skeleton_file(path, bvh_scale=bvh_scale, motion_up=motion_up)[0]


def read_skeleton_file(path: str, *, bvh_scale: float | None = None, motion_up: str = "y"
                       ) -> tuple[SkeletonMotion, list[str]]:
    """:func:`read_skeleton_motion`, and report lines: a BVH file whose guessed up axis is +Z
    read with ``motion_up="auto"`` is turned Y-up, and a line says so."""
    if Path(path).suffix.lower() == ".bvh":
        from posecli.readers.bvh import bvh_motion, guess_up, read_bvh_file

        bvh = read_bvh_file(path)
        notes = []
        if motion_up == "auto":
            up, why = guess_up(bvh)
            motion_up = "z" if up == "+z" else "y"
            if motion_up == "z":
                notes.append(f"{path}: its skeleton stands along +Z ({why}): read as Z-up "
                             "(--motion-up y reads it as it is)")
        return bvh_motion(bvh, scale=bvh_scale, up=motion_up), notes
    from posecli.readers.fbx import read_fbx

    if motion_up not in ("y", "auto"):
        raise PosecliError(f"{path}: --motion-up: an FBX file states its up axis in its "
                           "GlobalSettings, which posecli applies")
    return read_fbx(path), []


def has_ik(doc: dict) -> bool:
    """Whether a pose document asks for inverse kinematics (top level or in a keyframe)."""
    keys = doc.get("keyframes")
    return "ik" in doc or (isinstance(keys, list)
                           and any(isinstance(k, dict) and "ik" in k for k in keys))


def document_input(doc: dict, model: BodyModel, source: str, *, fps: float | None = None,
                   frames: slice | None = None, retarget: Retarget | None = None) -> Input:
    """A parsed pose document -> its frames (solving any IK first; on
    ``retarget.source_model`` and retargeted onto ``model`` when one is given)."""
    if retarget is not None and retarget.source_model:
        from posecli.readers import load_model

        body = load_model(retarget.source_model, dtype=np.float64)
        read = document_input(doc, body, source, fps=fps, frames=frames)
        return _from_body(read, body, model, retarget, source)
    if retarget is not None and retarget.asked:
        raise PosecliError(f"{source}: --map, --contacts, --partial and --no-plant apply to a "
                           "retarget: give --source-model for the model this pose spec was "
                           "made for")
    if fps is not None:
        if "keyframes" not in doc:
            raise PosecliError(f"{source}: --fps needs a timeline ('keyframes') or a motion file")
        doc = {**doc, "fps": fps}
    report: list = []
    if has_ik(doc):
        from posecli.ik.documents import solve_document

        doc, report = solve_document(doc, model, source)
    seq = sequence_from_spec(doc, model, source)
    seq = _pick(seq, frames, source)
    return Input(seq, doc, report)


def _bvh_retargeted(motion: SkeletonMotion, model: BodyModel, path: str, *, fps, frames,
                    retarget: Retarget) -> Input:
    from posecli.motion.sequence import resample

    seq, report = retarget_onto(motion, model, retarget, path)
    if fps is not None and fps != seq.fps and seq.num_frames > 1:
        seq = resample(seq, fps)
    seq = _pick(seq, frames, path)
    return Input(seq, {}, report)


def _on_source_model(path: str, model: BodyModel, *, fps, frames, motion_up,
                     retarget: Retarget) -> Input:
    from posecli.readers import load_model

    body = load_model(retarget.source_model, dtype=np.float64)
    read = read_input(path, body, fps=fps, frames=frames, motion_up=motion_up)
    return _from_body(read, body, model, retarget, path)


def _from_body(read: Input, body: BodyModel, model: BodyModel, retarget: Retarget,
               path: str) -> Input:
    """Frames read on the source ``body``, retargeted onto ``model``."""
    from posecli.motion.skeleton import from_body_frames

    src = read.seq
    _, rest = body.shape(src.betas[0])
    source = from_body_frames(body.joint_names, body.parents, rest, src.rotations, src.transl,
                              src.fps or 30.0)
    seq, report = retarget_onto(source, model, retarget, path, animated=src.animated)
    return Input(seq, {}, read.report + report)


def _load_map(path: str):
    from posecli.io import read_text
    from posecli.motion.joint_maps import parse_user_map
    from posecli.motion.spec import load_document

    text, source = read_text(path, what="joint map")
    return parse_user_map(load_document(text, source), source), source


def _planting(plan, model: BodyModel, legs, s_parts, v_shaped, world_p, standing):
    """The arguments of :func:`posecli.motion.planting.plant_feet` after the pose: (the target
    tree, its planted legs and their soles), the wanted heights and the holds (F, S); or None
    without feet to plant. ``legs``: per side (thigh, shin, foot), None where a part is
    missing. Each target sole is wanted where the source has its foot, scaled, while that
    foot is near its floor. The source foot's height over its floor is that of its lowest
    joint over its standing height (:func:`posecli.motion.floor.feet_over_floor`, per side),
    less the floor under it."""
    from posecli.motion.floor import feet_over_floor, ground, sole_points
    from posecli.motion.planting import NEAR, holding

    feet = plan.source_feet.tolist()
    if not feet:
        return None
    floor = ground(feet_over_floor(world_p, plan.source_feet, plan.feet_clearance), standing)
    planted, soles, over = [], [], []
    for side, leg in zip("lr", legs, strict=True):
        mine = [feet.index(s_parts[p]) for p in (f"{side}_foot", f"{side}_toe")
                if s_parts.get(p) in feet]
        if None in leg or not mine or min(plan.mapping[leg]) < 0:
            continue
        planted.append(leg)
        soles.append(sole_points(model.weights, v_shaped, model.parents, [leg[2]],
                                 model.posedirs))
        over.append(plan.scale * (feet_over_floor(world_p, plan.source_feet[mine],
                                                  plan.feet_clearance[mine]) - floor))
    if not planted:
        return None
    over = np.stack(over, axis=1)
    # a source foot within NEAR of its floor stands on it (a capture's planted foot hovers a
    # few millimetres): wanted on the floor there, NEAR lower than the source's above
    return ((plan.rest, model.parents, model.levels, np.array(planted), soles),
            np.maximum(over - NEAR, 0.0), holding(over))


def _above_floor(model: BodyModel, v_shaped, t_rest, plan, local, root, skinning=None
                 ) -> tuple[np.ndarray, str]:
    """The root raised in the frames where the soles (which contacts may have moved) or any
    other vertex (a hand, a knee on the floor) would go below y = 0, skinned by linear
    blending and by ``skinning`` (the output's method; None: the model's default), and a
    report line saying so ("" when no frame is): the frames to skin whole are those where
    :func:`~posecli.motion.floor.lowest_bound` allows it."""
    from posecli.motion.floor import moved_by, reaches
    from posecli.motion.sequence import FRAME_CHUNK

    reach = reaches(model.weights, v_shaped, t_rest,
                    moved_by(model.weights, model.parents, plan.feet), model.posedirs)
    lift = np.zeros(len(root))
    risky = np.concatenate([_soles_up(model, t_rest, plan, local, root, reach, lift, f0)
                            for f0 in range(0, len(root), FRAME_CHUNK)])
    root_joint = model.levels[0][0]
    for k in range(0, len(risky), FRAME_CHUNK):
        idx = risky[k:k + FRAME_CHUNK]
        transl = (root[idx] + lift[idx, None] * np.eye(3)[1] - t_rest[root_joint])
        for method in sorted({"lbs", skinning or model.default_skinning}):
            low = model.forward(local[idx].astype(model.dtype), None,
                                transl.astype(model.dtype),
                                skinning=method).vertices[..., 1].min(axis=1)
            lift[idx] += np.maximum(0.0, -low)
            transl[:, 1] += np.maximum(0.0, -low)
    if not lift.any():
        return root, ""
    root = root.copy()
    root[:, 1] += lift
    return root, (f"floor: {int(np.count_nonzero(lift))} frames raised, by up to "
                  f"{1000 * lift.max():.1f} mm, so that no vertex goes below it")


def _soles_up(model: BodyModel, t_rest, plan, local, root, reach, lift, f0: int) -> np.ndarray:
    """For the chunk of frames from ``f0``: ``lift`` (F,) set where the soles, blended
    linearly, lie more than 1 mm below y = 0 (contacts may have pushed a foot down; within
    that, their hold stands as their solver left it); returns the frames whose other
    vertices may go below (:func:`~posecli.motion.floor.lowest_bound`)."""
    from posecli.kernels.kinematics import forward_kinematics
    from posecli.motion.floor import lowest_bound, lowest_sole
    from posecli.motion.sequence import FRAME_CHUNK

    part = slice(f0, f0 + FRAME_CHUNK)
    rot, joints = forward_kinematics(local[part], t_rest, model.parents, model.levels)
    joints = joints + (root[part] - t_rest[model.levels[0][0]])[:, None]
    if plan.sole_joints.size:
        low = lowest_sole(rot, joints, plan.rest, plan.sole, local[part])
        lift[part] = np.where(low < -1e-3, -low, 0.0)
        joints[..., 1] += lift[part, None]
    return f0 + np.flatnonzero(lowest_bound(joints, reach) < 0)


def retarget_onto(source, model: BodyModel, retarget: Retarget, label: str, *,
                  animated: bool = True) -> tuple[Sequence, list[str]]:
    """A :class:`~posecli.motion.skeleton.SkeletonMotion` as frames of ``model``.

    -> (the sequence, report lines: the correspondence found and the contacts held)
    """
    from posecli.motion.floor import sole_points
    from posecli.motion.joint_maps import build_map, foot_joints, skeleton_parts
    from posecli.motion.planting import plant_feet
    from posecli.motion.retarget import plan_retarget, retarget_arrays

    user, map_source = _load_map(retarget.joint_map) if retarget.joint_map else (None, "")
    s_names, t_names = list(source.names), list(model.joint_names)
    _check_retarget_memory(source, model, label)
    s_rest = source.rest_joints()
    v_shaped, t_rest = (np.asarray(a, dtype=np.float64) for a in model.shape())
    mapping = build_map(t_names, model.parents, s_names, source.parents, user, source=label,
                        map_source=map_source, target_rest=t_rest, source_rest=s_rest)
    t_parts, how_t = skeleton_parts(t_names, model.parents, t_rest)
    s_parts, how_s = skeleton_parts(s_names, source.parents, s_rest)
    unmapped = _unmapped_main(t_parts, mapping, t_names, s_names, model.name, label,
                              retarget.partial)
    t_feet = foot_joints(t_parts, model.parents, t_rest)
    legs = [[t_parts.get(f"{side}_{p}") for p in ("thigh", "shin", "foot")] for side in "lr"]
    plan = plan_retarget(source.parents, s_rest, model.parents, t_rest, mapping,
                         target_feet=t_feet,
                         sole=sole_points(model.weights, v_shaped, model.parents,
                                          [j for j in t_feet if model.parents[j] not in t_feet],
                                          model.posedirs),
                         source_feet=foot_joints(s_parts, source.parents, s_rest),
                         target_floor=float(v_shaped[:, 1].min()),
                         legs=[[j for j in leg if j is not None] for leg in legs])
    world_r, world_p = source.world()
    standing = _standing(plan, world_p, source.fps)
    local, root = retarget_arrays(plan, world_r, world_p, standing)
    planting = (_planting(plan, model, legs, s_parts, v_shaped, world_p, standing)
                if retarget.plant else None)
    unplanted = local
    if planting:
        tree, wanted, hold = planting
        local, root = plant_feet(local, root, *tree, wanted, hold)
    report = [f"retarget: {label}: {_how(how_s, user, len(s_names))} onto {model.name} "
              f"({how_t or 'named'}): {int(np.sum(mapping >= 0))} of "
              f"{len(t_names)} joints mapped, scale {plan.scale:.3f}"
              + (f"; unmapped main parts: {', '.join(unmapped)}" if unmapped else "")]
    if retarget.contacts:
        local, line = _contacts(plan, model, t_parts, retarget.contacts, world_p, local, root,
                                source.fps, label)
        report.append(line)
    raised, lifted = _above_floor(model, v_shaped, t_rest, plan, local, root,
                                  retarget.skinning)
    if lifted:
        report.append(lifted)
        idx = np.flatnonzero(raised[:, 1] != root[:, 1])
        if planting:  # the legs stretch back down to the floor where they can
            local[idx], _ = plant_feet(local[idx], raised[idx], *tree, wanted[idx], hold[idx],
                                       move_body=False, reference=unplanted[idx])
            raised, _ = _above_floor(model, v_shaped, t_rest, plan, local, raised,
                                     retarget.skinning)
    root = raised
    frames = local.shape[0]
    root_joint = model.levels[0][0]
    seq = Sequence(times=np.arange(frames) / source.fps, rotations=local,
                   betas=np.zeros((frames, model.num_betas)),
                   transl=root - t_rest[root_joint], fps=source.fps,
                   animated=animated or frames > 1, units=source.units)
    return seq, report


def _check_retarget_memory(source, model: BodyModel, label: str) -> None:
    """What a retarget holds for its frames: the source's world rotations and positions (and
    their forward-kinematics copies), the target's local rotations six times (plain, planted
    and the planting's working copies, with contacts) and the sequence they become."""
    from posecli import limits
    from posecli.motion.sequence import sequence_bytes

    frames, j_s, j_t = source.num_frames, source.num_joints, model.num_joints
    need = frames * (2 * j_s * 96 + 6 * j_t * 72) + sequence_bytes(frames, j_t, model.num_betas)
    limits.check_memory(need, f"{label}: retargeting {frames:,} frames of {j_s} joints onto "
                              f"{j_t}")


def _how(how: str | None, user, count: int) -> str:
    """How the source's parts were found, for the report."""
    if how == "inferred":
        return f"unnamed skeleton ({count} joints, parts inferred from its rest pose)"
    return f"{how or ('mapped by --map' if user else 'named')} skeleton ({count} joints)"


def _unmapped_main(t_parts, mapping, t_names, s_names, model_name, label, partial):
    """The target's main parts left unmapped (an error unless ``partial``) -> their names."""
    from posecli.motion.infer import missing_parts

    missing = missing_parts(t_parts, lambda j: mapping[j] >= 0)
    if not missing or partial:
        return missing
    joints = [t_names[t_parts[p if p != "spine" else next(
        q for q in ("spine", "spine1", "chest") if q in t_parts)]] for p in missing]
    listed = ", ".join(f"{p} ({j})" for p, j in zip(missing, joints, strict=True))
    like = difflib.get_close_matches(joints[0].lower(), [n.lower() for n in s_names], n=1,
                                     cutoff=0.0)
    example = s_names[[n.lower() for n in s_names].index(like[0])] if like else s_names[0]
    raise PosecliError(
        f"{label}: the retarget onto '{model_name}' leaves main body parts unmapped: {listed}; "
        f"give --map FILE with lines 'target joint: source joint' (e.g. '{joints[0]}: "
        f"{example}'), or --partial to allow it")


def _standing(plan, source_positions, fps):
    """(F,) frames where one of the source's feet stands on its floor (near it and still, as
    contacts are detected), or None when the source has no feet."""
    from posecli.ik.contacts import detect_contacts
    from posecli.motion.floor import feet_over_floor

    if not plan.source_feet.size:
        return None
    floor = float(feet_over_floor(source_positions, plan.source_feet,
                                  plan.feet_clearance).min())
    size = plan.source_rest[plan.mapping[plan.anchors], 1].mean() - plan.source_floor
    return detect_contacts(source_positions[:, plan.source_feet], plan.feet_clearance, floor,
                           max(size, 1e-6), fps).any(axis=1)


def _contacts(plan, model, t_parts, groups, source_positions, local, root, fps, label):
    from posecli.ik.contacts import detect_contacts, keep_contacts
    from posecli.motion.retarget import source_ground

    wanted = [p for g in groups for p in CONTACT_GROUPS[g]]
    joints = [t_parts[p] for p in wanted if p in t_parts and plan.mapping[t_parts[p]] >= 0]
    if not joints:
        raise PosecliError(f"{label}: --contacts {','.join(groups)}: no mapped "
                           f"{' or '.join(groups)} joints on model '{model.name}'")
    src = plan.mapping[joints]
    sole = np.array([p.endswith(("foot", "toe")) for p in wanted if p in t_parts
                     and plan.mapping[t_parts[p]] >= 0])
    lift = np.where(sole, plan.source_rest[src, 1] - plan.source_floor, 0.0)
    size = plan.source_rest[plan.mapping[plan.anchors], 1].mean() - plan.source_floor
    contacts = detect_contacts(source_positions[:, src], lift,
                               source_ground(plan, source_positions), max(size, 1e-6), fps)
    result = keep_contacts(model.parents, plan.rest, local, root, np.array(joints), contacts, fps)
    worst = float(result.errors.max()) if result.errors.size else 0.0
    return result.rotations, (f"contacts: {int(contacts.any(axis=1).sum())} of "
                              f"{len(contacts)} frames in contact, {result.solved} solved, "
                              f"largest distance from a held position {worst * 100:.1f} cm")


def bvh_input(motion: SkeletonMotion, model: BodyModel, source: str, *, fps: float | None = None,
              frames: slice | None = None) -> Input:
    """A skeleton motion (from a BVH file) whose joints are ``model``'s -> its frames."""
    from posecli.motion.sequence import resample

    index = {name: j for j, name in enumerate(motion.names)}
    if not _same_skeleton(motion, model):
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
                   fps=motion.fps, animated=True, units=motion.units)
    report = []
    if misfit > 1e-4:
        report.append(f"{source}: its rest skeleton differs from the best fitting shape of "
                      f"model '{model.name}' by up to {misfit:.3g} m; the joint rotations are "
                      "kept as they are")
    if fps is not None and fps != seq.fps:
        seq = resample(seq, fps)
    seq = _pick(seq, frames, source)
    return Input(seq, {}, report)


def _drives_directly(retarget: Retarget) -> bool:
    """Whether a motion of the model's own skeleton drives it as it is: nothing asked of a
    retarget, or only a --map that maps every joint it names onto itself (so the motion
    comes back exactly, its shape and floor included; --no-plant changes nothing there)."""
    if not replace(retarget, plant=True).asked:
        return True
    if retarget.source_model or retarget.contacts or not retarget.joint_map:
        return False
    user, _ = _load_map(retarget.joint_map)
    return all(source == target for target, source in user.items())


def _same_skeleton(motion: SkeletonMotion, model: BodyModel) -> bool:
    """Whether ``motion``'s joints are ``model``'s: the same names in the same tree."""
    index = {name: j for j, name in enumerate(motion.names)}
    return sorted(index) == sorted(model.joint_names) and all(
        (motion.names[motion.parents[index[name]]] if motion.parents[index[name]] >= 0
         else None) == (model.joint_names[p] if p >= 0 else None)
        for name, p in zip(model.joint_names, model.parents, strict=True))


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


def _pick(seq: Sequence, frames: slice | None, source: str) -> Sequence:
    """The frames ``--frames`` selects (all for None); selecting none is an error."""
    if frames is None:
        return seq
    picked = seq.select(frames)
    if picked.num_frames == 0:
        raise PosecliError(f"{source}: --frames selects no frame of {seq.num_frames}")
    return picked
