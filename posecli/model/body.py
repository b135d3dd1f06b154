"""BodyModel: validated, read-only arrays of a body model and its forward pass.

Construct models through :func:`posecli.load_model` or
:func:`posecli.readers.native.model_from_arrays`, which validate every array; the constructor
itself only derives the cached quantities.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

import numpy as np

from posecli.errors import PosecliError
from posecli.kernels.blendshapes import blend
from posecli.kernels.forward import ForwardPlan, make_plan, pose_frames
from posecli.kernels.kinematics import tree_levels
from posecli.kernels.ordered import regress
from posecli.kernels.rotations import rotvec_to_matrix

__all__ = ["BodyModel", "ModelOutput"]


@dataclass(frozen=True)
class ModelOutput:
    """Result of :meth:`BodyModel.forward`; batch dimensions ``...`` as given to it.

    vertices : (..., V, 3) posed mesh, metres;  joints : (..., J, 3) posed joint positions
    transforms : (..., J, 4, 4) world transform of each joint frame (rotation and position),
    translation included
    """

    vertices: np.ndarray
    joints: np.ndarray
    transforms: np.ndarray


@dataclass(frozen=True, eq=False, repr=False)
class BodyModel:
    """A parametric body: template, blend shapes, regressor, weights and kinematic tree.

    v_template : (V, 3) rest mesh, metres;  faces : (F, 3) int vertex indices
    weights : (V, J) skinning weights, rows sum to 1;  parents : (J,) int, -1 for the root
    J_regressor : (J, V) rest joints from the shaped mesh;  shapedirs : (V, 3, S)
    posedirs : (V, 3, P) pose correctives with P = 9 (J - 1), or P = 0 for none
    joint_names : J names;  shape_names : S names;  metadata : free-form, JSON-compatible
    extras : further named arrays a model family carries (hand PCA, landmarks ...), read-only
    cor_centers : (V, 3) centres of rotation for ``skinning="cor"``, or None (computed from the
    rest mesh on first use, see :func:`posecli.kernels.cor.cor_centers`)
    """

    v_template: np.ndarray
    faces: np.ndarray
    weights: np.ndarray
    parents: np.ndarray
    J_regressor: np.ndarray
    shapedirs: np.ndarray
    posedirs: np.ndarray
    joint_names: tuple[str, ...]
    shape_names: tuple[str, ...]
    name: str = "model"
    metadata: Any = field(default_factory=dict)
    extras: Any = field(default_factory=dict)
    cor_centers: np.ndarray | None = None
    # Derived once: depth levels of the tree and the regressor folded into the shape space,
    # J(betas) = J_regressor @ (v_template + shapedirs . betas) = J_template + J_shapedirs . betas.
    levels: tuple[np.ndarray, ...] = field(init=False, repr=False)
    J_template: np.ndarray = field(init=False, repr=False)
    J_shapedirs: np.ndarray = field(init=False, repr=False)
    # The forward pass's own layout of these arrays, derived on the first forward().
    _plan: ForwardPlan | None = field(init=False, repr=False, default=None)
    # Kernels of the other skinning methods, made on first use (posecli.model.skinning).
    _skinners: dict = field(init=False, repr=False, default_factory=dict)

    def __post_init__(self) -> None:
        put = object.__setattr__
        put(self, "metadata", MappingProxyType(dict(self.metadata)))
        put(self, "extras", MappingProxyType(dict(self.extras)))
        for array in self.extras.values():
            array.flags.writeable = False
        put(self, "levels", tree_levels(self.parents))
        # J_template[j, c] = sum_v J_regressor[j, v] v_template[v, c], J_shapedirs[j, c, s]
        # likewise with shapedirs[v, c, s], in the fixed order of ordered.regress.
        folded = regress(self.J_regressor, np.concatenate(
            [self.v_template[:, :, None], self.shapedirs], axis=2))  # (J, 3, 1 + S)
        put(self, "J_template", np.ascontiguousarray(folded[:, :, 0]))
        put(self, "J_shapedirs", np.ascontiguousarray(folded[:, :, 1:]))
        for name in ("v_template", "faces", "weights", "parents", "J_regressor", "shapedirs",
                     "posedirs", "J_template", "J_shapedirs"):
            getattr(self, name).flags.writeable = False
        if self.cor_centers is not None:
            self.cor_centers.flags.writeable = False

    def __repr__(self) -> str:
        return (f"BodyModel({self.name!r}, vertices={self.num_vertices}, faces={self.num_faces}, "
                f"joints={self.num_joints}, betas={self.num_betas}, "
                f"pose_correctives={self.num_pose_correctives}, dtype={self.dtype})")

    # Sizes -------------------------------------------------------------------------------
    @property
    def dtype(self) -> np.dtype:
        return self.v_template.dtype

    @property
    def num_vertices(self) -> int:
        return self.v_template.shape[0]

    @property
    def num_faces(self) -> int:
        return self.faces.shape[0]

    @property
    def num_joints(self) -> int:
        return self.parents.shape[0]

    @property
    def num_betas(self) -> int:
        return self.shapedirs.shape[2]

    @property
    def num_pose_correctives(self) -> int:
        return self.posedirs.shape[2]

    def astype(self, dtype: Any) -> BodyModel:
        """The same model with its float arrays in ``dtype``."""
        dtype = np.dtype(dtype)
        if dtype == self.dtype:
            return self
        if dtype not in (np.float32, np.float64):
            raise PosecliError(f"dtype: expected float32 or float64, found {dtype}")
        cast = {n: getattr(self, n).astype(dtype) for n in
                ("v_template", "weights", "J_regressor", "shapedirs", "posedirs")}
        # Only stored centres carry over: computed ones are a function of the model's own
        # arrays, so the new model computes its own (the same bytes whatever came before).
        centres = self.cor_centers
        return BodyModel(faces=self.faces, parents=self.parents, joint_names=self.joint_names,
                         shape_names=self.shape_names, name=self.name,
                         metadata=dict(self.metadata), extras=dict(self.extras),
                         cor_centers=None if centres is None else centres.astype(dtype), **cast)

    # Inputs ------------------------------------------------------------------------------
    def pad_betas(self, betas: Any) -> np.ndarray:
        """Betas ``(..., S')`` with ``S' <= S`` zero-padded to ``(..., S)`` in the model dtype."""
        b = np.asarray(betas, dtype=self.dtype)
        if b.ndim == 0:
            raise PosecliError(f"betas: expected an array (..., <= {self.num_betas}), found a "
                               "scalar")
        if b.shape[-1] > self.num_betas:
            raise PosecliError(f"betas: the model has {self.num_betas} shape parameters, found "
                               f"{b.shape[-1]} values")
        if b.shape[-1] < self.num_betas:
            pad = [(0, 0)] * (b.ndim - 1) + [(0, self.num_betas - b.shape[-1])]
            b = np.pad(b, pad)
        return b

    def _pose_layout(self, pose: Any) -> tuple[np.ndarray, bool, tuple[int, ...]]:
        """``pose`` as ``(..., J, 3)`` axis-angle or ``(..., J, 3, 3)`` matrices (chosen when the
        last three dimensions are ``(J, 3, 3)``; a flat ``(..., 3 J)`` vector is reshaped)
        -> (array in the model dtype, is_matrix, batch shape)."""
        p = np.asarray(pose, dtype=self.dtype)
        j = self.num_joints
        if p.ndim >= 3 and p.shape[-3:] == (j, 3, 3):
            return p, True, p.shape[:-3]
        if p.ndim >= 2 and p.shape[-2:] == (j, 3):
            return p, False, p.shape[:-2]
        if p.ndim >= 1 and j > 1 and p.shape[-1] == 3 * j:
            return p.reshape(p.shape[:-1] + (j, 3)), False, p.shape[:-1]
        raise PosecliError(f"pose: expected (..., {j}, 3) axis-angle, (..., {3 * j}) or "
                           f"(..., {j}, 3, 3) matrices, found shape {p.shape}")

    def pose_to_matrices(self, pose: Any) -> np.ndarray:
        """Joint rotations ``(..., J, 3, 3)`` from any pose layout :meth:`forward` takes."""
        p, is_matrix, _ = self._pose_layout(pose)
        return p if is_matrix else rotvec_to_matrix(p)

    # Pipeline ----------------------------------------------------------------------------
    def shape(self, betas: Any = None) -> tuple[np.ndarray, np.ndarray]:
        """Shaped rest mesh and its regressed joints.

        betas : (..., <= S) or None  ->  (v_shaped (..., V, 3), joints (..., J, 3))
        """
        b = self.pad_betas(np.zeros(self.num_betas) if betas is None else betas)
        return blend(self.v_template, self.shapedirs, b), blend(self.J_template,
                                                                self.J_shapedirs, b)

    @property
    def default_skinning(self) -> str:
        """The skinning method :meth:`forward` uses unless told: the metadata's ``skinning``,
        else ``"lbs"``."""
        return str(self.metadata.get("skinning", "lbs"))

    @property
    def known_cor_centers(self) -> np.ndarray | None:
        """The centres of rotation if stored or already computed, else None (never computes)."""
        return self.cor_centers if self.cor_centers is not None else \
            self._skinners.get("centres")

    def centres_of_rotation(self) -> np.ndarray:
        """(V, 3) centres of rotation for ``skinning="cor"``: the stored ones, else computed
        from the rest mesh and weights once (and kept)."""
        from posecli.model.skinning import model_centres

        return model_centres(self)

    def forward(self, pose: Any = None, betas: Any = None, transl: Any = None, *,
                chunk_size: int | None = None, skinning: str | None = None) -> ModelOutput:
        """Pose the model: shape blend shapes, joint regression, pose correctives, forward
        kinematics, skinning, then translation.

        pose : (..., J, 3) axis-angle radians, (..., 3 J), or (..., J, 3, 3); None is the rest pose
        betas : (..., <= S) shape coefficients, zero-padded;  transl : (..., 3) metres
        Batch dimensions broadcast; unbatched inputs give unbatched outputs.
        chunk_size : frames computed at a time (default 128); the scratch memory is bounded by
        it, so a long batch needs little more than its outputs.
        skinning : "lbs" (linear blend), "dqs" (dual quaternions) or "cor" (optimised centres of
        rotation); None is the model's default (:attr:`default_skinning`).
        """
        if chunk_size is not None and (isinstance(chunk_size, bool) or not
                                       isinstance(chunk_size, (int, np.integer)) or chunk_size < 1):
            raise PosecliError(f"chunk_size: expected a positive integer, found {chunk_size!r}")
        batch, pose_rows, is_matrix, betas_rows, transl_rows = self._frames(pose, betas, transl)
        if self._plan is None:
            object.__setattr__(self, "_plan", make_plan(
                self.v_template, self.shapedirs, self.posedirs, self.J_template,
                self.J_shapedirs, self.weights, self.parents))
        skinner = None
        method = self.default_skinning if skinning is None else skinning
        if method != "lbs":
            from posecli.model.skinning import skinner_for

            skinner = skinner_for(self, method)
        vertices, joints, transforms = pose_frames(
            self._plan, pose_rows, is_matrix, betas_rows, transl_rows, math.prod(batch),
            chunk_size, skinner=skinner)
        return ModelOutput(vertices=vertices.reshape(batch + vertices.shape[1:]),
                           joints=joints.reshape(batch + joints.shape[1:]),
                           transforms=transforms.reshape(batch + transforms.shape[1:]))

    def _frames(self, pose: Any, betas: Any, transl: Any) -> tuple:
        """Checked inputs as frames: ``(batch, pose (N, J, 3) or (N, J, 3, 3) or None,
        is_matrix, betas (N, S) or None, transl (N, 3) or None)``, views where possible."""
        p, is_matrix, pose_batch = (None, False, ()) if pose is None else self._pose_layout(pose)
        b = None if betas is None else self.pad_betas(betas)
        t = None if transl is None else np.asarray(transl, dtype=self.dtype)
        if t is not None and (t.ndim == 0 or t.shape[-1] != 3):
            raise PosecliError(f"transl: expected shape (..., 3), found {t.shape}")
        shapes = {"pose": pose_batch, "betas": () if b is None else b.shape[:-1],
                  "transl": () if t is None else t.shape[:-1]}
        given = {shape for shape, a in zip(shapes.values(), (p, b, t), strict=True)
                 if a is not None}
        try:
            batch = given.pop() if len(given) == 1 else np.broadcast_shapes(*shapes.values())
        except ValueError:
            found = ", ".join(f"{k} {v}" for k, v in shapes.items())
            raise PosecliError(f"pose, betas, transl: expected batch shapes that broadcast, "
                               f"found {found}") from None
        count = math.prod(batch)

        def rows(a: np.ndarray | None, tail: int) -> np.ndarray | None:
            if a is None:
                return None
            trailing = a.shape[a.ndim - tail:]
            if a.shape[:a.ndim - tail] != batch:
                a = np.broadcast_to(a, batch + trailing)
            return a.reshape((count,) + trailing)

        return batch, rows(p, 3 if is_matrix else 2), is_matrix, rows(b, 1), rows(t, 1)

    def describe(self) -> dict[str, Any]:
        """Counts and metadata, as ``posecli info`` shows them."""
        return {
            "name": self.name,
            "vertices": self.num_vertices,
            "faces": self.num_faces,
            "joints": self.num_joints,
            "betas": self.num_betas,
            "pose_correctives": self.num_pose_correctives,
            "dtype": str(self.dtype),
            **{k: v for k, v in self.metadata.items() if k not in ("source",)},
        }
