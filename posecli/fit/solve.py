"""Fitting a body to keypoints over time: shape, root, pose per frame, then the whole sequence.

The problem (float64, metres, radians; see :mod:`posecli.fit.problem` for the unknowns): for
frames ``t`` with keypoints ``y_tk`` of confidence ``c_tk`` (0 where missing),

    sum_tk c_tk rho(|x_k(z_t, beta) - y_tk|)                       data, robust
  + alpha sum_tj s_j |r_tj|^2  +  tau sum_tj (b_j . r_tj)^2          stiffness; twist about bones
  + kappa sum_tja (excess of B_j^T r_tj beyond [lower, upper])_a^2   human limits
  + lambda sum_t |p_{t-1} - 2 p_t + p_{t+1}|^2                      smoothness of all joints p

with ``rho(d) = d^2 sigma^2 / (sigma^2 + d^2)`` (Geman-McClure, ``sigma`` the robust scale). The
limits are the body's human ones (:mod:`posecli.ik.limits`, in their limit frames ``B_j``) as a
prior: a pose beyond them costs in proportion to how far, so keypoints that demand it (mocap
of a contortionist, a rig whose rest differs from the table's) still get it. The twist term
pulls the rotation about each single-child joint's bone (``b_j`` its rest direction) towards
rest, where keypoints cannot see it (a forearm's roll from elbow and wrist alone). Solved in
stages, each exact and batched over frames:

1. shape from bone lengths (``--shape fit``): Gauss-Newton on ``beta`` for the median lengths of
   the segments between observed joints, with a prior ``gamma |beta|^2``;
2. the root of every frame by a reweighted Procrustes (Kabsch) fit of the observed torso joints,
   then each joint in tree order turned to point its bones at its observed children;
3. Levenberg-Marquardt on every frame at once (a batch of independent systems in the rotations
   of the joints that move a keypoint, and the translation), iteratively reweighted for the
   robust cost: first at four times its scale, then frames whose keypoints lie far off start
   again from those keypoints' robust weights (graduated non-convexity: an outlier pulls a
   wide fit but cannot capture it); ``beta`` again by linear least squares for the fitted
   rotations (keypoints are linear in ``beta`` for fixed rotations), reweighted alike; then the
   frames at the robust scale. Where every keypoint is one joint of the body, this stage's
   frame-by-frame parts (the Levenberg-Marquardt, the frames' costs and their elimination from
   the joint step with the shape) run in compiled code, frame after frame, the same mathematics
   to rounding (:mod:`posecli.fit.compiled`);
4. with ``lambda > 0``, Gauss-Newton steps on the whole sequence at once: the smoothness term
   couples a frame to the two before and after, so the normal matrix is block-banded (5 blocks
   wide) and is solved as such, by a block Cholesky factorisation in time. Frames without any
   keypoint are filled by it (and by the priors), which turns sparse keyframes into motion.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from posecli.errors import PosecliError
from posecli.fit import compiled
from posecli.fit.layouts import KeypointMap
from posecli.fit.problem import Body
from posecli.kernels import parallel
from posecli.kernels.parallel import one_blas_thread
from posecli.kernels.rotations import matrix_to_rotvec, smallest_rotation
from posecli.motion.joint_maps import body_parts

__all__ = ["FitOptions", "FitResult", "fit", "fit_bytes"]

_TORSO = ("hips", "l_thigh", "r_thigh", "spine", "spine1", "chest", "neck", "l_clavicle",
          "r_clavicle", "l_upperarm", "r_upperarm")
# The smoothness weight is relative to the noise the keypoints show: lambda = smooth (noise /
# this)^2, so exact keypoints are met exactly and noisy ones are smoothed (see _noise).
_REFERENCE_NOISE = 0.02  # metres
_UNMEASURED_NOISE = 0.001  # metres: keyframes too sparse to show their noise
_RTOL, _ATOL = 1e-3, 1e-10  # a frame has converged when a step gains less (squared metres)
_SEQ_RTOL = 1e-2  # the sequence stage stops when a step gains less than this share
_WIDE_STEPS = 3  # steps of the first, wide pass: a start for the second, not a solve
_WINDOW_BYTES = 256 << 20  # the sequence stage's windows: their normal equations' bytes,
_CONTEXT, _CONTEXT_KEYS = 32, 3  # their context (frames, frames with keypoints) each side
_CHUNK = 128  # frames solved at once in stage 3 (bounds the Jacobians' memory)
_DAMPING = 1e-4  # the Levenberg-Marquardt damping a frame starts from


@dataclass(frozen=True)
class FitOptions:
    """shape: "fit" (from the keypoints) or "fixed" (``betas``, zeros if None);
    smooth: the smoothness weight at a keypoint noise of 2 cm; lambda is it times (noise /
    2 cm)^2, the noise measured from the keypoints (0: no smoothing);
    iterations: LM steps per stage;
    robust: sigma in metres (0: plain least squares);  stiffness: alpha (m^2 per rad^2);
    twist: tau;  shape_prior: gamma (m^2 per unit beta^2, per frame with keypoints: the
    prior keeps its weight against the data however long the sequence);  limits: kappa (m^2 per
    rad^2 of
    excess over the human limits; 0: none)"""

    shape: str = "fit"
    betas: np.ndarray | None = None
    smooth: float = 10.0
    iterations: int = 20
    robust: float = 0.15
    stiffness: float = 1e-6
    twist: float = 1e-4
    shape_prior: float = 1e-5
    limits: float = 1e-3

    def __post_init__(self) -> None:
        if self.shape not in ("fit", "fixed"):
            raise PosecliError(f"shape: expected fit or fixed, found {self.shape!r}")
        for name in ("smooth", "robust", "stiffness", "twist", "shape_prior", "limits"):
            value = getattr(self, name)
            if not (np.isfinite(value) and 0 <= value <= 1e12):
                raise PosecliError(f"{name}: expected a number from 0 to 1e12, found {value!r}")
        if not 0 <= self.iterations <= 10_000:
            raise PosecliError(f"iterations: expected 0 to 10000, found {self.iterations!r}")


@dataclass(frozen=True)
class FitResult:
    """pose (F, J, 3) axis-angle, radians;  transl (F, 3) metres;  betas (S,)
    fitted (F, K, 3) the body's keypoints;  errors (F, K) metres, NaN where missing"""

    pose: np.ndarray
    transl: np.ndarray
    betas: np.ndarray
    fitted: np.ndarray
    errors: np.ndarray
    seconds: float
    stages: dict = field(default_factory=dict)

    @property
    def mpjpe(self) -> float:
        return float(np.nanmean(self.errors))

    @property
    def p95(self) -> float:
        return float(np.nanpercentile(self.errors, 95))


def fit_bytes(frames: int, joints: int, keypoints: int) -> int:
    """Bytes :func:`fit` holds for ``frames`` frames, an upper estimate: with ``n = 3 J + 3``
    unknowns a frame, the float64 blocks of the normal equations (the Hessian, its damped copy,
    its solve, the smoothness couplings: nine ``n x n``) of a chunk of frames and of a window of
    the sequence stage with its context, four copies of a chunk's keypoint Jacobian
    (``3 K x n``), and per frame the unknowns, the keypoints and the shape stage's eliminated
    blocks (``n x 17``)."""
    n = 3 * joints + 3
    window = min(frames, 3 * _window_frames(n))
    held = window * 9 * n * n + min(frames, _CHUNK) * (9 * n * n + 4 * 3 * keypoints * n)
    return 8 * (held + frames * (17 * n + 12 * keypoints + 64))


def _window_frames(unknowns: int) -> int:
    """Frames in a window of the sequence stage: its normal equations within
    :data:`_WINDOW_BYTES`, between 64 and 1,024 frames."""
    return int(np.clip(_WINDOW_BYTES // (9 * 8 * unknowns * unknowns), 64, 1024))


def fit(model, kmap: KeypointMap, positions: np.ndarray, confidence: np.ndarray,
        options: FitOptions | None = None, progress=None) -> FitResult:
    """Fit ``model`` to keypoints ``positions (F, K, 3)`` (NaN where missing) of weights
    ``confidence (F, K)`` in the layout ``kmap``; see the module docstring."""
    options = FitOptions() if options is None else options
    y = np.asarray(positions, dtype=np.float64)
    conf = np.where(np.isnan(y).any(axis=2), 0.0, np.asarray(confidence, dtype=np.float64))
    if y.ndim != 3 or y.shape[1:] != (len(kmap.names), 3):
        raise PosecliError(f"keypoints: expected (frames, {len(kmap.names)}, 3) for the layout "
                           f"{kmap.layout}, found {y.shape}")
    began = time.perf_counter()
    stages = {}
    with one_blas_thread():
        betas = np.zeros(model.num_betas) if options.betas is None else \
            np.asarray(options.betas, dtype=np.float64)
        if options.shape == "fit" and model.num_betas:
            betas = _shape_from_lengths(model, kmap, y, conf, betas, options)
        stages["shape"] = time.perf_counter() - began
        body = Body.at(model, kmap, betas, limited=options.limits > 0)
        pose, transl = _initial(body, y, conf)
        pose = _align(body, pose, transl, y, conf)
        stages["root"] = time.perf_counter() - began
        # Graduated: first with a wide robust scale (close to least squares, which an outlier
        # pulls but cannot capture), then the frames again at the scale asked for.
        wide = replace(options, robust=4.0 * options.robust,
                       iterations=min(options.iterations, _WIDE_STEPS))
        pose, transl = _frames(body, pose, transl, y, conf, wide, progress)
        # Second round: keypoints the first found far off (outliers) count by their robust
        # weight in a fresh start, then the shape for the rotations found, then the frames.
        trusted = _trusted(body, pose, transl, y, conf, options.robust)
        again = np.any(trusted < 0.1 * conf, axis=1)  # a keypoint 1.5 robust scales off
        if again.any():
            start, t0 = _initial(body, y, trusted)
            start = _align(body, start, t0, y, trusted)
            pose[again], transl[again] = start[again], t0[again]
        if options.shape == "fit" and model.num_betas:
            betas = _shape_for_rotations(body, pose, transl, y, trusted, options)
            body = Body.at(model, kmap, betas, limited=options.limits > 0)
        pose, transl = _frames(body, pose, transl, y, conf, options, None)
        if options.shape == "fit" and model.num_betas:
            body, pose, transl = _jointly(body, pose, transl, y, conf, options)
            betas = body.betas
        stages["frames"] = time.perf_counter() - began
        if options.smooth > 0 and len(y) >= 3:
            noise = _noise(y, conf)
            stages["noise"] = noise
            lam = options.smooth * (noise / _REFERENCE_NOISE) ** 2
            if lam > 0:
                pose, transl = _sequence_windows(body, pose, transl, y, conf,
                                                 replace(options, smooth=lam))
        stages["sequence"] = time.perf_counter() - began
        fitted = body.keypoints(pose, transl)
    errors = np.where(conf > 0, np.linalg.norm(fitted - np.nan_to_num(y), axis=2), np.nan)
    return FitResult(pose, transl, betas, fitted, errors, time.perf_counter() - began, stages)


# Stage 1: shape from bone lengths --------------------------------------------------------------
def _segments(model, kmap: KeypointMap) -> list[tuple[int, int, int, int]]:
    """(keypoint a, keypoint b, joint a, joint b) for each observed joint b and its nearest
    observed ancestor a."""
    observed = {kmap.joint_of(k): k for k in range(len(kmap.names))}
    observed.pop(None, None)
    out = []
    for jb, kb in observed.items():
        ja = int(model.parents[jb])
        while ja >= 0 and ja not in observed:
            ja = int(model.parents[ja])
        if ja >= 0:
            out.append((observed[ja], kb, ja, jb))
    return out


def _shape_from_lengths(model, kmap, y, conf, betas, options) -> np.ndarray:
    segs = _segments(model, kmap)
    if len(segs) < 2:
        return betas
    ka, kb, ja, jb = (np.array(c) for c in zip(*segs, strict=True))
    both = (conf[:, ka] > 0) & (conf[:, kb] > 0)
    lengths = np.linalg.norm(y[:, kb] - y[:, ka], axis=2)
    have = both.any(axis=0)
    target = np.array([np.median(lengths[both[:, i], i]) if have[i] else 0.0
                       for i in range(len(segs))])
    ka, kb, ja, jb, target = ka[have], kb[have], ja[have], jb[have], target[have]
    j0 = np.asarray(model.J_template, dtype=np.float64)
    jd = np.asarray(model.J_shapedirs, dtype=np.float64)
    d0, dd = j0[jb] - j0[ja], jd[jb] - jd[ja]  # (M, 3), (M, 3, S)
    gamma = options.shape_prior
    b = betas.copy()
    for _ in range(20):
        vec = d0 + dd @ b
        length = np.linalg.norm(vec, axis=1)
        unit = vec / np.maximum(length, 1e-12)[:, None]
        jac = np.einsum("mc,mcs->ms", unit, dd)
        res = length - target
        h = jac.T @ jac + gamma * np.eye(len(b))
        step = -np.linalg.solve(h, jac.T @ res + gamma * b)
        b = b + step
        if np.linalg.norm(step) < 1e-10:
            break
    bound = _beta_bound(model)
    return np.clip(b, -bound, bound)


# Stage 2: the root by Procrustes -------------------------------------------------------------
def _initial(body: Body, y, conf) -> tuple[np.ndarray, np.ndarray]:
    """Rest pose, the root turned and moved onto the observed torso joints in every frame
    (frames without enough torso take the nearest frame's)."""
    model, kmap = body.model, body.kmap
    f, n = len(y), model.num_joints
    parts = body_parts(model.joint_names, model.parents)
    torso = {parts[p] for p in _TORSO if p in parts}
    ks = [k for k in range(len(kmap.names)) if kmap.joint_of(k) in torso]
    if len(ks) < 3:
        ks = [k for k in range(len(kmap.names)) if kmap.joint_of(k) is not None]
    rest = body.keypoints(np.zeros((1, n, 3)), np.zeros((1, 3)))[0]  # (K, 3) at rest
    root = int(np.flatnonzero(np.asarray(model.parents) < 0)[0])
    pivot = body.skeleton.rest_joints[root]
    pose, transl = np.zeros((f, n, 3)), np.zeros((f, 3))
    w = conf[:, ks]
    good = np.count_nonzero(w, axis=1) >= 3
    if good.any():
        q = np.nan_to_num(y[good][:, ks])
        wg = w[good]
        for _ in range(3):  # reweighted: a torso keypoint far from the others counts less
            rot, shift = _kabsch(rest[ks], q, wg)
            d = np.einsum("fij,kj->fki", rot, rest[ks]) + shift[:, None] - q
            wg = w[good] * _robust((d * d).sum(axis=2), 0.1)[1]
        pose[good, root] = matrix_to_rotvec(rot)
        # x = R (p - pivot) + pivot + transl  must equal  R p + shift
        transl[good] = shift + rot @ pivot - pivot
    if not good.any():
        centre = np.nanmean(y.reshape(-1, 3), axis=0) - rest.mean(axis=0)
        transl[:] = centre
        return pose, transl
    return pose[_nearest(good)], transl[_nearest(good)]


def _nearest(good: np.ndarray) -> np.ndarray:
    """(F,) for each frame the nearest frame where ``good`` holds (the earlier one of two as
    near), in O(F log F)."""
    idx = np.flatnonzero(good)
    frames = np.arange(len(good))
    after = np.minimum(np.searchsorted(idx, frames), len(idx) - 1)
    before = np.maximum(after - 1, 0)
    take_before = np.abs(frames - idx[before]) <= np.abs(idx[after] - frames)
    return np.where(take_before, idx[before], idx[after])


def _align(body: Body, pose, transl, y, conf) -> np.ndarray:
    """Each joint below the root turned, in tree order and every frame at once, so that its
    bones point at its observed children (the smallest rotation for one child, a Procrustes
    fit of the bone directions for several): a start close enough for a few LM steps."""
    from posecli.kernels.rotations import rotvec_to_matrix

    sk, kmap = body.skeleton, body.kmap
    n, f = len(sk.parents), len(y)
    key = {kmap.joint_of(k): k for k in range(len(kmap.names))}
    key.pop(None, None)
    rest = sk.rest_joints
    rot = rotvec_to_matrix(pose)  # (F, J, 3, 3)
    world = np.zeros_like(rot)
    place = np.zeros((f, n, 3))
    for level in sk.levels:
        for j in level.tolist():
            p = int(sk.parents[j])
            if p < 0:
                world[:, j] = rot[:, j]
                place[:, j] = rest[j] + transl
            else:
                place[:, j] = place[:, p] + np.einsum("fab,b->fa", world[:, p], rest[j] - rest[p])
            here = place[:, j]
            if j in key:  # the keypoint where it is there, else where the chain puts it
                here = np.where((conf[:, key[j]] > 0)[:, None], np.nan_to_num(y[:, key[j]]),
                                here)
            kids = [c for c in np.flatnonzero(sk.parents == j).tolist() if c in key]
            if p >= 0 and kids:
                bones = np.stack([rest[c] - rest[j] for c in kids])  # (C, 3) rest, parent frame
                seen = np.stack([np.nan_to_num(y[:, key[c]]) - here for c in kids], axis=1)
                # in the parent's frame: G_parent^T (observed bone)
                local = np.einsum("fba,fcb->fca", world[:, p], seen)
                w = np.stack([conf[:, key[c]] for c in kids], axis=1)
                # a bone much longer or shorter than the body's is an outlier's: left out
                length = np.linalg.norm(bones, axis=1)
                gap = np.abs(np.nan_to_num(np.linalg.norm(seen, axis=2), nan=np.inf) - length)
                w = np.where(gap < np.maximum(0.35 * length, 0.1), w, 0.0)
                if j in key:
                    w = w * (conf[:, key[j]] > 0)[:, None]
                fitted = _turns(bones, local, w)
                rot[:, j] = np.where((w.sum(axis=1) > 0)[:, None, None], fitted, rot[:, j])
            if p >= 0:
                world[:, j] = world[:, p] @ rot[:, j]
    return matrix_to_rotvec(rot)


def _turns(bones: np.ndarray, seen: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Rotations (F, 3, 3) taking rest bones (C, 3) onto observed ones (F, C, 3): the smallest
    for one bone (or where ``w (F, C)`` leaves one: a single direction does not fix the turn
    about itself, which a Procrustes fit would leave to rounding), else Procrustes on the unit
    directions weighted by ``w``."""
    a = bones / np.maximum(np.linalg.norm(bones, axis=1, keepdims=True), 1e-12)
    b = seen / np.maximum(np.linalg.norm(seen, axis=2, keepdims=True), 1e-12)
    seen_or_rest = np.where(np.any(b != 0, axis=2, keepdims=True), b, a)  # no length: I
    if len(bones) == 1:
        return smallest_rotation(np.broadcast_to(a[0], b[:, 0].shape), seen_or_rest[:, 0])
    # h[f] = sum_c w[f, c] a_c b[f, c]^T;  R = V diag(1, 1, d) U^T
    h = np.einsum("fc,ci,fcj->fij", w, a, b)
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(np.swapaxes(vt, 1, 2) @ np.swapaxes(u, 1, 2)))
    d = np.where(d == 0, 1.0, d)
    fix = np.zeros((len(b), 3, 3))
    fix[:, 0, 0] = fix[:, 1, 1] = 1.0
    fix[:, 2, 2] = d
    rot = np.swapaxes(vt, 1, 2) @ fix @ np.swapaxes(u, 1, 2)
    one = np.count_nonzero(w, axis=1) == 1
    if one.any():
        c = np.argmax(w[one], axis=1)
        rot[one] = smallest_rotation(a[c], seen_or_rest[one, c])
    return rot


def _kabsch(p: np.ndarray, q: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per frame, the rotation R (F, 3, 3) and shift s (F, 3) minimising
    ``sum_i w_fi |R p_i + s - q_fi|^2``: p (K, 3), q (F, K, 3), w (F, K) >= 0."""
    total = w.sum(axis=1, keepdims=True)
    cp = (w @ p) / total  # (F, 3)
    cq = np.einsum("fk,fkc->fc", w, q) / total
    # h[f] = sum_k w_fk (p_k - cp_f) (q_fk - cq_f)^T
    h = np.einsum("fk,fki,fkj->fij", w, p[None] - cp[:, None], q - cq[:, None])
    u, _, vt = np.linalg.svd(h)
    v, ut = np.swapaxes(vt, 1, 2), np.swapaxes(u, 1, 2)
    d = np.sign(np.linalg.det(v @ ut))
    fix = np.broadcast_to(np.eye(3), h.shape).copy()
    fix[:, 2, 2] = np.where(d == 0, 1.0, d)
    rot = v @ fix @ ut
    return rot, cq - np.einsum("fij,fj->fi", rot, cp)


# Stage 3: every frame at once ------------------------------------------------------------------
def _robust(d2: np.ndarray, sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """Geman-McClure cost and IRLS weight of squared distances."""
    if sigma <= 0:
        return d2, np.ones_like(d2)
    s2 = sigma * sigma
    return d2 * s2 / (s2 + d2), (s2 / (s2 + d2)) ** 2


def _priors(body: Body, options: FitOptions) -> np.ndarray:
    """(3J, 3J) the quadratic prior per frame: alpha s_j I + tau b_j b_j^T by joint."""
    sk = body.skeleton
    n = len(sk.parents)
    prior = np.zeros((3 * n, 3 * n))
    children = [np.flatnonzero(sk.parents == j) for j in range(n)]
    for j in range(n):
        block = options.stiffness * sk.stiffness[j] * np.eye(3)
        if len(children[j]) == 1:
            b = sk.rest_joints[children[j][0]] - sk.rest_joints[j]
            b = b / max(np.linalg.norm(b), 1e-12)
            block = block + options.twist * np.outer(b, b)
        prior[3 * j:3 * j + 3, 3 * j:3 * j + 3] = block
    return prior


def _trusted(body, pose, transl, y, conf, sigma) -> np.ndarray:
    """Confidences times the robust weights of the keypoints' current residuals (F, K)."""
    if sigma <= 0:
        return conf
    d = body.keypoints(pose, transl) - np.nan_to_num(y)
    return conf * _robust((d * d).sum(axis=2), sigma)[1]


def _excess(body: Body, pose: np.ndarray) -> np.ndarray:
    """How far each limited component lies beyond its limits (F, J, 3): ``c - upper`` above,
    ``c - lower`` below, 0 within, for the components ``c = B_j^T r_j``."""
    sk = body.skeleton
    c = pose.copy()
    framed = np.flatnonzero(sk.framed)
    if framed.size:  # c[f, j, a] = sum_b B[j, b, a] r[f, j, b]
        c[:, framed] = np.einsum("jba,fjb->fja", sk.frames[framed], pose[:, framed])
    return np.where(c > sk.upper, c - sk.upper, np.where(c < sk.lower, c - sk.lower, 0.0))


def _frame_cost(body, pose, transl, y, conf, prior, sigma, kappa):
    d = body.keypoints(pose, transl) - np.nan_to_num(y)
    rho, _ = _robust((d * d).sum(axis=2), sigma)
    r = pose.reshape(len(pose), -1)
    cost = (conf * rho).sum(axis=1) + ((r @ prior) * r).sum(axis=1)
    if kappa:
        e = _excess(body, pose)
        cost = cost + kappa * (e * e).sum(axis=(1, 2))
    return cost


def _frames(body, pose, transl, y, conf, options, progress) -> tuple[np.ndarray, np.ndarray]:
    """Batched Levenberg-Marquardt on every frame (in chunks)."""
    pose, transl = pose.copy(), transl.copy()
    prior = _priors(body, options)
    fast = compiled.kernels(body, prior, options.robust, options.limits)
    if fast is not None:
        fast.lm(pose, transl, y, conf, options.iterations, _DAMPING, _RTOL, _ATOL, progress)
        return pose, transl

    def chunk(part: slice):
        def run() -> None:
            pose[part], transl[part] = _lm(body, pose[part], transl[part], y[part],
                                           conf[part], prior, options)
            if progress is not None:
                progress(part.stop - part.start)
        return run

    # chunks are independent: posecli's threads take them (NumPy releases the GIL inside)
    parallel.run([chunk(slice(f0, min(f0 + _CHUNK, len(y)))) for f0 in range(0, len(y), _CHUNK)])
    return pose, transl


def _normal_equations(body, pose, transl, y, conf, prior, sigma, cols, kappa, lin=None):
    """Per frame: H (F, M, M) and g (F, M) of the IRLS-weighted Gauss-Newton model in the
    unknowns ``cols = body.columns`` (M of the N); ``lin`` the keypoints and their Jacobian if
    already known (from :meth:`Body.linearised`)."""
    f, n = pose.shape[:2]
    pts, jac = body.linearised(pose, transl) if lin is None else lin[:2]
    d = pts - np.nan_to_num(y)
    _, w = _robust((d * d).sum(axis=2), sigma)
    w = w * conf  # (F, K)
    jm = jac.reshape(f, -1, len(cols))
    weighted = jm * np.repeat(w, 3, axis=1)[:, :, None]  # (F, 3K, M)
    # h[f] = J_f^T W_f J_f,  g[f] = J_f^T W_f d_f
    h = np.matmul(weighted.transpose(0, 2, 1), jm)
    g = np.matmul(weighted.transpose(0, 2, 1), d.reshape(f, -1, 1))[..., 0]
    r = pose.reshape(f, -1)
    rot = cols[cols < 3 * n]
    h[:, :len(rot), :len(rot)] += prior[np.ix_(rot, rot)]
    extra_g = r @ prior
    if kappa:
        # the excess e = c - bound on violated components: d e_a / d r_j = B[j, :, a]
        e = _excess(body, pose)
        on = (e != 0).astype(float)
        frames = body.skeleton.frames
        # blocks[f, j] = kappa sum_a on[f, j, a] B[j, :, a] B[j, :, a]^T;  grad = kappa B e
        blocks = kappa * np.matmul(frames[None] * on[:, :, None, :], np.swapaxes(frames, 1, 2))
        grad = kappa * np.matmul(frames[None], e[..., None])[..., 0]
        slot = {int(c) // 3: 3 * i for i, c in enumerate(rot[::3])}  # joint -> its first row
        for j in np.flatnonzero(on.any(axis=(0, 2))).tolist():
            if j in slot:
                k = slot[j]
                h[:, k:k + 3, k:k + 3] += blocks[:, j]
        extra_g += grad.reshape(f, -1)
    g[:, :len(rot)] += extra_g[:, rot]
    return h, g


def _lm(body, pose, transl, y, conf, prior, options):
    f, n = pose.shape[:2]
    sigma = options.robust
    cols = body.columns
    kappa = options.limits
    cost = _frame_cost(body, pose, transl, y, conf, prior, sigma, kappa)
    damping = np.full(f, _DAMPING)
    live = conf.sum(axis=1) > 0
    for _ in range(options.iterations):
        if not live.any():
            break
        idx = np.flatnonzero(live)
        h, g = _normal_equations(body, pose[idx], transl[idx], y[idx], conf[idx], prior, sigma,
                                 cols, kappa)
        h = h + (damping[idx, None] * _damping_scale(h) + 1e-12)[:, :, None] * np.eye(len(cols))
        trial_pose, trial_t = _stepped(pose[idx], transl[idx], cols,
                                       -np.linalg.solve(h, g[..., None])[..., 0])
        trial = _frame_cost(body, trial_pose, trial_t, y[idx], conf[idx], prior, sigma, kappa)
        better = trial < cost[idx]
        take = idx[better]
        pose[take], transl[take], cost_before = trial_pose[better], trial_t[better], cost[take]
        cost[take] = trial[better]
        damping[take] = np.maximum(damping[take] / 3.0, 1e-9)
        damping[idx[~better]] *= 4.0
        # converged: the cost stopped moving (_RTOL, _ATOL) or no step helps any more
        done = np.zeros(f, dtype=bool)
        done[take] = (cost_before - cost[take]) <= _RTOL * cost_before + _ATOL
        worse = idx[~better]
        done[worse] = damping[worse] > 1e8
        live &= ~done
    return pose, transl


def _stepped(pose: np.ndarray, transl: np.ndarray, cols: np.ndarray, step: np.ndarray):
    """``pose (F, J, 3)`` and ``transl (F, 3)`` moved by ``step (F, M)`` in the unknowns
    ``cols`` of ``z = [r, t]`` (the others stay)."""
    f, n = pose.shape[:2]
    full = np.zeros((f, 3 * n + 3))
    full[:, cols] = step
    return pose + full[:, :3 * n].reshape(f, n, 3), transl + full[:, 3 * n:]


def _damping_scale(h: np.ndarray) -> np.ndarray:
    """(F, M) what the damping multiplies: the normal matrices' diagonals plus their mean. The
    diagonal alone (Marquardt's scaling) leaves directions the keypoints hardly see (a twist
    held by its prior alone) nearly undamped, so a step far along them is refused and the
    damping grows for every direction; the mean bounds the damping from below."""
    diag = np.einsum("fnn->fn", h)
    return diag + diag.mean(axis=1, keepdims=True)


def _beta_bound(model) -> float:
    """How far a shape coefficient may go: a model whose shape parameters are sliders (its
    metadata lists them, as ``makehuman``'s, whose linear targets hold within -1..1) 1, else 5
    (SMPL-family betas are standard deviations)."""
    return 1.0 if "shape_parameters" in getattr(model, "metadata", {}) else 5.0


def _gamma(options: FitOptions, conf: np.ndarray) -> float:
    """The shape prior's weight for a whole sequence: gamma per frame with keypoints."""
    return options.shape_prior * max(1, int(np.count_nonzero(conf.sum(axis=1) > 0)))


def _shape_for_rotations(body, pose, transl, y, conf, options) -> np.ndarray:
    """``beta`` by weighted linear least squares for the fitted rotations (and translations),
    iteratively reweighted by the robust cost of its own residuals."""
    fast = compiled.kernels(body)
    if fast is None:
        points, jac = body.keypoints(pose, transl), body.shape_jacobian(pose, transl)
    else:
        points, jac = fast.keypoints(pose, transl, shape=True)
    x0 = points - jac @ body.betas  # jac (F, K, 3, S): keypoints are linear in beta
    a = jac.reshape(-1, jac.shape[-1])
    b = (np.nan_to_num(y) - x0).reshape(-1)
    weights = conf
    betas = body.betas
    for _ in range(4):
        w = np.repeat(weights, 3, axis=1).reshape(-1)
        h = (a * w[:, None]).T @ a + _gamma(options, conf) * np.eye(a.shape[1])
        betas = np.linalg.solve(h, (a * w[:, None]).T @ b)
        if options.robust <= 0:
            break
        d = (a @ betas - b).reshape(conf.shape + (3,))
        weights = conf * _robust((d * d).sum(axis=2), options.robust)[1]
    bound = _beta_bound(body.model)
    return np.clip(betas, -bound, bound)


def _noise(y, conf) -> float:
    """The keypoints' noise, metres per coordinate, from their own roughness.

    White noise of deviation s gives third differences ``y_{t+2h} - 3 y_{t+h} + 3 y_t -
    y_{t-h}`` of variance ``20 s^2`` per coordinate at any spacing ``h``; a smooth motion's
    third difference grows with ``h^3``, its square with ``h^6``. So with ``m_h`` the median
    (over keypoints and frames, robust to outliers) of the squared third difference averaged
    over the coordinates, ``(64 m_1 - m_2) / 63`` keeps the noise and removes the motion's
    share (0.789: the median of that average over its mean, for Gaussian noise)."""
    def median(h: int) -> float | None:
        span = 3 * h
        if len(y) <= span:
            return None
        ok = (conf[:-span] > 0) & (conf[h:len(y) - 2 * h] > 0) & \
            (conf[2 * h:len(y) - h] > 0) & (conf[span:] > 0)
        if not ok.any():
            return None
        third = np.nan_to_num(y[span:] - 3 * y[2 * h:len(y) - h] + 3 * y[h:len(y) - 2 * h]
                              - y[:-span])
        return float(np.median((third * third).sum(axis=2)[ok] / 3.0))

    m1, m2 = median(1), median(2)
    if m1 is None:  # too few frames in a row to tell: taken as clean keypoints
        return _UNMEASURED_NOISE
    share = m1 if m2 is None else max(0.0, (64.0 * m1 - m2) / 63.0)
    return float(np.sqrt(share / (20.0 * 0.789)))


def _jointly(body, pose, transl, y, conf, options):
    """Gauss-Newton steps on every frame and the shape at once. The normal matrix is block
    diagonal in the frames with a dense border for ``beta``: the frames are eliminated (a Schur
    complement), ``beta`` solved, then each frame's step."""
    model, kmap = body.model, body.kmap
    prior = _priors(body, options)
    cols = body.columns
    sigma, kappa, gamma = options.robust, options.limits, _gamma(options, conf)
    f, n = pose.shape[:2]

    def cost(b, p, t):
        fast = compiled.kernels(b, prior, sigma, kappa)
        per = _frame_cost(b, p, t, y, conf, prior, sigma, kappa) if fast is None else \
            fast.costs(p, t, y, conf)
        return float(per.sum() + gamma * b.betas @ b.betas)

    current = cost(body, pose, transl)
    damping = 1e-4
    for _ in range(max(1, options.iterations // 4)):
        step_b, step_z = _joint_step(body, pose, transl, y, conf, prior, damping, options,
                                     gamma)
        bound = _beta_bound(model)
        trial_body = Body.at(model, kmap, np.clip(body.betas + step_b, -bound, bound),
                             limited=kappa > 0)
        trial_pose, trial_t = _stepped(pose, transl, cols, step_z)
        trial = cost(trial_body, trial_pose, trial_t)
        if trial < current:
            gain = current - trial
            body, pose, transl, current = trial_body, trial_pose, trial_t, trial
            damping = max(damping / 3.0, 1e-9)
            if gain <= _RTOL * current + f * _ATOL:
                break
        else:
            damping *= 4.0
            if damping > 1e6:
                break
    return body, pose, transl


def _joint_step(body, pose, transl, y, conf, prior, damping, options, gamma):
    """One damped Gauss-Newton step of :func:`_jointly`: the shape's ``(S,)`` and the frames'
    ``(F, M)``. Each frame's block is eliminated (:func:`_eliminated`), ``beta`` solved from
    the Schur complement, then each frame's step."""
    fast = compiled.kernels(body, prior, options.robust, options.limits)
    if fast is None:
        parts = _eliminated(body, pose, transl, y, conf, prior, damping, options)
    else:
        parts = fast.schur(pose, transl, y, conf, damping)
    hinv_g, hinv_c, schur, rhs, hbb, gb = parts
    s = len(body.betas)
    hbb, gb = hbb + gamma * np.eye(s), gb + gamma * body.betas
    step_b = np.linalg.solve(hbb * (1 + damping) - schur, rhs - gb)
    return step_b, -(hinv_g + np.einsum("fms,s->fm", hinv_c, step_b))


def _eliminated(body, pose, transl, y, conf, prior, damping, options):
    """The frames' blocks of :func:`_joint_step` eliminated a chunk at a time (their normal
    matrices are not all held at once), with ``H_f`` damped by ``damping`` times its diagonal:
    ``H_f^-1 g_f (F, M)``, ``H_f^-1 C_f (F, M, S)`` and the sums over the frames of
    ``C_f^T H_f^-1 C_f (S, S)``, ``C_f^T H_f^-1 g_f (S,)`` and the keypoints' ``H_bb (S, S)``,
    ``g_b (S,)``."""
    cols, sigma, kappa = body.columns, options.robust, options.limits
    f, s = len(pose), len(body.betas)
    hinv_g, hinv_c = np.empty((f, len(cols))), np.empty((f, len(cols), s))
    hbb, gb = np.zeros((s, s)), np.zeros(s)
    schur, rhs = np.zeros((s, s)), np.zeros(s)
    for f0 in range(0, f, _CHUNK):
        part = slice(f0, min(f0 + _CHUNK, f))
        p, t, yc, cc = pose[part], transl[part], y[part], conf[part]
        pts, jz = lin = body.linearised(p, t)
        h, g = _normal_equations(body, p, t, yc, cc, prior, sigma, cols, kappa, lin)
        jb = body.shape_jacobian(p, t)  # (F, K, 3, S)
        d = pts - np.nan_to_num(yc)
        w = np.repeat(cc * _robust((d * d).sum(axis=2), sigma)[1], 3, axis=1)  # (F, 3K)
        a = jz.reshape(len(p), -1, len(cols))
        bmat = jb.reshape(len(p), -1, s)
        wb = bmat * w[:, :, None]
        coupling = np.matmul(np.swapaxes(a, 1, 2), wb)  # (F, M, S)
        hbb = hbb + np.einsum("frs,frq->sq", wb, bmat)
        gb = gb + np.einsum("frs,fr->s", wb, d.reshape(len(p), -1))
        h = h + (damping * np.einsum("fnn->fn", h) + 1e-12)[:, :, None] * np.eye(len(cols))
        solved = np.linalg.solve(h, np.concatenate([g[..., None], coupling], axis=2))
        hinv_g[part], hinv_c[part] = solved[..., 0], solved[..., 1:]
        schur += np.einsum("fms,fmq->sq", coupling, hinv_c[part])
        rhs += np.einsum("fms,fm->s", coupling, hinv_g[part])
    return hinv_g, hinv_c, schur, rhs, hbb, gb


# Stage 4: the whole sequence -----------------------------------------------------------------
def _sequence_windows(body, pose, transl, y, conf, options) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_sequence` on windows of frames in turn (memory in the window, not the
    sequence; :func:`_window_frames`): each is solved with context on both sides, at least
    :data:`_CONTEXT` frames and as many as it takes to hold :data:`_CONTEXT_KEYS` frames with
    keypoints (so that a gap is filled from keyframes on both sides; at most a window's
    length), and keeps its own frames; the context starts from the windows already solved."""
    f = len(y)
    window = _window_frames(len(body.columns))
    if f <= 3 * window:
        return _sequence(body, pose, transl, y, conf, options)
    keyed = np.flatnonzero(conf.sum(axis=1) > 0)
    pose, transl = pose.copy(), transl.copy()
    for s in range(0, f, window):
        e = min(s + window, f)
        before, after = keyed[keyed < s], keyed[keyed >= e]
        a = min(s - _CONTEXT, before[-_CONTEXT_KEYS] if len(before) >= _CONTEXT_KEYS else 0)
        b = max(e + _CONTEXT, after[_CONTEXT_KEYS - 1] + 1 if len(after) >= _CONTEXT_KEYS
                else f)
        a, b = max(a, s - window, 0), min(b, e + window, f)
        p, t = _sequence(body, pose[a:b], transl[a:b], y[a:b], conf[a:b], options)
        pose[s:e], transl[s:e] = p[s - a:e - a], t[s - a:e - a]
    return pose, transl


def _sequence(body, pose, transl, y, conf, options) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Newton (damped) on every frame at once with the smoothness term."""
    f, n = pose.shape[:2]
    prior = _priors(body, options)
    lam = options.smooth
    sigma = options.robust
    cols = body.columns
    kappa = options.limits

    def total(p, t):
        data = _frame_cost(body, p, t, y, conf, prior, sigma, kappa).sum()
        joints = body.joints(p, t)
        acc = joints[:-2] - 2 * joints[1:-1] + joints[2:]
        return data + lam * float((acc * acc).sum())

    cost = total(pose, transl)
    damping = 1e-3
    for _ in range(max(3, options.iterations // 3)):
        lin = body.linearised(pose, transl, joints=True)
        h, g = _normal_equations(body, pose, transl, y, conf, prior, sigma, cols, kappa, lin)
        joints, jj = lin[2], lin[3]
        off = _add_smoothness(h, g, joints, jj, lam)
        diag = np.einsum("fnn->fn", h)
        h = h + (damping * diag + 1e-12)[:, :, None] * np.eye(len(cols))
        trial_pose, trial_t = _stepped(pose, transl, cols, -_solve_banded(h, off, g))
        trial = total(trial_pose, trial_t)
        if trial < cost:
            improvement = cost - trial
            pose, transl, cost = trial_pose, trial_t, trial
            damping = max(damping / 3.0, 1e-9)
            if improvement <= _SEQ_RTOL * cost + f * _ATOL:
                break
        else:
            damping *= 4.0
            if damping > 1e8:
                break
    return pose, transl


def _add_smoothness(h, g, joints, jj, lam):
    """Add ``lam sum_s |p_{s-1} - 2 p_s + p_{s+1}|^2`` to the normal equations: its diagonal
    blocks into ``h``, gradient into ``g``; returns the blocks above the diagonal,
    ``off[0][t] = H[t, t + 1]`` (F - 1, N, N) and ``off[1][t] = H[t, t + 2]`` (F - 2, N, N)."""
    f = len(joints)
    p = jj.reshape(f, -1, jj.shape[-1])  # (F, 3J, N)
    acc = (joints[:-2] - 2 * joints[1:-1] + joints[2:]).reshape(f - 2, -1)  # (F - 2, 3J)
    pt = np.swapaxes(p, 1, 2)
    # products P_u^T P_v for v - u = 0, 1, 2
    same = np.matmul(pt, p)
    # the residual of frame s + 1 is p_s - 2 p_{s+1} + p_{s+2}: coefficients (1, -2, 1)
    for shift, coef in ((0, 1.0), (1, -2.0), (2, 1.0)):
        frames = slice(shift, f - 2 + shift)
        h[frames] += lam * coef * coef * same[frames]
        g[frames] += lam * coef * np.matmul(pt[frames], acc[..., None])[..., 0]
    next1 = np.matmul(pt[:-1], p[1:])  # P_t^T P_{t+1}
    off1 = np.zeros_like(next1)
    off1[:-1] += lam * 1.0 * -2.0 * next1[:-1]  # residual s: frames (s, s + 1)
    off1[1:] += lam * -2.0 * 1.0 * next1[1:]  # residual s: frames (s + 1, s + 2)
    off2 = lam * np.matmul(pt[:-2], p[2:])  # residual s: frames (s, s + 2)
    return off1, off2


def _solve_banded(diag, off, rhs):
    """Solve the symmetric positive definite block-pentadiagonal system with diagonal blocks
    ``diag (F, N, N)``, blocks above it ``off = (H[t, t+1], H[t, t+2])`` and right-hand side
    ``rhs (F, N)``, by block Cholesky in time (``L`` lower, bandwidth two blocks)."""
    f, n, _ = diag.shape
    off1, off2 = off
    ll = np.zeros_like(diag)
    l1 = np.zeros((f, n, n))  # L[t, t - 1]
    l2 = np.zeros((f, n, n))  # L[t, t - 2]
    for t in range(f):
        a = diag[t].copy()
        if t >= 2:  # L[t, t-2] L[t-2, t-2]^T = H[t, t-2]
            l2[t] = np.linalg.solve(ll[t - 2], off2[t - 2]).T
            a -= l2[t] @ l2[t].T
        if t >= 1:  # L[t, t-1] L[t-1, t-1]^T = H[t, t-1] - L[t, t-2] L[t-1, t-2]^T
            b = off1[t - 1].T - (l2[t] @ l1[t - 1].T if t >= 2 else 0.0)
            l1[t] = np.linalg.solve(ll[t - 1], b.T).T
            a -= l1[t] @ l1[t].T
        ll[t] = np.linalg.cholesky(a)
    z = np.zeros_like(rhs)
    for t in range(f):  # L z = rhs
        v = rhs[t].copy()
        if t >= 1:
            v -= l1[t] @ z[t - 1]
        if t >= 2:
            v -= l2[t] @ z[t - 2]
        z[t] = np.linalg.solve(ll[t], v)
    x = np.zeros_like(rhs)
    for t in range(f - 1, -1, -1):  # L^T x = z
        v = z[t].copy()
        if t + 1 < f:
            v -= l1[t + 1].T @ x[t + 1]
        if t + 2 < f:
            v -= l2[t + 2].T @ x[t + 2]
        x[t] = np.linalg.solve(ll[t].T, v)
    return x
