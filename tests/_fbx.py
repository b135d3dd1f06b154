"""A small binary FBX writer for tests: node records from Python values, and skeleton scenes.

Written from the format's description (header, records of end offset / property count /
property bytes / name, typed properties, null records), independently of posecli's reader.
"""

from __future__ import annotations

import struct
import zlib

import numpy as np

MAGIC = b"Kaydara FBX Binary  \x00\x1a\x00"
TICKS = 46_186_158_000
_ARRAY_CODES = {"f4": b"f", "f8": b"d", "i4": b"i", "i8": b"l", "b1": b"b"}


class Raw:
    """A property written exactly as given (for hostile files): type code and bytes."""

    def __init__(self, code: bytes, payload: bytes) -> None:
        self.code, self.payload = code, payload


def prop(value, compress: bool) -> bytes:
    if isinstance(value, Raw):
        return value.code + value.payload
    if isinstance(value, bool):
        return b"C" + struct.pack("<?", value)
    if isinstance(value, int):
        return b"L" + struct.pack("<q", value)
    if isinstance(value, float):
        return b"D" + struct.pack("<d", value)
    if isinstance(value, str):
        raw = value.encode()
        return b"S" + struct.pack("<I", len(raw)) + raw
    if isinstance(value, bytes):
        return b"R" + struct.pack("<I", len(value)) + value
    array = np.ascontiguousarray(value)
    code = _ARRAY_CODES[f"{array.dtype.kind}{array.dtype.itemsize}"]
    raw = array.astype(array.dtype.newbyteorder("<")).tobytes()
    data = zlib.compress(raw) if compress else raw
    return code + struct.pack("<III", array.size, int(compress), len(data)) + data


def record(node, at: int, wide: bool, compress: bool) -> bytes:
    """One node ``(name, [props], [children])`` starting at file offset ``at``."""
    name, props, children = node
    head = 25 if wide else 13
    body = b"".join(prop(p, compress) for p in props)
    pos = at + head + len(name) + len(body)
    kids = b""
    if children:
        for child in children:
            kids += record(child, pos + len(kids), wide, compress)
        kids += b"\0" * head
    end = pos + len(kids)
    fmt = "<QQQB" if wide else "<IIIB"
    return struct.pack(fmt, end, len(props), len(body), len(name)) + name.encode() + body + kids


def encode(nodes, version: int = 7500, compress: bool = False) -> bytes:
    wide = version >= 7500
    out = MAGIC + struct.pack("<I", version)
    for node in nodes:
        out += record(node, len(out), wide, compress)
    return out + b"\0" * (25 if wide else 13) + b"\0" * 16


def p70(*entries) -> tuple:
    """``Properties70`` from ``(name, type, value...)`` entries."""
    return ("Properties70", [], [("P", [name, kind, "", "A", *values], [])
                                 for name, kind, *values in entries])


def skeleton_scene(joints, curves=(), settings=(), stack=(0, TICKS), fps_mode=6,
                   compress=False, version=7500) -> bytes:
    """A scene of LimbNode joints: ``joints`` are ``(name, parent name or None, {property:
    value})`` (properties: ``"Lcl Translation": (x, y, z)``, ``"PreRotation"``, ...,
    ``"RotationOrder": k``); ``curves`` are ``(joint, channel, axis, times_s, values, flags)``
    with ``channel`` one of "T", "R", "S" and ``flags`` one KeyAttrFlags for all keys (or a
    (flags, [4 floats]) pair); ``settings`` extra GlobalSettings entries."""
    ids = {name: 1000 + k for k, (name, _, _) in enumerate(joints)}
    objects, links = [], []
    for name, parent, props in joints:
        entries = [(key, "Vector3D", *map(float, v)) if isinstance(v, tuple) else
                   (key, "enum", v) for key, v in props.items()]
        objects.append(("Model", [ids[name], f"{name}\x00\x01Model", "LimbNode"],
                        [("Version", [232], []), p70(*entries)]))
        links.append(("C", ["OO", ids[name], ids[parent] if parent else 0], []))
    objects.append(("AnimationStack", [1, "Take 001\x00\x01AnimStack", ""], [
        p70(("LocalStart", "KTime", int(stack[0])), ("LocalStop", "KTime", int(stack[1])))]))
    objects.append(("AnimationLayer", [2, "BaseLayer\x00\x01AnimLayer", ""], []))
    links.append(("C", ["OO", 2, 1], []))
    nodes: dict = {}
    names = {"T": "Lcl Translation", "R": "Lcl Rotation", "S": "Lcl Scaling"}
    for k, (joint, channel, axis, times, values, flags) in enumerate(curves):
        key = (joint, channel)
        if key not in nodes:
            nodes[key] = 5000 + len(nodes)
            objects.append(("AnimationCurveNode", [nodes[key], f"{channel}\x00\x01AnimCurveNode",
                                                   ""], []))
            links.append(("C", ["OO", nodes[key], 2], []))
            links.append(("C", ["OP", nodes[key], ids[joint], names[channel]], []))
        flag, data = flags if isinstance(flags, tuple) else (flags, [0.0, 0.0, 0.0, 0.0])
        ticks = np.round(np.asarray(times, dtype=np.float64) * TICKS).astype(np.int64)
        objects.append(("AnimationCurve", [9000 + k, "\x00\x01AnimCurve", ""], [
            ("Default", [0.0], []), ("KeyVer", [4009], []),
            ("KeyTime", [ticks], []),
            ("KeyValueFloat", [np.asarray(values, dtype=np.float32)], []),
            ("KeyAttrFlags", [np.array([flag], dtype=np.int32)], []),
            ("KeyAttrDataFloat", [np.asarray(data, dtype=np.float32)], []),
            ("KeyAttrRefCount", [np.array([len(ticks)], dtype=np.int32)], [])]))
        links.append(("C", ["OP", 9000 + k, nodes[key], f"d|{'XYZ'[axis]}"], []))
    glob = p70(("UpAxis", "int", 1), ("UpAxisSign", "int", 1), ("FrontAxis", "int", 2),
               ("FrontAxisSign", "int", 1), ("CoordAxis", "int", 0), ("CoordAxisSign", "int", 1),
               ("UnitScaleFactor", "double", 1.0), ("TimeMode", "enum", fps_mode), *settings)
    # a later entry of the same name wins in the reader, as in a dict
    return encode([("Creator", ["posecli tests"], []),
                   ("GlobalSettings", [], [("Version", [1000], []), glob]),
                   ("Objects", [], objects), ("Connections", [], links),
                   ("Takes", [], [("Current", ["Take 001"], [])])], version, compress)
