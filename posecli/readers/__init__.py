"""Model readers. :func:`load_model` takes a path or the name of a built-in model."""

from __future__ import annotations

import difflib
import os
from pathlib import Path
from typing import Any

import numpy as np

from posecli.errors import PosecliError
from posecli.model.body import BodyModel
from posecli.readers import builtin
from posecli.readers.native import model_from_arrays, model_to_arrays
from posecli.readers.smpl import load_npz, load_pkl
from posecli.textdocs import shown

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
    # A built-in name stays the built-in (a folder ``tiny`` in the working directory must not
    # shadow it) unless the argument looks like a path and is a file.
    separators = {"/", os.sep, os.altsep} - {None}
    looks_like_path = (any(sep in text for sep in separators)
                       or path.suffix.lower() in READERS)
    if text in builtin.BUILTINS and not (looks_like_path and path.is_file()):
        return builtin.load(text, dtype=dtype)
    if looks_like_path or path.exists():
        if not path.exists():
            raise PosecliError(f"{text}: no such file")
        if path.is_dir():
            raise PosecliError(f"{text}: expected a model file, found a folder")
        reader = READERS.get(path.suffix.lower())
        if reader is None:
            raise PosecliError(f"{path}: unknown model format {shown(path.suffix)}, expected one "
                               f"of {', '.join(sorted(READERS))}")
        return reader(path, dtype=dtype)
    close = difflib.get_close_matches(text, list(builtin.BUILTINS), n=3)
    hint = f"; did you mean {', '.join(close)}?" if close else (
        f"; built-in models: {', '.join(builtin.BUILTINS)}")
    raise PosecliError(f"{text}: no such model file or built-in model{hint}")
