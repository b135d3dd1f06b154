"""Inverse kinematics: joint rotations that put joints or skinned mesh points at target positions.

Conventions (all arrays float64, metres and radians):

- The unknowns are the joints' axis-angle rotations ``pose (J, 3)`` relative to their parents,
  the parameters :meth:`posecli.BodyModel.forward` takes. Joints not in ``free`` keep their
  starting rotation. Target positions are in the model frame: world positions minus ``transl``.
- Limits bound each component of a joint's axis-angle vector along the three axes of a fixed
  limit frame ``B_j`` (orthonormal columns in the parent frame; the identity unless a limits
  table sets one): ``lower[j] <= B_j^T pose[j] <= upper[j]`` with ``-inf`` / ``inf`` for none.
  As ``B_j^T r_j`` is a linear change of the solver's own parameters, the box is exact to
  enforce (the LM step clips onto it and an active-set rule keeps bound components out of the
  step; no Euler order or gimbal lock), and a hinge about one axis of the limit frame (SMPL's
  knees about the parent's x; an A-posed elbow about the axis normal to its two bones) is
  exactly one component in a range with the others near zero. For large rotations about several
  axes at once the components are not independent anatomical angles: the box is a practical
  envelope, not a joint-coupling model.
- Stiffness ``s_j > 0`` (1 for all by default) weighs joint j's share of the motion in LM: the
  solver works in the scaled parameters ``y_j = sqrt(s_j) B_j^T r_j``, so its damping and its
  pull towards the start cost ``s_j |r_j - r_j,start|^2`` and each step is the stiffness-weighted
  least-norm step: a joint of stiffness 10 turns about a tenth as far as one of stiffness 1 with
  the same lever arm, where either could do the work. The Jacobian in those parameters is the
  exact analytic one times ``B_j / sqrt(s_j)`` (see :class:`Coordinates`).
- An effector is a skinned point ``e = sum_k w_k (Rw_{j_k} (p + C f(R) - J_{j_k}) + t_{j_k})``
  over K influences (world rotation ``Rw``, position ``t``, rest joints ``J``, pose feature
  ``f(R)``, corrective directions ``C``). A joint target is the point ``p = J_j`` with the single
  influence ``j``; a vertex target is the shaped vertex with its skinning weights and pose
  correctives, so its position here equals the model's forward pass exactly.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from posecli.errors import PosecliError
from posecli.kernels.blendshapes import pose_feature
from posecli.kernels.kinematics import forward_kinematics
from posecli.kernels.rotations import _sinc_and_cosc

__all__ = [
    "Coordinates", "IKOptions", "IKResult", "Skeleton", "Targets", "effector_jacobian",
    "effector_positions", "left_jacobian",
]

SOLVERS = ("lm", "ccd")


@dataclass(frozen=True, eq=False)
class Skeleton:
    """The body the solver moves.

    parents : (J,) int, -1 for the root
    levels : from :func:`posecli.kernels.kinematics.tree_levels`
    rest_joints : (J, 3) float, shaped rest joints, metres
    free : (J,) bool, joints that may rotate;  lower, upper : (J, 3) float, axis-angle bounds
    (radians, along the limit frame's axes, +-inf for none)
    frames : (J, 3, 3) float, limit frames (orthonormal columns in the parent frame, det 1);
    None for the identity;  stiffness : (J,) float > 0, None for all 1
    """

    parents: np.ndarray
    levels: tuple[np.ndarray, ...]
    rest_joints: np.ndarray
    free: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    frames: np.ndarray | None = None
    stiffness: np.ndarray | None = None
    # ancestors[k, j]: j is k or one of k's ancestors; depth[j]: level of joint j.
    ancestors: np.ndarray = field(init=False, repr=False)
    depth: np.ndarray = field(init=False, repr=False)
    framed: np.ndarray = field(init=False, repr=False)  # (J,) bool: frame not the identity

    def __post_init__(self) -> None:
        n = len(self.parents)
        if self.frames is None:
            object.__setattr__(self, "frames", np.broadcast_to(np.eye(3), (n, 3, 3)))
        if self.stiffness is None:
            object.__setattr__(self, "stiffness", np.ones(n))
        stiffness = np.asarray(self.stiffness, dtype=np.float64)
        if stiffness.shape != (n,) or not np.all(np.isfinite(stiffness) & (stiffness > 0)):
            shown = (f"shape {stiffness.shape}" if stiffness.shape != (n,) else
                     f"{stiffness[~(np.isfinite(stiffness) & (stiffness > 0))][0]!r}")
            raise PosecliError(f"stiffness: expected {n} finite numbers > 0, found {shown}")
        object.__setattr__(self, "stiffness", stiffness)
        frames = np.asarray(self.frames, dtype=np.float64)
        object.__setattr__(self, "frames", frames)
        object.__setattr__(self, "framed", ~np.all(frames == np.eye(3), axis=(1, 2)))
        anc = np.eye(n, dtype=bool)
        depth = np.zeros(n, dtype=np.int64)
        for d, idx in enumerate(self.levels[1:], start=1):
            anc[idx] |= anc[self.parents[idx]]
            depth[idx] = d
        object.__setattr__(self, "ancestors", anc)
        object.__setattr__(self, "depth", depth)

    @classmethod
    def unlimited(cls, parents: np.ndarray, levels: tuple[np.ndarray, ...],
                  rest_joints: np.ndarray) -> Skeleton:
        """Every joint free, no limits."""
        n = len(parents)
        return cls(np.asarray(parents), levels, np.asarray(rest_joints, dtype=np.float64),
                   np.ones(n, dtype=bool), np.full((n, 3), -np.inf), np.full((n, 3), np.inf))

    def clip(self, pose: np.ndarray) -> np.ndarray:
        """``pose (J, 3)`` with free joints clipped into the limits (in their limit frames)."""
        clipped = np.clip(pose, self.lower, self.upper)
        if np.any(self.framed):
            f = np.flatnonzero(self.framed)
            # c[f, a] = sum_b B[f, b, a] r[f, b];  r[f, b] = sum_a B[f, b, a] clip(c)[f, a]
            c = np.einsum("fba,fb->fa", self.frames[f], pose[f])
            clipped[f] = np.einsum("fba,fa->fb", self.frames[f],
                                   np.clip(c, self.lower[f], self.upper[f]))
        return np.where(self.free[:, None], clipped, pose)

    def components(self, pose: np.ndarray) -> np.ndarray:
        """The limited components ``B_j^T r_j``: pose (..., J, 3) -> (..., J, 3)"""
        # c[..., j, a] = sum_b B[j, b, a] r[..., j, b]
        return np.einsum("jba,...jb->...ja", self.frames, pose)


MIN_STIFFNESS = 1e-6  # the least stiffness the LM solver tells apart from a free joint


@dataclass(frozen=True, eq=False)
class Coordinates:
    """The LM solver's unknowns: for the free joints f, ``y_f = sqrt(s_f) B_f^T r_f`` flattened
    (F free joints -> 3F values, ``s_f`` at least :data:`MIN_STIFFNESS`), with the limits'
    box in the same coordinates.

    free : (F,) joint indices;  frames : (F, 3, 3);  scale : (F,) ``sqrt(s_f)``
    lower, upper : (3F,) bounds of y
    """

    free: np.ndarray
    frames: np.ndarray
    scale: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    plain: bool  # identity frames and unit stiffness: y is the free joints' pose itself

    @classmethod
    def of(cls, skeleton: Skeleton) -> Coordinates:
        free = np.flatnonzero(skeleton.free)
        frames = skeleton.frames[free]
        # a stiffness below MIN_STIFFNESS is a free joint, not a column a trillion times the
        # others (which leaves the normal equations no digits for the other joints)
        scale = np.sqrt(np.maximum(skeleton.stiffness[free], MIN_STIFFNESS))
        plain = not np.any(skeleton.framed[free]) and bool(np.all(scale == 1.0))
        return cls(free, frames, scale, (skeleton.lower[free] * scale[:, None]).ravel(),
                   (skeleton.upper[free] * scale[:, None]).ravel(), plain)

    def from_pose(self, pose: np.ndarray) -> np.ndarray:
        """pose (J, 3) -> y (3F,)"""
        if self.plain:
            return pose[self.free].ravel()
        # y[f, a] = scale[f] sum_b B[f, b, a] r[f, b]
        return (self.scale[:, None] * np.einsum("fba,fb->fa", self.frames,
                                                pose[self.free])).ravel()

    def to_pose(self, y: np.ndarray, pose: np.ndarray) -> np.ndarray:
        """A copy of ``pose (J, 3)`` with the free joints set from ``y (3F,)``."""
        out = pose.copy()
        c = y.reshape(-1, 3)
        # r[f, b] = sum_a B[f, b, a] y[f, a] / scale[f]
        out[self.free] = c if self.plain else np.einsum("fba,fa->fb", self.frames,
                                                        c / self.scale[:, None])
        return out

    def jacobian(self, jac: np.ndarray) -> np.ndarray:
        """Pose Jacobian ``(T, 3, J, 3)`` -> ``d e / d y`` as ``(3T, 3F)``."""
        sub = jac[:, :, self.free, :]
        if not self.plain:
            # d[t, c, f, a] = sum_b jac[t, c, f, b] B[f, b, a] / scale[f]
            sub = np.einsum("tcfb,fba->tcfa", sub, self.frames / self.scale[:, None, None])
        return sub.reshape(-1, self.free.size * 3)


@dataclass(frozen=True, eq=False)
class Targets:
    """T target positions and the effector that should reach each.

    positions : (T, 3) float, model frame, metres;  weights : (T,) float > 0
    joints : (T, K) int influences;  blend : (T, K) float, skinning weights (padding has 0)
    points : (T, 3) float, rest point (shaped);  correctives : (T, 3, P) float, P = 0 for none
    """

    positions: np.ndarray
    weights: np.ndarray
    joints: np.ndarray
    blend: np.ndarray
    points: np.ndarray
    correctives: np.ndarray

    @classmethod
    def at_joints(cls, joints: Sequence[int], positions: np.ndarray, rest_joints: np.ndarray,
                  weights: Sequence[float] | None = None) -> Targets:
        """Targets for joints ``joints (T,)`` of a skeleton with ``rest_joints (J, 3)``."""
        idx = np.asarray(joints, dtype=np.int64)
        t = len(idx)
        w = np.ones(t) if weights is None else np.asarray(weights, dtype=np.float64)
        return cls(np.asarray(positions, dtype=np.float64).reshape(t, 3), w, idx[:, None],
                   np.ones((t, 1)), np.asarray(rest_joints, dtype=np.float64)[idx],
                   np.zeros((t, 3, 0)))

    def moved_to(self, positions: np.ndarray) -> Targets:
        """The same effectors with new target positions ``(T, 3)``."""
        return replace(self, positions=np.asarray(positions, dtype=np.float64))


@dataclass(frozen=True)
class IKOptions:
    """solver: "lm" or "ccd"; max_iterations: LM trial steps or CCD sweeps; tolerance: metres,
    per target; regularization: weight (m^2 per rad^2) of ``|pose - start|^2`` in the LM cost,
    multiplied by ``regularization_decay`` after every accepted step, so the pull towards the
    start shapes the early steps and fades to let reachable targets be met to tolerance."""

    solver: str = "lm"
    max_iterations: int = 100
    tolerance: float = 1e-4
    regularization: float = 1e-3
    regularization_decay: float = 0.5
    ccd_extrapolation: bool = True

    def __post_init__(self) -> None:
        if self.solver not in SOLVERS:
            raise PosecliError(f"solver: expected one of {', '.join(SOLVERS)}, found "
                               f"{self.solver!r}")
        if self.max_iterations < 0 or not self.tolerance > 0 or not self.regularization >= 0 \
                or not 0 < self.regularization_decay <= 1:
            raise PosecliError(f"IK options out of range: {self}")


@dataclass(frozen=True)
class IKResult:
    """pose : (J, 3) axis-angle, radians;  positions : (T, 3) effector positions reached;
    errors : (T,) distances to the targets, metres, from a full forward evaluation"""

    pose: np.ndarray
    positions: np.ndarray
    errors: np.ndarray
    iterations: int
    converged: bool
    seconds: float
    solver: str


def _skew(v: np.ndarray) -> np.ndarray:
    """``[v]x`` like :func:`posecli.kernels.rotations.skew`, filled in place (faster on small
    arrays)."""
    out = np.zeros(v.shape + (3,), dtype=v.dtype)
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    out[..., 0, 1], out[..., 0, 2], out[..., 1, 2] = -z, y, -x
    out[..., 1, 0], out[..., 2, 0], out[..., 2, 1] = z, -y, x
    return out


def _rodrigues(rotvec: np.ndarray, *, jacobian: bool = False):
    """Rotation matrices by Rodrigues' formula ``I + a [r]x + b [r]x^2`` (the same rotations as
    :func:`posecli.kernels.rotations.rotvec_to_matrix` to rounding: the forward pass computes its
    own, in its fixed order), and with ``jacobian`` also :func:`left_jacobian`, sharing ``[r]x``
    and its square. rotvec : (..., 3)  ->  R (..., 3, 3)[, J_l (..., 3, 3)]"""
    t = np.linalg.norm(rotvec, axis=-1)
    a, b = _sinc_and_cosc(t)
    k = _skew(rotvec)
    kk = k @ k
    eye = np.eye(3)
    rot = eye + a[..., None, None] * k + b[..., None, None] * kk
    if not jacobian:
        return rot
    small = t < 1e-4
    s = np.where(small, 1.0, t)
    t2 = t * t
    # (t - sin t) / t^3 and its series 1/6 - t^2/120 + t^4/5040.
    c = np.where(small, 1.0 / 6.0 - t2 / 120.0 + t2 * t2 / 5040.0, (s - np.sin(s)) / (s ** 3))
    return rot, eye + b[..., None, None] * k + c[..., None, None] * kk


def left_jacobian(rotvec: np.ndarray) -> np.ndarray:
    """Left Jacobian of SO(3): ``exp([r + d]x) = exp([J_l(r) d]x) exp([r]x)`` to first order.

    ``J_l = I + (1 - cos t)/t^2 [r]x + (t - sin t)/t^3 [r]x^2``, with series below 1e-4 rad.
    rotvec : (..., 3) float, radians  ->  (..., 3, 3) float
    """
    return _rodrigues(np.asarray(rotvec, dtype=np.float64), jacobian=True)[1]


def _influence_points(pose, skeleton, targets, jacobian=False):
    """Rotations, world frames and each influence's transformed point ``x (..., T, K, 3)``
    (and with ``jacobian`` the left Jacobians ``(..., J, 3, 3)`` as a fifth item)."""
    rot = _rodrigues(pose, jacobian=jacobian)
    if jacobian:
        rot, jl = rot
    wr, wt = forward_kinematics(rot, skeleton.rest_joints, skeleton.parents, skeleton.levels)
    p = targets.points
    if targets.correctives.shape[-1]:
        # p[..., t, c] = points[t, c] + sum_q correctives[t, c, q] feature[..., q]
        p = p + np.einsum("tcq,...q->...tc", targets.correctives, pose_feature(rot))
    offset = p[..., :, None, :] - skeleton.rest_joints[targets.joints]
    # x[..., t, k, a] = sum_b Rw[..., j_tk, a, b] offset[..., t, k, b] + t[..., j_tk, a]
    x = np.einsum("...tkab,...tkb->...tka", wr[..., targets.joints, :, :], offset)
    x += wt[..., targets.joints, :]
    return (rot, wr, wt, x, jl) if jacobian else (rot, wr, wt, x)


def effector_positions(pose: np.ndarray, skeleton: Skeleton, targets: Targets) -> np.ndarray:
    """Exact effector positions (pose correctives included).

    pose : (..., J, 3) axis-angle, radians  ->  (..., T, 3) float, model frame, metres
    """
    x = _influence_points(np.asarray(pose, dtype=np.float64), skeleton, targets)[3]
    # e[..., t, a] = sum_k blend[t, k] x[..., t, k, a]
    return np.einsum("tk,...tka->...ta", targets.blend, x)


def effector_jacobian(pose: np.ndarray, skeleton: Skeleton,
                      targets: Targets) -> tuple[np.ndarray, np.ndarray]:
    """Effector positions and their analytic derivatives with respect to the axis-angle pose.

    Perturbing ``r_j`` by ``d`` turns joint j's subtree about ``t_j`` by the world angular step
    ``w = Rw_parent(j) J_l(r_j) d``, so a point x of the subtree moves by ``[t_j - x]x w``. A
    skinned point sums that over its influences in the subtree; its pose correctives add
    ``B C df/dr_j`` with ``B = sum_k w_k Rw_{j_k}`` and ``dR_j/dd_a = [J_l(r_j) e_a]x R_j``.

    pose : (..., J, 3) axis-angle, radians
    -> (positions (..., T, 3), jacobian (..., T, 3, J, 3) with ``[..., t, a, j, b] =
    d e_{t,a} / d r_{j,b}``, metres per radian)
    """
    pose = np.asarray(pose, dtype=np.float64)
    state = _influence_points(pose, skeleton, targets, jacobian=True)
    # e[..., t, a] = sum_k blend[t, k] x[..., t, k, a]
    e = np.einsum("tk,...tka->...ta", targets.blend, state[3])
    return e, _jacobian(pose, state, skeleton, targets)


def _jacobian(pose, state, skeleton, targets):
    """The Jacobian of :func:`effector_jacobian` from the forward state of ``pose``."""
    rot, wr, wt, x, jl = state
    # moved[t, k, j] = blend[t, k] when influence j_tk is in joint j's subtree
    moved = targets.blend[:, :, None] * skeleton.ancestors[targets.joints]
    share = moved.sum(axis=1)  # (T, J)
    # lever[..., t, j, a] = share[t, j] t[..., j, a] - sum_k moved[t, k, j] x[..., t, k, a]
    lever = share[:, :, None] * wt[..., None, :, :] - np.einsum("tkj,...tka->...tja", moved, x)
    parent_r = np.where((skeleton.parents < 0)[:, None, None], np.eye(3),
                        wr[..., np.maximum(skeleton.parents, 0), :, :])
    axes = parent_r @ jl  # (..., J, 3, 3): world angular step per unit of r_j
    # jac[..., t, a, j, c] = sum_b [lever]x[..., t, j, a, b] axes[..., j, b, c]
    jac = np.swapaxes(_skew(lever) @ axes[..., None, :, :, :], -3, -2)
    n_corr = targets.correctives.shape[-1]
    if n_corr:
        n = pose.shape[-2]
        # dR[..., j, c, m, n] = sum_o skew(jl[..., :, c])[m, o] R_j[o, n]: derivative by r_{j,c}
        d_rot = _skew(np.swapaxes(jl, -1, -2)) @ rot[..., :, None, :, :]
        corr = targets.correctives.reshape(targets.correctives.shape[:2] + (n - 1, 3, 3))
        # dp[..., t, a, j, c] = sum_mn corr[t, a, j, m, n] dR[..., j + 1, c, m, n]
        dp = np.einsum("tajmn,...jcmn->...tajc", corr, d_rot[..., 1:, :, :, :])
        # blended[..., t, a, b] = sum_k blend[t, k] Rw[..., j_tk, a, b]
        blended = np.einsum("tk,...tkab->...tab", targets.blend, wr[..., targets.joints, :, :])
        # jac[..., t, a, j, c] += sum_b blended[..., t, a, b] dp[..., t, b, j, c]
        jac[..., 1:, :] += np.einsum("...tab,...tbjc->...tajc", blended, dp)
    return jac


