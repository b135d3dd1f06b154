"""The fit's per-frame stages in compiled code, for layouts whose keypoints are single joints.

:mod:`posecli.fit.solve` runs its frame-by-frame stages here where they apply (the compiled
module ``posecli.kernels._ordered`` built and in use, see :mod:`posecli.kernels.ordered`; every
keypoint one joint of the body: the model's own joints, ``smpl22``, ``smpl24``, and the layouts
that map to joints on a body), else in NumPy. Both evaluate the same mathematics (that module's
docstring) to rounding, not to the bit: the compiled code computes each frame in C, one after
the other in a fixed order of operations (so its bytes do not depend on the thread count either),
with a Cholesky factorisation where NumPy calls LAPACK. The frames go to posecli's threads in
fixed chunks (the compiled code releases the GIL).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from posecli.kernels import parallel
from posecli.kernels.ordered import compiled_module, tree_sum

__all__ = ["FrameKernels", "kernels"]

CHUNK = 128  # frames a thread takes at once


@dataclass(frozen=True, eq=False)
class FrameKernels:
    """A body's problem as the compiled code takes it: ``problem`` the tuple (parents, order,
    rest joints, keypoint joints, moving joints, prior blocks, limit frames, lower, upper,
    sigma, kappa); ``dirs (J, 3, S)`` the joints' shape directions."""

    module: object
    problem: tuple
    dirs: np.ndarray

    def lm(self, pose: np.ndarray, transl: np.ndarray, y: np.ndarray, conf: np.ndarray,
           iterations: int, damping: float, rtol: float, atol: float, progress=None) -> None:
        """Levenberg-Marquardt on every frame of ``pose (F, J, 3)`` and ``transl (F, 3)``
        (C-contiguous float64, updated in place) for ``y (F, K, 3)`` and ``conf
        (F, K)``, as :func:`posecli.fit.solve._lm`."""
        y, conf = _keypoints(y, conf)

        def run(part: slice) -> None:
            self.module.fit_lm(self.problem, pose[part], transl[part], y[part], conf[part],
                               part.stop - part.start, iterations, damping, rtol, atol)
            if progress is not None:
                progress(part.stop - part.start)

        _chunks(len(pose), run)

    def keypoints(self, pose: np.ndarray, transl: np.ndarray, *,
                  shape: bool = False) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
        """Keypoints (F, K, 3) of ``pose (F, J, 3)``, ``transl (F, 3)``, as
        :meth:`posecli.fit.problem.Body.keypoints`; with ``shape`` also their Jacobian in the
        betas (F, K, 3, S), as :meth:`~posecli.fit.problem.Body.shape_jacobian`."""
        pose, transl = _c(pose), _c(transl)
        f, k, s = len(pose), len(self.problem[3]), self.dirs.shape[2]
        points = np.empty((f, k, 3))
        jac = np.empty((f, k, 3, s) if shape else (0,))

        def run(part: slice) -> None:
            self.module.fit_points(self.problem, self.dirs, pose[part], transl[part],
                                   points[part], jac[part] if shape else jac,
                                   part.stop - part.start, s, shape)

        _chunks(f, run)
        return (points, jac) if shape else points

    def costs(self, pose: np.ndarray, transl: np.ndarray, y: np.ndarray,
              conf: np.ndarray) -> np.ndarray:
        """(F,) each frame's cost, as :func:`posecli.fit.solve._frame_cost`."""
        pose, transl, (y, conf) = _c(pose), _c(transl), _keypoints(y, conf)
        out = np.empty(len(pose))

        def run(part: slice) -> None:
            self.module.fit_cost(self.problem, pose[part], transl[part], y[part], conf[part],
                                 out[part], part.stop - part.start)

        _chunks(len(pose), run)
        return out

    def schur(self, pose: np.ndarray, transl: np.ndarray, y: np.ndarray, conf: np.ndarray,
              damping: float) -> tuple[np.ndarray, ...]:
        """The frames' shares of :func:`posecli.fit.solve._joint_step` with H damped by
        ``damping`` times its diagonal: ``H^-1 g (F, M)``, ``H^-1 C (F, M, S)`` and, summed over
        the frames (in order within a chunk, the chunks in a fixed pairwise order),
        ``C^T H^-1 C (S, S)``, ``C^T H^-1 g (S,)``, ``H_bb (S, S)`` and ``g_b (S,)`` of the
        keypoints."""
        pose, transl, (y, conf) = _c(pose), _c(transl), _keypoints(y, conf)
        f, s = len(pose), self.dirs.shape[2]
        m = 3 * len(self.problem[4]) + 3
        out = np.empty((f, m + m * s))
        sums = np.zeros((-(-f // CHUNK), 2 * s * s + 2 * s))

        def run(part: slice) -> None:
            self.module.fit_schur(self.problem, self.dirs, pose[part], transl[part], y[part],
                                  conf[part], out[part], sums[part.start // CHUNK],
                                  part.stop - part.start, s, damping)

        _chunks(f, run)
        hg, hc = out[:, :m], out[:, m:].reshape(f, m, s)
        cc, cg, hbb, gb = np.split(tree_sum(sums, axis=0), np.cumsum([s * s, s, s * s]))
        return hg, hc, cc.reshape(s, s), cg, hbb.reshape(s, s), gb


def kernels(body, prior: np.ndarray | None = None, sigma: float = 0.0,
            kappa: float = 0.0) -> FrameKernels | None:
    """The compiled stages for ``body`` with the per-frame prior ``prior (3J, 3J)`` (block
    diagonal; None for none), or None where they do not apply."""
    module, joints = compiled_module(), body.keypoint_joints
    if module is None or not hasattr(module, "fit_lm") or joints is None:
        return None
    sk = body.skeleton
    n = len(sk.parents)
    blocks = np.zeros((n, 3, 3)) if prior is None else \
        prior.reshape(n, 3, n, 3)[np.arange(n), :, np.arange(n), :]  # (J, 3, 3)
    problem = (np.ascontiguousarray(sk.parents, dtype=np.int64),
               np.ascontiguousarray(np.concatenate(sk.levels), dtype=np.int64),
               _c(sk.rest_joints), np.ascontiguousarray(joints, dtype=np.int64),
               np.ascontiguousarray(body.moving, dtype=np.int64), _c(blocks), _c(sk.frames),
               _c(sk.lower), _c(sk.upper), float(sigma), float(kappa))
    s = len(body.betas)
    dirs = _c(np.asarray(body.model.J_shapedirs, dtype=np.float64)[:, :, :s])
    return FrameKernels(module, problem, dirs)


def _c(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64)


def _keypoints(y: np.ndarray, conf: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Keypoints with 0 for NaN (their confidence is 0) and confidences, as the C code reads
    them."""
    return _c(np.nan_to_num(y)), _c(conf)


def _chunks(frames: int, run) -> None:
    """``run(part)`` for fixed chunks of the frames, on posecli's threads: one task a thread
    (:func:`posecli.kernels.parallel.run` gives the caller's thread the first task alone),
    each taking every so many chunks in turn."""
    parts = [slice(f0, min(f0 + CHUNK, frames)) for f0 in range(0, frames, CHUNK)]
    tasks = min(len(parts), parallel.thread_count())

    def task(first: int) -> None:
        for part in parts[first::tasks]:
            run(part)

    parallel.run([lambda first=first: task(first) for first in range(tasks)])
