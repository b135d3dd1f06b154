"""Wavefront OBJ writer, formatted with numpy (no generic exporter on the hot path)."""

from __future__ import annotations

import numpy as np

from posecli.writers.mesh import Mesh, face_block


def _rows(prefix: str, fmt: str, array: np.ndarray) -> bytes:
    if len(array) == 0:
        return b""
    per_row = array.shape[1] // fmt.count("%")
    line = prefix + " " + " ".join([fmt] * per_row) + "\n"
    return ((line * len(array)) % tuple(array.ravel().tolist())).encode("ascii")


def export_obj(mesh: Mesh, *, normals: bool = False, **_: object) -> bytes:
    """OBJ text: ``v`` lines with 9 significant digits (float32 round-trips exactly), optional
    ``vn`` lines, then 1-based ``f`` lines (``f a//a ...`` when normals are written)."""
    header = b"# posecli\n"
    v = _rows("v", "%.9g", np.asarray(mesh.vertices, dtype=np.float32).astype(np.float64))
    if not normals:
        return header + v + face_block(mesh.faces, "obj", _faces)
    n = _rows("vn", "%.6f", mesh.with_normals().normals.astype(np.float64))
    return header + v + n + face_block(mesh.faces, "obj-normals", _faces_with_normals)


def _faces(faces: np.ndarray) -> bytes:
    return _rows("f", "%d", np.asarray(faces, dtype=np.int64) + 1)


def _faces_with_normals(faces: np.ndarray) -> bytes:
    return _rows("f", "%d//%d", np.repeat(np.asarray(faces, dtype=np.int64) + 1, 2, axis=1))


EXPORTERS = {"obj": export_obj}
