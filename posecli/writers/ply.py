"""Stanford PLY writer: binary little-endian by default, ASCII on request."""

from __future__ import annotations

import numpy as np

from posecli.writers.mesh import Mesh, face_block


def _header(n_verts: int, n_faces: int, encoding: str, normals: bool) -> bytes:
    lines = ["ply", f"format {encoding} 1.0", "comment posecli", f"element vertex {n_verts}",
             "property float x", "property float y", "property float z"]
    if normals:
        lines += ["property float nx", "property float ny", "property float nz"]
    lines += [f"element face {n_faces}", "property list uchar int vertex_indices", "end_header"]
    return ("\n".join(lines) + "\n").encode("ascii")


def export_ply(mesh: Mesh, *, ascii: bool = False, normals: bool = False, **_: object) -> bytes:
    """PLY with float32 positions (and normals) and int32 triangle lists."""
    verts = np.asarray(mesh.vertices, dtype=np.float32)
    if normals:
        verts = np.concatenate([verts, mesh.with_normals().normals.astype(np.float32)], axis=1)
    n_faces = len(mesh.faces)
    if ascii:
        head = _header(len(verts), n_faces, "ascii", normals)
        vfmt = " ".join(["%.9g"] * verts.shape[1]) + "\n"
        vtext = (vfmt * len(verts)) % tuple(verts.astype(np.float64).ravel().tolist())
        return head + vtext.encode("ascii") + face_block(mesh.faces, "ply-ascii", _ascii_faces)
    head = _header(len(verts), n_faces, "binary_little_endian", normals)
    return head + verts.astype("<f4").tobytes() + face_block(mesh.faces, "ply", _binary_faces)


def _ascii_faces(faces: np.ndarray) -> bytes:
    f = np.asarray(faces, dtype=np.int64)
    return (("3 %d %d %d\n" * len(f)) % tuple(f.ravel().tolist())).encode("ascii")


def _binary_faces(faces: np.ndarray) -> bytes:
    rec = np.empty(len(faces), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    rec["n"] = 3
    rec["i"] = faces
    return rec.tobytes()


EXPORTERS = {"ply": export_ply}
