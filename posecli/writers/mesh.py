"""The data every mesh writer takes."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from posecli.kernels.geometry import vertex_normals


@dataclass(frozen=True)
class Mesh:
    """A triangle mesh to write.

    vertices : (V, 3) float, metres;  faces : (F, 3) int, counter-clockwise from outside
    normals : (V, 3) float unit vertex normals, or None (writers that need them compute them)
    """

    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray | None = None

    def with_normals(self) -> Mesh:
        if self.normals is not None:
            return self
        return Mesh(self.vertices, self.faces, vertex_normals(self.vertices, self.faces))


# The faces of consecutive frames are the same array: their serialised block is built once.
_FACE_BLOCKS: dict = {}


def face_block(faces: np.ndarray, key: str, build) -> bytes:
    """``build(faces)``, cached per ``key`` for the last faces array seen (by identity)."""
    entry = _FACE_BLOCKS.get(key)
    if entry is not None and entry[0] is faces:
        return entry[1]
    data = build(faces)
    _FACE_BLOCKS[key] = (faces, data)
    return data
