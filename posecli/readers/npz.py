"""Reading NPZ archives within bounds, whatever their headers claim.

An NPZ is a ZIP archive of ``.npy`` members. Every size in it is a claim: the archive's member
count, each member's declared uncompressed size, the shape in each ``.npy`` header, the
deflate stream's real length. This reader checks each claim against :mod:`posecli.limits`
before it allocates anything, and counts the bytes it inflates, so a lying header, a zip bomb or
``/dev/zero`` gets one line instead of a hang or an out-of-memory kill:

1. the file is opened through :class:`posecli.io.BoundedReader` (size checked; pipes and
   devices read up to ``FILE_BYTES``);
2. the member count in the end-of-archive record is checked (``ARCHIVE_MEMBERS``) before
   ``zipfile`` lists the members;
3. every ``.npy`` header is read first (shape, dtype); the declared bytes of each array
   (``ARRAY_BYTES``), of all arrays (``DECOMPRESSED_BYTES``) and the sizes the keys imply
   (vertices, joints, frames) are checked before any array data is read;
4. array data is inflated in chunks, never more than the header declares; a member that holds
   fewer or more bytes than its header declares is refused.

Object arrays (pickles) are left unread, as :class:`PickledMember`, or refused. A caller that
names the keys it uses gets the other members as :class:`UnreadMember`: listed, never inflated
(a junk member that inflates to gigabytes costs nothing).
"""

from __future__ import annotations

import io
import math
import os
import struct
import tokenize
import warnings
import zipfile
import zlib
from collections.abc import Collection
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from posecli import limits
from posecli.errors import PosecliError
from posecli.io import BoundedReader

__all__ = ["PickledMember", "UnreadMember", "read_npy_header", "read_npz", "read_object_member",
           "shown"]

# dtype kinds an array member may have: bool, integers, floats, complex, bytes, text
_KINDS = "biufcSU"
_CHUNK = 1 << 24
# key -> {axis: bound}: the sizes a member's declared shape implies, checked before reading.
DIMENSION_BOUNDS: dict[str, dict[int, str]] = {
    "v_template": {0: "VERTICES"},
    "weights": {0: "VERTICES", 1: "JOINTS"},
    "shapedirs": {0: "VERTICES"},
    "posedirs": {0: "VERTICES"},
    "J_regressor": {0: "JOINTS", 1: "VERTICES"},
    "kintree_table": {1: "JOINTS"},
    "parents": {0: "JOINTS"},
    "joint_names": {0: "JOINTS"},
    "poses": {0: "FRAMES"},
    "trans": {0: "FRAMES"},
}


def shown(value: Any, width: int = 60) -> str:
    """``value`` as text fit for a one-line message: control and non-printable characters
    escaped as ``repr`` does, cut to about ``width`` characters."""
    text = value.decode("latin-1") if isinstance(value, bytes) else str(value)
    cut = len(text) > width
    escaped = repr(text[:width])[1:-1]
    if len(escaped) > width + 8:
        escaped = escaped[:width]
        cut = True
    return escaped + ("..." if cut else "")


@dataclass(frozen=True)
class PickledMember:
    """An object array of an NPZ file, left unread (it is a pickle): decode it only through
    :func:`posecli.readers.pickle_safe.load_npz_member`, and only when it is needed."""

    path: Path
    key: str


@dataclass(frozen=True)
class UnreadMember:
    """A member of an NPZ file whose key the caller does not use: named, left unread."""

    path: Path
    key: str


def read_npz(path: str | Path, *, keep_objects: bool = False,
             keys: Collection[str] | None = None) -> dict[str, Any]:
    """The arrays of an NPZ file, read without pickle and within the limits. Object arrays are
    an error, or with ``keep_objects`` come back unread as :class:`PickledMember`. With
    ``keys``, only members of those keys are read; the others come back as
    :class:`UnreadMember` (their headers and data untouched)."""
    wanted = None if keys is None else frozenset(keys)
    return _guarded(Path(path), lambda archive: _read_archive(archive, Path(path),
                                                              keep_objects, wanted))


def read_object_member(path: str | Path, key: str) -> bytes:
    """The pickle bytes of the object array ``key`` of the NPZ at ``path`` (after its ``.npy``
    header), read within the limits; decode them only with the restricted unpickler."""
    path = Path(path)
    source = f"{path}: key '{shown(key)}'"

    def read(archive: zipfile.ZipFile) -> bytes:
        info = archive.getinfo(f"{key}.npy")
        _check_info(info, source)
        with archive.open(info) as member:
            _, _, dtype = read_npy_header(member, source)
            if not dtype.hasobject:
                raise PosecliError(f"{source}: expected an object array, found dtype "
                                   f"{shown(dtype.str)}")
            parts, got = [], 0
            while True:  # never more than the member declares (checked against the limit)
                chunk = member.read(min(_CHUNK, info.file_size - got + 1))
                if not chunk:
                    return b"".join(parts)
                got += len(chunk)
                if got > info.file_size:
                    raise PosecliError(f"{source}: the member inflates to more than its "
                                       f"declared {info.file_size:,} bytes")
                parts.append(chunk)

    return _guarded(path, read)


def _guarded(path: Path, job: Any) -> Any:
    """``job(archive)`` on the ZIP archive at ``path``, opened within the limits; any damage
    becomes one line."""
    with BoundedReader(path) as reader:
        magic = reader.read(4)
        if magic not in (b"PK\x03\x04", b"PK\x05\x06"):
            found = ("a pickle (a .pkl file with the wrong extension?)" if magic[:1] == b"\x80"
                     else "an empty file" if not magic else "a file that is not a ZIP archive")
            raise PosecliError(f"{path}: expected an NPZ archive, found {found}")
        if reader.regular:
            handle: Any = os.fdopen(os.dup(reader.fd), "rb")
        else:
            try:
                handle = io.BytesIO(magic + reader.read())
            except MemoryError:
                raise PosecliError(f"{path}: too big to hold in memory") from None
    with handle:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("error")
                with _members(handle, path) as archive:
                    return job(archive)
        except PosecliError:
            raise
        except MemoryError:
            raise PosecliError(f"{path}: refused: the archive asks for more memory than is "
                               "available") from None
        except KeyError as exc:
            raise PosecliError(f"{path}: missing member {shown(exc)}") from None
        except (zipfile.BadZipFile, EOFError, OSError, ValueError, zlib.error, struct.error,
                NotImplementedError, RuntimeError, OverflowError, Warning) as exc:
            raise PosecliError(f"{path}: expected an NPZ archive, found a truncated or damaged "
                               f"file ({shown(exc, 80)})") from None


def _check_info(info: zipfile.ZipInfo, source: str) -> None:
    if info.flag_bits & 0x1:
        raise PosecliError(f"{source}: expected a plain member, found an encrypted one")
    if info.compress_type not in (zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED):
        raise PosecliError(f"{source}: expected a stored or deflated member, found "
                           f"compression method {info.compress_type}")
    limits.check("ARRAY_BYTES", info.file_size, f"{source}: declared size")


def _members(handle: Any, path: Path) -> zipfile.ZipFile:
    end = getattr(zipfile, "_EndRecData", None)
    if end is not None:  # the member count, before zipfile builds a record per member
        record = end(handle)
        if record is None:
            raise PosecliError(f"{path}: expected an NPZ archive, found a ZIP file without its "
                               "end record (truncated?)")
        limits.check("ARCHIVE_MEMBERS", int(record[4]), f"{path}: members")
        handle.seek(0)
    return zipfile.ZipFile(handle)


_MAX_HEADER = 65536  # bytes of a .npy header (numpy itself refuses more than 10,000)


def read_npy_header(member: Any, source: str) -> tuple[tuple[int, ...], bool, np.dtype]:
    """Shape, Fortran order and dtype from the ``.npy`` header at the start of the binary
    stream ``member`` (left just past the header). The header's declared length is checked
    before the header is read, then numpy's own parser reads it; whatever it finds wrong is one
    line naming ``source``."""
    prefix = member.read(10)
    if len(prefix) < 10 or prefix[:6] != b"\x93NUMPY":
        raise PosecliError(f"{source}: expected a .npy array, found "
                           + ("a truncated header" if prefix[:6] == b"\x93NUMPY"[:len(prefix)]
                              else "another kind of data"))
    version = (prefix[6], prefix[7])
    if version not in ((1, 0), (2, 0)):
        raise PosecliError(f"{source}: unsupported .npy format version {version[0]}."
                           f"{version[1]}")
    if version == (2, 0):
        prefix += member.read(2)
    length = struct.unpack("<H" if version == (1, 0) else "<I", prefix[8:])[0]
    if length > _MAX_HEADER:
        raise PosecliError(f"{source}: expected a .npy header of at most {_MAX_HEADER:,} bytes, "
                           f"found one that declares {length:,}")
    header = io.BytesIO(prefix + member.read(length))
    try:
        np.lib.format.read_magic(header)
        if version == (1, 0):
            return np.lib.format.read_array_header_1_0(header)
        return np.lib.format.read_array_header_2_0(header)
    except (ValueError, TypeError, SyntaxError, tokenize.TokenError, EOFError, struct.error,
            MemoryError, RecursionError) as exc:
        detail = exc.args[0] if isinstance(exc, tokenize.TokenError) and exc.args else exc
        raise PosecliError(f"{source}: expected a .npy array, found a malformed header "
                           f"({shown(detail, 80)})") from None


def _read_archive(archive: zipfile.ZipFile, path: Path, keep_objects: bool,
                  wanted: frozenset[str] | None) -> dict[str, Any]:
    infos = archive.infolist()
    limits.check("ARCHIVE_MEMBERS", len(infos), f"{path}: members")
    plans = []
    seen: set[str] = set()
    total = 0
    for info in infos:
        key = info.filename[:-4] if info.filename.endswith(".npy") else info.filename
        source = f"{path}: key '{shown(key)}'"
        if not info.filename.endswith(".npy"):
            raise PosecliError(f"{source}: expected a .npy member, found another file")
        if key in seen:
            raise PosecliError(f"{source}: expected each key once, found it twice")
        seen.add(key)
        if wanted is not None and key not in wanted:
            plans.append((info, key, UnreadMember(path, key)))
            continue
        _check_info(info, source)
        with archive.open(info) as member:
            shape, fortran, dtype = read_npy_header(member, source)
        if dtype.hasobject:
            if not keep_objects:
                raise PosecliError(f"{source}: expected a numeric or string array, found "
                                   "an object array (a pickle, not read)")
            plans.append((info, key, None))
            continue
        if dtype.kind not in _KINDS or dtype.itemsize == 0:
            raise PosecliError(f"{source}: expected a numeric or string array, found "
                               f"dtype {shown(dtype.str)}")
        for axis, bound in DIMENSION_BOUNDS.get(key, {}).items():
            if len(shape) > axis:
                limits.check(bound, shape[axis], f"{source}: shape {shown(shape)}")
        nbytes = math.prod(shape) * dtype.itemsize
        limits.check("ARRAY_BYTES", nbytes, f"{source}: shape {shown(shape)}")
        if nbytes > info.file_size:
            raise PosecliError(f"{source}: the header declares shape {shown(shape)} "
                               f"({nbytes:,} bytes), the member holds {info.file_size:,}")
        total += nbytes
        limits.check("DECOMPRESSED_BYTES", total, f"{path}: arrays in all")
        plans.append((info, key, (shape, fortran, dtype, nbytes)))
    # Every claim checked: now the data, one member at a time.
    arrays: dict[str, Any] = {}
    for info, key, layout in plans:
        if layout is None or isinstance(layout, UnreadMember):
            arrays[key] = layout or PickledMember(path, key)
            continue
        source = f"{path}: key '{shown(key)}'"
        with archive.open(info) as member:
            read_npy_header(member, "")
            skip = member.tell()
            if info.compress_type != zipfile.ZIP_STORED:
                arrays[key] = _data(member, *layout, source)
                continue
        arrays[key] = _stored_data(archive, info, skip, *layout, source)
    return arrays


def _stored_data(archive: zipfile.ZipFile, info: zipfile.ZipInfo, skip: int,
                 shape: tuple[int, ...], fortran: bool, dtype: np.dtype, nbytes: int,
                 source: str) -> np.ndarray:
    """The data of a stored (uncompressed) member read straight into the array, one copy, its
    CRC checked over the whole member; ``skip`` is the length of its ``.npy`` header."""
    if skip + nbytes != info.file_size:
        raise PosecliError(f"{source}: the member holds more bytes than its header declares "
                           f"({nbytes:,})")
    handle = archive.fp
    handle.seek(info.header_offset)
    local = handle.read(30)
    if len(local) < 30 or local[:4] != b"PK\x03\x04":
        raise PosecliError(f"{source}: expected a ZIP member, found a damaged local header")
    names, extra = struct.unpack("<HH", local[26:30])
    handle.seek(info.header_offset + 30 + names + extra)
    crc = zlib.crc32(handle.read(skip))
    buffer = np.empty(nbytes, dtype=np.uint8)
    view, got = memoryview(buffer), 0
    while got < nbytes:
        count = handle.readinto(view[got:got + _CHUNK])
        if not count:
            raise PosecliError(f"{source}: the header declares {nbytes:,} bytes of data, "
                               f"the member holds {got:,} (truncated)")
        got += count
    if zlib.crc32(buffer, crc) != info.CRC:
        raise PosecliError(f"{source}: expected the member's CRC-32 {info.CRC:08x}, found "
                           "another (a damaged file)")
    flat = buffer.view(dtype) if nbytes else np.zeros(0, dtype=dtype)
    if fortran:
        return flat.reshape(shape[::-1]).transpose()
    return flat.reshape(shape)


def _data(member: Any, shape: tuple[int, ...], fortran: bool, dtype: np.dtype, nbytes: int,
          source: str) -> np.ndarray:
    """The array data of an open member, inflated in chunks, exactly ``nbytes`` of it."""
    buffer = np.empty(nbytes, dtype=np.uint8)
    got = 0
    while got < nbytes:
        chunk = member.read(min(nbytes - got, _CHUNK))
        if not chunk:
            raise PosecliError(f"{source}: the header declares {nbytes:,} bytes of data, "
                               f"the member holds {got:,} (truncated)")
        buffer[got:got + len(chunk)] = np.frombuffer(chunk, dtype=np.uint8)
        got += len(chunk)
    if member.read(1):  # also checks the CRC at the member's end
        raise PosecliError(f"{source}: the member holds more bytes than its header "
                           f"declares ({nbytes:,})")
    flat = buffer.view(dtype) if nbytes else np.zeros(0, dtype=dtype)
    if fortran:
        return flat.reshape(shape[::-1]).transpose()
    return flat.reshape(shape)
