"""From a keypoint file to a fitted motion of a model: the layout chosen, the keypoints put in
its order, the solve (:func:`posecli.fit.solve.fit`) and its frames as a :class:`Sequence`.
``posecli fit`` and ``posecli batch --fit`` both come here."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from posecli.errors import PosecliError
from posecli.fit.solve import FitOptions, FitResult
from posecli.motion.sequence import Sequence

__all__ = ["FitRequest", "Fitted", "Prepared", "fit_keypoints", "prepare", "solve"]

_BY_COUNT = {22: "smpl22", 24: "smpl24", 25: "openpose25", 33: "mediapipe33"}


@dataclass(frozen=True)
class FitRequest:
    """How to read keypoint files and fit a model to them.

    layout : a built-in layout name, a YAML layout file, or "auto" (from the file's keypoint
        names, else their count)
    units, up : of the keypoint coordinates (None: the file's, else metres); "z" turns Z-up
    fps : frames per second (None: the file's, else 30)
    """

    layout: str = "auto"
    units: str | None = None
    up: str = "y"
    fps: float | None = None
    options: FitOptions = field(default_factory=FitOptions)


@dataclass(frozen=True)
class Prepared:
    """Keypoints read and put in their layout's order, ready to fit: ``positions (F, K, 3)``
    (NaN where missing), ``confidence (F, K)``, for ``body`` (float64)."""

    body: object
    kmap: object
    positions: np.ndarray
    confidence: np.ndarray
    fps: float

    @property
    def num_frames(self) -> int:
        return len(self.positions)


@dataclass(frozen=True)
class Fitted:
    """A fit: its frames at ``fps``, the solver's result and its layout."""

    seq: Sequence
    result: FitResult
    kmap: object
    fps: float


def prepare(path: str, model, request: FitRequest) -> Prepared:
    """Read the keypoint file ``path`` for ``model`` (any dtype: the fit is float64)."""
    from posecli import limits
    from posecli.fit.solve import fit_bytes
    from posecli.readers.keypoints import read_keypoints

    body = model if np.dtype(model.dtype) == np.float64 else model.astype("float64")
    kp = read_keypoints(path, units=request.units, up=request.up)
    kmap = _layout(request.layout, body, kp, path)
    count = kp.positions.shape[1]
    if count != len(kmap.names):
        raise PosecliError(f"{path}: {count} keypoints per frame, the layout {kmap.layout} "
                           f"has {len(kmap.names)}")
    betas = request.options.betas
    if betas is not None and len(betas) > body.num_betas:
        raise PosecliError(f"--betas: {body.name} has {body.num_betas} shape coefficients, "
                           f"found {len(betas)}")
    positions, confidence = _ordered(kp, kmap, path)
    limits.check_memory(fit_bytes(kp.num_frames, body.num_joints, count),
                        f"{path}: fitting {kp.num_frames:,} frames of {count} keypoints")
    return Prepared(body, kmap, positions, confidence, request.fps or kp.fps or 30.0)


def solve(prepared: Prepared, options: FitOptions, progress=None) -> Fitted:
    """Fit the prepared keypoints; ``progress(frames)`` is told of frames done."""
    from posecli.fit.solve import fit

    p = prepared
    if options.betas is not None:  # the start or fixed shape, zeros beyond the ones given
        options = replace(options, betas=p.body.pad_betas(options.betas).astype(float))
    result = fit(p.body, p.kmap, p.positions, p.confidence, options, progress=progress)
    return Fitted(_sequence(result, p.fps), result, p.kmap, p.fps)


def fit_keypoints(path: str, model, request: FitRequest, progress=None) -> Fitted:
    """Read the keypoint file ``path`` and fit ``model`` to it."""
    return solve(prepare(path, model, request), request.options, progress)


def _layout(layout, body, kp, source):
    from posecli.fit.layouts import layout_names, resolve, resolve_user

    if layout == "auto":
        return resolve(_guess(body, kp, source), body)
    if layout in layout_names():
        return resolve(layout, body)
    if Path(layout).suffix.lower() in (".yaml", ".yml"):
        from posecli.io import read_text
        from posecli.textdocs import load_yaml

        text, where = read_text(layout, what="layout file")
        return resolve_user(load_yaml(text, where), body, layout)
    raise PosecliError(f"--layout: expected one of {', '.join(layout_names())} or a .yaml "
                       f"file, found {layout!r}")


def _guess(body, kp, source) -> str:
    from posecli.fit.layouts import LAYOUTS

    count = kp.positions.shape[1]
    if kp.names is not None:
        if set(kp.names) <= set(body.joint_names):
            return "joints"
        for name, table in LAYOUTS.items():
            if set(kp.names) <= {n for n, _ in table}:
                return name
    if count == body.num_joints and kp.names is None:
        return "joints"
    if count in _BY_COUNT:
        return _BY_COUNT[count]
    raise PosecliError(f"{source}: {count} keypoints per frame: give --layout (17 could be "
                       "h36m17 or coco17)" if count == 17 else
                       f"{source}: {count} keypoints per frame match no built-in layout: "
                       "give --layout")


def _ordered(kp, kmap, source):
    """The keypoints in the layout's order (by name when the file names them)."""
    if kp.names is None or tuple(kp.names) == kmap.names:
        return kp.positions, kp.confidence
    index = {n: i for i, n in enumerate(kp.names)}
    missing = [n for n in kmap.names if n not in index]
    if missing:
        raise PosecliError(f"{source}: the layout {kmap.layout} needs {', '.join(missing[:5])}"
                           f"{' ...' if len(missing) > 5 else ''}, which the file does not name")
    order = [index[n] for n in kmap.names]
    return kp.positions[:, order], kp.confidence[:, order]


def _sequence(result: FitResult, fps: float) -> Sequence:
    from posecli.kernels.rotations import rotvec_to_matrix

    frames = len(result.pose)
    return Sequence(times=np.arange(frames) / fps, rotations=rotvec_to_matrix(result.pose),
                    betas=np.broadcast_to(result.betas, (frames, len(result.betas))).copy(),
                    transl=result.transl, fps=fps if frames > 1 else None,
                    animated=frames > 1)
