"""Skinned, animated glTF 2.0: a real rig that reproduces posecli's frames.

The document holds

- the skeleton as a node hierarchy in the shaped rest pose: joint j's node has translation
  ``J_j - J_parent`` (the root's: ``J_root``) and no rotation;
- a skin whose inverse bind matrices are the inverses of those rest transforms, ``[I | -J_j]``;
- the shaped rest mesh (``v_shaped``) with ``JOINTS_n``/``WEIGHTS_n`` sets of four influences,
  as many sets as the vertex with the most non-zero weights needs (so skinning is exact);
- pose correctives as morph targets, weights always in [0, 1] (see :func:`corrective_targets`);
- for a skinning method other than linear blend (``dqs``, ``cor``), one morph target per frame
  that carries the difference to linear blend skinning exactly (see :func:`skinning_targets`);
- one animation, LINEAR, keyed at the frame times: every joint's rotation, the root's
  translation ``J_root + transl`` and the morph weights.

glTF skinning, ``v = sum_j w_j N_j IBM_j (v_shaped + sum_k m_k D_k)`` with ``N_j`` the animated
joint's world transform, is posecli's pipeline term for term (correctives before skinning,
``N_j IBM_j = A_j`` plus the translation), so at each frame time the glTF equals
:meth:`BodyModel.forward` up to float32 rounding. A single frame is written without an
animation: the joint nodes carry the pose and the mesh's default morph weights its correctives.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from posecli.errors import PosecliError
from posecli.kernels.blendshapes import pose_feature
from posecli.kernels.rotations import matrix_to_quat
from posecli.model.body import BodyModel
from posecli.writers.gltf import ARRAY_BUFFER, Document, add_primitive, check_name
from posecli.writers.mesh import Mesh

__all__ = ["Rig", "corrective_targets", "joint_influences", "prepare_rig", "skinned_gltf",
           "skinning_targets"]

_ORTHONORMAL_TOLERANCE = 1e-4
# A vertex whose blended rotation part has a determinant below this has collapsed under linear
# blend skinning: no rest-space offset can carry another method's result there.
_COLLAPSED = 1e-6
_SOLVE_FRAMES = 16
# Row labels of R_j - I in the pose feature, for the morph targets' names.
_ENTRY = ("xx", "xy", "xz", "yx", "yy", "yz", "zx", "zy", "zz")


def joint_influences(weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-vertex influences in sets of four, strongest first, for ``JOINTS_n``/``WEIGHTS_n``.

    As many sets as the vertex with the most non-zero weights needs, so no influence is dropped.
    Unused slots get weight 0 and joint 0 (the validator warns about any other joint there).
    In float32 each vertex's weights are made to sum to 1 to the rounding of the largest.

    weights : (V, J) float, rows sum to 1
    -> joints (V, 4 n) uint8 (uint16 for more than 256 joints), weights (V, 4 n) float32
    """
    w = np.asarray(weights, dtype=np.float64)
    n_verts, n_joints = w.shape
    slots = 4 * max(1, -(-int(np.count_nonzero(w, axis=1).max()) // 4))
    order = np.argsort(-w, axis=1, kind="stable")[:, :min(slots, n_joints)]
    top = np.take_along_axis(w, order, axis=1)
    if slots > n_joints:  # fewer joints than slots: pad with joint 0 at weight 0
        order = np.pad(order, ((0, 0), (0, slots - n_joints)))
        top = np.pad(top, ((0, 0), (0, slots - n_joints)))
    top /= top.sum(axis=1, keepdims=True)
    out = top.astype(np.float32)
    # The largest takes up the float32 rounding of the others: |sum - 1| <= half an ulp of it.
    out[:, 0] = (1.0 - out[:, 1:].astype(np.float64).sum(axis=1)).astype(np.float32)
    order[out == 0] = 0
    joint_type = np.uint8 if n_joints <= 256 else np.uint16
    return order.astype(joint_type), out


def corrective_targets(
    posedirs: np.ndarray, features: np.ndarray, names: tuple[str, ...],
) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[str]]:
    """Morph targets and weights in [0, 1] whose blend equals ``posedirs . features`` per frame.

    Two exact encodings; the one with fewer targets is used:

    - per frame: target t is frame t's corrective offset, weights one-hot at the frame times
      (between frames both blends interpolate the offset linearly);
    - per coefficient p used by the animation (non-zero column, non-zero feature): with
      ``lo_p = min(0, min_t f_p)``, ``hi_p = max(0, max_t f_p)``, target ``(hi_p - lo_p) D_p`` has
      weight ``(f_p - lo_p) / (hi_p - lo_p)``, and one bias target ``sum_p lo_p D_p`` has weight 1.
      The rest pose (f = 0) is inside every range, so the default weights give the rest mesh.

    posedirs : (V, 3, P) float;  features : (T, P) float pose features of the frames
    names : (P,) labels of the coefficients
    -> targets (K, V, 3) float64, weights (T, K) float64, rest weights (K,), K target names
    """
    dirs = np.asarray(posedirs, dtype=np.float64)
    feats = np.asarray(features, dtype=np.float64)
    used = np.flatnonzero(np.any(dirs != 0, axis=(0, 1)) & np.any(feats != 0, axis=0))
    n_frames, n_verts = feats.shape[0], dirs.shape[0]
    dirs, feats = dirs[:, :, used], feats[:, used]
    lo = np.minimum(feats.min(axis=0, initial=0.0), 0.0)
    bias = bool(np.any(lo < 0))
    if len(used) == 0:
        return (np.zeros((0, n_verts, 3)), np.zeros((n_frames, 0)), np.zeros(0), [])
    if n_frames <= len(used) + bias:
        # offsets[t, v, c] = sum_p dirs[v, c, p] feats[t, p]
        offsets = np.einsum("vcp,tp->tvc", dirs, feats)
        moving = np.flatnonzero(np.any(offsets != 0, axis=(1, 2)))
        weights = np.zeros((n_frames, len(moving)))
        weights[moving, np.arange(len(moving))] = 1.0
        return (offsets[moving], weights, np.zeros(len(moving)),
                [f"corrective_frame_{t}" for t in moving])
    span = np.maximum(feats.max(axis=0), 0.0) - lo
    # targets[k, v, c] = dirs[v, c, k] span[k]
    targets = np.einsum("vck,k->kvc", dirs, span)
    weights = (feats - lo) / span
    rest = -lo / span
    labels = [names[p] for p in used]
    if bias:
        # bias[v, c] = sum_k dirs[v, c, k] lo[k]
        targets = np.concatenate([targets, np.einsum("vck,k->vc", dirs, lo)[None]])
        weights = np.concatenate([weights, np.ones((n_frames, 1))], axis=1)
        rest = np.append(rest, 1.0)
        labels.append("corrective_bias")
    return targets, np.clip(weights, 0.0, 1.0), rest, labels


def skinning_targets(
    model: BodyModel, method: str, rotations: np.ndarray, betas: Any, transl: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[str]]:
    """Morph targets that turn the rig's linear blend skinning into ``method``'s result.

    glTF adds morph targets to the rest mesh before skinning, so frame t's target is the
    rest-space offset ``d_v = M_v^-1 (x_v - l_v)``, with ``x`` the method's and ``l`` linear
    blend skinning's vertices and ``M_v = sum_j w_vj R_j`` the linear part of the vertex's
    blended transform (the translation does not act on an offset): then
    ``LBS(v + d) = l + M d = x``. Weights are one-hot at the frame times (between frames the
    playback blends the two frames' offsets linearly).

    rotations : (T, J, 3, 3);  betas : (<= S,) or None;  transl : (T, 3) metres
    -> targets (K, V, 3) float64, weights (T, K), rest weights (K,), K names
    """
    m64 = model.astype(np.float64)
    n = rotations.shape[0]
    weights = np.asarray(m64.weights)
    offsets = np.zeros((n, model.num_vertices, 3))
    for f0 in range(0, n, _SOLVE_FRAMES):
        part = slice(f0, f0 + _SOLVE_FRAMES)
        skinned = m64.forward(rotations[part], betas, transl[part], skinning=method)
        linear = m64.forward(rotations[part], betas, transl[part], skinning="lbs")
        # blend[t, v, c, d] = sum_j w_vj R[t, j, c, d]
        blend = np.einsum("vj,tjcd->tvcd", weights, linear.transforms[:, :, :3, :3])
        det = np.linalg.det(blend)
        if np.any(np.abs(det) < _COLLAPSED):
            t, v = np.argwhere(np.abs(det) < _COLLAPSED)[0]
            raise PosecliError(f"skinning '{method}': a glTF, USD or FBX rig plays back linear "
                               f"blend skinning, which collapses vertex {v} at frame {f0 + t}; no "
                               "morph target can carry the difference: write mesh files, or "
                               "use --skinning lbs")
        diff = skinned.vertices - linear.vertices
        offsets[part] = np.linalg.solve(blend, diff[..., None])[..., 0]
    moving = np.flatnonzero(np.any(offsets != 0, axis=(1, 2)))
    hot = np.zeros((n, len(moving)))
    hot[moving, np.arange(len(moving))] = 1.0
    return (offsets[moving], hot, np.zeros(len(moving)),
            [f"skinning_{method}_frame_{t}" for t in moving])


def _frames(model: BodyModel, rotations: Any, transl: Any, times: Any):
    """Validated (T, J, 3, 3) rotations, (T, 3) translations and (T,) times (float64, strictly
    increasing in float32 too)."""
    j = model.num_joints
    rot = None if rotations is None else model.pose_to_matrices(rotations).astype(np.float64)
    if rot is not None and rot.ndim != 4:
        raise PosecliError(f"rotations: expected (T, {j}, 3, 3) or (T, {j}, 3), found shape "
                           f"{np.shape(rotations)}")
    t = None if transl is None else np.asarray(transl, dtype=np.float64)
    if t is not None and (t.ndim not in (1, 2) or t.shape[-1] != 3):
        raise PosecliError(f"transl: expected shape (T, 3) or (3,), found {t.shape}")
    if times is None:
        raise PosecliError("times: expected (T,) frame times in seconds, found none")
    tm = np.asarray(times, dtype=np.float64)
    if tm.ndim != 1 or len(tm) == 0:
        raise PosecliError(f"times: expected shape (T,) with T >= 1, found {tm.shape}")
    n = len(tm)
    for label, arr in (("rotations", rot), ("transl", t if t is not None and t.ndim == 2
                                                     else None)):
        if arr is not None and arr.shape[0] != n:
            raise PosecliError(f"{label}: expected {n} frames (one per time), found "
                               f"{arr.shape[0]}")
    rot = np.broadcast_to(np.eye(3), (n, j, 3, 3)) if rot is None else rot
    t = np.zeros((n, 3)) if t is None else np.broadcast_to(t, (n, 3))
    if not (np.all(np.isfinite(rot)) and np.all(np.isfinite(t)) and np.all(np.isfinite(tm))):
        raise PosecliError("rotations, transl, times: expected finite values, found NaN or "
                           "infinity")
    gram = np.abs(rot @ np.swapaxes(rot, -1, -2) - np.eye(3)).max(axis=(-2, -1))
    bad = (gram > _ORTHONORMAL_TOLERANCE) | (np.linalg.det(rot) <= 0)
    if np.any(bad):
        f, jj = np.argwhere(bad)[0]
        raise PosecliError(f"rotations: expected rotation matrices, found a non-rotation at "
                           f"frame {f}, joint {model.joint_names[jj]}")
    if np.abs(tm).max() > np.finfo(np.float32).max:  # a rig keeps its times as float32
        raise PosecliError(f"times: expected seconds within float32's range (up to "
                           f"{np.finfo(np.float32).max:.3g} s), found {tm.max():.6g} s")
    t32 = tm.astype(np.float32)
    if t32[0] < 0 or np.any(np.diff(t32) <= 0):
        raise PosecliError(f"times: expected non-negative, strictly increasing seconds (as "
                           f"float32), found {tm[:6].tolist()}")
    return rot, t, tm


def _quaternions(rot: np.ndarray) -> np.ndarray:
    """(T, J, 3, 3) -> (T, J, 4) float32 unit quaternions xyzw, signs continuous in time so that
    slerp between frames takes the short way."""
    q = matrix_to_quat(rot)
    dots = np.sum(q[1:] * q[:-1], axis=-1)
    flips = np.cumprod(np.where(dots < 0, -1.0, 1.0), axis=0)
    q[1:] *= flips[..., None]
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    return q.astype(np.float32)


def _skeleton(doc: Document, model: BodyModel, joints: np.ndarray) -> None:
    """Joint nodes 0..J-1 in rest pose and the skin (inverse bind matrices [I | -J_j])."""
    parents = model.parents
    for j in range(model.num_joints):
        offset = joints[j] - (joints[parents[j]] if parents[j] >= 0 else 0.0)
        node: dict[str, Any] = {"name": model.joint_names[j], "translation": offset.tolist()}
        children = np.flatnonzero(parents == j).tolist()
        if children:
            node["children"] = children
        doc.add("nodes", node)
    ibm = np.broadcast_to(np.eye(4), (model.num_joints, 4, 4)).copy()
    ibm[:, :3, 3] = -joints
    # glTF stores matrices column-major: the transpose, flattened row by row.
    ibm_acc = doc.accessor(np.swapaxes(ibm, 1, 2).astype(np.float32))
    doc.add("skins", {"name": model.name, "inverseBindMatrices": ibm_acc,
                      "joints": list(range(model.num_joints)), "skeleton": int(model.levels[0][0])})


@dataclass(frozen=True)
class Rig:
    """What a skinned, animated file of a model holds, whatever its format.

    rotations : (T, J, 3, 3) float64, each joint relative to its parent
    transl : (T, 3) float64 metres;  times : (T,) float64 seconds (strictly increasing in float32)
    v_shaped : (V, 3) float64 shaped rest mesh;  joints : (J, 3) float64 its joints
    quats : (T, J, 4) float32 unit quaternions xyzw of ``rotations``, continuous in time
    targets : (K, V, 3) float64 blend shapes, added to the rest mesh before skinning
    weights : (T, K) float64 their weights per frame;  rest : (K,) their weights at rest
    labels : (K,) their names;  method : the skinning method the frames reproduce
    """

    rotations: np.ndarray
    transl: np.ndarray
    times: np.ndarray
    v_shaped: np.ndarray
    joints: np.ndarray
    quats: np.ndarray
    targets: np.ndarray
    weights: np.ndarray
    rest: np.ndarray
    labels: list[str]
    method: str


def prepare_rig(
    model: BodyModel, *, betas: Any = None, rotations: Any = None, transl: Any = None,
    times: Any = (0.0,), correctives: bool = True, skinning: str | None = None,
) -> Rig:
    """Validate the frames and compute what a rig of them holds (arguments as
    :func:`skinned_gltf` takes them): the shaped rest mesh and joints, the rotations as
    quaternions, and the blend shapes with their weights per frame (pose correctives when
    asked and the model has them, then the difference of a method other than lbs)."""
    from posecli.model.skinning import check_method

    method = check_method(model.default_skinning if skinning is None else skinning)
    rot, transl, seconds = _frames(model, rotations, transl, times)
    v_shaped, joints = (a.astype(np.float64) for a in model.shape(betas))
    morphs = []
    if correctives and model.num_pose_correctives:
        morphs.append(_corrective_morphs(model, pose_feature(rot)))
    if method != "lbs":
        morphs.append(skinning_targets(model, method, rot, betas, transl))
    n_frames, n_verts = len(seconds), model.num_vertices
    return Rig(
        rotations=rot, transl=transl, times=seconds, v_shaped=v_shaped, joints=joints,
        quats=_quaternions(rot),
        targets=np.concatenate([m[0] for m in morphs]) if morphs else np.zeros((0, n_verts, 3)),
        weights=(np.concatenate([m[1] for m in morphs], axis=1) if morphs
                 else np.zeros((n_frames, 0))),
        rest=np.concatenate([m[2] for m in morphs]) if morphs else np.zeros(0),
        labels=[name for m in morphs for name in m[3]], method=method)


def skinned_gltf(
    model: BodyModel, *, betas: Any = None, rotations: Any = None, transl: Any = None,
    times: Any = (0.0,), correctives: bool = True, binary: bool = True, name: str = "body",
    skinning: str | None = None,
) -> bytes | dict[str, bytes]:
    """A skinned glTF of ``model`` shaped by ``betas`` and animated through the frames.

    betas : (<= S,) shape coefficients or None
    rotations : (T, J, 3, 3) rotation matrices (or (T, J, 3) axis-angle radians), each joint
    relative to its parent, as :meth:`BodyModel.forward` takes them; None is the rest pose
    transl : (T, 3) or (3,) metres, or None;  times : (T,) seconds, non-negative, increasing
    correctives : write pose correctives as morph targets (when the model has them)
    binary : True -> the bytes of one GLB; False -> ``{"<name>.gltf": ..., "<name>.bin": ...}``
    skinning : the method the frames reproduce ("lbs", "dqs", "cor"; None: the model's
    default); other than lbs it rides on morph targets (:func:`skinning_targets`)
    One frame (T = 1) writes the pose into the joint nodes and no animation.
    """
    if not binary:
        name = check_name(name)
    rig = prepare_rig(model, betas=betas, rotations=rotations, transl=transl, times=times,
                      correctives=correctives, skinning=skinning)
    times32 = rig.times.astype(np.float32)
    doc = Document()
    _skeleton(doc, model, rig.joints)
    mesh_node = model.num_joints
    primitive = _skinned_primitive(doc, model, rig.v_shaped)
    mesh: dict[str, Any] = {"name": model.name, "primitives": [primitive]}
    _add_morphs(doc, mesh, rig)
    doc.add("meshes", mesh)
    doc.add("nodes", {"name": name, "mesh": 0, "skin": 0})
    root = int(model.levels[0][0])
    root_translation = rig.joints[root] + rig.transl
    quats = rig.quats
    if len(times32) == 1:
        for j, node in enumerate(doc.json["nodes"][:mesh_node]):
            if np.any(quats[0, j, :3] != 0):
                node["rotation"] = quats[0, j].tolist()
        doc.json["nodes"][root]["translation"] = root_translation[0].tolist()
    else:
        _animation(doc, times32, quats, root, root_translation, rig.weights, mesh_node)
    doc.json["scenes"] = [{"nodes": [mesh_node, root]}]
    doc.json["scene"] = 0
    return doc.glb() if binary else doc.gltf(name)


def _skinned_primitive(doc: Document, model: BodyModel, v_shaped: np.ndarray) -> dict[str, Any]:
    """The shaped rest mesh with its normals and every JOINTS_n/WEIGHTS_n set."""
    normals = Mesh(v_shaped, model.faces).with_normals().normals
    normals = (normals / np.linalg.norm(normals, axis=1, keepdims=True)).astype(np.float32)
    primitive = add_primitive(doc, v_shaped.astype(np.float32), normals, model.faces)
    influence_joints, influence_weights = joint_influences(model.weights)
    for s in range(influence_joints.shape[1] // 4):
        cols = slice(4 * s, 4 * s + 4)
        primitive["attributes"][f"JOINTS_{s}"] = doc.accessor(influence_joints[:, cols],
                                                              target=ARRAY_BUFFER)
        primitive["attributes"][f"WEIGHTS_{s}"] = doc.accessor(influence_weights[:, cols],
                                                               target=ARRAY_BUFFER)
    return primitive


def _corrective_morphs(model: BodyModel, features: np.ndarray) -> tuple:
    """Morph targets of the pose correctives, as :func:`corrective_targets` returns them."""
    names = tuple(f"{model.joint_names[1 + k // 9]}_{_ENTRY[k % 9]}"
                  for k in range(model.num_pose_correctives))
    return corrective_targets(model.posedirs, features, names)


def _add_morphs(doc: Document, mesh: dict[str, Any], rig: Rig) -> None:
    """The rig's blend shapes as morph targets of the mesh's primitive, named in
    ``extras.targetNames``, default weights: the rest pose (the pose itself for one frame)."""
    if rig.labels:
        mesh["primitives"][0]["targets"] = [{"POSITION": doc.sparse_accessor(
            t.astype(np.float32), target=ARRAY_BUFFER, bounds=True)} for t in rig.targets]
        default = rig.weights[0] if len(rig.weights) == 1 else rig.rest
        mesh["weights"] = default.astype(np.float32).tolist()
        mesh["extras"] = {"targetNames": list(rig.labels)}


def _animation(doc: Document, times: np.ndarray, quats: np.ndarray, root: int,
               root_translation: np.ndarray, weights: np.ndarray, mesh_node: int) -> None:
    """One LINEAR animation keyed at ``times``: rotations of every joint, the root's
    translation and, when there are morph targets, their weights."""
    time_acc = doc.accessor(times, bounds=True)
    samplers: list[dict[str, Any]] = []
    channels: list[dict[str, Any]] = []

    def channel(node: int, path: str, values: np.ndarray) -> None:
        samplers.append({"input": time_acc, "output": doc.accessor(values),
                         "interpolation": "LINEAR"})
        channels.append({"sampler": len(samplers) - 1, "target": {"node": node, "path": path}})

    for j in range(quats.shape[1]):
        channel(j, "rotation", np.ascontiguousarray(quats[:, j]))
    channel(root, "translation", root_translation.astype(np.float32))
    if weights.shape[1]:
        channel(mesh_node, "weights", weights.astype(np.float32).reshape(-1))
    doc.add("animations", {"name": "posecli", "samplers": samplers, "channels": channels})
