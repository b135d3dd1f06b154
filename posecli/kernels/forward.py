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

Same input, same bits: a frame's result never depends on the number of BLAS threads, on the other
frames of its chunk or on the chunk's size. Every product is a GEMM (a single frame rides with a
spare row, never a GEMV, whose sums run in another order and split over threads), whose width
is a whole number of micro-kernel tiles (vertices padded to a multiple of ``_LANE``; OpenBLAS's
edge kernels and its thread partitions otherwise sum some columns differently), and whose
contracted length stays within ``_K_BLOCK`` (longer ones OpenBLAS cuts into blocks that depend
on the thread count); longer contractions are fixed blocks of the model's columns, added in
order. Within those bounds each output element is one chain of fused multiply-adds in column
order, whatever the rows, threads or tiles, and a column whose coefficient is zero leaves the
chain unchanged, so leaving out the correctives of joints at rest is exact. The joint
regression is summed term by term, and the vertices are moved by an ``einsum`` whose sums run
per vertex in a fixed order. tests/test_determinism.py holds these claims to account.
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
# Columns of every product come in whole tiles of this many (a multiple of every x86 and ARM
# GEMM micro-kernel's width), see the module docstring.
_LANE = 16
# Contracted length of one product: at most this many coefficients (below OpenBLAS's K blocking,
# 256 and more on every target); SMPL's 218 fit one block, SMPL-X's are cut into three.
_K_BLOCK = 224
# Products of one or two rows run in column tiles of this many (multiple of _LANE): a whole-width
# GEMM of two rows packs all of ``basis`` first (measured 2-4x slower than these tiles, which are
# as fast as the GEMV they replace).
_FEW_COLUMNS = 1024


@dataclass(frozen=True, eq=False)
class ForwardPlan:
    """Arrays derived from a model for :func:`pose_frames`; read-only.

    basis : (P + 1 + S, 3 W), see :func:`posecli.kernels.blendshapes.coefficient_basis`, each
    coordinate's V columns followed by ``W - V`` zero columns (``W = padded``, a multiple of
    ``_LANE``)
    joint_basis : (1 + S, 6 J): ``[1, betas] @ joint_basis`` gives the rest joints ``(J, 3)``
    followed by each joint's offset from its parent ``(J, 3)`` (the root's from the origin)
    weights_t : (J + 1, W) skinning weights, transposed, then a row of ones (the translation);
    zero-padded columns
    blocks : ``(q0, q1)`` column ranges of ``basis`` contracted by one product each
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
    padded: int
    blocks: tuple[tuple[int, int], ...]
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
        self.coeffs = np.zeros((_rows(n), p + 1 + s), dtype=dt)
        self.coeffs[:, p] = 1
        # Flat, viewed per tile as (frames, 3, width) and (frames, 12, width); frames * width
        # never exceeds the budget or 16 vertices a frame (see tile_width).
        self.cells = cells = _cells(plan, n)
        self.posed = np.empty(3 * cells, dtype=dt)
        # A block of frames of one tile (see _pose_chunk), at least one frame of a whole mesh.
        block = max(_BLOCK_BYTES // dt.itemsize, 12 * plan.padded)
        self.blended = np.empty(min(12 * cells, block), dtype=dt)
        self.rot = np.empty((n, j, 3, 3), dtype=dt)
        self.unbind = np.zeros((n, j, 4, 4), dtype=dt)
        self.unbind[:] = np.eye(4, dtype=dt)
        self.skin = np.empty((n, j, 4, 4), dtype=dt)
        self.world = np.empty((n, j, 4, 4), dtype=dt) if plan.order is not None else None
        self.rows = np.zeros((n, 3, 4, j + 1), dtype=dt)
        self.nbytes = sum(a.nbytes for a in vars(self).values() if isinstance(a, np.ndarray))


def _rows(n: int) -> int:
    """Rows of a chunk's products: a single frame rides with a spare row (a GEMM, not a GEMV)."""
    return max(n, 2)


def _cells(plan: ForwardPlan, n: int) -> int:
    """Vertex-frame cells of per-vertex scratch that chunks of up to ``n`` frames need."""
    budget = _TILE_BYTES // (15 * plan.dtype.itemsize)
    m = _rows(n)
    return max(min(budget, m * plan.padded), _LANE * m)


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
    n_v = v_template.shape[0]
    padded = -(-n_v // _LANE) * _LANE
    rows = p + 1 + s
    basis = np.zeros((rows, 3, padded), dtype=np.result_type(v_template, shapedirs, posedirs))
    basis[..., :n_v] = coefficient_basis(v_template, shapedirs, posedirs).reshape(rows, 3, n_v)
    weights_t = np.zeros((n_j + 1, padded), dtype=weights.dtype)
    weights_t[:n_j, :n_v] = weights.T[order]
    weights_t[n_j, :n_v] = 1
    arrays = dict(
        basis=basis.reshape(rows, 3 * padded),
        joint_basis=np.ascontiguousarray(joint_basis),
        weights_t=weights_t,
        eye_tile=np.tile(np.eye(3, dtype=v_template.dtype).ravel(), p // 9),
    )
    for a in arrays.values():
        a.flags.writeable = False
    count = -(-rows // _K_BLOCK)
    edges = [k * rows // count for k in range(count + 1)]
    return ForwardPlan(schedule=chain_schedule(sorted_parents), num_vertices=n_v, padded=padded,
                       blocks=tuple(zip(edges[:-1], edges[1:], strict=True)),
                       num_joints=n_j, num_betas=s, num_correctives=p,
                       order=None if identity else order, inverse=None if identity else position,
                       **arrays)


def default_chunk(plan: ForwardPlan) -> int:
    """Frames per chunk when the caller names none."""
    return _CHUNK_FRAMES


def tile_width(plan: ForwardPlan, frames: int) -> int:
    """Vertices per tile (padding included) for a chunk of ``frames``: all of them when they fit
    the budget, else a multiple of ``_LANE`` (at least one)."""
    width = _TILE_BYTES // (15 * _rows(frames) * plan.dtype.itemsize)
    return plan.padded if width >= plan.padded else max(_LANE, width - width % _LANE)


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
    live, rot = _coefficients(plan, ws, n, pose, pose_is_matrix, betas)
    m = _rows(n)
    coeffs = ws.coeffs[:m]
    p = plan.num_correctives
    hi = p + 1 + (0 if betas is None else plan.num_betas)
    rows = _skeleton(plan, ws, n, rot, coeffs[:n, p:hi], transl,
                     joints, transforms)
    parts = _parts(plan, coeffs, live)
    # Steps 2, 5 and 6, tile by tile: the posed rest mesh (blend shapes and correctives in one
    # product), the blended transforms and the moved vertices, straight into the output.
    n_v, n_w = plan.num_vertices, plan.padded
    tile = tile_width(plan, n)
    weights_t = plan.weights_t[:rows.shape[2]]
    for v0 in range(0, n_w, tile):
        v1 = min(v0 + tile, n_w)
        real = min(v1, n_v) - v0  # the rest of the tile is padding
        posed = ws.posed[:3 * m * (v1 - v0)].reshape(m, 3, v1 - v0)
        if v1 - v0 == n_w:
            _product(parts, plan.basis, slice(0, 3 * n_w), posed.reshape(m, 3 * n_w))
        else:
            for c in range(3):
                _product(parts, plan.basis, slice(c * n_w + v0, c * n_w + v1), posed[:, c])
        if skinner is not None:  # another skinning method from the same transforms
            skinner(ws.skin[:n], posed[:n, :, :real], v0, v0 + real, transl,
                    vertices[:, v0:v0 + real], coeffs[:n, p:hi])
            continue
        # Blend and apply a block of frames at a time, so the blended transforms are read back
        # while still in cache.
        step = max(1, _BLOCK_BYTES // (12 * (v1 - v0) * plan.dtype.itemsize))
        for b0 in range(0, n, step):
            b1 = min(b0 + step, n)
            blended = ws.blended[:12 * (b1 - b0) * (v1 - v0)].reshape(b1 - b0, 12, v1 - v0)
            blend_transforms(rows[b0:b1], weights_t[:, v0:v1], blended)
            apply_blended(blended[..., :real], posed[b0:b1, :, :real],
                          vertices[b0:b1, v0:v0 + real])


def _parts(plan, coeffs, live):
    """The operands ``(coefficients (m, k), rows of basis: a slice or k indices)`` of step 2,
    one pair per column block of the plan that has a live column: the block's span of live
    columns when most of it is live, else its live columns alone."""
    parts = []
    for q0, q1 in plan.blocks:
        cols = np.flatnonzero(live[q0:q1]) + q0
        if not cols.size:
            continue
        lo, hi = int(cols[0]), int(cols[-1]) + 1
        if cols.size > _SPARSE_POSE * (hi - lo):
            parts.append((coeffs[:, lo:hi], slice(lo, hi)))
        else:
            parts.append((coeffs[:, cols], cols))
    return parts


def _product(parts, basis, columns, out):
    """``out = sum over parts (a, rows) of a @ basis[rows, columns]``, the parts added in
    order. A product of one or two rows runs in column tiles (see ``_FEW_COLUMNS``), each
    gathering its rows of ``basis`` while they are in cache."""
    c0 = columns.start or 0
    width = out.shape[1] if out.shape[0] > 2 else _FEW_COLUMNS
    for v0 in range(0, out.shape[1], width):
        v1 = min(v0 + width, out.shape[1])
        target = out[:, v0:v1]
        for k, (a, rows) in enumerate(parts):
            block = basis[rows, c0 + v0:c0 + v1]
            if k == 0:
                np.matmul(a, block, out=target)
            else:
                target += a @ block


def _coefficients(plan, ws, n, pose, pose_is_matrix, betas):
    """Step 1: ``coeffs = [vec(R_j - I), 1, betas]`` in ``ws.coeffs``; returns the mask of
    columns that can be non-zero, and the rotations in the plan's joint order.

    Columns that are zero for every frame of the chunk are left out of the product, which is
    exact: no betas, no pose, or joints at rest (a pose spec usually turns a few joints), whose
    correctives then need not be read at all.
    """
    p, s = plan.num_correctives, plan.num_betas
    coeffs = ws.coeffs[:n]
    live = np.zeros(p + 1 + s, dtype=bool)
    live[p] = True
    if betas is not None and s:
        coeffs[:, p + 1:] = betas
        live[p + 1:] = True
    if pose is None:
        return live, np.eye(3, dtype=plan.dtype)
    rot = pose if pose_is_matrix else rotvec_to_matrix(pose, out=ws.rot[:n])
    if p:  # the feature follows the model's joint numbers, joint 0 left out
        feature = coeffs[:, :p]
        np.subtract(rot[:, 1:].reshape(n, p), plan.eye_tile, out=feature)
        moving = np.any(feature.reshape(n, p // 9, 9), axis=(0, 2))
        live[:p] = np.repeat(moving, 9)
    if plan.order is not None:
        rot = np.take(rot, plan.order, axis=1)
    return live, rot


def _skeleton(plan, ws, n, rot, shape_coeffs, transl, joints, transforms):
    """Steps 3-4 and the skinning transforms from ``shape_coeffs = [1, betas]``; writes joints
    and transforms, returns the rows ``(n, 12, K)`` of the skinning product (K = J, or J + 1
    with a translation)."""
    n_j = plan.num_joints
    # Rest joints and parent offsets from the folded regressor, summed term by term in a fixed
    # order (a product of one row would be a GEMV): rest_off[b, k] = sum_q coeffs[b, q] basis[q, k]
    basis = plan.joint_basis
    rest_off = shape_coeffs[:, :1] * basis[0]
    for q in range(1, shape_coeffs.shape[1]):
        rest_off += shape_coeffs[:, q:q + 1] * basis[q]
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
