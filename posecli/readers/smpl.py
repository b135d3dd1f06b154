"""Readers for the SMPL family's files as users download them.

- ``.pkl``: the official Python-2 pickles (numpy arrays, a scipy sparse ``J_regressor``, chumpy
  ``shapedirs``), read through :mod:`posecli.readers.pickle_safe`;
- ``.npz``: smplx-style files (``SMPL_*.npz``, ``SMPLH_*.npz``, AMASS ``model.npz``,
  ``SMPLX_*.npz``, which also hold pickled dicts such as ``joint2num``: those are left unread
  unless a key posecli uses is stored that way) and posecli's own native NPZ.

Both become arrays in the native layout (family joint names, shape/expression split and hand
and landmark extras in place) and are validated by :func:`native.model_from_arrays`, the one
path every model takes.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from posecli import limits
from posecli.errors import PosecliError
from posecli.model.body import BodyModel
from posecli.model.families import detect_family, shape_layout, shape_names
from posecli.readers import native
from posecli.readers.npz import shown
from posecli.readers.pickle_types import SparseMatrix

__all__ = ["family_arrays", "load_npz", "load_pkl", "read_source"]

# Keys read as they are (native names); everything else a file holds is listed as ignored.
_CORE = ("v_template", "f", "weights", "kintree_table", "parents", "J_regressor",
         "J_regressor_data", "J_regressor_indices", "J_regressor_indptr", "J_regressor_shape",
         "shapedirs", "posedirs", "joint_names", "shape_names", "format_version")
# Keys that describe the model and must say what posecli computes.
_EXPECTED = {"bs_style": "lbs", "bs_type": "lrotmin"}
# The keys read at all (the others are listed, never inflated).
_USED = frozenset((*_CORE, *native.EXTRA_KEYS, *_EXPECTED, "metadata"))
_EXPECTED_MEANING = {"bs_style": "linear blend skinning",
                     "bs_type": "pose correctives from rotation matrices minus identity"}


def read_source(path: str | Path, *, keep_sparse: bool = False) -> dict[str, Any]:
    """The raw key -> value dict of a ``.pkl`` or ``.npz`` model file, nothing validated yet.
    NPZ object arrays come back as unread :class:`native.PickledMember`; a pickle's sparse
    matrices as dense arrays, or with ``keep_sparse`` as ``SparseMatrix`` (sized up against
    the model before they are made dense)."""
    path = Path(path)
    if path.suffix.lower() == ".pkl":
        from posecli.readers.pickle_safe import load_pickle

        raw = load_pickle(path, keep_sparse=keep_sparse)
        if not isinstance(raw, dict):
            raise PosecliError(f"{path}: expected a pickled dict of model arrays, found a "
                               f"{type(raw).__name__}")
        return {(k.decode("latin-1") if isinstance(k, bytes) else str(k)): v
                for k, v in raw.items()}
    return native.read_npz(path, keep_objects=True, keys=_USED)


def _unpickled(value: Any) -> Any:
    """``value``, a pickled NPZ member decoded safely (sparse matrices kept sparse)."""
    if isinstance(value, native.PickledMember):
        from posecli.readers.pickle_safe import load_npz_member

        return load_npz_member(value.path, value.key, keep_sparse=True)
    return value


def _sparse_regressor(raw: dict[str, Any], source: str) -> dict[str, Any]:
    """``raw`` with a sparse ``J_regressor`` as the CSR keys of the native layout, whose shape
    :func:`native.model_from_arrays` checks against (J, V) before it makes the matrix dense."""
    if "J_regressor" not in raw:
        return raw
    value = _unpickled(raw["J_regressor"])
    if not isinstance(value, SparseMatrix):
        return {**raw, "J_regressor": value}
    limits.check("JOINTS", value.shape[0], f"{source}: key 'J_regressor': rows")
    data, indices, indptr = value.csr()
    out = {k: v for k, v in raw.items() if k != "J_regressor"}
    out.update(J_regressor_data=data, J_regressor_indices=indices, J_regressor_indptr=indptr,
               J_regressor_shape=np.array(value.shape, dtype=np.int64))
    return out


def _plain(value: Any, key: str, source: str) -> Any:
    """A value of a key posecli uses, as a numpy array (pickled NPZ members decoded safely)."""
    value = _unpickled(value)
    if isinstance(value, SparseMatrix):
        rows, cols = value.shape
        limits.check("ARRAY_BYTES", rows * cols * 8,
                     f"{source}: key '{shown(key)}': the sparse matrix made dense")
        value = value.dense()
    if isinstance(value, np.ndarray) and value.dtype.kind == "O" and value.shape == ():
        value = value[()]
    if isinstance(value, bytes):
        value = value.decode("latin-1")
    try:
        arr = np.asarray(value)
    except (ValueError, TypeError):
        raise PosecliError(f"{source}: key '{shown(key)}': expected an array, found a "
                           f"{type(value).__name__}") from None
    if arr.dtype.kind == "O":
        raise PosecliError(f"{source}: key '{shown(key)}': expected a numeric array, found "
                           f"{type(value).__name__} of objects")
    return arr


def _text(value: Any) -> str:
    arr = np.asarray(value)
    item = arr.item() if arr.size == 1 else value
    return item.decode("latin-1") if isinstance(item, bytes) else str(item)


def _existing_metadata(raw: dict[str, Any], source: str) -> dict[str, Any]:
    if "metadata" not in raw:
        return {}
    text = _plain(raw["metadata"], "metadata", source)
    if text.dtype.kind not in "US" or text.ndim != 0:
        raise PosecliError(f"{source}: key 'metadata': expected a JSON string, found "
                           f"{text.dtype} array of shape {shown(text.shape)}")
    return native.parse_metadata(_text(text), source)


def family_arrays(raw: dict[str, Any], *, source: str, fmt: str = "npz") -> dict[str, Any]:
    """Arrays of a family file (or a native file) in the native layout, with the family's joint
    names, shape names, extras and family facts in ``metadata``; validation of sizes and values
    is left to :func:`native.model_from_arrays`."""
    for key, want in _EXPECTED.items():
        if key in raw and _text(_plain(raw[key], key, source)) != want:
            found = _text(_plain(raw[key], key, source))
            raise PosecliError(f"{source}: key '{key}': expected '{want}' "
                               f"({_EXPECTED_MEANING[key]}), found '{shown(found)}'")
    raw = _sparse_regressor(raw, source)
    arrays = {k: _plain(raw[k], k, source) for k in _CORE if k in raw}
    arrays.update({k: _plain(raw[k], k, source) for k in native.EXTRA_KEYS if k in raw})
    shapedirs = arrays.get("shapedirs")
    if shapedirs is not None and shapedirs.ndim == 2:  # one shape component stored flat
        arrays["shapedirs"] = shapedirs[:, :, None]
    meta = _existing_metadata(raw, source)
    parents = native.read_parents(arrays, source)
    fam = detect_family(parents, raw.keys(), declared=meta.get("family"), source=source)
    if fam is not None:
        arrays.setdefault("joint_names", np.array(fam.joint_names))
        meta["family"] = fam.name
    s = arrays["shapedirs"].shape[-1] if "shapedirs" in arrays else 0
    layout = shape_layout(fam, s)
    if all(k in meta for k in ("num_shape", "expression_start", "num_expression")):
        layout = tuple(meta[k] for k in ("num_shape", "expression_start", "num_expression"))
        if (not all(isinstance(n, int) and n >= 0 for n in layout)
                or layout[0] > s or layout[1] + layout[2] > s):
            raise PosecliError(f"{source}: key 'metadata': shape layout {list(layout)} "
                               f"(num_shape, expression_start, num_expression) does not fit "
                               f"{s} shape components")
    elif fam is not None:
        meta.update(zip(("num_shape", "expression_start", "num_expression"), layout,
                        strict=True))
    if fam is not None and "shape_names" not in arrays:
        arrays["shape_names"] = np.array(shape_names(fam, s), dtype="U")
    meta.setdefault("units", "m")
    meta.setdefault("up_axis", "y")
    if "format_version" not in raw:
        meta.setdefault("source_format", fmt)
        ignored = sorted(set(raw) - set(_CORE) - set(native.EXTRA_KEYS) - set(_EXPECTED)
                         - {"metadata"})
        if ignored:
            meta.setdefault("ignored_keys", ignored)
    arrays["metadata"] = np.array(json.dumps(meta, sort_keys=True))
    return arrays


def _load(path: str | Path, fmt: str, dtype: Any) -> BodyModel:
    path = Path(path)
    arrays = family_arrays(read_source(path, keep_sparse=True), source=str(path), fmt=fmt)
    return native.model_from_arrays(arrays, source=str(path), dtype=dtype, name=path.stem)


def load_npz(path: str | Path, *, dtype: Any = np.float32) -> BodyModel:
    """A model from a native or smplx-style NPZ file."""
    return _load(path, "npz", dtype)


def load_pkl(path: str | Path, *, dtype: Any = np.float32) -> BodyModel:
    """A model from an official SMPL-family pickle (read without running anything in it)."""
    return _load(path, "pkl", dtype)
