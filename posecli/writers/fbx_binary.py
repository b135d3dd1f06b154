"""The binary FBX encoding (version 7400): node records, typed properties, the header and footer.

A file is ``Kaydara FBX Binary  \\x00\\x1a\\x00``, the version (uint32), the top-level node records,
a null record (13 zero bytes), and a footer. A node record is ``end offset, property count,
property bytes`` (uint32 each: absolute file offsets), the name (uint8 length), the properties,
the child records and, when the node has children or no properties, a null record.

Properties are typed by one letter: ``Y`` int16, ``C`` bool, ``I`` int32, ``F`` float32, ``D``
float64, ``L`` int64, ``S`` string and ``R`` bytes (uint32 length first), and arrays ``f d l i
b`` (uint32 count, encoding 0 raw or 1 zlib, uint32 byte length, the data). Python values map to
them as: ``str`` S, ``bytes`` R, ``bool`` C, ``int`` I, :class:`Int64` L, ``float`` D, numpy
arrays by dtype (float32 f, float64 d, int32 i, int64 l, bool b).
"""

from __future__ import annotations

import struct
import zlib
from typing import Any

import numpy as np

from posecli.errors import PosecliError

__all__ = ["Int64", "Node", "encode_document", "node"]

VERSION = 7400
MAGIC = b"Kaydara FBX Binary  \x00\x1a\x00"
_NULL_RECORD = b"\x00" * 13
_HEADER = struct.Struct("<IIIB")
# Footer constants as FBX files carry them; readers check none of them, the FBX SDK the first.
_FOOTER_ID = bytes.fromhex("fabcab09d0c8d466b176fb831cf7267e")
_FOOTER_END = bytes.fromhex("f85a8c6adef5d97eece90ce3758f290b")
# The file id and creation time that go with that footer id.
FILE_ID = bytes.fromhex("28b32aebb624ccc2bfc8b02aa92bfcf1")
CREATION_TIME = "1970-01-01 10:00:00:000"
_COMPRESS_ABOVE = 128  # bytes: smaller arrays stay raw, as zlib's header would not pay
_ARRAY_CODES = {np.dtype(np.float32): b"f", np.dtype(np.float64): b"d",
                np.dtype(np.int32): b"i", np.dtype(np.int64): b"l", np.dtype(np.bool_): b"b"}
_LIMIT = 2**32 - 1  # offsets are uint32 in version 7400


class Int64(int):
    """An integer written as an ``L`` property (object ids, times), not as an ``I``."""


Node = tuple  # (name: str, properties: list, children: list of Node)


def node(name: str, *properties: Any, children: list | None = None) -> Node:
    """One node record: ``name``, its properties in order, its child nodes."""
    return (name, list(properties), children or [])


def _property(value: Any) -> bytes:
    if isinstance(value, np.ndarray):
        return _array(value)
    if isinstance(value, str):
        value = value.encode("utf-8")
        return b"S" + struct.pack("<I", len(value)) + value
    if isinstance(value, bytes):
        return b"R" + struct.pack("<I", len(value)) + value
    if isinstance(value, bool):
        return b"C" + struct.pack("<?", value)
    if isinstance(value, Int64):
        return b"L" + struct.pack("<q", value)
    if isinstance(value, int):
        return b"I" + struct.pack("<i", value)
    if isinstance(value, float):
        return b"D" + struct.pack("<d", value)
    raise TypeError(f"FBX property: no encoding for {type(value).__name__}")


def _array(values: np.ndarray) -> bytes:
    code = _ARRAY_CODES[values.dtype]
    raw = np.ascontiguousarray(values.reshape(-1)).astype(values.dtype.newbyteorder("<")).tobytes()
    encoding = 0
    if len(raw) > _COMPRESS_ABOVE:
        raw, encoding = zlib.compress(raw, 6), 1
    return code + struct.pack("<III", values.size, encoding, len(raw)) + raw


def _record(item: Node, offset: int) -> bytes:
    name, properties, children = item
    name_bytes = name.encode("ascii")
    props = b"".join(_property(p) for p in properties)
    start = offset + _HEADER.size + len(name_bytes) + len(props)
    body = bytearray()
    for child in children:
        body += _record(child, start + len(body))
    if children or not properties:
        body += _NULL_RECORD
    end = start + len(body)
    if end > _LIMIT:
        raise PosecliError(f"FBX: the file would exceed {_LIMIT} bytes, the limit of FBX "
                           f"{VERSION // 1000}.{VERSION % 1000 // 100}: write fewer frames")
    return (_HEADER.pack(end, len(properties), len(props), len(name_bytes)) + name_bytes
            + props + bytes(body))


def encode_document(nodes: list[Node]) -> bytes:
    """The bytes of a binary FBX file holding the top-level ``nodes``."""
    out = bytearray(MAGIC + struct.pack("<I", VERSION))
    for item in nodes:
        out += _record(item, len(out))
    out += _NULL_RECORD + _FOOTER_ID
    out += b"\x00" * (-len(out) % 16)
    out += b"\x00" * 4 + struct.pack("<I", VERSION) + b"\x00" * 120 + _FOOTER_END
    return bytes(out)
