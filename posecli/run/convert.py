"""``posecli convert``: any readable model to posecli's native NPZ, losslessly.

Arrays keep the precision the source file has (float64 stays float64, float32 stays float32);
family facts (joint names, shape / expression split, hand PCA, landmarks) travel in the native
keys and ``metadata``, so the converted file poses exactly like the original.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from posecli.errors import PosecliError
from posecli.io import atomic_write, check_output
from posecli.model.body import BodyModel
from posecli.readers import builtin
from posecli.readers.native import model_from_arrays, model_to_arrays
from posecli.readers.smpl import family_arrays, read_source

__all__ = ["convert_model", "model_npz_bytes"]

_FLOAT_KEYS = ("v_template", "weights", "J_regressor", "shapedirs", "posedirs")


def model_npz_bytes(model: BodyModel, *, float_dtype: object = None,
                    compress: bool = False) -> bytes:
    """The native NPZ file of ``model`` as bytes; float arrays in ``float_dtype`` (default the
    model's dtype)."""
    arrays = model_to_arrays(model)
    if float_dtype is not None:
        arrays = {k: (v.astype(float_dtype) if v.dtype.kind == "f" else v)
                  for k, v in arrays.items()}
    buffer = io.BytesIO()
    (np.savez_compressed if compress else np.savez)(buffer, **arrays)
    return buffer.getvalue()


def _read_full(src: str | Path) -> tuple[BodyModel, np.dtype]:
    """The source model in float64 and the float dtype its file stores."""
    text = str(src)
    if not Path(text).exists() and text in builtin.BUILTINS:
        return builtin.load(text, dtype=np.float64), np.dtype(np.float64)
    path = Path(text)
    if path.suffix.lower() not in (".npz", ".pkl"):
        raise PosecliError(f"{path}: unknown model format '{path.suffix}', expected .npz or "
                           ".pkl (or the name of a built-in model)")
    fmt = path.suffix.lower()[1:]
    arrays = family_arrays(read_source(path), source=str(path), fmt=fmt)
    model = model_from_arrays(arrays, source=str(path), dtype=np.float64, name=path.stem)
    kinds = [np.asarray(arrays[k]).dtype for k in _FLOAT_KEYS
             if k in arrays and np.asarray(arrays[k]).dtype.kind == "f"]
    stored = np.result_type(*kinds) if kinds else np.dtype(np.float64)
    return model, np.dtype(np.float32 if stored == np.float32 else np.float64)


def _is_stream(path: Path) -> bool:
    """Whether ``path`` is a character device or a FIFO (written to as it stands)."""
    import stat

    try:
        mode = path.stat().st_mode
    except OSError:
        return False
    return stat.S_ISCHR(mode) or stat.S_ISFIFO(mode)


def convert_model(src: str | Path, dst: str | Path, *, compress: bool = False,
                  cor_centers: bool = False) -> BodyModel:
    """Read ``src`` (any readable model file or a built-in name) and write it to ``dst`` as a
    native NPZ (with centres of rotation for ``skinning="cor"`` when ``cor_centers``, computed
    if the source has none). Returns the model as read (float64)."""
    dst = Path(dst)
    if dst.suffix.lower() != ".npz" and not _is_stream(dst):
        raise PosecliError(f"{dst}: expected an output path ending in .npz, found "
                           f"'{dst.suffix or 'no extension'}'")
    check_output(dst)  # missing folders are created when writing
    model, stored = _read_full(src)
    if cor_centers:
        model.centres_of_rotation()
    atomic_write(dst, model_npz_bytes(model, float_dtype=stored, compress=compress))
    return model
