"""Model readers. :func:`load_model` takes a path or the name of a built-in model."""

from __future__ import annotations

import difflib
from pathlib import Path
from typing import Any

import numpy as np

from posecli.errors import PosecliError
from posecli.model.body import BodyModel
from posecli.readers import builtin
from posecli.readers.native import model_from_arrays, model_to_arrays
from posecli.readers.smpl import load_npz, load_pkl

__all__ = ["load_model", "model_from_arrays", "model_to_arrays", "READERS"]

# File extension -> reader(path, dtype=...) -> BodyModel. One NPZ reader takes both posecli's
# native files and smplx-style ones; .pkl is the SMPL family's legacy pickle, read safely.
READERS = {".npz": load_npz, ".pkl": load_pkl}


def load_model(model: str | Path | BodyModel, *, dtype: Any = np.float32) -> BodyModel:
    """A model from a file path (by extension) or the name of a built-in model."""
    if isinstance(model, BodyModel):
        return model.astype(dtype)
    text = str(model)
    path = Path(text)
    if path.suffix.lower() in READERS or path.exists():
        if not path.exists():
            raise PosecliError(f"{path}: no such file")
        reader = READERS.get(path.suffix.lower())
        if reader is None:
            raise PosecliError(f"{path}: unknown model format '{path.suffix}', expected one of "
                               f"{', '.join(sorted(READERS))}")
        return reader(path, dtype=dtype)
    if text in builtin.BUILTINS:
        return builtin.load(text, dtype=dtype)
    close = difflib.get_close_matches(text, list(builtin.BUILTINS), n=3)
    hint = f"; did you mean {', '.join(close)}?" if close else (
        f"; built-in models: {', '.join(builtin.BUILTINS)}")
    raise PosecliError(f"{text}: no such model file or built-in model{hint}")
