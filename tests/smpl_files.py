"""Synthetic SMPL-family files in each family's exact layout, for the tests.

Same keys, dtypes, shapes and pickling as the official files, random values:

- :class:`Py2Pickler` writes protocol-2 pickles the way Python 2's cPickle did (byte strings as
  ``SHORT_BINSTRING`` / ``BINSTRING`` latin-1, globals memoised and fetched back with
  ``BINGET``), with numpy arrays, scipy sparse matrices and chumpy objects spelled out as the
  opcodes those libraries produced, so no chumpy (and no scipy) is needed to write them;
- :func:`family_arrays` makes the arrays of a model of one family, :func:`write_pkl` and
  :func:`write_npz` store them as the official pickles and the smplx-style NPZ files.
"""

from __future__ import annotations

import pickle
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from smplx_tables import FAMILY

_ROOT = 4294967295
FACES = {name: facts[1] for name, facts in FAMILY.items()}


@dataclass(frozen=True)
class Global:
    module: str
    name: str


@dataclass(frozen=True)
class Reduce:
    func: Global
    args: tuple


@dataclass(frozen=True)
class NewObj:
    """A new-style object: ``cls.__new__(cls)`` then ``BUILD`` with its ``__dict__``."""

    cls: Global
    state: Any


@dataclass(frozen=True)
class Unicode:
    """A Python-2 ``unicode`` object (``BINUNICODE``); plain ``str`` is written as a byte string."""

    text: str


class Py2Pickler:
    """Protocol-2 pickle bytes as Python 2 wrote them (see the module docstring)."""

    def __init__(self) -> None:
        self.out = bytearray()
        self.memo: dict[Global, int] = {}

    def dumps(self, obj: Any) -> bytes:
        self.out += b"\x80\x02"
        self.save(obj)
        self.out += b"."
        return bytes(self.out)

    def _put(self) -> int:
        index = len(self.memo)
        self.out += b"q" + bytes([index]) if index < 256 else b"r" + struct.pack("<I", index)
        return index

    def save(self, obj: Any) -> None:  # noqa: C901 - one branch per pickle opcode family
        out = self.out
        if obj is None:
            out += b"N"
        elif obj is True or obj is False:
            out += b"\x88" if obj else b"\x89"
        elif isinstance(obj, (int, np.integer)) and not isinstance(obj, bool):
            obj = int(obj)
            if 0 <= obj < 256:
                out += b"K" + bytes([obj])
            elif 0 <= obj < 65536:
                out += b"M" + struct.pack("<H", obj)
            elif -2**31 <= obj < 2**31:
                out += b"J" + struct.pack("<i", obj)
            else:
                raw = obj.to_bytes((obj.bit_length() + 8) // 8, "little", signed=True)
                out += b"\x8a" + bytes([len(raw)]) + raw
        elif isinstance(obj, float):
            out += b"G" + struct.pack(">d", obj)
        elif isinstance(obj, (str, bytes)):
            raw = obj.encode("latin-1") if isinstance(obj, str) else obj
            out += (b"U" + bytes([len(raw)]) if len(raw) < 256
                    else b"T" + struct.pack("<i", len(raw))) + raw
        elif isinstance(obj, Unicode):
            raw = obj.text.encode("utf-8")
            out += b"X" + struct.pack("<I", len(raw)) + raw
        elif isinstance(obj, tuple):
            if not obj:
                out += b")"
            elif len(obj) <= 3:
                for item in obj:
                    self.save(item)
                out += {1: b"\x85", 2: b"\x86", 3: b"\x87"}[len(obj)]
            else:
                out += b"("
                for item in obj:
                    self.save(item)
                out += b"t"
        elif isinstance(obj, list):
            out += b"]"
            if obj:
                out += b"("
                for item in obj:
                    self.save(item)
                out += b"e"
        elif isinstance(obj, dict):
            out += b"}"
            if obj:
                out += b"("
                for key, value in obj.items():
                    self.save(key)
                    self.save(value)
                out += b"u"
        elif isinstance(obj, Global):
            if obj in self.memo:
                index = self.memo[obj]
                out += b"h" + bytes([index]) if index < 256 else b"j" + struct.pack("<I", index)
            else:
                out += b"c" + f"{obj.module}\n{obj.name}\n".encode()
                self.memo[obj] = self._put()
        elif isinstance(obj, Reduce):
            self.save(obj.func)
            self.save(obj.args)
            out += b"R"
        elif isinstance(obj, NewObj):
            self.save(obj.cls)
            out += b")\x81"
            self.save(obj.state)
            out += b"b"
        elif isinstance(obj, np.dtype):
            self.save(Reduce(Global("numpy", "dtype"), (obj.str[1:], 0, 1)))
            order = obj.str[0] if obj.itemsize > 1 else "|"
            self.save((3, order, None, None, None, -1, -1, 0))
            out += b"b"
        elif isinstance(obj, np.ndarray):
            self.save(Reduce(Global("numpy.core.multiarray", "_reconstruct"),
                             (Global("numpy", "ndarray"), (0,), "b")))
            data = np.ascontiguousarray(obj)
            self.save((1, tuple(int(n) for n in obj.shape), obj.dtype, False, data.tobytes()))
            out += b"b"
        else:
            raise TypeError(f"cannot write {type(obj).__name__}")


def py2_dumps(obj: Any) -> bytes:
    return Py2Pickler().dumps(obj)


def chumpy_ch(x: np.ndarray) -> NewObj:
    """A pickled ``chumpy.ch.Ch`` holding ``x``, with the bookkeeping chumpy stored."""
    return NewObj(Global("chumpy.ch", "Ch"), {
        "_dirty_vars": Reduce(Global("__builtin__", "set"), (["x"],)),
        "_itr": None, "_depends_on_deps": {}, "_make_dense": False, "_make_sparse": False,
        "x": x})


def chumpy_select(a: NewObj, idxs: np.ndarray, shape: tuple) -> NewObj:
    return NewObj(Global("chumpy.reordering", "Select"), {
        "_dirty_vars": Reduce(Global("__builtin__", "set"), (["a", "idxs"],)),
        "_itr": None, "_depends_on_deps": {}, "_make_dense": False, "_make_sparse": False,
        "a": a, "idxs": idxs, "preferred_shape": shape})


def csc_matrix(dense: np.ndarray) -> NewObj:
    """A pickled ``scipy.sparse.csc.csc_matrix`` (old scipy's module path) of ``dense``."""
    cols = [np.flatnonzero(dense[:, j]) for j in range(dense.shape[1])]
    indptr = np.concatenate([[0], np.cumsum([len(c) for c in cols])]).astype(np.int32)
    indices = np.concatenate(cols).astype(np.int32)
    data = np.concatenate([dense[c, j] for j, c in enumerate(cols)]).astype(np.float64)
    return NewObj(Global("scipy.sparse.csc", "csc_matrix"), {
        "_shape": tuple(int(n) for n in dense.shape), "maxprint": 50, "format": "csc",
        "indices": indices, "indptr": indptr, "data": data, "_has_sorted_indices": True})


def family_arrays(family: str, *, num_betas: int, seed: int = 0) -> dict[str, Any]:
    """Random arrays of one family's model with the official keys, dtypes and shapes."""
    v, _, names, parents, hands = FAMILY[family]
    rng = np.random.default_rng(seed)
    j = len(parents)
    top = np.argpartition(rng.random((v, j)), 4, axis=1)[:, :4]
    weights = np.zeros((v, j))
    np.put_along_axis(weights, top, rng.random((v, 4)) + 0.1, axis=1)
    weights /= weights.sum(axis=1, keepdims=True)
    regressor = np.zeros((j, v))
    for row in regressor:
        idx = rng.choice(v, size=8, replace=False)
        row[idx] = rng.random(8) + 0.1
    regressor /= regressor.sum(axis=1, keepdims=True)
    v_template = rng.normal(scale=0.3, size=(v, 3))
    kintree = np.array([parents, np.arange(j)], dtype=np.int64)
    kintree[0, 0] = _ROOT
    arrays: dict[str, Any] = {
        "v_template": v_template,
        "f": rng.integers(0, v, size=(FACES[family], 3)).astype(np.uint32),
        "weights": weights,
        "kintree_table": kintree,
        "J_regressor": regressor,
        "J": regressor @ v_template,
        "shapedirs": (0.01 * rng.standard_normal((v, 3, num_betas), dtype=np.float32)
                      ).astype(np.float64),
        "posedirs": (0.01 * rng.standard_normal((v, 3, 9 * (j - 1)), dtype=np.float32)
                     ).astype(np.float64),
        "bs_style": "lbs",
        "bs_type": "lrotmin",
    }
    for suffix in hands:
        arrays[f"hands_components{suffix}"] = rng.normal(scale=0.3, size=(45, 45))
        arrays[f"hands_mean{suffix}"] = rng.normal(scale=0.3, size=45)
        arrays[f"hands_coeffs{suffix}"] = rng.normal(size=(12, 45))
    if family == "smplx":
        arrays["lmk_faces_idx"] = rng.integers(0, FACES[family], size=51).astype(np.int64)
        bary = rng.random((51, 3)) + 0.05
        arrays["lmk_bary_coords"] = bary / bary.sum(axis=1, keepdims=True)
        arrays["dynamic_lmk_faces_idx"] = rng.integers(0, FACES[family], size=(79, 17))
        dyn = rng.random((79, 17, 3)) + 0.05
        arrays["dynamic_lmk_bary_coords"] = dyn / dyn.sum(axis=2, keepdims=True)
        arrays["vt"] = rng.random((11313, 2))
        arrays["ft"] = rng.integers(0, 11313, size=(FACES[family], 3)).astype(np.uint32)
        arrays["joint2num"] = np.array({n: i for i, n in enumerate(names)},
                                       dtype=object)
        arrays["part2num"] = np.array({"body": 0, "face": 1}, dtype=object)
    return arrays


def write_pkl(path: Path, arrays: dict[str, Any]) -> Path:
    """The official pickle: J_regressor (and its prior) scipy CSC, shapedirs a chumpy Ch, J a
    chumpy Select, the rest numpy arrays and byte strings, all as Python 2 wrote them."""
    obj: dict[str, Any] = {}
    for key, value in arrays.items():
        if key in ("joint2num", "part2num"):
            continue
        if key == "J_regressor":
            obj[key] = csc_matrix(value)
            obj["J_regressor_prior"] = csc_matrix(value)
        elif key == "shapedirs":
            obj[key] = chumpy_ch(value)
        elif key == "J":
            obj[key] = chumpy_select(chumpy_ch(value.ravel()), np.arange(value.size),
                                     value.shape)
        else:
            obj[key] = value
    obj["weights_prior"] = arrays["weights"]
    obj["vert_sym_idxs"] = np.arange(len(arrays["v_template"]), dtype=np.int64)
    obj["pose_training_info"] = {"nPoses": 1786, "nSubjects": 40, "sources": ["caesar", 3.5]}
    path.write_bytes(py2_dumps(obj))
    return path


def write_npz(path: Path, arrays: dict[str, Any], *, drop: tuple[str, ...] = ()) -> Path:
    """The smplx-style NPZ: every array dense, strings as 0-d text arrays, dicts as object
    arrays (as np.savez stores them)."""
    out = {k: (np.array(v) if isinstance(v, str) else v) for k, v in arrays.items()
           if k not in drop}
    np.savez(path, **out)
    return path


def pickle_roundtrip_check(obj: Any) -> Any:
    """``obj`` written by :class:`Py2Pickler` and read by the stock unpickler with only the
    builtins it needs (a check of the writer itself, for plain data)."""
    return pickle.loads(py2_dumps(obj), encoding="latin1")
