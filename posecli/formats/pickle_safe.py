"""A restricted reader for the SMPL family's legacy pickles.

The official ``.pkl`` model files are Python-2 pickles of a dict holding numpy arrays, scipy
sparse matrices (``J_regressor``) and chumpy arrays (``shapedirs``). Reading them with plain
``pickle`` would run whatever callable a file names; reading them with chumpy needs a package
that no longer installs. This module reads them with neither:

- ``find_class`` answers only for the names such files contain (numpy's array and dtype
  reconstructors, scipy's sparse matrix classes, chumpy's array classes, ``set``), each with a
  stand-in defined here; any other name stops the load before anything runs;
- the stand-ins only record the state the pickle hands them; once the pickle is read, the result
  is walked and every stand-in is rebuilt as a plain numpy array (sparse matrices become dense,
  chumpy expressions are evaluated), checking sizes before allocating anything;
- Python-2 byte strings are read as latin-1, as numpy expects for array data.

No scipy, chumpy or torch import happens here.
"""

from __future__ import annotations

import io
import pickle
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import PosecliError

__all__ = ["load_pickle", "loads_pickle", "load_npz_member"]

_MAX_DEPTH = 100
# dtype kinds an array in a model file may have: bool, integers, floats, complex, bytes, text,
# and object arrays (whose items went through this same restricted reader).
_ARRAY_KINDS = "biufcSUO"


class _Refused(Exception):
    """Raised inside the unpickler; turned into one PosecliError line by the public functions."""


class _Stand:
    """Base of the stand-ins: they hold pickled state until :func:`_rebuild` turns them into
    plain values."""

    state: Any = None

    def __setstate__(self, state: Any) -> None:
        self.state = state

    def rebuild(self, rebuild: Any) -> Any:  # pragma: no cover - every subclass overrides
        raise NotImplementedError


# numpy -------------------------------------------------------------------------------------
class _NdarrayType:
    """What the pickle's ``numpy.ndarray`` (or ``numpy.matrix``) global resolves to."""


class _Dtype(_Stand):
    def __init__(self, descr: Any, align: Any = False, copy: Any = False) -> None:
        if not isinstance(descr, str):
            raise _Refused(f"numpy dtype described by {type(descr).__name__}, expected a "
                           "type code such as 'f8'")
        self.descr = descr
        self.state = None

    def rebuild(self, rebuild: Any) -> np.dtype:
        try:
            dtype = np.dtype(self.descr)
        except TypeError:
            raise _Refused(f"unknown numpy type code {self.descr!r}") from None
        if dtype.kind not in _ARRAY_KINDS or dtype.names is not None:
            raise _Refused(f"numpy dtype {self.descr!r} is not a plain numeric or text type")
        state = self.state
        if state is not None:
            if not isinstance(state, tuple) or len(state) < 8:
                raise _Refused("malformed numpy dtype state")
            if state[3] is not None or state[4] is not None:
                raise _Refused("structured numpy dtypes are not model arrays")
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
        raise _Refused(f"expected a numpy dtype, found {type(dtype).__name__}")
    return dtype


def _as_bytes(data: Any) -> bytes:
    if isinstance(data, str):  # a Python-2 byte string read as latin-1
        return data.encode("latin-1")
    if isinstance(data, (bytes, bytearray)):
        return bytes(data)
    if isinstance(data, pickle.PickleBuffer):
        return bytes(data.raw())
    raise _Refused(f"array data given as {type(data).__name__}, expected bytes")


def _array_from(data: Any, dtype: np.dtype, shape: Any, fortran: bool, rebuild: Any):
    if (not isinstance(shape, tuple) or
            not all(isinstance(n, int) and not isinstance(n, bool) and n >= 0 for n in shape)):
        raise _Refused(f"array shape {shape!r} is not a tuple of sizes")
    count = int(np.prod(shape, dtype=np.int64)) if shape else 1
    order = "F" if fortran else "C"
    if dtype.kind == "O":
        if not isinstance(data, list) or len(data) != count:
            raise _Refused(f"object array of shape {shape} holds "
                           f"{len(data) if isinstance(data, list) else 'no list of'} items")
        out = np.empty(count, dtype=object)
        for i, item in enumerate(data):
            out[i] = rebuild(item)
        return out.reshape(shape, order=order)
    raw = _as_bytes(data)
    if count == 0 and not raw:
        return np.zeros(shape, dtype=dtype.newbyteorder("="), order=order)
    if len(raw) != count * dtype.itemsize:
        raise _Refused(f"array of shape {shape} and dtype {dtype} needs "
                       f"{count * dtype.itemsize} bytes, the pickle holds {len(raw)}")
    flat = np.frombuffer(raw, dtype=dtype, count=count)
    out = flat.reshape(shape, order=order)
    return np.ascontiguousarray(out.astype(dtype.newbyteorder("="), copy=True))


class _Array(_Stand):
    """State of ``_reconstruct(ndarray, (0,), b'b')``: (version, shape, dtype, fortran, data)."""

    def __init__(self) -> None:
        self.state = None

    def rebuild(self, rebuild: Any) -> np.ndarray:
        state = self.state
        if not isinstance(state, tuple) or len(state) not in (4, 5):
            raise _Refused("malformed numpy array state")
        shape, dtype, fortran, data = state[-4:]
        return _array_from(data, _dtype_of(dtype, rebuild), shape, bool(fortran), rebuild)


def _reconstruct(subtype: Any, shape: Any, typecode: Any) -> _Array:
    if subtype is not _NdarrayType:
        raise _Refused(f"numpy array reconstructor called for {type(subtype).__name__}")
    return _Array()


class _Scalar(_Stand):
    def __init__(self, dtype: Any, data: Any = None) -> None:
        self.dtype, self.data, self.state = dtype, data, None

    def rebuild(self, rebuild: Any) -> Any:
        dtype = _dtype_of(self.dtype, rebuild)
        return _array_from(self.data, dtype, (), False, rebuild)[()]


class _Frombuffer(_Stand):
    """``numpy.core.numeric._frombuffer(buffer, dtype, shape, order)`` of protocol-5 pickles."""

    def __init__(self, buf: Any, dtype: Any, shape: Any, order: Any) -> None:
        self.args, self.state = (buf, dtype, shape, order), None

    def rebuild(self, rebuild: Any) -> np.ndarray:
        buf, dtype, shape, order = self.args
        return _array_from(buf, _dtype_of(dtype, rebuild), shape, order == "F", rebuild)


# scipy.sparse --------------------------------------------------------------------------------
class _Sparse(_Stand):
    """A scipy sparse matrix, rebuilt dense from its ``__dict__`` (no scipy needed)."""

    layout = ""

    def rebuild(self, rebuild: Any) -> np.ndarray:
        state = self.state
        if not isinstance(state, dict):
            raise _Refused(f"malformed scipy {self.layout} matrix state")
        state = {k: rebuild(v) for k, v in state.items()}
        shape = state.get("_shape", state.get("shape"))
        if (not isinstance(shape, tuple) or len(shape) != 2 or
                not all(isinstance(n, (int, np.integer)) and n >= 0 for n in shape)):
            raise _Refused(f"scipy {self.layout} matrix with shape {shape!r}")
        rows, cols = int(shape[0]), int(shape[1])
        parts = ("row", "col", "data") if self.layout == "coo" else ("indices", "indptr", "data")
        arrays = [np.asarray(state.get(p)) for p in parts]
        if any(a.ndim != 1 for a in arrays) or arrays[2].dtype.kind not in "biuf":
            raise _Refused(f"scipy {self.layout} matrix without 1-D {', '.join(parts)} arrays")
        data = arrays[2].astype(np.float64)
        if self.layout == "coo":
            r, c = arrays[0].astype(np.int64), arrays[1].astype(np.int64)
        else:
            indices, indptr = arrays[0].astype(np.int64), arrays[1].astype(np.int64)
            major = cols if self.layout == "csc" else rows
            if (len(indptr) != major + 1 or indptr[0] != 0 or np.any(np.diff(indptr) < 0)
                    or indptr[-1] != len(data) or len(indices) != len(data)):
                raise _Refused(f"scipy {self.layout} matrix with an inconsistent index pointer")
            outer = np.repeat(np.arange(major), np.diff(indptr))
            r, c = (indices, outer) if self.layout == "csc" else (outer, indices)
        if len(r) != len(data) or len(c) != len(data):
            raise _Refused(f"scipy {self.layout} matrix with index arrays of different lengths")
        if len(data) and (r.min() < 0 or r.max() >= rows or c.min() < 0 or c.max() >= cols):
            raise _Refused(f"scipy {self.layout} matrix with indices outside {shape}")
        dense = np.zeros((rows, cols), dtype=np.float64)
        np.add.at(dense, (r, c), data)
        return dense


class _Csc(_Sparse):
    layout = "csc"


class _Csr(_Sparse):
    layout = "csr"


class _Coo(_Sparse):
    layout = "coo"


# chumpy ----------------------------------------------------------------------------------------
class _Chumpy(_Stand):
    """A chumpy node; its pickled state is its ``__dict__`` (terms, dterms and bookkeeping)."""

    name = "Ch"

    def term(self, key: str, rebuild: Any) -> Any:
        if not isinstance(self.state, dict) or key not in self.state:
            raise _Refused(f"chumpy {self.name} without its '{key}' term")
        return rebuild(self.state[key])

    def array(self, key: str, rebuild: Any) -> np.ndarray:
        value = np.asarray(self.term(key, rebuild))
        if value.dtype.kind not in "biuf":
            raise _Refused(f"chumpy {self.name} term '{key}' is not numeric")
        return value

    def rebuild(self, rebuild: Any) -> np.ndarray:
        return np.array(self.array("x", rebuild), dtype=np.float64)


class _ChSelect(_Chumpy):
    name = "Select"

    def rebuild(self, rebuild: Any) -> np.ndarray:
        flat = self.array("a", rebuild).ravel()
        idxs = self.array("idxs", rebuild).astype(np.int64).ravel()
        if idxs.size and (idxs.min() < -flat.size or idxs.max() >= flat.size):
            raise _Refused("chumpy Select indices outside its array")
        out = flat[idxs]
        if isinstance(self.state, dict) and "preferred_shape" in self.state:
            shape = rebuild(self.state["preferred_shape"])
            try:
                out = out.reshape(shape)
            except (TypeError, ValueError):
                raise _Refused(f"chumpy Select cannot take shape {shape!r}") from None
        return out


class _ChReshape(_Chumpy):
    name = "Reshape"

    def rebuild(self, rebuild: Any) -> np.ndarray:
        shape = self.term("newshape", rebuild)
        try:
            return self.array("a", rebuild).reshape(shape)
        except (TypeError, ValueError):
            raise _Refused(f"chumpy Reshape to {shape!r} does not fit its array") from None


class _ChTranspose(_Chumpy):
    name = "transpose"

    def rebuild(self, rebuild: Any) -> np.ndarray:
        axes = rebuild(self.state.get("axes")) if isinstance(self.state, dict) else None
        try:
            return np.ascontiguousarray(np.transpose(self.array("a", rebuild), axes))
        except (TypeError, ValueError):
            raise _Refused(f"chumpy transpose with axes {axes!r}") from None


# the rest ----------------------------------------------------------------------------------------
class _ObjectType:
    """What ``__builtin__.object`` resolves to: only a base class for ``_reconstructor``."""


def _reconstructor(cls: Any, base: Any, state: Any) -> _Stand:
    """Protocol 0/1 object creation (``copy_reg._reconstructor``), for the stand-ins only."""
    if not (isinstance(cls, type) and issubclass(cls, _Stand)) or base is not _ObjectType:
        raise _Refused("copy_reg._reconstructor for something other than a model array")
    if state is not None:
        raise _Refused("copy_reg._reconstructor with a base state")
    return cls.__new__(cls)


def _codecs_encode(text: Any, encoding: Any = "utf-8") -> bytes:
    """How Python 3 writes ``bytes`` at protocols 0-2: ``_codecs.encode(text, 'latin1')``."""
    if not isinstance(text, str) or encoding not in ("latin1", "latin-1"):
        raise _Refused("_codecs.encode used for something other than latin-1 bytes")
    return text.encode("latin-1")


def _set(items: Any = ()) -> set:
    return set(items)


def _frozenset(items: Any = ()) -> frozenset:
    return frozenset(items)


_NUMPY_CORE = ("numpy.core.multiarray", "numpy._core.multiarray")
_SPARSE_MODULES = ("scipy.sparse", "scipy.sparse.csc", "scipy.sparse._csc", "scipy.sparse.csr",
                   "scipy.sparse._csr", "scipy.sparse.coo", "scipy.sparse._coo",
                   "scipy.sparse._arrays")
_SPARSE = {"csc_matrix": _Csc, "csc_array": _Csc, "csr_matrix": _Csr, "csr_array": _Csr,
           "coo_matrix": _Coo, "coo_array": _Coo}
_CHUMPY = {("chumpy.ch", "Ch"): _Chumpy, ("chumpy", "Ch"): _Chumpy,
           ("chumpy.reordering", "Select"): _ChSelect,
           ("chumpy.reordering", "Reshape"): _ChReshape,
           ("chumpy.reordering", "transpose"): _ChTranspose}
_ALLOWED: dict[tuple[str, str], Any] = {
    **{(m, "_reconstruct"): _reconstruct for m in _NUMPY_CORE},
    **{(m, "scalar"): _Scalar for m in _NUMPY_CORE},
    **{(m, "_frombuffer"): _Frombuffer for m in ("numpy.core.numeric", "numpy._core.numeric")},
    ("numpy", "ndarray"): _NdarrayType,
    ("numpy", "matrix"): _NdarrayType,
    ("numpy.matrixlib.defmatrix", "matrix"): _NdarrayType,
    ("numpy", "dtype"): _Dtype,
    **{(m, n): c for m in _SPARSE_MODULES for n, c in _SPARSE.items()},
    **_CHUMPY,
    ("copy_reg", "_reconstructor"): _reconstructor,
    ("copyreg", "_reconstructor"): _reconstructor,
    ("__builtin__", "object"): _ObjectType,
    ("builtins", "object"): _ObjectType,
    ("__builtin__", "set"): _set,
    ("builtins", "set"): _set,
    ("__builtin__", "frozenset"): _frozenset,
    ("builtins", "frozenset"): _frozenset,
    ("_codecs", "encode"): _codecs_encode,
}


class _Unpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str) -> Any:
        try:
            return _ALLOWED[(module, name)]
        except KeyError:
            if module.split(".")[0] == "chumpy":
                what = "a chumpy class this reader does not evaluate (Ch, Select, Reshape, " \
                       "transpose are read)"
            else:
                what = "not a model array type (numpy arrays, scipy sparse matrices and " \
                       "chumpy arrays are read)"
            raise _Refused(f"the pickle asks for '{module}.{name}', {what}; refused, nothing "
                           "in the file was run") from None

    def persistent_load(self, pid: Any) -> Any:
        raise _Refused("the pickle refers to persistent objects; refused, nothing in the file "
                       "was run")


def _rebuild(obj: Any) -> Any:
    """Replace every stand-in in ``obj`` by its plain value (shared references stay shared)."""
    done: dict[int, Any] = {}
    busy: set[int] = set()

    def walk(x: Any, depth: int = 0) -> Any:
        if isinstance(x, (str, bytes, int, float, complex, bool, type(None), np.generic)):
            return x
        key = id(x)
        if key in done:
            return done[key]
        if key in busy:
            raise _Refused("the pickle holds a cyclic structure")
        if depth > _MAX_DEPTH:
            raise _Refused(f"the pickle nests deeper than {_MAX_DEPTH} levels")
        busy.add(key)

        def sub(y: Any) -> Any:
            return walk(y, depth + 1)

        if isinstance(x, _Stand):
            out = x.rebuild(sub)
        elif isinstance(x, dict):
            out = {sub(k): sub(v) for k, v in x.items()}
        elif isinstance(x, (list, tuple, set, frozenset)):
            out = type(x)(sub(v) for v in x)
        elif isinstance(x, np.ndarray):
            if x.dtype.kind == "O":
                out = np.empty(x.shape, dtype=object)
                for idx in np.ndindex(x.shape):
                    out[idx] = sub(x[idx])
            else:
                out = x
        elif isinstance(x, np.dtype):
            out = x
        elif isinstance(x, type) or x is _reconstruct:
            raise _Refused(f"the pickle leaves a bare {getattr(x, '__name__', x)!r} in its data")
        else:
            raise _Refused(f"the pickle holds a {type(x).__name__}, not model data")
        busy.discard(key)
        done[key] = out
        return out

    return walk(obj)


def loads_pickle(data: bytes, source: str) -> Any:
    """Read a pickle through the restricted unpickler and return plain Python / numpy values.

    data : the pickle's bytes;  source : the name used in error messages (a path)
    Raises PosecliError naming ``source`` when the pickle is refused, truncated or corrupted.
    """
    if data[:4] == b"PK\x03\x04":
        raise PosecliError(f"{source}: expected a pickle, found a ZIP archive (an NPZ file with "
                           "the wrong extension?)")
    if not data:
        raise PosecliError(f"{source}: expected a pickle, found an empty file")
    try:
        raw = _Unpickler(io.BytesIO(data), encoding="latin1").load()
        return _rebuild(raw)
    except _Refused as exc:
        raise PosecliError(f"{source}: refused to read the pickle: {exc}") from None
    except RecursionError:
        raise PosecliError(f"{source}: refused to read the pickle: it nests too deeply") from None
    except MemoryError:
        raise PosecliError(f"{source}: refused to read the pickle: it asks for more memory "
                           "than is available") from None
    except (EOFError, pickle.UnpicklingError) as exc:
        detail = str(exc) or "it ends early"
        raise PosecliError(f"{source}: expected a complete pickle, found a truncated or "
                           f"corrupted file ({detail})") from None
    except (ValueError, TypeError, KeyError, IndexError, AttributeError, OverflowError,
            UnicodeError) as exc:
        raise PosecliError(f"{source}: expected a model pickle, found a corrupted file "
                           f"({type(exc).__name__}: {exc})") from None


def load_pickle(path: str | Path) -> Any:
    """Read the pickle file at ``path`` through the restricted unpickler (as
    :func:`loads_pickle`)."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise PosecliError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise PosecliError(f"{path}: expected a model file, found a folder") from None
    except PermissionError:
        raise PosecliError(f"{path}: permission denied") from None
    except OSError as exc:
        raise PosecliError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    return loads_pickle(data, str(path))


def load_npz_member(path: str | Path, key: str) -> Any:
    """The object array stored under ``key`` in the NPZ at ``path`` (an ``.npy`` member holding
    a pickle), read through the restricted unpickler. A 0-d array gives its single item."""
    source = f"{path}: key '{key}'"
    try:
        with zipfile.ZipFile(path) as archive, archive.open(f"{key}.npy") as member:
            version = np.lib.format.read_magic(member)
            if version == (1, 0):
                shape, fortran, dtype = np.lib.format.read_array_header_1_0(member)
            elif version == (2, 0):
                shape, fortran, dtype = np.lib.format.read_array_header_2_0(member)
            else:
                raise PosecliError(f"{source}: unsupported .npy version {version}")
            data = member.read()
    except PosecliError:
        raise
    except (OSError, KeyError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise PosecliError(f"{source}: cannot be read ({exc})") from None
    if dtype.kind != "O":
        raise PosecliError(f"{source}: expected an object array, found dtype {dtype}")
    value = loads_pickle(data, source)
    if isinstance(value, np.ndarray) and value.dtype == object and value.shape == ():
        return value[()]
    return value
