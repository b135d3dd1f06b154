"""The skinning methods of a :class:`~posecli.model.body.BodyModel`: names, checks, kernels.

``lbs`` is linear blend skinning (the forward pass's own steps 5-6); ``dqs`` and ``cor`` are
kernels of :mod:`posecli.kernels.dqs` and :mod:`posecli.kernels.cor` handed to the forward pass,
made once per model and kept on it.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from posecli import limits
from posecli.errors import PosecliError

__all__ = ["METHODS", "check_method", "model_centres", "skinner_for"]

METHODS = ("lbs", "dqs", "cor")


def check_method(method: Any, where: str = "skinning") -> str:
    """``method`` if it names a skinning method, else one clear error."""
    if not isinstance(method, str) or method not in METHODS:
        from posecli.textdocs import shown

        raise PosecliError(f"{where}: expected one of {', '.join(METHODS)}, found "
                           f"{shown(method if isinstance(method, str) else repr(method))}")
    return method


def model_centres(model: Any) -> np.ndarray:
    """The model's centres of rotation: stored, or computed once from its rest mesh."""
    if model.cor_centers is not None:
        return model.cor_centers
    cached = model._skinners.get("centres")
    if cached is not None:
        return cached
    if model.num_faces == 0:
        raise PosecliError(f"{model.name}: skinning 'cor': expected a mesh with faces to compute "
                           "centres of rotation from, found none (use lbs or dqs)")
    from posecli.kernels.cor import cor_centers, cor_work

    work = cor_work(np.asarray(model.weights, dtype=np.float64), model.faces)
    limits.check("COR_WORK", work, f"{model.name}: skinning 'cor': vertex-triangle terms of "
                                   "the centres of rotation")
    centres = cor_centers(model.v_template, model.faces, model.weights).astype(model.dtype)
    centres.flags.writeable = False
    model._skinners["centres"] = centres
    return centres


def skinner_for(model: Any, method: str) -> Any:
    """The forward-pass kernel of ``method`` ("dqs" or "cor") for ``model`` (after its plan)."""
    check_method(method)
    kernel = model._skinners.get(method)
    if kernel is None:
        plan = model._plan
        if method == "dqs":
            from posecli.kernels.dqs import DualQuatSkinner

            kernel = DualQuatSkinner(plan.influences)
        else:
            from posecli.kernels.cor import CentreSkinner

            kernel = CentreSkinner(plan.influences, model_centres(model), plan.joint_template)
        model._skinners[method] = kernel
    return kernel
