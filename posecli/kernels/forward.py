"""The forward pass of a body model: the same bits on every machine, fast at one pose and many.

:func:`make_plan` derives, once per model, what the pass needs in the layout its kernels want:
the template, shape blend shapes and pose correctives packed as one basis of ``S + P`` rows over
the ``3 V`` coordinates (vertex-major: ``x, y, z`` of each vertex in turn), the joint regressor
folded into the shape space, the skinning weights as compressed rows, the joints renumbered by
depth and a pointer-jumping schedule for the tree. :func:`pose_frames` then poses ``N`` frames,
``chunk`` at a time, in this order for each frame (every step a fixed-order computation of
:mod:`posecli.kernels.ordered`, so nothing depends on the CPU, BLAS, threads, the chunking or the
frames beside it):

1. ``R_j`` by Rodrigues (:func:`posecli.kernels.rotations.rotvec_to_matrix`), unless given;
2. ``v_posed = (sum_s beta_s S_s + sum_p f_p P_p) + v_template`` with ``f = vec(R_j - I)`` for
   joints 1..J-1 (row-major), the terms in that order from zero, the template last; columns
   zero in every frame of a chunk are left out, which is exact (see :mod:`posecli.kernels.ordered`);
3. rest joints ``J = (sum_s beta_s J_s) + J_template`` (the regressor folded into the shape space:
   regressed from the shaped mesh, before the correctives), then ``[R_j | J_j - J_parent]``;
4. world transforms ``G_j = G_parent [R_j | J_j - J_parent]``, in ``log2(depth)`` steps;
5. ``A_j = G_j [I | -J_j]``: ``t_A = G_t - ((R_0 J_x + R_1 J_y) + R_2 J_z)``;
6. ``v = sum_j w_vj A_j [v_posed; 1]``, then ``+ transl`` (:func:`posecli.kernels.ordered.lbs`),
   or another skinning method's kernel.

Frames are spread over posecli's own threads (:mod:`posecli.kernels.parallel`); a single frame
splits its columns and vertices instead. Scratch memory is bounded by the chunk, not by ``N``.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from itertools import accumulate
from typing import Any

import numpy as np

from posecli.kernels import ordered, parallel
from posecli.kernels.kinematics import chain_schedule, compose_chains, depth_order
from posecli.kernels.rotations import rotvec_to_matrix

__all__ = ["ForwardPlan", "default_chunk", "make_plan", "pose_frames"]

# Frames per chunk: bounds the scratch memory (about 3 V values a frame, 0.1 MB for SMPL).
_CHUNK_FRAMES = 64
# A pass over fewer frames than this splits one chunk's columns and vertices over the threads
# instead of giving each thread its own frames.
_FEW_FRAMES = 12
# Below this many multiply-adds a piece of work is not worth a thread.
_MIN_SPLIT = 200_000


@dataclass(frozen=True, eq=False)
class ForwardPlan:
    """Arrays derived from a model for :func:`pose_frames`; read-only. Joints are in the plan's
    (depth) order, see ``order``.

    panels : the basis ``[shapedirs (S), posedirs (P)]`` over ``3 V`` columns, template as base
    joint_template : (J, 3);  joint_dirs : (S, J, 3) the folded regressor
    parents : (J,) in plan order;  schedule : from :func:`posecli.kernels.kinematics.chain_schedule`
    influences : the weights, with plan joint numbers
    order : (J,) model joint of each plan joint, or None when they agree;  inverse : its inverse
    steps : the schedule flattened for the compiled skeleton: ``(starts (steps + 1,), joints,
    ancestors)``, int64
    """

    panels: ordered.Panels
    joint_template: np.ndarray
    joint_dirs: np.ndarray
    parents: np.ndarray
    schedule: tuple
    influences: ordered.Influences
    num_vertices: int
    num_joints: int
    num_betas: int
    num_correctives: int
    order: np.ndarray | None
    inverse: np.ndarray | None
    steps: tuple[np.ndarray, np.ndarray, np.ndarray]
    _local: threading.local = field(default_factory=threading.local, repr=False)

    @property
    def dtype(self) -> np.dtype:
        return self.panels.packed.dtype

    def workspace(self, n: int) -> _Workspace:
        """Scratch buffers for chunks of up to ``n`` frames, one set per thread."""
        cached = getattr(self._local, "workspace", None)
        if cached is None or cached.size < n:
            cached = self._local.workspace = _Workspace(self, n)
        return cached


class _Workspace:
    def __init__(self, plan: ForwardPlan, n: int) -> None:
        j, q, dt = plan.num_joints, plan.num_betas + plan.num_correctives, plan.dtype
        self.size = n
        self.coeffs = np.zeros((n, q), dtype=dt)
        self.posed = np.empty((n, plan.panels.padded), dtype=dt)
        self.local = np.empty((n, j, 3, 4), dtype=dt)
        # A_j by columns, (n, J, 4 columns, 4): [..., d, c] = entry (c, d), [..., 3] = 0
        self.skin = np.zeros((n, j, 4, 4), dtype=dt)
        self.rest = np.empty((n, j, 3), dtype=dt)


def make_plan(v_template: np.ndarray, shapedirs: np.ndarray, posedirs: np.ndarray,
              J_template: np.ndarray, J_shapedirs: np.ndarray, weights: np.ndarray,
              parents: np.ndarray) -> ForwardPlan:
    """Derive the forward-pass arrays of a model (arrays as in :class:`posecli.BodyModel`; the
    regressor folded into ``J_template (J, 3)`` and ``J_shapedirs (J, 3, S)``, see
    :func:`posecli.kernels.ordered.regress`)."""
    n_j, n_v = parents.shape[0], v_template.shape[0]
    s, p = shapedirs.shape[2], posedirs.shape[2]
    dt = np.result_type(v_template, shapedirs, posedirs)
    order = depth_order(parents)
    position = np.argsort(order)
    sorted_parents = np.where(parents[order] < 0, -1, position[np.maximum(parents[order], 0)])
    # Basis rows q over the columns 3 v + c: shapedirs[v, c, q] for q < S, then
    # posedirs[v, c, q - S]; the template is the base.
    panels = ordered.pack_panels(v_template.reshape(-1).astype(dt),
                                 shapedirs.reshape(3 * n_v, s).astype(dt, copy=False),
                                 posedirs.reshape(3 * n_v, p).astype(dt, copy=False))
    joint_template = np.ascontiguousarray(J_template[order], dtype=dt)
    dirs = J_shapedirs[order].transpose(2, 0, 1).astype(dt)  # (S, J, 3)
    identity = np.array_equal(order, np.arange(n_j))
    infl = ordered.influences(weights.astype(dt, copy=False), None if identity else position)
    schedule = chain_schedule(sorted_parents)
    flat = [np.arange(n_j)[j] for j, _ in schedule]
    steps = (np.array(list(accumulate([len(j) for j in flat], initial=0)), dtype=np.int64),
             np.concatenate(flat + [np.zeros(0, np.int64)]).astype(np.int64),
             np.concatenate([a for _, a in schedule] + [np.zeros(0, np.int64)]).astype(np.int64))
    dirs = np.ascontiguousarray(dirs)
    for a in (joint_template, dirs, sorted_parents, *steps):
        a.flags.writeable = False
    return ForwardPlan(panels=panels, joint_template=joint_template, joint_dirs=dirs,
                       parents=sorted_parents.astype(np.int64), steps=steps,
                       schedule=schedule, influences=infl,
                       num_vertices=n_v, num_joints=n_j, num_betas=s, num_correctives=p,
                       order=None if identity else order, inverse=None if identity else position)


def default_chunk(plan: ForwardPlan) -> int:
    """Frames per chunk when the caller names none."""
    return _CHUNK_FRAMES


def pose_frames(
    plan: ForwardPlan, pose: np.ndarray | None, pose_is_matrix: bool, betas: np.ndarray | None,
    transl: np.ndarray | None, count: int, chunk: int | None = None, skinner: Any = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pose ``count`` frames, ``chunk`` at a time.

    pose : (N, J, 3) axis-angle radians or (N, J, 3, 3) matrices (``pose_is_matrix``), None for
    the rest pose;  betas : (N, S) or None (mean shape);  transl : (N, 3) metres or None
    skinner : None for linear blend skinning, or another method's kernel (step 6): per chunk
    ``state = skinner.prepare(skin (n, J, 3, 4), rest (n, J, 3), dtype)``, then
    ``skinner(state, posed (n, L), transl, out (n, V, 3), v0, v1)`` per range of vertices,
    joints in the plan's order (see :mod:`posecli.kernels.dqs`)
    -> vertices (N, V, 3), joints (N, J, 3), transforms (N, J, 4, 4), all in the plan's dtype
    """
    dt = plan.dtype
    vertices = np.empty((count, plan.num_vertices, 3), dtype=dt)
    joints = np.empty((count, plan.num_joints, 3), dtype=dt)
    transforms = np.empty((count, plan.num_joints, 4, 4), dtype=dt)
    if count == 0:
        return vertices, joints, transforms
    chunk = default_chunk(plan) if chunk is None else chunk
    threads = parallel.thread_count()
    if threads > 1 and count >= _FEW_FRAMES:
        chunk = min(chunk, -(-count // threads))
    pieces = [(i0, min(i0 + chunk, count)) for i0 in range(0, count, chunk)]
    split = threads if len(pieces) == 1 else 1

    def task(i0: int, i1: int):
        def run() -> None:
            _pose_chunk(plan, i1 - i0, None if pose is None else pose[i0:i1], pose_is_matrix,
                        None if betas is None else betas[i0:i1],
                        None if transl is None else np.ascontiguousarray(transl[i0:i1]),
                        vertices[i0:i1], joints[i0:i1], transforms[i0:i1], skinner, split)
        return run

    tasks = [task(i0, i1) for i0, i1 in pieces]
    if len(tasks) > 1 and threads > 1:
        # Threads take frames in turn, so each works through its own chunks in order.
        parallel.run([_sequence(tasks[k::threads]) for k in range(min(threads, len(tasks)))])
    else:
        for t in tasks:
            t()
    return vertices, joints, transforms


def _sequence(tasks):
    def run() -> None:
        for t in tasks:
            t()
    return run


def _pose_chunk(plan, n, pose, pose_is_matrix, betas, transl, vertices, joints, transforms,
                skinner, split):
    ws = plan.workspace(n)
    if ordered.compiled_module() is not None:
        skin, rest = _skeleton_compiled(plan, ws, n, pose, pose_is_matrix, betas, transl, joints,
                                        transforms)
    else:
        rot = _coefficients(plan, ws, n, pose, pose_is_matrix, betas)
        skin, rest = _skeleton(plan, ws, n, rot, betas, transl, joints, transforms)
    coeffs = ws.coeffs[:n]
    # Columns zero in every frame are left out (exact, see posecli.kernels.ordered).
    cols = np.flatnonzero(np.any(coeffs != 0, axis=0)).astype(np.int64)
    posed = ws.posed[:n]
    if skinner is None:
        flat = skin.reshape(n, plan.num_joints, 16)
    else:
        state = skinner.prepare(skin[..., :3].transpose(0, 1, 3, 2), rest, plan.dtype)

    def piece(p0: int, p1: int, v0: int, v1: int):
        def run() -> None:
            ordered.blend(plan.panels, coeffs, cols, posed, p0, p1)
            if skinner is None:
                ordered.lbs(flat, plan.influences, posed, transl, vertices, v0, v1)
            else:
                skinner(state, posed, transl, vertices, v0, v1)
        return run

    work = n * (len(cols) * plan.panels.padded + 40 * plan.num_vertices)
    parallel.run([piece(*cut) for cut in _cuts(plan, split, work)])


def _cuts(plan: ForwardPlan, threads: int, work: int) -> list[tuple[int, int, int, int]]:
    """Panels ``p0:p1`` of the blend and the vertices ``v0:v1`` they hold, cut into up to
    ``threads`` pieces when the work is worth it: each piece blends its columns, then skins its
    vertices (cuts fall every 3 panels, on a vertex's first coordinate)."""
    count, width, n_v = plan.panels.packed.shape[0], plan.panels.width, plan.num_vertices
    triples = -(-count // 3)
    parts = max(1, min(threads, work // _MIN_SPLIT, triples))
    edges = [3 * (k * triples // parts) for k in range(parts + 1)]
    edges[-1] = count
    return [(p0, p1, min(p0 * width // 3, n_v), n_v if p1 == count else p1 * width // 3)
            for p0, p1 in zip(edges[:-1], edges[1:], strict=True)]


def _coefficients(plan, ws, n, pose, pose_is_matrix, betas):
    """Step 1: ``coeffs = [betas, vec(R_j - I)]`` in ``ws.coeffs`` (zeros where not given);
    returns the rotations (n, J, 3, 3) in the plan's joint order, or None at rest."""
    s, p = plan.num_betas, plan.num_correctives
    coeffs = ws.coeffs[:n]
    coeffs[:, :s] = 0 if betas is None else betas
    if pose is None:
        coeffs[:, s:] = 0
        return None
    rot = pose.astype(plan.dtype, copy=False) if pose_is_matrix else \
        rotvec_to_matrix(pose).astype(plan.dtype, copy=False)
    if p:  # the feature follows the model's joint numbers, joint 0 left out
        np.subtract(rot[:, 1:].reshape(n, p), np.eye(3, dtype=plan.dtype).ravel()[None].repeat(
            p // 9, axis=0).ravel(), out=coeffs[:, s:])
    return rot if plan.order is None else np.take(rot, plan.order, axis=1)


def _skeleton_compiled(plan, ws, n, pose, pose_is_matrix, betas, transl, joints, transforms):
    """Steps 1 and 3-5 in the compiled module, the same bits as :func:`_coefficients` and
    :func:`_skeleton`; returns ``(skin (n, J, 4, 4) by columns, rest (n, J, 3))``, plan order."""
    dt = plan.dtype
    if pose is None:
        mode, rot = 0, b""
    elif pose_is_matrix:
        mode, rot = 2, np.ascontiguousarray(pose, dtype=dt)
    else:
        mode, rot = 1, np.ascontiguousarray(pose, dtype=np.float64)
    b = b"" if betas is None else np.ascontiguousarray(betas, dtype=dt)
    t = b"" if transl is None else np.ascontiguousarray(transl, dtype=dt)
    order = plan.order if plan.order is not None else _identity(plan.num_joints)
    skin, rest = ws.skin[:n], ws.rest[:n]
    ordered.compiled_module().skeleton(
        mode, rot, b, t, plan.joint_template, plan.joint_dirs, plan.parents, order, *plan.steps,
        ws.coeffs[:n], skin, rest, transforms, joints, n, plan.num_joints, plan.num_betas,
        plan.num_correctives > 0, betas is not None, transl is not None, dt == np.float64)
    return skin, rest


_IDENTITIES: dict[int, np.ndarray] = {}


def _identity(n: int) -> np.ndarray:
    if n not in _IDENTITIES:
        _IDENTITIES[n] = np.arange(n, dtype=np.int64)
    return _IDENTITIES[n]


def _skeleton(plan, ws, n, rot, betas, transl, joints, transforms):
    """Steps 3-5: writes the joints and world transforms (model order, translation included);
    returns the skinning transforms ``A`` by columns ``(n, J, 4, 4)`` (see ``_Workspace``) and the
    rest joints ``(n, J, 3)``, both in plan order."""
    n_j, dt = plan.num_joints, plan.dtype
    # rest[b, j, c] = ((beta_0 J_0[j, c] + beta_1 J_1[j, c]) + ...) + J_template[j, c]
    rest = np.zeros((n, n_j, 3), dtype=dt)
    if betas is not None:
        for q in np.flatnonzero(np.any(betas != 0, axis=0)).tolist():
            rest += betas[:, q, None, None] * plan.joint_dirs[q]
    rest += plan.joint_template
    world = ws.local[:n]
    if rot is None:
        world[:, :, :, :3] = np.eye(3, dtype=dt)
    else:
        world[:, :, :, :3] = rot
    has_parent = plan.parents >= 0
    offsets = world[..., 3]
    offsets[...] = rest
    offsets[:, has_parent] -= rest[:, plan.parents[has_parent]]
    compose_chains(world, plan.schedule)
    # A_j = G_j [I | -J_j]: t_A = G_t - ((R_0 J_x + R_1 J_y) + R_2 J_z)
    skin = ws.skin[:n]
    columns = skin[..., :3].transpose(0, 1, 3, 2)  # (n, J, 3, 4) view
    columns[...] = world
    moved = world[..., 0] * rest[..., None, 0]
    moved += world[..., 1] * rest[..., None, 1]
    moved += world[..., 2] * rest[..., None, 2]
    columns[..., 3] -= moved
    columns += 0.0
    # Outputs in the model's joint order, with the translation.
    out = transforms if plan.order is None else np.empty((n, n_j, 4, 4), dtype=dt)
    out[:, :, :3] = world
    if transl is not None:
        out[:, :, :3, 3] += transl[:, None, :]
    out[:, :, :3] += 0.0
    out[:, :, 3, :3] = 0
    out[:, :, 3, 3] = 1
    if plan.order is not None:
        np.take(out, plan.inverse, axis=1, out=transforms)
    joints[...] = transforms[:, :, :3, 3]
    return skin, rest
