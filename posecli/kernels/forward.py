"""The forward pass of a body model, fast and in bounded memory.

:func:`make_plan` derives, once per model, the arrays the pass needs in the layout its products
want: blend shapes and pose correctives stacked into one ``(P + 1 + S, 3 V)`` matrix, the joint
regressor folded into the shape space (joints and parent offsets), weights transposed to
``(J + 1, V)`` (a row of ones carries the translation), and a pointer-jumping schedule for the
tree. :func:`pose_frames` then poses ``N``
frames ``chunk`` at a time through preallocated buffers (kept between calls for small batches),
writing straight into the output arrays, so memory beyond the outputs is bounded by the chunk,
not by ``N``.

Per chunk of ``n`` frames (``q`` runs over ``[feature, 1, betas]``):

1. ``R`` from axis-angle (Rodrigues), ``coeffs = [vec(R_j - I), 1, betas]``;
2. ``v_posed = coeffs @ basis``: pose correctives, template and shape in one GEMM;
3. ``[rest joints | offsets] = [1, betas] @ joint_basis`` (folded regressor);
4. local transforms ``[R_j | J_j - J_parent]``, composed in ``log2(depth)`` batched steps;
5. ``A_j = G_j [I | -J_j]`` and ``T_v = sum_j w_vj A_j`` as one GEMM for all joints and frames;
6. ``v = T_v [v_posed; 1]`` by whole-row operations on the coordinates.

Steps 2, 5 and 6 run over vertex tiles when a chunk's per-vertex scratch exceeds its budget.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from posecli.kernels.blendshapes import coefficient_basis
from posecli.kernels.kinematics import chain_schedule, compose_chains, depth_order
from posecli.kernels.rotations import rotvec_to_matrix
from posecli.kernels.skinning import apply_blended, blend_transforms

__all__ = ["ForwardPlan", "default_chunk", "make_plan", "pose_frames"]

# Frames per chunk: the rows of the GEMMs (more rows, better GEMMs; 128 measured best for an
# SMPL-sized model on 2 cores, against 32 to 256).
_CHUNK_FRAMES = 128
# Bytes of per-vertex scratch (posed rest mesh and blended transforms, 15 values a vertex and
# frame) for one tile of a chunk: this bounds the scratch memory. Tiles small enough for L2
# measured slower than whole meshes (more, smaller BLAS calls), so the budget is generous.
_TILE_BYTES = 64 << 20
# Below this fraction of joints turned (in any frame of a chunk), only their correctives are
# read, one product per run of consecutive joints.
_SPARSE_POSE = 0.5
# Bytes of blended transforms made and used in one go within a tile (two dozen SMPL frames):
# more rows make a better blend product, which outweighs leaving L2 (8 MB measured 4-7% faster
# than 3 MB at batch 256 and 1024 on 2 cores, 32 MB slower).
_BLOCK_BYTES = 8 << 20
# Workspaces up to this size are kept between calls (per thread); larger ones are per call.
_KEEP_BYTES = 16 << 20


@dataclass(frozen=True, eq=False)
class ForwardPlan:
    """Arrays derived from a model for :func:`pose_frames`; read-only.

    basis : (P + 1 + S, 3 V), see :func:`posecli.kernels.blendshapes.coefficient_basis`
    joint_basis : (1 + S, 6 J): ``[1, betas] @ joint_basis`` gives the rest joints ``(J, 3)``
    followed by each joint's offset from its parent ``(J, 3)`` (the root's from the origin)
    weights_t : (J + 1, V) skinning weights, transposed, then a row of ones (the translation)
    schedule : from :func:`posecli.kernels.kinematics.chain_schedule`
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
        """Scratch buffers for chunks of up to ``n`` frames; small ones are kept per thread (so
        concurrent callers never share them), large ones live for one call."""
        cached = getattr(self._local, "workspace", None)
        if cached is not None and cached.size >= n and cached.cells >= _cells(self, n):
            return cached
        ws = _Workspace(self, n)
        if ws.nbytes <= _KEEP_BYTES:
            self._local.workspace = ws
        return ws


class _Workspace:
    """Preallocated per-chunk arrays; constant parts (the 1 coefficient, the identity blocks)
    are written once here."""

    def __init__(self, plan: ForwardPlan, n: int) -> None:
        j, s, p = plan.num_joints, plan.num_betas, plan.num_correctives
        dt = plan.dtype
        self.size = n
        self.coeffs = np.zeros((n, p + 1 + s), dtype=dt)
        self.coeffs[:, p] = 1
        # Flat, viewed per tile as (frames, 3, width) and (frames, 12, width); frames * width
        # never exceeds the budget or 16 vertices a frame (see tile_width).
        self.cells = cells = _cells(plan, n)
        self.posed = np.empty(3 * cells, dtype=dt)
        # A block of frames of one tile (see _pose_chunk), at least one frame of a whole mesh.
        block = max(_BLOCK_BYTES // dt.itemsize, 12 * plan.num_vertices)
        self.blended = np.empty(min(12 * cells, block), dtype=dt)
        self.rot = np.empty((n, j, 3, 3), dtype=dt)
        self.unbind = np.zeros((n, j, 4, 4), dtype=dt)
        self.unbind[:] = np.eye(4, dtype=dt)
        self.skin = np.empty((n, j, 4, 4), dtype=dt)
        self.world = np.empty((n, j, 4, 4), dtype=dt) if plan.order is not None else None
        self.rows = np.zeros((n, 3, 4, j + 1), dtype=dt)
        self.nbytes = sum(a.nbytes for a in vars(self).values() if isinstance(a, np.ndarray))


def _cells(plan: ForwardPlan, n: int) -> int:
    """Vertex-frame cells of per-vertex scratch that chunks of up to ``n`` frames need."""
    budget = _TILE_BYTES // (15 * plan.dtype.itemsize)
    return max(min(budget, n * plan.num_vertices), 16 * n)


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
    """Frames per chunk when the caller names none."""
    return _CHUNK_FRAMES


def tile_width(plan: ForwardPlan, frames: int) -> int:
    """Vertices per tile for a chunk of ``frames``: all of them when they fit the budget, else a
    multiple of 16 (at least 16)."""
    width = _TILE_BYTES // (15 * frames * plan.dtype.itemsize)
    return plan.num_vertices if width >= plan.num_vertices else max(16, width - width % 16)


def pose_frames(
    plan: ForwardPlan, pose: np.ndarray | None, pose_is_matrix: bool, betas: np.ndarray | None,
    transl: np.ndarray | None, count: int, chunk: int | None = None, skinner: Any = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pose ``count`` frames, ``chunk`` at a time.

    pose : (N, J, 3) axis-angle radians or (N, J, 3, 3) matrices (``pose_is_matrix``), None for
    the rest pose;  betas : (N, S) or None (mean shape);  transl : (N, 3) metres or None
    skinner : None for linear blend skinning, or another method's kernel (steps 5-6), called
    per tile as ``skinner(A (n, J, 4, 4), posed (n, 3, w), v0, v1, transl, out (n, w, 3),
    shape_coeffs (n, 1 + S'))`` with joints in the plan's order (see :mod:`posecli.kernels.dqs`)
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
                    vertices[i0:i1], joints[i0:i1], transforms[i0:i1], skinner)
    return vertices, joints, transforms


def _pose_chunk(plan, ws, n, pose, pose_is_matrix, betas, transl, vertices, joints, transforms,
                skinner=None):
    ranges, rot = _coefficients(plan, ws, n, pose, pose_is_matrix, betas)
    coeffs = ws.coeffs[:n]
    rows = _skeleton(plan, ws, n, rot, coeffs[:, plan.num_correctives:ranges[-1][1]], transl,
                     joints, transforms)
    # Steps 2, 5 and 6, tile by tile: the posed rest mesh (blend shapes and correctives in one
    # product), the blended transforms and the moved vertices, straight into the output.
    n_v = plan.num_vertices
    tile = tile_width(plan, n)
    weights_t = plan.weights_t[:rows.shape[2]]
    for v0 in range(0, n_v, tile):
        v1 = min(v0 + tile, n_v)
        posed = ws.posed[:3 * n * (v1 - v0)].reshape(n, 3, v1 - v0)
        if v1 - v0 == n_v:
            _product(coeffs, plan.basis, ranges, slice(None), posed.reshape(n, 3 * n_v))
        else:
            for c in range(3):
                _product(coeffs, plan.basis, ranges, slice(c * n_v + v0, c * n_v + v1),
                         posed[:, c])
        if skinner is not None:  # another skinning method from the same transforms
            skinner(ws.skin[:n], posed, v0, v1, transl, vertices[:, v0:v1],
                    coeffs[:, plan.num_correctives:ranges[-1][1]])
            continue
        # Blend and apply a block of frames at a time, so the blended transforms are read back
        # while still in cache.
        step = max(1, _BLOCK_BYTES // (12 * (v1 - v0) * plan.dtype.itemsize))
        for b0 in range(0, n, step):
            b1 = min(b0 + step, n)
            blended = ws.blended[:12 * (b1 - b0) * (v1 - v0)].reshape(b1 - b0, 12, v1 - v0)
            blend_transforms(rows[b0:b1], weights_t[:, v0:v1], blended)
            apply_blended(blended, posed[b0:b1], vertices[b0:b1, v0:v1])


def _product(coeffs, basis, ranges, columns, out):
    """``out = sum over row ranges r of coeffs[:, r] @ basis[r, columns]``."""
    (r0, r1), *others = ranges
    np.matmul(coeffs[:, r0:r1], basis[r0:r1, columns], out=out)
    for r0, r1 in others:
        out += coeffs[:, r0:r1] @ basis[r0:r1, columns]


def _coefficients(plan, ws, n, pose, pose_is_matrix, betas):
    """Step 1: ``coeffs = [vec(R_j - I), 1, betas]`` in ``ws.coeffs``; returns the ranges of
    columns that can be non-zero, and the rotations in the plan's joint order.

    Columns that are zero for every frame of the chunk are left out of the product, which is
    exact: no betas, no pose, or joints at rest (a pose spec usually turns a few joints), whose
    correctives then need not be read at all.
    """
    p, s = plan.num_correctives, plan.num_betas
    coeffs = ws.coeffs[:n]
    hi = p + 1
    if betas is not None and s:
        coeffs[:, p + 1:] = betas
        hi += s
    if pose is None:
        return [(p, hi)], np.eye(3, dtype=plan.dtype)
    rot = pose if pose_is_matrix else rotvec_to_matrix(pose, out=ws.rot[:n])
    ranges = [(0, hi)]
    if p:  # the feature follows the model's joint numbers, joint 0 left out
        feature = coeffs[:, :p]
        np.subtract(rot[:, 1:].reshape(n, p), plan.eye_tile, out=feature)
        moving = np.any(feature.reshape(n, p // 9, 9), axis=(0, 2))
        if np.count_nonzero(moving) <= _SPARSE_POSE * (p // 9):
            ranges = _runs(np.flatnonzero(moving), p, hi)
    if plan.order is not None:
        rot = np.take(rot, plan.order, axis=1)
    return ranges, rot


def _runs(moving: np.ndarray, p: int, hi: int) -> list[tuple[int, int]]:
    """Column ranges of the moving joints' 9-blocks, then of ``[1, betas]`` (``p:hi``)."""
    ranges: list[tuple[int, int]] = []
    for j in moving.tolist():
        if ranges and ranges[-1][1] == 9 * j:
            ranges[-1] = (ranges[-1][0], 9 * j + 9)
        else:
            ranges.append((9 * j, 9 * j + 9))
    if ranges and ranges[-1][1] == p:
        ranges[-1] = (ranges[-1][0], hi)
    else:
        ranges.append((p, hi))
    return ranges


def _skeleton(plan, ws, n, rot, shape_coeffs, transl, joints, transforms):
    """Steps 3-4 and the skinning transforms from ``shape_coeffs = [1, betas]``; writes joints
    and transforms, returns the rows ``(n, 12, K)`` of the skinning product (K = J, or J + 1
    with a translation)."""
    n_j = plan.num_joints
    # Rest joints and parent offsets from the folded regressor.
    rest_off = np.matmul(shape_coeffs, plan.joint_basis[:shape_coeffs.shape[1]])
    rest = rest_off[:, :3 * n_j].reshape(n, n_j, 3)
    # Local transforms, composed in place (in the output array when no renumbering).
    world = transforms if plan.order is None else ws.world[:n]
    world[:, :, :3, :3] = rot
    world[:, :, :3, 3] = rest_off[:, 3 * n_j:].reshape(n, n_j, 3)
    world[:, :, 3, :3] = 0
    world[:, :, 3, 3] = 1
    compose_chains(world, plan.schedule)
    # A_j = G_j [I | -J_j], its entries as rows. The translation rides on an extra joint of
    # weight 1 for every vertex ([0 | transl]), so it is added inside the skinning product,
    # after the weights (which need not sum to exactly 1).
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
    return rows.reshape(n, 12, n_j + 1)[..., :k]
