"""Skinned, animated binary FBX: the rig of :mod:`posecli.writers.gltf_skin` in FBX's objects.

The file holds

- the skeleton as ``LimbNode`` Models (each with a Skeleton NodeAttribute) in the shaped rest
  pose: joint j's ``Lcl Translation`` is ``J_j - J_parent`` (the root's ``J_root``), no rotation,
  no pre/post rotations or pivots;
- the shaped rest mesh (Model ``Mesh`` at the origin, a Geometry with normals by vertex);
- a Skin deformer with one Cluster per joint holding every non-zero weight, ``TransformLink`` the
  joint's rest world matrix and ``Transform`` its inverse (the mesh sits at the origin), and a
  BindPose of the same matrices;
- the rig's blend targets (pose correctives, the difference of dqs/cor to linear blend) as one
  BlendShape deformer with a BlendShapeChannel and a Shape per target, ``DeformPercent`` =
  100 x the weight;
- one AnimationStack with one AnimationLayer: per joint an ``Lcl Rotation`` curve node (Euler
  XYZ, ``R = Rz Ry Rx``, degrees), the root's ``Lcl Translation`` (``J_root + transl``) and each
  channel's ``DeformPercent``, keyed at the frame times (KTime, 46186158000 ticks per second).

FBX plays back blend shapes before skinning and linear blend skinning, which is the rig's
pipeline term for term, so an FBX reader evaluates posecli's frames at the frame times.
Coordinates are written in the file's units (``cm``: metres x 100 with ``UnitScaleFactor`` 1;
``m``: ``UnitScaleFactor`` 100) and axes (``up="z"`` turns everything by +90 degrees about X,
(x, y, z) -> (x, -z, y)); GlobalSettings state both, and the frame rate.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from posecli.errors import PosecliError
from posecli.kernels.axes import up_axis_rotation
from posecli.kernels.euler import matrix_to_euler
from posecli.writers.fbx_binary import CREATION_TIME, FILE_ID, VERSION, Int64, encode_document
from posecli.writers.fbx_binary import node as n
from posecli.writers.fbx_scene import Ids, anim_curve_node, properties, scene_sections
from posecli.writers.mesh import Mesh

if TYPE_CHECKING:  # the rig's preparation is imported when an FBX is written
    from posecli.model.body import BodyModel
    from posecli.writers.gltf_skin import Rig

__all__ = ["EXPORTERS", "FBX_UNITS", "KTIME_PER_SECOND", "skinned_fbx"]

KTIME_PER_SECOND = 46186158000
FBX_UNITS = {"cm": 100.0, "m": 1.0}  # file units per metre


def skinned_fbx(
    model: BodyModel, *, fmt: str = "fbx", betas: Any = None, rotations: Any = None,
    transl: Any = None, times: Any = (0.0,), fps: float | None = None, correctives: bool = True,
    skinning: str | None = None, up: str = "y", units: str = "cm", name: str = "body",
) -> bytes:
    """A binary FBX 7.4 of ``model`` shaped by ``betas`` and animated through the frames.

    fmt : "fbx" (the rig exporters' calling convention, :data:`posecli.writers.RIG_EXPORTERS`)
    betas, rotations, transl, times, correctives, skinning : as
    :func:`posecli.writers.gltf_skin.skinned_gltf` takes them
    fps : the frame rate GlobalSettings state (None: from the first two times, else 30)
    up : "y" or "z", the file's up axis;  units : "cm" or "m", the file's length unit
    name : the mesh Model's name
    """
    if fmt != "fbx":
        raise PosecliError(f"FBX output: expected the format 'fbx', found {fmt!r}")
    if units not in FBX_UNITS:
        raise PosecliError(f"--fbx-units: expected 'cm' or 'm', found {units!r}")
    if fps is not None and not (np.isfinite(fps) and fps > 0):
        raise PosecliError(f"fps: expected a positive frame rate, found {fps!r}")
    from posecli.writers.gltf_skin import prepare_rig

    axes = up_axis_rotation(up)
    rig = prepare_rig(model, betas=betas, rotations=rotations, transl=transl, times=times,
                      correctives=correctives, skinning=skinning)
    if fps is None:
        fps = 1.0 / float(np.diff(rig.times[:2])[0]) if len(rig.times) > 1 else 30.0
    writer = _Writer(model, rig, axes, FBX_UNITS[units])
    writer.build(name)
    start, stop = (int(t) for t in _ktime(rig.times[[0, -1]]))
    sections = scene_sections(writer.objects, writer.links, up=up,
                              unit_cm=100.0 / FBX_UNITS[units], fps=float(fps), start=start,
                              stop=stop)
    return encode_document(_header() + sections)


# format name -> exporter of a whole rig (gathered in posecli.writers.RIG_EXPORTERS)
EXPORTERS = {"fbx": skinned_fbx}


def _header() -> list:
    """The header nodes, with the fixed creation time that goes with the footer (the same rig
    gives the same bytes)."""
    stamp = [n(key, value) for key, value in (("Version", 1000), ("Year", 1970), ("Month", 1),
                                              ("Day", 1), ("Hour", 10), ("Minute", 0),
                                              ("Second", 0), ("Millisecond", 0))]
    return [n("FBXHeaderExtension", children=[
        n("FBXHeaderVersion", 1003), n("FBXVersion", VERSION), n("EncryptionType", 0),
        n("CreationTimeStamp", children=stamp), n("Creator", "posecli")]),
        n("FileId", FILE_ID), n("CreationTime", CREATION_TIME), n("Creator", "posecli")]


def _ktime(seconds: np.ndarray) -> np.ndarray:
    """Seconds -> FBX ticks (int64)."""
    return np.round(np.asarray(seconds, dtype=np.float64) * KTIME_PER_SECOND).astype(np.int64)


def _matrix(translation: np.ndarray) -> np.ndarray:
    """The 4x4 matrix [I | t] as FBX stores it (column-major: translation at 12, 13, 14)."""
    m = np.eye(4)
    m[3, :3] = translation
    return m.reshape(-1)


class _Writer:
    """Builds the Objects and Connections of one rig (in the file's units and axes)."""

    def __init__(self, model: BodyModel, rig: Rig, axes: np.ndarray, scale: float) -> None:
        self.model, self.rig = model, rig
        self.axes, self.scale = axes, scale
        self.ids = Ids()
        self.objects: list = []
        self.links: list = []  # (child id, parent id, property name or None)
        self.joints = scale * rig.joints @ axes.T
        self.parents = model.parents

    def link(self, child: int, parent: int, prop: str | None = None) -> None:
        self.links.append((child, parent, prop))

    def build(self, name: str) -> None:
        models = self._skeleton()
        mesh_model, geometry = self._mesh(name)
        self._skin(geometry, models)
        self._bind_pose(mesh_model, models)
        channels = self._blend_shapes(geometry)
        self._animation(models, channels)

    def _skeleton(self) -> list[int]:
        names = self.model.joint_names
        models = [self.ids.next() for _ in names]
        for j, joint in enumerate(names):
            parent = self.parents[j]
            offset = self.joints[j] - (self.joints[parent] if parent >= 0 else 0.0)
            attribute = self.ids.next()
            self.objects.append(n("NodeAttribute", Int64(attribute),
                                  f"{joint}\x00\x01NodeAttribute", "LimbNode", children=[
                                      n("TypeFlags", "Skeleton"),
                                      properties([("Size", "double", "Number", "",
                                                   self.scale * 0.05)])]))
            self.objects.append(n("Model", Int64(models[j]), f"{joint}\x00\x01Model",
                                  "LimbNode", children=[
                                      n("Version", 232),
                                      properties(_model_properties(offset)),
                                      n("Shading", True), n("Culling", "CullingOff")]))
            self.link(attribute, models[j])
            self.link(models[j], models[parent] if parent >= 0 else 0)
        return models

    def _mesh(self, name: str) -> tuple[int, int]:
        rig, faces = self.rig, np.asarray(self.model.faces, dtype=np.int32)
        normals = Mesh(rig.v_shaped, faces).with_normals().normals
        normals = normals / np.linalg.norm(normals, axis=1, keepdims=True) @ self.axes.T
        polygons = faces.copy()
        polygons[:, -1] = ~polygons[:, -1]  # a negative index closes each polygon
        mesh_model, geometry = self.ids.next(), self.ids.next()
        self.objects.append(n("Geometry", Int64(geometry), f"{self.model.name}\x00\x01Geometry",
                              "Mesh", children=[
                                  n("Vertices", self.scale * rig.v_shaped @ self.axes.T),
                                  n("PolygonVertexIndex", polygons.reshape(-1)),
                                  n("GeometryVersion", 124),
                                  n("LayerElementNormal", 0, children=[
                                      n("Version", 101), n("Name", ""),
                                      n("MappingInformationType", "ByVertice"),
                                      n("ReferenceInformationType", "Direct"),
                                      n("Normals", np.ascontiguousarray(normals))]),
                                  n("Layer", 0, children=[
                                      n("Version", 100),
                                      n("LayerElement", children=[
                                          n("Type", "LayerElementNormal"),
                                          n("TypedIndex", 0)])])]))
        self.objects.append(n("Model", Int64(mesh_model), f"{name}\x00\x01Model", "Mesh",
                              children=[n("Version", 232),
                                        properties(_model_properties(np.zeros(3))),
                                        n("Shading", True), n("Culling", "CullingOff")]))
        self.link(geometry, mesh_model)
        self.link(mesh_model, 0)
        return mesh_model, geometry

    def _skin(self, geometry: int, models: list[int]) -> None:
        skin = self.ids.next()
        self.objects.append(n("Deformer", Int64(skin), f"{self.model.name}\x00\x01Deformer",
                              "Skin", children=[n("Version", 101),
                                                n("Link_DeformAcuracy", 50.0),
                                                n("SkinningType", "Linear")]))
        self.link(skin, geometry)
        weights = np.asarray(self.model.weights, dtype=np.float64)
        for j, joint in enumerate(self.model.joint_names):
            cluster = self.ids.next()
            index = np.flatnonzero(weights[:, j]).astype(np.int32)
            self.objects.append(n("Deformer", Int64(cluster), f"{joint}\x00\x01SubDeformer",
                                  "Cluster", children=[
                                      n("Version", 100), n("UserData", "", ""),
                                      n("Indexes", index), n("Weights", weights[index, j]),
                                      n("Transform", _matrix(-self.joints[j])),
                                      n("TransformLink", _matrix(self.joints[j]))]))
            self.link(cluster, skin)
            self.link(models[j], cluster)

    def _bind_pose(self, mesh_model: int, models: list[int]) -> None:
        pose_nodes = [n("PoseNode", children=[n("Node", Int64(mesh_model)),
                                              n("Matrix", _matrix(np.zeros(3)))])]
        pose_nodes += [n("PoseNode", children=[n("Node", Int64(m)),
                                               n("Matrix", _matrix(self.joints[j]))])
                       for j, m in enumerate(models)]
        self.objects.append(n("Pose", Int64(self.ids.next()), "BindPose\x00\x01Pose",
                              "BindPose", children=[n("Type", "BindPose"), n("Version", 100),
                                                    n("NbPoseNodes", len(pose_nodes)),
                                                    *pose_nodes]))

    def _blend_shapes(self, geometry: int) -> list[int]:
        rig = self.rig
        if not rig.labels:
            return []
        blend = self.ids.next()
        self.objects.append(n("Deformer", Int64(blend), "blend_shapes\x00\x01Deformer",
                              "BlendShape", children=[n("Version", 100)]))
        self.link(blend, geometry)
        default = rig.weights[0] if len(rig.weights) == 1 else rig.rest
        channels = []
        for k, label in enumerate(rig.labels):
            channel, shape = self.ids.next(), self.ids.next()
            index = np.flatnonzero(np.any(rig.targets[k] != 0, axis=1)).astype(np.int32)
            offsets = self.scale * rig.targets[k, index] @ self.axes.T
            percent = 100.0 * float(default[k])
            self.objects.append(n("Deformer", Int64(channel), f"{label}\x00\x01SubDeformer",
                                  "BlendShapeChannel", children=[
                                      n("Version", 100), n("DeformPercent", percent),
                                      n("FullWeights", np.array([100.0])),
                                      properties([("DeformPercent", "Number", "", "A",
                                                   percent)])]))
            self.objects.append(n("Geometry", Int64(shape), f"{label}\x00\x01Geometry",
                                  "Shape", children=[n("Version", 100), n("Indexes", index),
                                                     n("Vertices", np.ascontiguousarray(
                                                         offsets))]))
            self.link(channel, blend)
            self.link(shape, channel)
            channels.append(channel)
        return channels

    def _animation(self, models: list[int], channels: list[int]) -> None:
        rig, ids = self.rig, self.ids
        stack, layer = ids.next(), ids.next()
        self.objects.append(n("AnimationStack", Int64(stack), "posecli\x00\x01AnimStack", "",
                              children=[properties(_span(rig.times))]))
        self.objects.append(n("AnimationLayer", Int64(layer), "BaseLayer\x00\x01AnimLayer", ""))
        self.link(layer, stack)
        keys = _ktime(rig.times)
        # local rotations in the file's axes: C R C^T, as Euler XYZ (R = Rz Ry Rx) in degrees
        local = self.axes @ rig.rotations @ self.axes.T
        euler = np.unwrap(np.degrees(matrix_to_euler(local, "xyz")), period=360.0, axis=0)
        for j, model_id in enumerate(models):
            self._curves(layer, model_id, "Lcl Rotation", "R", keys, euler[:, j])
        root = int(self.model.levels[0][0])
        moved = self.joints[root] + self.scale * rig.transl @ self.axes.T
        self._curves(layer, models[root], "Lcl Translation", "T", keys, moved)
        for k, channel in enumerate(channels):
            self._curves(layer, channel, "DeformPercent", "DeformPercent", keys,
                         100.0 * rig.weights[:, k:k + 1], components=("DeformPercent",))

    def _curves(self, layer: int, target: int, prop: str, label: str, keys: np.ndarray,
                values: np.ndarray, components: tuple[str, ...] = ("X", "Y", "Z")) -> None:
        curve_node = self.ids.next()
        curve_ids = [self.ids.next() for _ in components]
        self.objects += anim_curve_node(curve_node, label, curve_ids, components, keys, values)
        self.link(curve_node, layer)
        self.link(curve_node, target, prop)
        for curve, component in zip(curve_ids, components, strict=True):
            self.link(curve, curve_node, f"d|{component}")


def _model_properties(translation: np.ndarray) -> list[tuple]:
    return [("RotationOrder", "enum", "", "", 0), ("InheritType", "enum", "", "", 1),
            ("DefaultAttributeIndex", "int", "Integer", "", 0),
            ("Lcl Translation", "Lcl Translation", "", "A", *map(float, translation)),
            ("Lcl Rotation", "Lcl Rotation", "", "A", 0.0, 0.0, 0.0),
            ("Lcl Scaling", "Lcl Scaling", "", "A", 1.0, 1.0, 1.0)]


def _span(times: np.ndarray) -> list[tuple]:
    start, stop = (Int64(t) for t in _ktime(times[[0, -1]]))
    return [("LocalStart", "KTime", "Time", "", start), ("LocalStop", "KTime", "Time", "", stop),
            ("ReferenceStart", "KTime", "Time", "", start),
            ("ReferenceStop", "KTime", "Time", "", stop)]
