"""The data every mesh writer takes."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geometry import vertex_normals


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
