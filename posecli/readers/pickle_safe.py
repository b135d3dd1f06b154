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
import pickletools
import struct
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from posecli import limits
from posecli.errors import PosecliError
from posecli.readers.npz import read_object_member, shown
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
            raise Refused(f"the pickle asks for '{shown(module, 40)}.{shown(name, 40)}', "
                          f"{what}; refused, nothing in the file was run") from None

    def persistent_load(self, pid: Any) -> Any:
        raise Refused("the pickle refers to persistent objects; refused, nothing in the file "
                       "was run")


class _Walker:
    """Replaces every stand-in of an unpickled object by its plain value (shared references stay
    shared), within bounds: the bytes of the arrays it creates (``ARRAY_BYTES`` each,
    ``PICKLE_BYTES`` in all) are claimed before they are allocated, and the size each value
    would have if its shared references were copied out (as ``numpy.asarray`` of a list does)
    is bounded by ``PICKLE_BYTES`` too, so a small pickle of shared references cannot expand
    into gigabytes later."""

    def __init__(self, keep_sparse: bool = False) -> None:
        self.keep_sparse = keep_sparse  # scipy matrices as SparseMatrix, not made dense
        self.done: dict[int, Any] = {}
        self.sizes: dict[int, int] = {}
        self.busy: set[int] = set()
        self.keep: list[Any] = []  # the walked inputs stay alive, so their ids stay unique
        self.depth = 0
        self.created = 0
        self.bound = limits.limit("PICKLE_BYTES")
        self.last_size = 0

    def claim(self, nbytes: int, what: str = "an array") -> None:
        """Before allocating ``nbytes`` for ``what``."""
        limits.check("ARRAY_BYTES", nbytes, f"the pickle's {what}")
        self.created += nbytes
        limits.check("PICKLE_BYTES", self.created, "the pickle's arrays in all")

    def _expanded(self, size: int) -> int:
        if size > self.bound:
            _, meaning = limits.DEFAULTS["PICKLE_BYTES"]
            raise Refused(f"its shared references expand to {size:,} bytes, more than the "
                          f"limit of {self.bound:,} {meaning} (set POSECLI_MAX_PICKLE_BYTES "
                          "to raise it)")
        return size

    def __call__(self, x: Any) -> Any:
        if isinstance(x, (str, bytes)):
            self.last_size = len(x)
            return x
        if isinstance(x, (int, float, complex, bool, type(None), np.generic)):
            self.last_size = 8
            return x
        key = id(x)
        if key in self.done:
            self.last_size = self.sizes[key]
            return self.done[key]
        if key in self.busy:
            raise Refused("the pickle holds a cyclic structure")
        if self.depth > _MAX_DEPTH:
            raise Refused(f"the pickle nests deeper than {_MAX_DEPTH} levels")
        self.busy.add(key)
        self.depth += 1
        try:
            out, size = self._walk(x)
        finally:
            self.depth -= 1
        self.busy.discard(key)
        self.keep.append(x)
        self.done[key] = out
        self.sizes[key] = self.last_size = self._expanded(size)
        return out

    def _children(self, items: Any) -> tuple[list[Any], int]:
        out, size = [], 0
        for item in items:
            out.append(self(item))
            size += self.last_size
            self._expanded(size)
        return out, size

    def _walk(self, x: Any) -> tuple[Any, int]:
        if isinstance(x, Stand):
            out = x.rebuild(self)
            return out, max(getattr(out, "nbytes", 8), self.last_size)
        if isinstance(x, dict):
            keys, k_size = self._children(x.keys())
            values, v_size = self._children(x.values())
            return dict(zip(keys, values, strict=True)), k_size + v_size
        if isinstance(x, (list, tuple, set, frozenset)):
            items, size = self._children(x)
            return type(x)(items), size
        if isinstance(x, np.ndarray):
            if x.dtype.kind == "O":
                self.claim(x.size * 8, "object array")
                items, size = self._children(x.ravel().tolist())
                out = np.empty(x.size, dtype=object)
                out[:] = items
                return out.reshape(x.shape), size
            return x, x.nbytes
        if isinstance(x, np.dtype):
            return x, 8
        if isinstance(x, type) or x is reconstruct:
            raise Refused(f"the pickle leaves a bare {shown(getattr(x, '__name__', x))!r} in "
                          "its data")
        raise Refused(f"the pickle holds a {type(x).__name__}, not model data")


def _rebuild(obj: Any, keep_sparse: bool) -> Any:
    """Replace every stand-in in ``obj`` by its plain value, within the limits."""
    return _Walker(keep_sparse)(obj)


_OPCODES = {op.code.encode("latin-1") for op in pickletools.opcodes}
_MEMO_PUTS = {"PUT", "BINPUT", "LONG_BINPUT"}


class _Recorder:
    """What the opcode scan reads from a :class:`~posecli.io.BoundedReader`, kept for the
    unpickler (``read`` and ``readline`` as :mod:`pickletools` needs them)."""

    def __init__(self, reader: Any, head: bytes = b"") -> None:
        self.reader, self.parts, self.buf, self.off = reader, [], head, 0

    def _fill(self, need: int) -> None:
        """At least ``need`` bytes ahead, unless the input ends first."""
        rest = len(self.buf) - self.off
        if rest >= need:
            return
        ask = max(need - rest, min(1 << 16, self.reader.left))
        self.buf = self.buf[self.off:] + self.reader.read(ask)
        self.off = 0

    def read(self, n: int) -> bytes:
        self._fill(n)
        out = self.buf[self.off:self.off + n]
        self.off += len(out)
        self.parts.append(out)
        return out

    def readline(self) -> bytes:
        while True:
            end = self.buf.find(b"\n", self.off)
            if end >= 0:
                return self.read(end + 1 - self.off)
            rest = len(self.buf) - self.off
            self._fill(rest + 1)
            if len(self.buf) - self.off == rest:
                return self.read(rest)

    def data(self) -> bytes:
        return b"".join(self.parts)


def _scan(stream: Any, source: str) -> None:
    """Walk the pickle's opcodes without building anything: their count and the memo indices
    they use are bounded (``PICKLE_OBJECTS``) before the unpickler allocates a memo table or a
    stack for them."""
    bound = limits.limit("PICKLE_OBJECTS")
    count = 0
    what = ""
    try:
        for op, arg, _ in pickletools.genops(stream):
            count += 1
            if count > bound:
                what = f"more than {bound:,} opcodes"
            elif op.name in _MEMO_PUTS and isinstance(arg, int) and arg > bound:
                what = f"memo index {arg:,}"
            if what:
                break
    except PosecliError:
        raise
    except (ValueError, EOFError, UnicodeError, OverflowError, struct.error) as exc:
        raise PosecliError(f"{source}: expected a complete pickle, found a truncated or "
                           f"corrupted file ({shown(exc, 80)})") from None
    if what:
        _, meaning = limits.DEFAULTS["PICKLE_OBJECTS"]
        raise PosecliError(f"{source}: refused to read the pickle: {what}, beyond the limit of "
                           f"{bound:,} {meaning} (set POSECLI_MAX_PICKLE_OBJECTS to raise it)")


def loads_pickle(data: bytes, source: str, *, keep_sparse: bool = False) -> Any:
    """Read a pickle through the restricted unpickler and return plain Python / numpy values.

    data : the pickle's bytes;  source : the name used in error messages (a path)
    keep_sparse : scipy sparse matrices come back as
    :class:`~posecli.readers.pickle_types.SparseMatrix` instead of dense arrays (whose size the
    caller can check against what it expects before making them dense)
    Raises PosecliError naming ``source`` when the pickle is refused, truncated, corrupted or
    beyond the limits (opcodes and memo size, bytes of the arrays it would create).
    """
    if data[:4] == b"PK\x03\x04":
        raise PosecliError(f"{source}: expected a pickle, found a ZIP archive (an NPZ file with "
                           "the wrong extension?)")
    if not data:
        raise PosecliError(f"{source}: expected a pickle, found an empty file")
    _scan(io.BytesIO(data), source)
    return _unpickle(data, source, keep_sparse)


def _unpickle(data: bytes, source: str, keep_sparse: bool = False) -> Any:
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            raw = _Unpickler(io.BytesIO(data), encoding="latin1").load()
            return _rebuild(raw, keep_sparse)
    except PosecliError as exc:
        raise PosecliError(f"{source}: refused to read the pickle: {exc}") from None
    except Refused as exc:
        raise PosecliError(f"{source}: refused to read the pickle: {exc}") from None
    except RecursionError:
        raise PosecliError(f"{source}: refused to read the pickle: it nests too deeply") from None
    except MemoryError:
        raise PosecliError(f"{source}: refused to read the pickle: it asks for more memory "
                           "than is available") from None
    except (EOFError, pickle.UnpicklingError) as exc:
        detail = shown(exc, 80) or "it ends early"
        raise PosecliError(f"{source}: expected a complete pickle, found a truncated or "
                           f"corrupted file ({detail})") from None
    except (ValueError, TypeError, KeyError, IndexError, AttributeError, OverflowError,
            UnicodeError, Warning) as exc:
        raise PosecliError(f"{source}: expected a model pickle, found a corrupted file "
                           f"({type(exc).__name__}: {shown(exc, 80)})") from None


def load_pickle(path: str | Path, *, keep_sparse: bool = False) -> Any:
    """Read the pickle file at ``path`` through the restricted unpickler (as
    :func:`loads_pickle`, ``keep_sparse`` alike), its opcodes scanned as they are read, so
    neither ``/dev/zero`` nor a huge declared length makes it read or allocate without bound."""
    from posecli.io import BoundedReader

    with BoundedReader(path) as reader:
        first = reader.read(1)
        if not first:
            raise PosecliError(f"{path}: expected a pickle, found an empty file")
        if first == b"P" or first not in _OPCODES:
            rest = reader.read(3) if first == b"P" else b""
            if first + rest == b"PK\x03\x04":
                raise PosecliError(f"{path}: expected a pickle, found a ZIP archive (an NPZ "
                                   "file with the wrong extension?)")
            if first not in _OPCODES:
                raise PosecliError(f"{path}: expected a pickle, found a file that does not "
                                   f"start like one (first byte {first!r})")
            first += rest
        recorder = _Recorder(reader, first)
        try:
            _scan(recorder, str(path))
        except MemoryError:
            raise PosecliError(f"{path}: too big to hold in memory") from None
        data = recorder.data()
    return _unpickle(data, str(path), keep_sparse)


def load_npz_member(path: str | Path, key: str, *, keep_sparse: bool = False) -> Any:
    """The object array stored under ``key`` in the NPZ at ``path`` (an ``.npy`` member holding
    a pickle), read within the limits through the restricted unpickler (``keep_sparse`` as in
    :func:`loads_pickle`). A 0-d array gives its single item."""
    value = loads_pickle(read_object_member(path, key), f"{path}: key '{shown(key)}'",
                         keep_sparse=keep_sparse)
    if isinstance(value, np.ndarray) and value.dtype == object and value.shape == ():
        return value[()]
    return value
