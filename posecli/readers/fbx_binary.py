"""The node records of a binary FBX file (versions 7.x), bounded.

Layout: the 23-byte magic ``Kaydara FBX Binary  \\x00\\x1a\\x00``, a little-endian uint32
version (7000 to 7700), then a list of node records closed by a null record. A record is its
end offset (from the start of the file), its property count and the byte length of its
property list (uint32 each before 7500, uint64 from 7500), a one-byte name length, the name,
the properties, then its children (a list closed by a null record) up to its end offset.
A property is typed by one letter: ``Y`` int16, ``C`` bool, ``I`` int32, ``F`` float32, ``D``
float64, ``L`` int64, ``S`` string and ``R`` bytes (a uint32 length first), and the arrays
``b i l f d`` (count, encoding, byte length as uint32 each; encoding 1 is zlib).

Every length is checked against what is left of its enclosing record before it is used, so a
truncated file or a record that lies about its size is named in one line. Arrays stay
undecoded (:class:`Array`) until a reader asks for them: a mesh's arrays are never inflated,
and a wanted array's declared size is checked against its bound before a byte is inflated,
inflating at most that many bytes.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass

import numpy as np

from posecli import limits
from posecli.errors import PosecliError

__all__ = ["MAGIC", "Array", "Node", "parse_nodes"]

MAGIC = b"Kaydara FBX Binary  \x00\x1a\x00"
_SCALARS = {b"Y": "<h", b"C": "<?", b"I": "<i", b"F": "<f", b"D": "<d", b"L": "<q"}
_ARRAYS = {b"b": np.dtype("?"), b"i": np.dtype("<i4"), b"l": np.dtype("<i8"),
           b"f": np.dtype("<f4"), b"d": np.dtype("<f8")}
# deflate emits at least one bit per 258 bytes of output: no stream inflates by more than this
_MAX_DEFLATE_RATIO = 1032


@dataclass(frozen=True, eq=False)
class Array:
    """An array property, not yet decoded: ``count`` items of ``dtype``, ``data`` as stored
    (``encoding`` 0 raw, 1 zlib); ``where`` names it in messages."""

    dtype: np.dtype
    count: int
    encoding: int
    data: bytes
    where: str

    def decode(self, bound: str) -> np.ndarray:
        """The values, after checking their count against the limit ``bound``."""
        limits.check(bound, self.count, f"{self.where}: array")
        size = self.count * self.dtype.itemsize
        limits.check("ARRAY_BYTES", size, f"{self.where}: array bytes")
        raw = self.data
        if self.encoding == 1:
            inflater = zlib.decompressobj()
            try:
                raw = inflater.decompress(self.data, size)
                more = bool(inflater.unconsumed_tail) or bool(inflater.decompress(b"", 1))
            except zlib.error as exc:
                raise PosecliError(f"{self.where}: expected a zlib stream, found a broken "
                                   f"one ({exc})") from None
            if more:
                raise PosecliError(f"{self.where}: the zlib stream inflates to more than the "
                                   f"{size:,} bytes of its {self.count:,} values")
        if len(raw) != size:
            raise PosecliError(f"{self.where}: expected {size:,} bytes for {self.count:,} "
                               f"values, found {len(raw):,}")
        return np.frombuffer(raw, dtype=self.dtype)


@dataclass(frozen=True, eq=False)
class Node:
    """A node record: its name, its properties (scalars, ``str`` for S, ``bytes`` for R,
    :class:`Array` for arrays), its children, and the file offset it starts at."""

    name: str
    props: tuple
    children: tuple[Node, ...]
    offset: int

    def child(self, name: str) -> Node | None:
        return next((c for c in self.children if c.name == name), None)

    def all(self, name: str) -> list[Node]:
        return [c for c in self.children if c.name == name]


class _Reader:
    """Walks the records of one file; ``source`` names the file in messages."""

    def __init__(self, data: bytes, source: str, version: int) -> None:
        self.data, self.source = data, source
        self.wide = version >= 7500
        self.head = struct.Struct("<QQQB" if self.wide else "<IIIB")
        self.nodes = 0

    def fail(self, offset: int, message: str) -> PosecliError:
        return PosecliError(f"{self.source}: byte {offset:,}: {message}")

    def take(self, pos: int, size: int, end: int, what: str) -> bytes:
        if size < 0 or pos + size > end:
            raise self.fail(pos, f"{what}: expected {size:,} bytes, found {max(end - pos, 0):,} "
                            "before the end of its record" if end < len(self.data) else
                            f"{what}: expected {size:,} bytes, found the end of the file "
                            f"after {max(len(self.data) - pos, 0):,} (a truncated file)")
        return self.data[pos:pos + size]

    def node_list(self, pos: int, end: int, depth: int, parent: str) -> tuple[list[Node], int]:
        """The records from ``pos`` up to a null record (or ``end``) -> (nodes, position
        after the list)."""
        limits.check("NESTING", depth, f"{self.source}: byte {pos:,}: node depth")
        nodes = []
        while True:
            if pos == end and depth == 0 and end == len(self.data):
                raise self.fail(pos, f"{parent}: expected a null record closing the node list, "
                                "found the end of the file (a truncated file)")
            raw = self.take(pos, self.head.size, end, f"{parent}: a node record")
            stop, count, length, name_len = self.head.unpack(raw)
            if stop == 0:
                if count or length or name_len:
                    raise self.fail(pos, f"{parent}: expected a node record or a null record, "
                                    "found neither")
                return nodes, pos + self.head.size
            nodes.append(self.node(pos, stop, count, length, name_len, end, depth))
            pos = stop

    def node(self, pos: int, stop: int, count: int, length: int, name_len: int, end: int,
             depth: int) -> Node:
        self.nodes += 1
        limits.check("FBX_NODES", self.nodes, f"{self.source}: byte {pos:,}: node records")
        start = pos + self.head.size
        if stop > len(self.data):
            raise self.fail(pos, f"a node record ends at byte {stop:,}, past the end of the "
                            f"file at {len(self.data):,} (a truncated file)")
        if not start + name_len + length <= stop <= end:
            raise self.fail(pos, f"a node record: end offset {stop:,} lies outside its "
                            f"enclosing list (bytes {start:,} to {end:,})")
        name = self.take(start, name_len, stop, "a node name").decode("latin-1")
        where = f"node {name!r}"
        props_end = start + name_len + length
        props, after = self.properties(start + name_len, count, props_end, where)
        if after != props_end:
            raise self.fail(pos, f"node {name!r}: its properties take {after - start - name_len:,}"
                            f" bytes, but it declares {length:,}")
        children: list[Node] = []
        if props_end < stop:
            children, after = self.node_list(props_end, stop, depth + 1, f"node {name!r}")
            if after != stop:
                raise self.fail(pos, f"node {name!r}: its children end at byte {after:,}, but "
                                f"it declares its end at {stop:,}")
        return Node(name, tuple(props), tuple(children), pos)

    def properties(self, pos: int, count: int, end: int, where: str) -> tuple[list, int]:
        if count > max(end - pos, 0):  # each property takes at least one byte
            raise self.fail(pos, f"{where}: {count:,} properties claimed in "
                            f"{max(end - pos, 0):,} bytes")
        props = []
        for k in range(count):
            kind = self.take(pos, 1, end, f"{where}: property {k}")
            pos += 1
            if kind in _SCALARS:
                fmt = struct.Struct(_SCALARS[kind])
                props.append(fmt.unpack(self.take(pos, fmt.size, end, where))[0])
                pos += fmt.size
            elif kind in (b"S", b"R"):
                (size,) = struct.unpack("<I", self.take(pos, 4, end, where))
                raw = self.take(pos + 4, size, end, f"{where}: property {k}")
                props.append(raw.decode("utf-8", "replace") if kind == b"S" else raw)
                pos += 4 + size
            elif kind in _ARRAYS:
                props.append(self.array(pos, kind, end, f"{where}: property {k}"))
                pos += 12 + len(props[-1].data)
            else:
                raise self.fail(pos - 1, f"{where}: property {k}: expected a type code "
                                f"(one of YCIFDLSRbilfd), found {kind!r}")
        return props, pos

    def array(self, pos: int, kind: bytes, end: int, where: str) -> Array:
        count, encoding, size = struct.unpack("<III", self.take(pos, 12, end, where))
        dtype = _ARRAYS[kind]
        if encoding not in (0, 1):
            raise self.fail(pos, f"{where}: array encoding: expected 0 (raw) or 1 (zlib), "
                            f"found {encoding}")
        want = count * dtype.itemsize
        if encoding == 0 and size != want:
            raise self.fail(pos, f"{where}: a raw array of {count:,} values takes {want:,} "
                            f"bytes, but it declares {size:,}")
        if encoding == 1 and want > size * _MAX_DEFLATE_RATIO + 64:
            raise self.fail(pos, f"{where}: {count:,} values claimed from {size:,} compressed "
                            "bytes, more than zlib can inflate them to")
        return Array(dtype, count, encoding, self.take(pos + 12, size, end, where),
                     f"{self.source}: byte {pos:,}: {where}")


def parse_nodes(data: bytes, source: str) -> tuple[int, list[Node]]:
    """The version and the top-level records of a binary FBX file's bytes."""
    if not data.startswith(MAGIC):
        if data.lstrip()[:1] == b";" or b"FBXHeaderExtension:" in data[:4096]:
            raise PosecliError(f"{source}: an ASCII FBX file: expected binary FBX (export it "
                               "as binary, 7.4 or 7.5)")
        raise PosecliError(f"{source}: expected a binary FBX file (starting "
                           f"'Kaydara FBX Binary'), found {data[:20]!r}")
    if len(data) < len(MAGIC) + 4:
        raise PosecliError(f"{source}: expected an FBX version after the magic, found the end "
                           "of the file (a truncated file)")
    (version,) = struct.unpack_from("<I", data, len(MAGIC))
    if not 7000 <= version < 8000:
        raise PosecliError(f"{source}: FBX version: expected 7000 to 7700 (FBX 7.x), found "
                           f"{version}")
    reader = _Reader(data, source, version)
    nodes, _ = reader.node_list(len(MAGIC) + 4, len(data), 0, "the top-level node list")
    return version, nodes
