"""glTF 2.0 writer: ``.glb`` (one binary file) and ``.gltf`` + ``.bin`` (JSON and its buffer).

A static mesh becomes one scene with one node and one mesh whose primitive has float32
``POSITION`` (with min/max), ``NORMAL`` and unsigned ``indices``. :class:`Document` is the small
builder the skinned writer (:mod:`posecli.writers.gltf_skin`) shares: one buffer, one buffer
view per accessor, every view 4-byte aligned.
"""

from __future__ import annotations

import json
import struct
from typing import Any
from urllib.parse import quote

import numpy as np

from posecli.errors import PosecliError
from posecli.writers.mesh import Mesh

__all__ = ["EXPORTERS", "MULTI_FILE", "Document", "export_glb", "export_gltf", "index_dtype"]

GENERATOR = "posecli"
ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER = 34962, 34963
MODE_POINTS, MODE_TRIANGLES = 0, 4
# numpy dtype -> glTF componentType
_COMPONENT = {np.dtype(np.int8): 5120, np.dtype(np.uint8): 5121, np.dtype(np.int16): 5122,
              np.dtype(np.uint16): 5123, np.dtype(np.uint32): 5125,
              np.dtype(np.float32): 5126}
# trailing shape -> glTF accessor type
_TYPE = {(): "SCALAR", (2,): "VEC2", (3,): "VEC3", (4,): "VEC4", (4, 4): "MAT4"}
_GLB_MAGIC, _GLB_VERSION = 0x46546C67, 2
_CHUNK_JSON, _CHUNK_BIN = 0x4E4F534A, 0x004E4942


def _pad(data: bytes, fill: bytes) -> bytes:
    return data + fill * (-len(data) % 4)


def index_dtype(num_vertices: int) -> np.dtype:
    """uint16 while every index stays below 65535 (that value is the reserved restart index),
    else uint32."""
    return np.dtype(np.uint16 if num_vertices < 65535 else np.uint32)


class Document:
    """A glTF JSON document and its single binary buffer, filled accessor by accessor."""

    def __init__(self) -> None:
        self.json: dict[str, Any] = {"asset": {"version": "2.0", "generator": GENERATOR}}
        self._chunks: list[bytes] = []
        self._length = 0

    def add(self, key: str, item: dict[str, Any]) -> int:
        """Append ``item`` to the top-level array ``key``; returns its index."""
        items = self.json.setdefault(key, [])
        items.append(item)
        return len(items) - 1

    def _view(self, data: bytes, target: int | None) -> int:
        view = {"buffer": 0, "byteOffset": self._length, "byteLength": len(data)}
        if target is not None:
            view["target"] = target
        padded = _pad(data, b"\0")
        self._chunks.append(padded)
        self._length += len(padded)
        return self.add("bufferViews", view)

    def accessor(self, array: np.ndarray, *, target: int | None = None, bounds: bool = False,
                 **fields: Any) -> int:
        """Store ``array`` (its dtype and trailing shape pick componentType and type) in a view of
        its own; ``bounds`` writes min/max per component, exact for the stored values."""
        array = np.ascontiguousarray(array)
        tail = array.shape[1:]
        accessor = {"bufferView": self._view(array.astype(array.dtype.newbyteorder("<"))
                                             .tobytes(), target),
                    "componentType": _COMPONENT[array.dtype], "count": int(array.shape[0]),
                    "type": _TYPE[tail], **fields}
        if bounds:
            flat = array.reshape(len(array), -1)
            accessor["min"] = [v.item() for v in flat.min(axis=0)]
            accessor["max"] = [v.item() for v in flat.max(axis=0)]
        return self.add("accessors", accessor)

    def sparse_accessor(self, array: np.ndarray, *, target: int | None = None,
                        bounds: bool = False) -> int:
        """Store the non-zero rows of ``array (N, C)`` as a sparse accessor over zeros (worth it
        for morph targets that move few vertices); falls back to dense when most rows move."""
        array = np.ascontiguousarray(array)
        rows = np.flatnonzero(np.any(array != 0, axis=1))
        if len(rows) == 0 or 2 * len(rows) > len(array):
            return self.accessor(array, target=target, bounds=bounds)
        idx = rows.astype(index_dtype(len(array)))
        accessor = {"componentType": _COMPONENT[array.dtype], "count": int(array.shape[0]),
                    "type": _TYPE[array.shape[1:]],
                    "sparse": {"count": len(rows),
                               "indices": {"bufferView": self._view(idx.astype(idx.dtype
                                                                    .newbyteorder("<")).tobytes(),
                                                                    None),
                                           "componentType": _COMPONENT[idx.dtype]},
                               "values": {"bufferView": self._view(array[rows].astype(
                                   array.dtype.newbyteorder("<")).tobytes(), None)}}}
        if bounds:  # the implicit zeros count too
            accessor["min"] = [min(v.item(), 0.0) for v in array[rows].min(axis=0)]
            accessor["max"] = [max(v.item(), 0.0) for v in array[rows].max(axis=0)]
        return self.add("accessors", accessor)

    def _finish(self, uri: str | None) -> tuple[dict[str, Any], bytes]:
        payload = b"".join(self._chunks)
        doc = dict(self.json)
        if payload:
            buffer: dict[str, Any] = {"byteLength": len(payload)}
            if uri is not None:
                buffer["uri"] = uri
            doc["buffers"] = [buffer]
        return doc, payload

    def glb(self) -> bytes:
        """The document as one GLB: header, JSON chunk (space padded), BIN chunk (zero padded)."""
        doc, payload = self._finish(None)
        text = _pad(json.dumps(doc, separators=(",", ":")).encode("utf-8"), b" ")
        chunks = struct.pack("<II", len(text), _CHUNK_JSON) + text
        if payload:
            chunks += struct.pack("<II", len(payload), _CHUNK_BIN) + payload
        return struct.pack("<III", _GLB_MAGIC, _GLB_VERSION, 12 + len(chunks)) + chunks

    def gltf(self, name: str) -> dict[str, bytes]:
        """``{"<name>.gltf": JSON, "<name>.bin": buffer}``; the JSON names the buffer by a
        relative, percent-encoded URI."""
        doc, payload = self._finish(quote(f"{name}.bin"))
        text = json.dumps(doc, separators=(",", ":")).encode("utf-8")
        files = {f"{name}.gltf": text}
        if payload:
            files[f"{name}.bin"] = payload
        return files


def check_name(name: Any) -> str:
    """A file stem for the ``.gltf`` + ``.bin`` pair: non-empty, no folder part."""
    if not isinstance(name, str) or not name or "/" in name or "\\" in name or name in (".", ".."):
        raise PosecliError(f"glTF: expected an output file stem without folders, found {name!r}")
    return name


def mesh_arrays(mesh: Mesh) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Validated float32 positions and normals and the face indices of ``mesh``."""
    vertices = np.asarray(mesh.vertices)
    faces = np.asarray(mesh.faces)
    if vertices.ndim != 2 or vertices.shape[1] != 3 or len(vertices) == 0:
        raise PosecliError(f"glTF: expected vertices of shape (V, 3) with V >= 1, found "
                           f"{vertices.shape}")
    if faces.ndim != 2 or faces.shape[1] != 3 or (faces.size and faces.dtype.kind not in "iu"):
        raise PosecliError(f"glTF: expected integer faces of shape (F, 3), found {faces.dtype} "
                           f"{faces.shape}")
    if faces.size and (faces.min() < 0 or faces.max() >= len(vertices)):
        raise PosecliError(f"glTF: expected face indices in 0..{len(vertices) - 1}, found "
                           f"{int(faces.min())}..{int(faces.max())}")
    positions = vertices.astype(np.float32)
    if not np.all(np.isfinite(positions)):
        raise PosecliError("glTF: expected finite vertex positions, found NaN or infinity")
    normals = np.asarray(mesh.with_normals().normals, dtype=np.float64)
    # Unit length in float32 (the validator checks it), one renormalisation after rounding.
    normals = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    return positions, normals.astype(np.float32), faces.astype(np.int64).reshape(-1, 3)


def add_primitive(doc: Document, positions: np.ndarray, normals: np.ndarray | None,
                  faces: np.ndarray) -> dict[str, Any]:
    """Accessors of one primitive; returns the primitive's JSON (attributes, indices, mode)."""
    attributes = {"POSITION": doc.accessor(positions, target=ARRAY_BUFFER, bounds=True)}
    if normals is not None:
        attributes["NORMAL"] = doc.accessor(normals, target=ARRAY_BUFFER)
    primitive: dict[str, Any] = {"attributes": attributes}
    if len(faces):
        indices = faces.reshape(-1).astype(index_dtype(len(positions)))
        primitive["indices"] = doc.accessor(indices, target=ELEMENT_ARRAY_BUFFER)
        primitive["mode"] = MODE_TRIANGLES
    else:  # a point set: triangles would need a vertex count divisible by three
        primitive["mode"] = MODE_POINTS
    return primitive


def static_document(mesh: Mesh, name: str = "mesh") -> Document:
    positions, normals, faces = mesh_arrays(mesh)
    doc = Document()
    primitive = add_primitive(doc, positions, normals, faces)
    doc.add("meshes", {"name": name, "primitives": [primitive]})
    doc.add("nodes", {"name": name, "mesh": 0})
    doc.json["scenes"] = [{"nodes": [0]}]
    doc.json["scene"] = 0
    return doc


def export_glb(mesh: Mesh, *, name: str = "mesh", **_: object) -> bytes:
    """The mesh as a GLB file (bytes)."""
    return static_document(mesh, name if isinstance(name, str) and name else "mesh").glb()


def export_gltf(mesh: Mesh, *, name: str, **_: object) -> dict[str, bytes]:
    """The mesh as ``{"<name>.gltf": JSON bytes, "<name>.bin": buffer bytes}``, main file first;
    ``name`` is the output file stem."""
    name = check_name(name)
    return static_document(mesh, name).gltf(name)


EXPORTERS = {"glb": export_glb}
MULTI_FILE = {"gltf": export_gltf}
