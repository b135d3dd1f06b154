"""The fitting problem's pieces: a body's keypoints and their derivatives, batched over frames.

Conventions (float64, metres, radians): each frame's unknowns are ``z = [r (J, 3), t (3,)]``,
the axis-angle rotation of every joint relative to its parent (as :meth:`posecli.BodyModel.
forward` takes them) and the translation; one shape ``betas (S,)`` serves the whole sequence.
A keypoint is a weighted sum of atoms (joints and skinned vertices, see
:class:`posecli.fit.layouts.KeypointMap`); an atom's position and its derivatives come from
:mod:`posecli.ik.core` (the analytic Jacobian of inverse kinematics), plus ``t``.

Everything an atom's position depends on besides the rotations (the rest joints, the shaped
vertices) is linear in the betas, so for fixed rotations keypoints are an affine function of the
betas: :meth:`Body.shape_jacobian` evaluates it exactly from unit betas.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from posecli.fit import compiled
from posecli.fit.layouts import KeypointMap
from posecli.ik.core import Skeleton, Targets, _influence_points, _jacobian
from posecli.ik.limits import default_stiffness, human_joint_limits
from posecli.ik.spec import effectors

__all__ = ["Body"]


@dataclass(frozen=True, eq=False)
class Body:
    """A model at one shape, ready to evaluate a layout's keypoints.

    skeleton : the IK skeleton at the shape (limits, stiffness);  targets : one per atom
    matrix : (K, A) keypoints from atoms
    """

    model: object
    kmap: KeypointMap
    betas: np.ndarray
    skeleton: Skeleton
    targets: Targets
    matrix: np.ndarray

    def __post_init__(self) -> None:
        put = object.__setattr__
        kinds = np.array([kind == "joint" for kind, _ in self.kmap.atoms])
        put(self, "_kinds", kinds)
        put(self, "_joint_slots", np.flatnonzero(kinds))
        put(self, "_joint_atoms", np.array([i for kind, i in self.kmap.atoms if kind == "joint"],
                                           dtype=np.int64))
        put(self, "_vertex_slots", np.flatnonzero(~kinds))
        put(self, "_vertex_rows", np.flatnonzero(~kinds))
        t = self.targets
        rows = self._vertex_rows
        put(self, "_vertex_targets", Targets(t.positions[rows], t.weights[rows], t.joints[rows],
                                             t.blend[rows], t.points[rows],
                                             t.correctives[rows]))
        # a layout whose keypoints are single atoms: rows of the Jacobian, not a product
        m = self.matrix
        single = (np.count_nonzero(m, axis=1) == 1) & (m.max(axis=1) == 1)
        put(self, "_selection", np.argmax(m, axis=1) if single.all() else None)
        moving = np.flatnonzero(self._movable())
        n = len(self.skeleton.parents)
        put(self, "moving", moving)
        put(self, "columns", np.concatenate([(3 * moving[:, None] + np.arange(3)).ravel(),
                                             3 * n + np.arange(3)]))

    @property
    def keypoint_joints(self) -> np.ndarray | None:
        """(K,) the joint of each keypoint where every keypoint is one joint, else None."""
        if self._selection is None or self._vertex_slots.size:
            return None
        return self._joint_atoms[self._selection]

    def _movable(self) -> np.ndarray:
        """(J,) bool: the joints whose rotation moves some keypoint (the others stay at rest)."""
        sk, model = self.skeleton, self.model
        n = len(sk.parents)
        moves = np.zeros(n, dtype=bool)
        for kind, i in self.kmap.atoms:
            if kind == "joint":
                moves |= sk.ancestors[i] & (np.arange(n) != i)
            else:
                for j in np.flatnonzero(np.asarray(model.weights)[i]):
                    moves |= sk.ancestors[j]
                if model.num_pose_correctives:
                    moves[:] = True
        return moves

    @classmethod
    def at(cls, model, kmap: KeypointMap, betas: np.ndarray, *, limited: bool = True) -> Body:
        betas = np.asarray(betas, dtype=np.float64)
        v_shaped, rest = _shaped(model, betas)
        limits = human_joint_limits(model.joint_names, rest) if limited else None
        n = model.num_joints
        if limits is None:
            lower, upper, frames = np.full((n, 3), -np.inf), np.full((n, 3), np.inf), None
        else:
            lower, upper, frames = limits
        lower, upper = lower.copy(), upper.copy()
        root = int(np.flatnonzero(np.asarray(model.parents) < 0)[0])
        lower[root], upper[root] = -np.inf, np.inf  # the root turns freely
        skeleton = Skeleton(np.asarray(model.parents), model.levels, rest, np.ones(n, bool),
                            lower, upper, frames, default_stiffness(model.joint_names))
        return cls(model, kmap, betas, skeleton, _atom_targets(model, kmap, v_shaped, rest),
                   kmap.matrix)

    def _atoms(self, state, transl):
        """Atom positions (F, A, 3) from the forward state: joints' world positions, vertices
        skinned (their targets come after the joints' in ``self.targets``)."""
        wt, x = state[2], state[3]
        kinds = self._kinds
        atoms = np.empty((wt.shape[0], len(kinds), 3))
        if self._joint_atoms.size:
            atoms[:, self._joint_slots] = wt[:, self._joint_atoms]
        if self._vertex_slots.size:
            # atoms[f, a, c] = sum_k blend[a, k] x[f, a, k, c] over the vertex targets
            atoms[:, self._vertex_slots] = np.einsum(
                "ak,fakc->fac", self.targets.blend[self._vertex_rows],
                x[:, self._vertex_rows])
        return atoms + transl[:, None, :]

    def keypoints(self, pose: np.ndarray, transl: np.ndarray) -> np.ndarray:
        """pose (F, J, 3), transl (F, 3) -> keypoints (F, K, 3)."""
        fast = compiled.kernels(self)
        if fast is not None:
            return fast.keypoints(pose, transl)
        state = _influence_points(pose, self.skeleton, self.targets)
        return self.matrix @ self._atoms(state, transl)

    def joints(self, pose: np.ndarray, transl: np.ndarray) -> np.ndarray:
        """World joint positions (F, J, 3)."""
        return _influence_points(pose, self.skeleton, self.targets)[2] + transl[:, None, :]

    def linearised(self, pose: np.ndarray, transl: np.ndarray, *, joints: bool = False):
        """Keypoints (F, K, 3) and their Jacobian (F, K, 3, M) in the unknowns ``z[columns]`` of
        ``z = [r, t]`` (the moving joints' rotations and the translation, M of 3 J + 3); with
        ``joints`` also the world joints (F, J, 3) and their Jacobian (F, J, 3, M)."""
        state = _influence_points(pose, self.skeleton, self.targets, jacobian=True)
        f = pose.shape[0]
        m = len(self.columns)
        jj = _joint_jacobian(pose, state, self.skeleton, self.moving)  # (F, J, 3, M)
        jac = np.empty((f, len(self._kinds), 3, m))
        if self._joint_atoms.size:
            jac[:, self._joint_slots] = jj[:, self._joint_atoms]
        if self._vertex_slots.size:
            vt = self._vertex_targets
            sub = (state[0], state[1], state[2], state[3][:, self._vertex_rows], state[4])
            jv = _jacobian(pose, sub, self.skeleton, vt)  # (F, Av, 3, J, 3)
            jac[:, self._vertex_slots, :, :-3] = jv[:, :, :, self.moving].reshape(f, -1, 3, m - 3)
            jac[:, self._vertex_slots, :, -3:] = np.eye(3)
        points = self.matrix @ self._atoms(state, transl)
        if self._selection is not None:
            out = jac[:, self._selection]
        else:
            # out[f, k, c, m] = sum_a matrix[k, a] jac[f, a, c, m]
            out = np.einsum("ka,fa...->fk...", self.matrix, jac)
        if not joints:
            return points, out
        return points, out, state[2] + transl[:, None, :], jj

    def shape_jacobian(self, pose: np.ndarray, transl: np.ndarray) -> np.ndarray:
        """``d keypoints / d betas`` (F, K, 3, S) for the fixed rotations ``pose``: exact, as the
        keypoints are linear in the betas for fixed rotations. With ``D`` the folded regressor's
        directions, a joint moves by ``dT_j = dT_parent + Rw_parent (D_j - D_parent)`` (the
        root by ``D_root``), a skinned vertex by ``sum_k w_k (Rw_k (S_v - D_k) + dT_k)`` with
        ``S_v`` its shape directions."""
        fast = compiled.kernels(self)
        if fast is not None:
            return fast.keypoints(pose, transl, shape=True)[1]
        model, sk = self.model, self.skeleton
        state = _influence_points(pose, sk, self.targets)
        wr = state[1]
        f, n = pose.shape[:2]
        s = len(self.betas)
        dirs = np.asarray(model.J_shapedirs, dtype=np.float64)[:, :, :s]  # (J, 3, S)
        dt = np.zeros((f, n, 3, s))
        for level in sk.levels:
            for j in level.tolist():
                p = int(sk.parents[j])
                if p < 0:
                    dt[:, j] = dirs[j]
                else:
                    # dt[f, j] = dt[f, p] + Rw[f, p] (D_j - D_p)
                    dt[:, j] = dt[:, p] + wr[:, p] @ (dirs[j] - dirs[p])
        atoms = np.zeros((f, len(self._kinds), 3, s))
        if self._joint_atoms.size:
            atoms[:, self._joint_slots] = dt[:, self._joint_atoms]
        if self._vertex_slots.size:
            vt = self._vertex_targets
            sdirs = np.asarray(model.shapedirs, dtype=np.float64)[:, :, :s]
            vids = np.array([i for kind, i in self.kmap.atoms if kind == "vertex"])
            # per influence: w (Rw_k (S_v - D_k) + dT_k)
            rel = sdirs[vids][:, None] - dirs[vt.joints]  # (Av, Kv, 3, S)
            moved = np.einsum("fakcd,akds->fakcs", wr[:, vt.joints], rel) + dt[:, vt.joints]
            atoms[:, self._vertex_slots] = np.einsum("ak,fakcs->facs", vt.blend, moved)
        # out[f, k, c, s] = sum_a matrix[k, a] atoms[f, a, c, s]
        return np.einsum("ka,facs->fkcs", self.matrix, atoms)


def _shaped(model, betas: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Shaped rest vertices (V, 3) and joints (J, 3) in float64 (shape blend shapes and the
    folded regressor, the same as :meth:`posecli.BodyModel.shape`)."""
    dirs = np.asarray(model.shapedirs, dtype=np.float64)
    jdirs = np.asarray(model.J_shapedirs, dtype=np.float64)
    v = np.asarray(model.v_template, dtype=np.float64) + dirs[:, :, :len(betas)] @ betas
    j = np.asarray(model.J_template, dtype=np.float64) + jdirs[:, :, :len(betas)] @ betas
    return v, j


def _atom_targets(model, kmap: KeypointMap, v_shaped: np.ndarray, rest: np.ndarray) -> Targets:
    """One effector per atom: a joint (one influence) or a skinned vertex with its pose
    correctives (as :mod:`posecli.ik.spec` builds vertex targets)."""
    return effectors([(kind, i, np.zeros(3), 1.0) for kind, i in kmap.atoms], model, v_shaped,
                     rest)


def _joint_jacobian(pose, state, skeleton, moving) -> np.ndarray:
    """``d (world joint j) / d z`` (F, J, 3, 3 M + 3) in the rotations of the joints ``moving``
    (M, ascending) and the translation: joint j moves with the rotation of each of its proper
    ancestors a as ``[t_a - x_j]x w_a`` (see :func:`posecli.ik.core.effector_jacobian`), and with
    the translation; evaluated for the (joint, moving ancestor) pairs only."""
    rot, wr, wt, x, jl = state
    f, n = pose.shape[:2]
    slot = np.full(n, -1)
    slot[moving] = np.arange(len(moving))
    pj, pa = _pairs(skeleton)
    keep = slot[pa] >= 0
    pj, pa = pj[keep], pa[keep]
    lever = wt[:, pa] - wt[:, pj]  # (F, P, 3): t_a - x_j
    parent_r = np.where((skeleton.parents < 0)[:, None, None], np.eye(3),
                        wr[:, np.maximum(skeleton.parents, 0)])
    axes = (parent_r @ jl)[:, pa]  # (F, P, 3, 3): world angular step per unit of r_a
    lx, ly, lz = lever[..., 0, None], lever[..., 1, None], lever[..., 2, None]
    # rows of [lever]x axes: (ly a_z - lz a_y, lz a_x - lx a_z, lx a_y - ly a_x)
    block = np.stack([ly * axes[..., 2, :] - lz * axes[..., 1, :],
                      lz * axes[..., 0, :] - lx * axes[..., 2, :],
                      lx * axes[..., 1, :] - ly * axes[..., 0, :]], axis=2)  # (F, P, 3, 3)
    # jac[f, j, c, slot a, b] = block[f, p, c, b] for the pair p = (j, a); slot M is the
    # translation
    m = len(moving)
    jac = np.zeros((f, n, 3, m + 1, 3))
    jac.transpose(1, 3, 0, 2, 4)[pj, slot[pa]] = block.transpose(1, 0, 2, 3)
    jac[:, :, :, m, :] = np.eye(3)
    return jac.reshape(f, n, 3, 3 * m + 3)


def _pairs(skeleton) -> tuple[np.ndarray, np.ndarray]:
    """Every (joint, proper ancestor) pair of the tree, as two index arrays."""
    anc = skeleton.ancestors.copy()
    np.fill_diagonal(anc, False)
    return np.nonzero(anc)
