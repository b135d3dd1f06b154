"""Stand-ins for the classes the SMPL family's pickles name (numpy arrays and dtypes, scipy
sparse matrices, chumpy arrays), used by :mod:`posecli.readers.pickle_safe`.

Each stand-in only records the state the pickle hands it; ``rebuild`` then makes the plain
value (a numpy array), checking sizes before allocating anything. Nothing here imports scipy or
chumpy, and nothing calls back into the pickle's data.
"""

from __future__ import annotations

import math
import pickle
from dataclasses import dataclass
from typing import Any

import numpy as np

# dtype kinds an array in a model file may have: bool, integers, floats, complex, bytes, text,
# and object arrays (whose items went through this same restricted reader).
_ARRAY_KINDS = "biufcSUO"


class Refused(Exception):
    """Raised inside the unpickler; turned into one PosecliError line by the public functions."""


class Stand:
    """Base of the stand-ins: they hold pickled state until :func:`_rebuild` turns them into
    plain values."""

    state: Any = None

    def __setstate__(self, state: Any) -> None:
        self.state = state

    def rebuild(self, rebuild: Any) -> Any:  # pragma: no cover - every subclass overrides
        raise NotImplementedError


# numpy -------------------------------------------------------------------------------------
class NdarrayType:
    """What the pickle's ``numpy.ndarray`` (or ``numpy.matrix``) global resolves to."""


class Dtype(Stand):
    def __init__(self, descr: Any, align: Any = False, copy: Any = False) -> None:
        if not isinstance(descr, str):
            raise Refused(f"numpy dtype described by {type(descr).__name__}, expected a "
                           "type code such as 'f8'")
        self.descr = descr
        self.state = None

    def rebuild(self, rebuild: Any) -> np.dtype:
        try:
            dtype = np.dtype(self.descr)
        except TypeError:
            raise Refused(f"unknown numpy type code {self.descr!r}") from None
        if dtype.kind == "V":
            raise Refused(f"numpy dtype {self.descr!r}: structured or raw-byte arrays are not "
                           "model arrays")
        if dtype.kind not in _ARRAY_KINDS:
            raise Refused(f"numpy dtype {self.descr!r} is not a plain numeric or text type")
        state = self.state
        if state is not None:
            if not isinstance(state, tuple) or len(state) < 8:
                raise Refused("malformed numpy dtype state")
            if state[3] is not None or state[4] is not None:
                raise Refused("structured numpy dtypes are not model arrays")
            if dtype.kind in "SU" and isinstance(state[5], int) and state[5] > 0:
                per_char = 4 if dtype.kind == "U" else 1
                dtype = np.dtype(f"{dtype.kind}{state[5] // per_char}")
            order = state[1]
            if order in ("<", ">") and dtype.itemsize > 1:
                dtype = dtype.newbyteorder(order)
        return dtype


def _dtype_of(value: Any, rebuild: Any) -> np.dtype:
    dtype = rebuild(value)
    if not isinstance(dtype, np.dtype):
        raise Refused(f"expected a numpy dtype, found {type(dtype).__name__}")
    return dtype


def _as_bytes(data: Any) -> bytes:
    if isinstance(data, str):  # a Python-2 byte string read as latin-1
        return data.encode("latin-1")
    if isinstance(data, (bytes, bytearray)):
        return bytes(data)
    if isinstance(data, pickle.PickleBuffer):
        return bytes(data.raw())
    raise Refused(f"array data given as {type(data).__name__}, expected bytes")


def _array_from(data: Any, dtype: np.dtype, shape: Any, fortran: bool, rebuild: Any):
    if (not isinstance(shape, tuple) or
            not all(isinstance(n, int) and not isinstance(n, bool) and n >= 0 for n in shape)):
        raise Refused(f"array shape {shape!r} is not a tuple of sizes")
    count = math.prod(shape)  # a Python int: a shape of (2**40, 2**40) must not wrap to 0
    order = "F" if fortran else "C"
    if dtype.kind == "O":
        rebuild.claim(count * 8, f"object array of shape {shape}")
        if not isinstance(data, list) or len(data) != count:
            raise Refused(f"object array of shape {shape} holds "
                           f"{len(data) if isinstance(data, list) else 'no list of'} items")
        out = np.empty(count, dtype=object)
        for i, item in enumerate(data):
            out[i] = rebuild(item)
        return out.reshape(shape, order=order)
    raw = _as_bytes(data)
    if count == 0 and not raw:
        return np.zeros(shape, dtype=dtype.newbyteorder("="), order=order)
    if len(raw) != count * dtype.itemsize:
        raise Refused(f"array of shape {shape} and dtype {dtype} needs "
                       f"{count * dtype.itemsize} bytes, the pickle holds {len(raw)}")
    rebuild.claim(len(raw), f"array of shape {shape}")
    flat = np.frombuffer(raw, dtype=dtype, count=count)
    out = flat.reshape(shape, order=order)
    return np.array(out, dtype=dtype.newbyteorder("="), order="C", copy=True)


class _Array(Stand):
    """An array made by numpy's ``_reconstruct(ndarray, (0,), b'b')``; its state is (version,
    shape, dtype, fortran, data)."""

    def __init__(self) -> None:
        self.state = None

    def rebuild(self, rebuild: Any) -> np.ndarray:
        state = self.state
        if not isinstance(state, tuple) or len(state) not in (4, 5):
            raise Refused("malformed numpy array state")
        shape, dtype, fortran, data = state[-4:]
        return _array_from(data, _dtype_of(dtype, rebuild), shape, bool(fortran), rebuild)


def reconstruct(subtype: Any, shape: Any, typecode: Any) -> _Array:
    if subtype is not NdarrayType:
        raise Refused(f"numpy array reconstructor called for {type(subtype).__name__}")
    return _Array()


class Scalar(Stand):
    def __init__(self, dtype: Any, data: Any = None) -> None:
        self.dtype, self.data, self.state = dtype, data, None

    def rebuild(self, rebuild: Any) -> Any:
        dtype = _dtype_of(self.dtype, rebuild)
        return _array_from(self.data, dtype, (), False, rebuild)[()]


class Frombuffer(Stand):
    """``numpy.core.numeric._frombuffer(buffer, dtype, shape, order)`` of protocol-5 pickles."""

    def __init__(self, buf: Any, dtype: Any, shape: Any, order: Any) -> None:
        self.args, self.state = (buf, dtype, shape, order), None

    def rebuild(self, rebuild: Any) -> np.ndarray:
        buf, dtype, shape, order = self.args
        return _array_from(buf, _dtype_of(dtype, rebuild), shape, order == "F", rebuild)


# scipy.sparse --------------------------------------------------------------------------------
class _Sparse(Stand):
    """A scipy sparse matrix, rebuilt dense from its ``__dict__`` (no scipy needed)."""

    layout = ""

    def rebuild(self, rebuild: Any) -> np.ndarray:
        state = self.state
        if not isinstance(state, dict):
            raise Refused(f"malformed scipy {self.layout} matrix state")
        state = {k: rebuild(v) for k, v in state.items()}
        shape = state.get("_shape", state.get("shape"))
        if (not isinstance(shape, tuple) or len(shape) != 2 or
                not all(isinstance(n, (int, np.integer)) and n >= 0 for n in shape)):
            raise Refused(f"scipy {self.layout} matrix with shape {shape!r}")
        rows, cols = int(shape[0]), int(shape[1])
        if self.layout == "coo" and "coords" in state:  # scipy >= 1.13 keeps (row, col)
            coords = state["coords"]
            if not isinstance(coords, tuple) or len(coords) != 2:
                raise Refused("scipy coo matrix whose coords are not (row, col)")
            state = {**state, "row": coords[0], "col": coords[1]}
        parts = ("row", "col", "data") if self.layout == "coo" else ("indices", "indptr", "data")
        arrays = [np.asarray(state.get(p)) for p in parts]
        if any(a.ndim != 1 for a in arrays) or arrays[2].dtype.kind not in "biuf":
            raise Refused(f"scipy {self.layout} matrix without 1-D {', '.join(parts)} arrays")
        data = arrays[2].astype(np.float64)
        if self.layout == "coo":
            r, c = arrays[0].astype(np.int64), arrays[1].astype(np.int64)
        else:
            indices, indptr = arrays[0].astype(np.int64), arrays[1].astype(np.int64)
            major = cols if self.layout == "csc" else rows
            if (len(indptr) != major + 1 or indptr[0] != 0 or np.any(np.diff(indptr) < 0)
                    or indptr[-1] != len(data) or len(indices) != len(data)):
                raise Refused(f"scipy {self.layout} matrix with an inconsistent index pointer")
            outer = np.repeat(np.arange(major), np.diff(indptr))
            r, c = (indices, outer) if self.layout == "csc" else (outer, indices)
        if len(r) != len(data) or len(c) != len(data):
            raise Refused(f"scipy {self.layout} matrix with index arrays of different lengths")
        if len(data) and (r.min() < 0 or r.max() >= rows or c.min() < 0 or c.max() >= cols):
            raise Refused(f"scipy {self.layout} matrix with indices outside {shape}")
        matrix = SparseMatrix((rows, cols), r, c, data)
        if rebuild.keep_sparse:
            return matrix
        rebuild.claim(rows * cols * 8, f"scipy {self.layout} matrix of shape {(rows, cols)} "
                                       "made dense")
        return matrix.dense()


@dataclass(frozen=True)
class SparseMatrix:
    """A pickled scipy sparse matrix kept sparse: ``shape (rows, cols)`` and its entries as
    COO arrays ``row``, ``col`` (int64) and ``data`` (float64); repeated entries add up."""

    shape: tuple[int, int]
    row: np.ndarray
    col: np.ndarray
    data: np.ndarray

    @property
    def nbytes(self) -> int:
        return self.row.nbytes + self.col.nbytes + self.data.nbytes

    def dense(self) -> np.ndarray:
        """The matrix as a dense float64 array (check its size first)."""
        out = np.zeros(self.shape, dtype=np.float64)
        np.add.at(out, (self.row, self.col), self.data)
        return out

    def csr(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(data, indices, indptr)`` in CSR order: rows ascending, a row's entries as stored;
        ``indptr`` has ``rows + 1`` entries (check the row count first)."""
        order = np.argsort(self.row, kind="stable")
        indptr = np.zeros(self.shape[0] + 1, dtype=np.int64)
        np.cumsum(np.bincount(self.row, minlength=self.shape[0]), out=indptr[1:])
        return self.data[order], self.col[order], indptr


class Csc(_Sparse):
    layout = "csc"


class Csr(_Sparse):
    layout = "csr"


class Coo(_Sparse):
    layout = "coo"


# chumpy ----------------------------------------------------------------------------------------
class Chumpy(Stand):
    """A chumpy node; its pickled state is its ``__dict__`` (terms, dterms and bookkeeping)."""

    name = "Ch"

    def term(self, key: str, rebuild: Any) -> Any:
        if not isinstance(self.state, dict) or key not in self.state:
            raise Refused(f"chumpy {self.name} without its '{key}' term")
        return rebuild(self.state[key])

    def array(self, key: str, rebuild: Any) -> np.ndarray:
        value = np.asarray(self.term(key, rebuild))
        if value.dtype.kind not in "biuf":
            raise Refused(f"chumpy {self.name} term '{key}' is not numeric")
        return value

    def rebuild(self, rebuild: Any) -> np.ndarray:
        x = self.array("x", rebuild)
        rebuild.claim(x.size * 8, f"chumpy array of shape {x.shape}")
        return np.array(x, dtype=np.float64)


class ChSelect(Chumpy):
    name = "Select"

    def rebuild(self, rebuild: Any) -> np.ndarray:
        flat = self.array("a", rebuild).ravel()
        idxs = self.array("idxs", rebuild).astype(np.int64).ravel()
        if idxs.size and (idxs.min() < -flat.size or idxs.max() >= flat.size):
            raise Refused("chumpy Select indices outside its array")
        rebuild.claim(idxs.size * flat.itemsize, f"chumpy Select of {idxs.size} items")
        out = flat[idxs]
        if isinstance(self.state, dict) and "preferred_shape" in self.state:
            shape = rebuild(self.state["preferred_shape"])
            try:
                out = out.reshape(shape)
            except (TypeError, ValueError):
                raise Refused(f"chumpy Select cannot take shape {shape!r}") from None
        return out


class ChReshape(Chumpy):
    name = "Reshape"

    def rebuild(self, rebuild: Any) -> np.ndarray:
        shape = self.term("newshape", rebuild)
        try:
            return self.array("a", rebuild).reshape(shape)
        except (TypeError, ValueError):
            raise Refused(f"chumpy Reshape to {shape!r} does not fit its array") from None


class ChTranspose(Chumpy):
    name = "transpose"

    def rebuild(self, rebuild: Any) -> np.ndarray:
        axes = rebuild(self.state.get("axes")) if isinstance(self.state, dict) else None
        a = self.array("a", rebuild)
        rebuild.claim(a.nbytes, "chumpy transpose")
        try:
            return np.ascontiguousarray(np.transpose(a, axes))
        except (TypeError, ValueError):
            raise Refused(f"chumpy transpose with axes {axes!r}") from None


# the rest ----------------------------------------------------------------------------------------
class ObjectType:
    """What ``__builtin__.object`` resolves to: only a base class for ``reconstructor``."""


def reconstructor(cls: Any, base: Any, state: Any) -> Stand:
    """Protocol 0/1 object creation (``copy_reg._reconstructor``), for the stand-ins only."""
    if not (isinstance(cls, type) and issubclass(cls, Stand)) or base is not ObjectType:
        raise Refused("copy_reg._reconstructor for something other than a model array")
    if state is not None:
        raise Refused("copy_reg._reconstructor with a base state")
    return cls.__new__(cls)


def codecs_encode(text: Any, encoding: Any = "utf-8") -> bytes:
    """How Python 3 writes ``bytes`` at protocols 0-2: ``_codecs.encode(text, 'latin1')``."""
    if not isinstance(text, str) or encoding not in ("latin1", "latin-1"):
        raise Refused("_codecs.encode used for something other than latin-1 bytes")
    return text.encode("latin-1")


def make_set(items: Any = ()) -> set:
    return set(items)


def make_frozenset(items: Any = ()) -> frozenset:
    return frozenset(items)
