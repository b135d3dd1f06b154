"""Skinned, animated USD (UsdSkel) written by usd-core: ``.usda`` text, ``.usdc`` binary and a
``.usdz`` package of the ``.usdc``.

The stage (``metersPerUnit`` 1, ``upAxis`` Y or Z, ``timeCodesPerSecond`` the frame rate, time
code = seconds x fps) holds one SkelRoot, the default prim ``/<name>``, with

- ``Skeleton``: the joints as paths from the root (parents before children), the
  ``bindTransforms`` in world space, ``[C | C J_j]``, and the ``restTransforms``: the root's
  ``[C | C J_root]``, every other joint's ``[I | J_j - J_parent]`` (no rotation in the rest
  pose), with ``C`` the rotation to the up axis (:func:`posecli.kernels.axes.up_axis_rotation`);
- ``Skeleton/Animation`` (SkelAnimation, the Skeleton's ``skel:animationSource``): per joint the
  translation, the rotation as a quatf and a unit scale, time-sampled at the frame times (a
  single frame as default values), the root's rotation ``C R_root`` and translation
  ``C (J_root + transl)``; and the blend shapes' weights;
- ``Body`` (Mesh): the shaped rest mesh ``C v_shaped`` with its normals, bound to the skeleton
  with ``primvars:skel:jointIndices`` / ``jointWeights`` (every non-zero influence, constant
  ``elementSize``), an identity ``primvars:skel:geomBindTransform``, and its blend shapes as
  BlendShape prims below it (``skel:blendShapes`` / ``skel:blendShapeTargets``).

UsdSkel skins ``v = sum_j w_j M_j (v_rest + sum_k m_k D_k)`` with ``M_j`` the joint's animated
world transform times its inverse bind transform, which is ``C A_j C^-1`` of posecli's pipeline:
the same rig as the glTF one (:mod:`posecli.writers.gltf_skin`, whose data preparation this
module shares: pose correctives and the difference of dqs and cor to lbs are blend shapes).

usd-core is optional (``pip install 'posecli[usd]'``) and imported only here. A ``.usdc`` or
``.usdz`` is only made through a file by usd-core: it is built in a private temporary folder and
returned as bytes; :mod:`posecli.io` writes it.
"""

from __future__ import annotations

import importlib.util
from typing import TYPE_CHECKING, Any

import numpy as np

from posecli.errors import PosecliError

if TYPE_CHECKING:  # the rest is imported when a USD file is written, off the start-up path
    from posecli.model.body import BodyModel
    from posecli.writers.gltf_skin import Rig

__all__ = ["EXTRA", "USD_FORMATS", "check_available", "joint_paths", "skinned_usd"]

EXTRA = "pip install 'posecli[usd]'"
USD_FORMATS = ("usda", "usdc", "usdz")


def check_available(fmt: str, path: str) -> None:
    """A one-line error naming the extra when usd-core, which writes ``fmt``, is missing."""
    if importlib.util.find_spec("pxr") is None:
        raise PosecliError(f"{path}: the {fmt} format is written by usd-core: expected it "
                           f"installed ({EXTRA}), found it missing")


def _require_pxr() -> None:
    try:
        import pxr  # noqa: F401
    except ImportError:
        raise PosecliError(f"usd-core is needed for USD outputs: {EXTRA}") from None


def _identifiers(names: list[str], make_valid) -> list[str]:
    """Valid, distinct USD prim names for ``names`` (``_2``, ``_3`` ... on a repeat)."""
    out: list[str] = []
    seen: set[str] = set()
    for name in names:
        base = make_valid(name) or "_"
        candidate, k = base, 1
        while candidate in seen:
            k += 1
            candidate = f"{base}_{k}"
        seen.add(candidate)
        out.append(candidate)
    return out


def joint_paths(model: BodyModel) -> tuple[np.ndarray, list[str]]:
    """The joints in an order with parents first, and their UsdSkel paths in that order.

    -> order (J,) int: order[i] is the model joint at USD joint i;  paths (J,) such as
    ``pelvis/spine1/spine2`` (each joint's name as a valid identifier)
    """
    from pxr import Tf

    order = np.concatenate(model.levels).astype(int)
    names = _identifiers(list(model.joint_names), Tf.MakeValidIdentifier)
    paths: dict[int, str] = {}
    for j in order:
        parent = int(model.parents[j])
        paths[int(j)] = names[j] if parent < 0 else f"{paths[parent]}/{names[j]}"
    return order, [paths[int(j)] for j in order]


def _matrices(rotation: np.ndarray, translation: np.ndarray) -> Any:
    """(N, 3, 3) rotations and (N, 3) translations -> a VtMatrix4dArray (row vectors: USD's
    matrices are the transposes of posecli's column-vector [R | t])."""
    from pxr import Gf, Vt

    m = np.zeros((len(translation), 4, 4))
    m[:, :3, :3] = np.swapaxes(rotation, 1, 2)
    m[:, 3, :3] = translation
    m[:, 3, 3] = 1.0
    return Vt.Matrix4dArray([Gf.Matrix4d(*row.ravel().tolist()) for row in m])


def skinned_usd(
    model: BodyModel, *, fmt: str = "usda", betas: Any = None, rotations: Any = None,
    transl: Any = None, times: Any = (0.0,), fps: float | None = None, correctives: bool = True,
    skinning: str | None = None, up: str = "y", name: str = "body",
) -> bytes:
    """The bytes of a UsdSkel file (``fmt``: usda, usdc or usdz) of ``model`` shaped by
    ``betas`` and animated through the frames (arguments as
    :func:`posecli.writers.gltf_skin.skinned_gltf` takes them).

    fps : time codes per second (None: 30); frame k is at time code ``times[k] * fps``
    up : "y" or "z", the stage's up axis (the rig is rotated into it)
    name : the SkelRoot's name (made a valid identifier)
    """
    if fmt not in USD_FORMATS:
        raise PosecliError(f"USD output: expected one of {', '.join(USD_FORMATS)}, found {fmt!r}")
    if fps is not None and not (np.isfinite(fps) and fps > 0):
        raise PosecliError(f"fps: expected a positive frame rate, found {fps!r}")
    from posecli.kernels.axes import up_axis_rotation
    from posecli.writers.gltf_skin import prepare_rig

    rotate = up_axis_rotation(up)
    _require_pxr()
    rig = prepare_rig(model, betas=betas, rotations=rotations, transl=transl, times=times,
                      correctives=correctives, skinning=skinning)
    from pxr import Tf, Usd, UsdGeom, UsdSkel

    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z if up == "z" else UsdGeom.Tokens.y)
    rate = 30.0 if fps is None else float(fps)
    codes = rig.times * rate
    stage.SetTimeCodesPerSecond(rate)
    stage.SetFramesPerSecond(rate)
    stage.SetStartTimeCode(float(codes[0]))
    stage.SetEndTimeCode(float(codes[-1]))
    root = UsdSkel.Root.Define(stage, "/" + (Tf.MakeValidIdentifier(name) or "body"))
    stage.SetDefaultPrim(root.GetPrim())
    order, paths = joint_paths(model)
    skel = _skeleton(stage, root, model, rig, order, paths, rotate)
    anim = _animation(stage, skel, model, rig, order, paths, rotate, codes)
    _mesh(stage, root, skel, anim, model, rig, order, rotate)
    return _serialise(stage, fmt)


def _skeleton(stage, root, model: BodyModel, rig: Rig, order, paths, rotate):
    """The Skeleton prim: joints, world bind transforms, local rest transforms."""
    from pxr import UsdSkel, Vt

    skel = UsdSkel.Skeleton.Define(stage, root.GetPath().AppendChild("Skeleton"))
    skel.CreateJointsAttr(Vt.TokenArray(paths))
    skel.CreateJointNamesAttr(Vt.TokenArray([model.joint_names[j] for j in order]))
    n = model.num_joints
    joints = rig.joints[order]
    skel.CreateBindTransformsAttr(_matrices(np.broadcast_to(rotate, (n, 3, 3)),
                                            joints @ rotate.T))
    local_rot, local_t = _rest_locals(model, rig.joints, order, rotate)
    skel.CreateRestTransformsAttr(_matrices(local_rot, local_t))
    UsdSkel.BindingAPI.Apply(skel.GetPrim())
    return skel


def _rest_locals(model: BodyModel, joints: np.ndarray, order, rotate):
    """Each joint's rest transform relative to its parent, in USD joint order: the root's
    ``[C | C J_root]``, the others' ``[I | J_j - J_parent]`` -> (J, 3, 3), (J, 3)."""
    parents = model.parents[order]
    rot = np.broadcast_to(np.eye(3), (len(order), 3, 3)).copy()
    offsets = joints[order] - np.where(parents[:, None] >= 0, joints[np.maximum(parents, 0)], 0)
    is_root = parents < 0
    rot[is_root] = rotate
    offsets[is_root] = joints[order][is_root] @ rotate.T
    return rot, offsets


def _animation(stage, skel, model: BodyModel, rig: Rig, order, paths, rotate, codes):
    """The SkelAnimation: joint translations, rotations (quatf) and scales at the time codes
    (default values for one frame), bound as the skeleton's animation source."""
    from pxr import Gf, Usd, UsdSkel, Vt

    from posecli.kernels.rotations import matrix_to_quat, quat_multiply

    anim = UsdSkel.Animation.Define(stage, skel.GetPath().AppendChild("Animation"))
    anim.CreateJointsAttr(Vt.TokenArray(paths))
    n_frames, n = len(codes), model.num_joints
    _, rest_t = _rest_locals(model, rig.joints, order, rotate)
    is_root = model.parents[order] < 0
    quats = rig.quats[:, order].astype(np.float64)  # xyzw
    translations = np.broadcast_to(rest_t, (n_frames, n, 3)).copy()
    root_world = rig.joints[order][is_root][None] + rig.transl[:, None, :]
    translations[:, is_root] = root_world @ rotate.T
    quats[:, is_root] = quat_multiply(matrix_to_quat(rotate), quats[:, is_root])
    translate_attr = anim.CreateTranslationsAttr()
    rotate_attr = anim.CreateRotationsAttr()
    anim.CreateScalesAttr(Vt.Vec3hArray([Gf.Vec3h(1.0, 1.0, 1.0)] * n))
    # One frame: default values (a posed rig at any time); more: a sample at each time code.
    stamps = ([Usd.TimeCode.Default()] if n_frames == 1
              else [Usd.TimeCode(float(code)) for code in codes])
    for k, at in enumerate(stamps):
        translate_attr.Set(Vt.Vec3fArray.FromNumpy(translations[k].astype(np.float32)), at)
        rotate_attr.Set(Vt.QuatfArray([Gf.Quatf(float(q[3]), float(q[0]), float(q[1]),
                                                float(q[2])) for q in quats[k]]), at)
    if rig.labels:
        anim.CreateBlendShapesAttr(Vt.TokenArray(_shape_names(rig)))
        weights_attr = anim.CreateBlendShapeWeightsAttr()
        for k, at in enumerate(stamps):
            weights_attr.Set(Vt.FloatArray.FromNumpy(rig.weights[k].astype(np.float32)), at)
    binding = UsdSkel.BindingAPI(skel.GetPrim())
    binding.CreateAnimationSourceRel().SetTargets([anim.GetPath()])
    return anim


def _shape_names(rig: Rig) -> list[str]:
    from pxr import Tf

    return _identifiers(rig.labels, Tf.MakeValidIdentifier)


def _mesh(stage, root, skel, anim, model: BodyModel, rig: Rig, order, rotate) -> None:
    """The shaped rest mesh bound to the skeleton, with its blend shapes."""
    from pxr import Gf, UsdGeom, UsdSkel, Vt

    from posecli.writers.gltf_skin import joint_influences
    from posecli.writers.mesh import Mesh

    mesh = UsdGeom.Mesh.Define(stage, root.GetPath().AppendChild("Body"))
    points = (rig.v_shaped @ rotate.T).astype(np.float32)
    normals = Mesh(rig.v_shaped, model.faces).with_normals().normals
    normals = (normals / np.linalg.norm(normals, axis=1, keepdims=True)) @ rotate.T
    faces = np.asarray(model.faces, dtype=np.int32)
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(points))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(faces), 3, np.int32)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(faces.ravel()))
    mesh.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(normals.astype(np.float32)))
    mesh.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    mesh.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(*points.min(axis=0).tolist()),
                                         Gf.Vec3f(*points.max(axis=0).tolist())]))
    binding = UsdSkel.BindingAPI.Apply(mesh.GetPrim())
    binding.CreateSkeletonRel().SetTargets([skel.GetPath()])
    usd_index = np.empty(model.num_joints, dtype=np.int32)
    usd_index[order] = np.arange(model.num_joints, dtype=np.int32)
    indices, weights = joint_influences(model.weights)
    k = max(1, int(np.count_nonzero(weights, axis=1).max()))
    binding.CreateJointIndicesPrimvar(False, k).Set(
        Vt.IntArray.FromNumpy(usd_index[indices[:, :k].astype(np.int64)].ravel()))
    binding.CreateJointWeightsPrimvar(False, k).Set(
        Vt.FloatArray.FromNumpy(np.ascontiguousarray(weights[:, :k]).ravel()))
    binding.CreateGeomBindTransformAttr(Gf.Matrix4d(1.0))
    if rig.labels:
        _blend_shapes(stage, mesh, binding, rig, rotate)


def _blend_shapes(stage, mesh, binding, rig: Rig, rotate) -> None:
    """One BlendShape prim per target below the mesh, sparse (pointIndices) where it moves only
    part of the mesh."""
    from pxr import UsdSkel, Vt

    names = _shape_names(rig)
    targets = []
    for label, offsets in zip(names, rig.targets, strict=True):
        shape = UsdSkel.BlendShape.Define(stage, mesh.GetPath().AppendChild(label))
        moving = np.flatnonzero(np.any(offsets != 0, axis=1))
        turned = (offsets[moving] @ rotate.T).astype(np.float32)
        shape.CreateOffsetsAttr(Vt.Vec3fArray.FromNumpy(turned))
        if len(moving) < len(offsets):
            shape.CreatePointIndicesAttr(Vt.IntArray.FromNumpy(moving.astype(np.int32)))
        targets.append(shape.GetPath())
    binding.CreateBlendShapesAttr(Vt.TokenArray(names))
    binding.CreateBlendShapeTargetsRel().SetTargets(targets)


def _serialise(stage, fmt: str) -> bytes:
    """The stage as the bytes of a .usda, .usdc or .usdz file."""
    import tempfile
    from pathlib import Path

    from pxr import Sdf, UsdUtils

    layer = stage.GetRootLayer()
    if fmt == "usda":
        return layer.ExportToString().encode("utf-8")
    with tempfile.TemporaryDirectory(prefix="posecli-usd-") as folder:
        crate = str(Path(folder) / "body.usdc")
        if not layer.Export(crate):
            raise PosecliError("USD output: usd-core could not write the .usdc layer")
        if fmt == "usdc":
            return Path(crate).read_bytes()
        package = str(Path(folder) / "body.usdz")
        if not UsdUtils.CreateNewUsdzPackage(Sdf.AssetPath(crate), package):
            raise PosecliError("USD output: usd-core could not pack the .usdz")
        return Path(package).read_bytes()


EXPORTERS = {fmt: skinned_usd for fmt in USD_FORMATS}
