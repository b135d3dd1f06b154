"""Mesh formats written by trimesh's exporters: STL (binary; ``--ascii`` for text) for printing a
posed figure, and OFF.

trimesh is an optional dependency (``pip install 'posecli[formats]'``), imported only when one of
these formats is written, never on the start-up path of the formats posecli writes itself. Only
formats whose exporters work with trimesh's own dependencies are offered: 3MF needs networkx and
lxml, COLLADA needs pycollada.
"""

from __future__ import annotations

import importlib.util

import numpy as np

from posecli.errors import PosecliError
from posecli.writers.mesh import Mesh

__all__ = ["EXPORTERS", "check_available", "export_off", "export_stl"]

EXTRA = "pip install 'posecli[formats]'"


def check_available(fmt: str, path: str) -> None:
    """A one-line error naming the extra when trimesh, which writes ``fmt``, is missing."""
    if importlib.util.find_spec("trimesh") is None:
        raise PosecliError(f"{path}: the {fmt} format is written by trimesh: expected it "
                           f"installed ({EXTRA}), found it missing")


def _trimesh(mesh: Mesh):
    try:
        import trimesh
    except ImportError:
        raise PosecliError(f"trimesh is needed for this format: {EXTRA}") from None
    return trimesh.Trimesh(np.asarray(mesh.vertices, dtype=np.float64),
                           np.asarray(mesh.faces, dtype=np.int64), process=False,
                           validate=False)


def export_stl(mesh: Mesh, *, ascii: bool = False, **_: object) -> bytes:
    """STL: binary (float32 corners and face normals) by default, text with ``ascii``."""
    body = _trimesh(mesh)
    if ascii:
        return body.export(file_type="stl_ascii").encode("ascii")
    return body.export(file_type="stl")


def export_off(mesh: Mesh, **_: object) -> bytes:
    """OFF text: the vertices (10 decimals) and triangles."""
    return _trimesh(mesh).export(file_type="off").encode("ascii")


EXPORTERS = {"stl": export_stl, "off": export_off}
