"""The two IK solvers behind :func:`posecli.ik.solve`: Levenberg-Marquardt and cyclic coordinate
descent. Both take a starting pose already clipped into the limits and return the final pose
``(J, 3)`` and the number of iterations used; conventions are those of :mod:`posecli.ik.core`."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from posecli.ik.core import (
    Coordinates,
    IKOptions,
    Skeleton,
    Targets,
    _influence_points,
    _jacobian,
)
from posecli.ik.core import effector_positions as _positions
from posecli.kernels.rotations import matrix_to_rotvec, rotvec_to_matrix

__all__ = ["solve_ccd", "solve_lm"]

_MAX_DAMPING = 1e16
# A step that brings the targets closer by less than this fraction of the tolerance (weighted
# root of summed squares, metres) makes no progress that matters; three in a row end the solve.
_STALL = 1e-3


def solve_lm(skeleton: Skeleton, targets: Targets, start: np.ndarray, options: IKOptions,
             jacobian: Callable | None = None) -> tuple[np.ndarray, int]:
    """Levenberg-Marquardt over the axis-angle of every free joint at once.

    The unknowns are :class:`posecli.ik.core.Coordinates` ``x`` (each free joint's axis-angle
    in its limit frame, scaled by the root of its stiffness). Cost ``sum_t w_t |e_t -
    target_t|^2 + mu |x - x_start|^2`` with the analytic Jacobian; the damping ``lambda |s|^2``
    follows the gain ratio (Nielsen's rule); ``mu`` decays after each accepted step. Both act
    in ``x``, so both weigh each joint by its stiffness. Limits: components at a bound whose
    gradient points outwards are held for the step (active set), the rest are solved for and
    the result is clipped into the box.

    jacobian : None for the analytic one, or ``(pose, skeleton, targets) -> (T, 3, J, 3)``
    (a benchmark swaps in finite differences). It is evaluated only at accepted poses.
    """
    coords = Coordinates.of(skeleton)
    if coords.free.size == 0 or len(targets.positions) == 0:
        return start, 0
    lo, hi = coords.lower, coords.upper
    sqrt_w = np.sqrt(targets.weights)[:, None]

    def evaluate(pose):
        """Weighted residuals, distances and the forward state kept for the Jacobian."""
        state = _influence_points(pose, skeleton, targets, jacobian=True)
        diff = np.einsum("tk,tka->ta", targets.blend, state[3]) - targets.positions
        return (sqrt_w * diff).ravel(), np.linalg.norm(diff, axis=1), state

    def weighted_jacobian(pose, state):
        jac = (_jacobian(pose, state, skeleton, targets) if jacobian is None
               else jacobian(pose, skeleton, targets))
        return coords.jacobian(sqrt_w[:, :, None, None] * jac)

    pose = start.copy()
    anchor = coords.from_pose(start)
    x = anchor.copy()
    r, err, state = evaluate(pose)
    if np.all(err <= options.tolerance):
        return pose, 0
    jr = weighted_jacobian(pose, state)
    mu = options.regularization
    damping, nu, stalled = None, 2.0, 0
    iterations = 0
    while iterations < options.max_iterations:
        iterations += 1
        gradient = jr.T @ r + mu * (x - anchor)
        if damping is None:
            damping = 1e-3 * max(float(np.max(np.sum(jr * jr, axis=0))) + mu, 1e-12)
        held = ((x <= lo) & (gradient > 0)) | ((x >= hi) & (gradient < 0))
        keep = np.flatnonzero(~held)
        if keep.size == 0:
            break  # every component is pressed against a limit
        step = np.zeros_like(x)
        step[keep] = _damped_step(jr[:, keep], gradient[keep], mu + damping)
        x_new = np.clip(x + step, lo, hi)
        step = x_new - x
        # Gauss-Newton model of the cost: F + 2 g.s + |J s|^2 + mu |s|^2.
        js = jr @ step
        predicted = -(2.0 * gradient @ step + js @ js + mu * step @ step)
        trial = coords.to_pose(x_new, pose)
        r_new, err_new, state = evaluate(trial)
        cost = r @ r + mu * np.sum((x - anchor) ** 2)
        actual = cost - (r_new @ r_new + mu * np.sum((x_new - anchor) ** 2))
        if predicted > 0 and actual > 0:
            rho = actual / predicted
            damping *= max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3)
            nu = 2.0
            mu *= options.regularization_decay
            gain = np.sqrt(r @ r) - np.sqrt(r_new @ r_new)
            pose, x, r, err = trial, x_new, r_new, err_new
            if np.all(err <= options.tolerance):
                break
            # (a step the fading pull towards the start pays for may move targets away: that
            # is progress of another kind, not a stall)
            stalled = stalled + 1 if abs(gain) <= _STALL * options.tolerance else 0
            if stalled >= 3 or _stationary(coords, step, x):
                break  # stationary: the closest reachable pose (for these limits)
            jr = weighted_jacobian(pose, state)
        else:
            damping *= nu
            nu *= 2.0
            if damping > _MAX_DAMPING:
                break  # no step lowers the cost any more
    return pose, iterations


def _stationary(coords: Coordinates, step: np.ndarray, x: np.ndarray) -> bool:
    """Whether a step turns no joint by more than 1e-12 of its angle (in radians, not in the
    stiffness-scaled coordinates, where a soft joint's turn looks small)."""
    per_joint = (step.reshape(-1, 3) / coords.scale[:, None], x.reshape(-1, 3) /
                 coords.scale[:, None])
    return bool(np.linalg.norm(per_joint[0]) <= 1e-12 * (1.0 + np.linalg.norm(per_joint[1])))


def _damped_step(jr: np.ndarray, gradient: np.ndarray, c: float) -> np.ndarray:
    """``-(J^T J + c I)^-1 g``. With fewer residuals than parameters (4 targets: 12 rows, 72
    columns on SMPL) the same vector comes from a system in residual space, by the identity
    ``(J^T J + c I)^-1 = (I - J^T (J J^T + c I)^-1 J) / c``.

    jr : (R, N) float;  gradient : (N,) float;  c > 0  ->  (N,) float
    """
    rows, cols = jr.shape
    if rows < cols:
        small = jr @ jr.T
        small[np.diag_indices(rows)] += c
        return -(gradient - jr.T @ np.linalg.solve(small, jr @ gradient)) / c
    big = jr.T @ jr
    big[np.diag_indices(cols)] += c
    return -np.linalg.solve(big, gradient)


def solve_ccd(skeleton: Skeleton, targets: Targets, start: np.ndarray,
              options: IKOptions) -> tuple[np.ndarray, int]:
    """Cyclic coordinate descent: each sweep visits the free joints that move some effector,
    deepest first, and turns each about its own position so the effectors it moves come onto
    the lines from it to their targets (for several targets, the weighted least-squares rotation
    of the moved parts; for one, the smallest rotation). Limits clip each joint's new axis-angle
    (in its limit frame). Stiffness plays no part: each step is one joint's best turn.
    """
    pose = start.copy()
    moves = skeleton.ancestors[targets.joints] & (targets.blend[:, :, None] > 0)  # (T, K, J)
    relevant = np.flatnonzero(skeleton.free & moves.any(axis=(0, 1)))
    order = relevant[np.argsort(-skeleton.depth[relevant], kind="stable")]
    limited = np.any(np.isfinite(skeleton.lower) | np.isfinite(skeleton.upper), axis=1)
    steps = [_CcdJoint(j, moves[:, :, j], targets, bool(limited[j])) for j in order]

    def cost_of(p):
        err = np.linalg.norm(_positions(p, skeleton, targets) - targets.positions, axis=1)
        return err, float(targets.weights @ err ** 2)

    err, cost = cost_of(pose)
    sweep, stretch, stalled = 0, 1.0, 0
    while sweep < options.max_iterations and not np.all(err <= options.tolerance):
        sweep += 1
        before = pose.copy()
        rot, wr, wt, x = _influence_points(pose, skeleton, targets)
        for step in steps:
            step.turn(pose, rot, wr, wt, x, skeleton, targets)
        # Unlimited joints were turned as matrices; read their axis-angle back once a sweep.
        pose[relevant] = np.where(limited[relevant, None], pose[relevant],
                                  matrix_to_rotvec(rot[relevant]))
        previous = cost
        err, cost = cost_of(pose)
        if options.ccd_extrapolation and not np.all(err <= options.tolerance):
            # Near full reach CCD creeps along one direction sweep after sweep: try going
            # further along this sweep's change, growing the stretch while it pays.
            trial = skeleton.clip(pose + stretch * (pose - before))
            err_t, cost_t = cost_of(trial)
            if cost_t < cost:
                pose, err, cost = trial, err_t, cost_t
                stretch = min(2.0 * stretch, 1024.0)
            else:
                stretch = 1.0
        gain = np.sqrt(previous) - np.sqrt(cost)
        stalled = stalled + 1 if gain <= _STALL * options.tolerance else 0
        if stalled >= 3:
            break
    return pose, sweep


class _CcdJoint:
    """What one CCD step at joint j needs, gathered once per solve: the targets j moves and
    the skinning weight of their influences that turn with j."""

    def __init__(self, j: int, moved: np.ndarray, targets: Targets, limited: bool) -> None:
        self.j, self.limited = j, limited
        self.moved = moved  # (T, K) bool: influence k of target t is in j's subtree
        self.use = np.flatnonzero(moved.any(axis=1))
        self.blend = targets.blend[self.use]
        self.share = (targets.blend * moved)[self.use]
        self.share_sum = self.share.sum(axis=1)[:, None]
        self.goal = targets.positions[self.use]
        self.weights = targets.weights[self.use]

    def turn(self, pose, rot, wr, wt, x, skeleton: Skeleton, targets: Targets) -> None:
        """Turn joint j, updating ``pose`` (limited joints), ``rot`` and the moved influence
        points ``x`` in place. Joints shallower than j and other branches keep their world
        frames, so ``wr``, ``wt`` stay valid for the rest of a deepest-first sweep."""
        j = self.j
        centre = wt[j]
        xs = x[self.use]
        # e[t, a] = sum_k blend[t, k] xs[t, k, a]; turning[t, a] likewise with the moved share.
        e = np.einsum("tk,tka->ta", self.blend, xs)
        turning = np.einsum("tk,tka->ta", self.share, xs)
        # u: the part of each effector that turns with j, about j; v: where it should go.
        u = turning - self.share_sum * centre
        v = self.goal - e + u
        q = best_rotation(u, v, self.weights)
        if q is None:
            return
        p = skeleton.parents[j]
        parent_r = wr[p] if p >= 0 else np.eye(3)
        local = parent_r.T @ q @ parent_r @ rot[j]
        if self.limited:
            frame = skeleton.frames[j]
            r_new = frame @ np.clip(frame.T @ matrix_to_rotvec(local), skeleton.lower[j],
                                    skeleton.upper[j])
            local = rotvec_to_matrix(r_new)
            pose[j] = r_new
            q = parent_r @ local @ rot[j].T @ parent_r.T  # the world turn actually taken
        rot[j] = local
        x[self.moved] = centre + (x[self.moved] - centre) @ q.T


def best_rotation(u: np.ndarray, v: np.ndarray, w: np.ndarray) -> np.ndarray | None:
    """Rotation R maximising ``sum_i w_i v_i . R u_i`` (weighted Kabsch); for one direction pair
    (or collinear ones) the smallest rotation taking u's direction to v's. None when no pair has
    both vectors non-zero.

    u, v : (N, 3) float;  w : (N,) float > 0  ->  (3, 3) float or None
    """
    scale = np.linalg.norm(u, axis=1) * np.linalg.norm(v, axis=1)
    ok = scale > 1e-24
    if not np.any(ok):
        return None
    if len(u) == 1:
        return _smallest_rotation(u[0] / np.linalg.norm(u[0]), v[0] / np.linalg.norm(v[0]))
    # h[a, b] = sum_i w_i u_i[a] v_i[b]
    h = np.einsum("i,ia,ib->ab", w[ok], u[ok], v[ok])
    left, sing, right_t = np.linalg.svd(h)
    if sing[1] > 1e-9 * sing[0]:
        d = np.sign(np.linalg.det(right_t.T @ left.T)) or 1.0
        return right_t.T @ np.diag([1.0, 1.0, d]) @ left.T
    return _smallest_rotation(left[:, 0], right_t[0])


def _smallest_rotation(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rotation by the smallest angle taking unit vector a to unit vector b."""
    ax, ay, az = a.tolist()
    bx, by, bz = b.tolist()
    kx, ky, kz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx  # k = a x b
    c = ax * bx + ay * by + az * bz
    if c > -0.99:
        # Rodrigues with k = sin(t) n: R = I + [k]x + [k]x^2 / (1 + cos t), where
        # [k]x^2 = k k^T - |k|^2 I; plain floats, as numpy's overhead dominates at 3x3.
        f = 1.0 / (1.0 + c)
        kk = kx * kx + ky * ky + kz * kz
        return np.array([
            [1.0 + f * (kx * kx - kk), -kz + f * kx * ky, ky + f * kx * kz],
            [kz + f * ky * kx, 1.0 + f * (ky * ky - kk), -kx + f * ky * kz],
            [-ky + f * kz * kx, kx + f * kz * ky, 1.0 + f * (kz * kz - kk)],
        ])
    axis = np.array([kx, ky, kz])
    s = float(np.linalg.norm(axis))
    angle = np.arctan2(s, c)
    if s < 1e-12:  # opposite: a half turn about any axis perpendicular to a
        helper = np.array([1.0, 0.0, 0.0]) if abs(ax) < 0.9 else np.array([0.0, 1.0, 0.0])
        axis = np.cross(a, helper)
        s = float(np.linalg.norm(axis))
    return rotvec_to_matrix(axis / s * angle)
