"""The forward pass of a body model, fast and in bounded memory.

:func:`make_plan` derives, once per model, the arrays the pass needs in the layout its products
want: blend shapes and pose correctives stacked into one ``(P + 1 + S, 3 V)`` matrix, the joint
regressor folded into the shape space (joints and parent offsets), weights transposed to
``(J, V)``, and a pointer-jumping schedule for the tree. :func:`pose_frames` then poses ``N``
frames ``chunk`` at a time through buffers allocated once per thread, writing straight into the
output arrays, so memory beyond the outputs is bounded by the chunk, not by ``N``.

Per chunk of ``n`` frames (``q`` runs over ``[feature, 1, betas]``):

1. ``R`` from axis-angle (Rodrigues), ``coeffs = [vec(R_j - I), 1, betas]``;
2. ``v_posed = coeffs @ basis``: pose correctives, template and shape in one GEMM;
3. ``[rest joints | offsets] = [1, betas] @ joint_basis`` (folded regressor);
4. local transforms ``[R_j | J_j - J_parent]``, composed in ``log2(depth)`` batched steps;
5. ``A_j = G_j [I | -J_j]`` and ``T_v = sum_j w_vj A_j`` as one GEMM for all joints and frames;
6. ``v = T_v [v_posed; 1]`` by whole-row operations on the coordinates.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field

import numpy as np

from .blendshapes import coefficient_basis
from .kinematics import axis_angle_matrices, chain_schedule, compose_chains, depth_order
from .skinning import apply_blended, blend_transforms

__all__ = ["ForwardPlan", "default_chunk", "make_plan", "pose_frames"]

# A chunk's posed rest meshes (3 V values a frame) take about this many bytes: enough frames
# for an efficient pose-corrective GEMM, few enough to stay in the last-level cache.
_CHUNK_BYTES = 8 << 20
# Frames whose blended transforms (12 V values a frame) are made and applied together: a block
# small enough to stay in the cores' L2 between the skinning GEMM and the per-vertex step.
_SKIN_BYTES = 11 << 18


@dataclass(frozen=True, eq=False)
class ForwardPlan:
    """Arrays derived from a model for :func:`pose_frames`; read-only.

    basis : (P + 1 + S, 3 V), see :func:`posecli.blendshapes.coefficient_basis`
    joint_basis : (1 + S, 6 J): ``[1, betas] @ joint_basis`` gives the rest joints ``(J, 3)``
    followed by each joint's offset from its parent ``(J, 3)`` (the root's from the origin)
    weights_t : (J + 1, V) skinning weights, transposed, then a row of ones (the translation)
    schedule : from :func:`posecli.kinematics.chain_schedule`
    eye_tile : (P,) ``vec(I)`` repeated for the J - 1 non-root joints
    order : (J,) model joint of each plan joint (depth order), or None when they agree;
    inverse : (J,) plan joint of each model joint, or None
    """

    basis: np.ndarray
    joint_basis: np.ndarray
    weights_t: np.ndarray
    schedule: tuple[tuple[np.ndarray, np.ndarray], ...]
    eye_tile: np.ndarray
    num_vertices: int
    num_joints: int
    num_betas: int
    num_correctives: int
    order: np.ndarray | None
    inverse: np.ndarray | None
    _local: threading.local = field(default_factory=threading.local, repr=False)

    @property
    def dtype(self) -> np.dtype:
        return self.basis.dtype

    def workspace(self, n: int) -> _Workspace:
        """Scratch buffers for chunks of up to ``n`` frames, kept per thread for the default
        chunk size (so concurrent callers never share them)."""
        cached = getattr(self._local, "workspace", None)
        if cached is not None and cached.size >= n:
            return cached
        ws = _Workspace(self, n)
        if n <= default_chunk(self):
            self._local.workspace = ws
        return ws


class _Workspace:
    """Preallocated per-chunk arrays; constant parts (the 1 coefficient, the identity blocks)
    are written once here."""

    def __init__(self, plan: ForwardPlan, n: int) -> None:
        v, j, s, p = plan.num_vertices, plan.num_joints, plan.num_betas, plan.num_correctives
        dt = plan.dtype
        self.size = n
        self.coeffs = np.zeros((n, p + 1 + s), dtype=dt)
        self.coeffs[:, p] = 1
        self.posed = np.empty((n, 3 * v), dtype=dt)
        self.rot = np.empty((n, j, 3, 3), dtype=dt)
        self.unbind = np.zeros((n, j, 4, 4), dtype=dt)
        self.unbind[:] = np.eye(4, dtype=dt)
        self.skin = np.empty((n, j, 4, 4), dtype=dt)
        self.world = np.empty((n, j, 4, 4), dtype=dt) if plan.order is not None else None
        self.rows = np.zeros((n, 3, 4, j + 1), dtype=dt)
        self.blended = np.empty((skin_block(plan, n), 12, v), dtype=dt)


def make_plan(v_template: np.ndarray, shapedirs: np.ndarray, posedirs: np.ndarray,
              J_regressor: np.ndarray, weights: np.ndarray, parents: np.ndarray) -> ForwardPlan:
    """Derive the forward-pass arrays of a model (arrays as in :class:`posecli.BodyModel`).

    Joints are renumbered by depth (root first) so that each step of the tree composition is a
    slice; every joint-indexed array of the plan is stored in that order.
    """
    n_j = parents.shape[0]
    s = shapedirs.shape[2]
    order = depth_order(parents)
    position = np.argsort(order)
    sorted_parents = np.where(parents[order] < 0, -1, position[np.maximum(parents[order], 0)])
    # Folded regressor: J(betas) = J_regressor @ (v_template + shapedirs . betas), basis rows
    # q = [1, betas]: joints[q, j, c] = sum_v J_regressor[j, v] dirs[q, v, c].
    dirs = np.concatenate([v_template[None], shapedirs.transpose(2, 0, 1)])  # (1 + S, V, 3)
    joints = np.matmul(J_regressor[order], dirs)  # (1 + S, J, 3)
    has_parent = sorted_parents >= 0
    offsets = joints.copy()
    offsets[:, has_parent] -= joints[:, sorted_parents[has_parent]]
    joint_basis = np.concatenate([joints, offsets], axis=1).reshape(1 + s, 6 * n_j)
    p = posedirs.shape[2]
    identity = np.array_equal(order, np.arange(n_j))
    arrays = dict(
        basis=coefficient_basis(v_template, shapedirs, posedirs),
        joint_basis=np.ascontiguousarray(joint_basis),
        weights_t=np.concatenate([weights.T[order], np.ones((1, weights.shape[0]),
                                                            weights.dtype)]),
        eye_tile=np.tile(np.eye(3, dtype=v_template.dtype).ravel(), p // 9),
    )
    for a in arrays.values():
        a.flags.writeable = False
    return ForwardPlan(schedule=chain_schedule(sorted_parents), num_vertices=v_template.shape[0],
                       num_joints=n_j, num_betas=s, num_correctives=p,
                       order=None if identity else order, inverse=None if identity else position,
                       **arrays)


def default_chunk(plan: ForwardPlan) -> int:
    """Frames per chunk: as many as fit the scratch budget, at least one."""
    return max(1, _CHUNK_BYTES // (3 * plan.num_vertices * plan.dtype.itemsize))


def skin_block(plan: ForwardPlan, chunk: int) -> int:
    """Frames blended and skinned together within a chunk."""
    return max(1, min(chunk, _SKIN_BYTES // (12 * plan.num_vertices * plan.dtype.itemsize)))


def pose_frames(
    plan: ForwardPlan, pose: np.ndarray | None, pose_is_matrix: bool, betas: np.ndarray | None,
    transl: np.ndarray | None, count: int, chunk: int | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pose ``count`` frames, ``chunk`` at a time.

    pose : (N, J, 3) axis-angle radians or (N, J, 3, 3) matrices (``pose_is_matrix``), None for
    the rest pose;  betas : (N, S) or None (mean shape);  transl : (N, 3) metres or None
    -> vertices (N, V, 3), joints (N, J, 3), transforms (N, J, 4, 4), all in the plan's dtype
    """
    dt = plan.dtype
    n_v, n_j = plan.num_vertices, plan.num_joints
    vertices = np.empty((count, n_v, 3), dtype=dt)
    joints = np.empty((count, n_j, 3), dtype=dt)
    transforms = np.empty((count, n_j, 4, 4), dtype=dt)
    chunk = default_chunk(plan) if chunk is None else chunk
    ws = plan.workspace(min(chunk, count)) if count else None
    for i0 in range(0, count, chunk):
        i1 = min(i0 + chunk, count)
        _pose_chunk(plan, ws, i1 - i0,
                    None if pose is None else pose[i0:i1], pose_is_matrix,
                    None if betas is None else betas[i0:i1],
                    None if transl is None else transl[i0:i1],
                    vertices[i0:i1], joints[i0:i1], transforms[i0:i1])
    return vertices, joints, transforms


def _pose_chunk(plan, ws, n, pose, pose_is_matrix, betas, transl, vertices, joints, transforms):
    p, s, n_j = plan.num_correctives, plan.num_betas, plan.num_joints
    coeffs = ws.coeffs[:n]
    # Steps 1-2: coefficients and one product for blend shapes and pose correctives; the rows of
    # the basis that would multiply zeros (no pose, no betas) are left out.
    if pose is None:
        rot, lo = np.eye(3, dtype=plan.dtype), p
    else:
        rot = pose if pose_is_matrix else axis_angle_matrices(pose, out=ws.rot[:n])
        if p:  # the feature follows the model's joint numbers, joint 0 left out
            np.subtract(rot[:, 1:].reshape(n, p), plan.eye_tile, out=coeffs[:, :p])
        if plan.order is not None:
            rot = np.take(rot, plan.order, axis=1)
        lo = 0
    hi = p + 1
    if betas is not None and s:
        coeffs[:, p + 1:] = betas
        hi += s
    posed = ws.posed[:n]
    np.matmul(coeffs[:, lo:hi], plan.basis[lo:hi], out=posed)
    # Step 3: rest joints and parent offsets from the folded regressor.
    rest_off = np.matmul(coeffs[:, p:hi], plan.joint_basis[:hi - p])
    rest = rest_off[:, :3 * n_j].reshape(n, n_j, 3)
    # Step 4: local transforms, composed in place (in the output array when no renumbering).
    world = transforms if plan.order is None else ws.world[:n]
    world[:, :, :3, :3] = rot
    world[:, :, :3, 3] = rest_off[:, 3 * n_j:].reshape(n, n_j, 3)
    world[:, :, 3, :3] = 0
    world[:, :, 3, 3] = 1
    compose_chains(world, plan.schedule)
    # Step 5: A_j = G_j [I | -J_j], entries as rows, blended per vertex. The translation rides
    # on an extra joint of weight 1 for every vertex ([0 | transl]), so it is added inside the
    # product, after the weights (which need not sum to exactly 1).
    unbind = ws.unbind[:n]
    np.negative(rest, out=unbind[:, :, :3, 3])
    skin = np.matmul(world, unbind, out=ws.skin[:n])
    rows = ws.rows[:n]
    rows[..., :n_j] = skin[:, :, :3, :].transpose(0, 2, 3, 1)  # rows[b, c, d, j] = A[b, j, c, d]
    k = n_j
    if transl is not None:
        rows[:, :, 3, n_j] = transl
        k += 1
        world[:, :, :3, 3] += transl[:, None, :]
    if plan.order is not None:
        np.take(world, plan.inverse, axis=1, out=transforms)
    joints[...] = transforms[:, :, :3, 3]
    # Step 6: a few frames at a time, blend the transforms and move every vertex by its own,
    # straight into the output.
    rows = rows.reshape(n, 12, n_j + 1)[..., :k]
    posed = posed.reshape(n, 3, -1)
    step = ws.blended.shape[0]
    for i0 in range(0, n, step):
        i1 = min(i0 + step, n)
        blended = blend_transforms(rows[i0:i1], plan.weights_t[:k], ws.blended[:i1 - i0])
        apply_blended(blended, posed[i0:i1], vertices[i0:i1])
