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

from posecli.errors import PosecliError
from posecli.readers.pickle_types import (
    ChReshape,
    ChSelect,
    ChTranspose,
    Chumpy,
    Coo,
    Csc,
    Csr,
    Dtype,
    Frombuffer,
    NdarrayType,
    ObjectType,
    Refused,
    Scalar,
    Stand,
    codecs_encode,
    make_frozenset,
    make_set,
    reconstruct,
    reconstructor,
)

__all__ = ["load_pickle", "loads_pickle", "load_npz_member"]

_MAX_DEPTH = 100


_NUMPY_CORE = ("numpy.core.multiarray", "numpy._core.multiarray")
_SPARSE_MODULES = ("scipy.sparse", "scipy.sparse.csc", "scipy.sparse._csc", "scipy.sparse.csr",
                   "scipy.sparse._csr", "scipy.sparse.coo", "scipy.sparse._coo",
                   "scipy.sparse._arrays")
_SPARSE = {"csc_matrix": Csc, "csc_array": Csc, "csr_matrix": Csr, "csr_array": Csr,
           "coo_matrix": Coo, "coo_array": Coo}
_CHUMPY = {("chumpy.ch", "Ch"): Chumpy, ("chumpy", "Ch"): Chumpy,
           ("chumpy.reordering", "Select"): ChSelect,
           ("chumpy.reordering", "Reshape"): ChReshape,
           ("chumpy.reordering", "transpose"): ChTranspose}
_ALLOWED: dict[tuple[str, str], Any] = {
    **{(m, "_reconstruct"): reconstruct for m in _NUMPY_CORE},
    **{(m, "scalar"): Scalar for m in _NUMPY_CORE},
    **{(m, "_frombuffer"): Frombuffer for m in ("numpy.core.numeric", "numpy._core.numeric")},
    ("numpy", "ndarray"): NdarrayType,
    ("numpy", "matrix"): NdarrayType,
    ("numpy.matrixlib.defmatrix", "matrix"): NdarrayType,
    ("numpy", "dtype"): Dtype,
    **{(m, n): c for m in _SPARSE_MODULES for n, c in _SPARSE.items()},
    **_CHUMPY,
    ("copy_reg", "_reconstructor"): reconstructor,
    ("copyreg", "_reconstructor"): reconstructor,
    ("__builtin__", "object"): ObjectType,
    ("builtins", "object"): ObjectType,
    ("__builtin__", "set"): make_set,
    ("builtins", "set"): make_set,
    ("__builtin__", "frozenset"): make_frozenset,
    ("builtins", "frozenset"): make_frozenset,
    ("_codecs", "encode"): codecs_encode,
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
            raise Refused(f"the pickle asks for '{module}.{name}', {what}; refused, nothing "
                           "in the file was run") from None

    def persistent_load(self, pid: Any) -> Any:
        raise Refused("the pickle refers to persistent objects; refused, nothing in the file "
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
            raise Refused("the pickle holds a cyclic structure")
        if depth > _MAX_DEPTH:
            raise Refused(f"the pickle nests deeper than {_MAX_DEPTH} levels")
        busy.add(key)

        def sub(y: Any) -> Any:
            return walk(y, depth + 1)

        if isinstance(x, Stand):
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
        elif isinstance(x, type) or x is reconstruct:
            raise Refused(f"the pickle leaves a bare {getattr(x, '__name__', x)!r} in its data")
        else:
            raise Refused(f"the pickle holds a {type(x).__name__}, not model data")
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
    except Refused as exc:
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
    from posecli.io import read_bytes

    return loads_pickle(read_bytes(path), str(path))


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
