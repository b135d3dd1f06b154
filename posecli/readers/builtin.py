"""Built-in models: name -> description and loader. Data files live in ``posecli/data``."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from posecli.model.body import BodyModel

DATA = Path(__file__).resolve().parent.parent / "data"

# name -> (one-line description, native NPZ file in DATA or None when generated in code)
BUILTINS: dict[str, tuple[str, str | None]] = {
    "tiny": ("small synthetic humanoid (one closed surface), SMPL's 24 joint names, 4 named "
             "shape parameters, pose correctives (made in code, for tests and examples)", None),
}
if (DATA / "makehuman.npz").exists():
    BUILTINS = {"makehuman": ("MakeHuman base mesh (CC0) with the game_engine rig",
                              "makehuman.npz"), **BUILTINS}


@lru_cache(maxsize=8)
def _load(name: str, dtype: str) -> BodyModel:
    from posecli.readers.native import MODEL_KEYS, model_from_arrays, read_npz

    filename = BUILTINS[name][1]
    if filename is None:
        from posecli.model.synthetic import humanoid_arrays

        arrays = humanoid_arrays()
    else:
        arrays = read_npz(DATA / filename, keys=MODEL_KEYS)
    return model_from_arrays(arrays, source=f"built-in:{name}", dtype=dtype, name=name)


def load(name: str, *, dtype: Any = np.float32) -> BodyModel:
    """The built-in model ``name`` (cached: models are read-only)."""
    return _load(name, np.dtype(dtype).name)
