"""Reading back what Blender's importers made, for the tests that run under ``bpy``."""

from __future__ import annotations

import numpy as np


def evaluated_vertices(bpy, obj, frames) -> np.ndarray:
    """(F, V, 3) the evaluated mesh of ``obj`` in world space (Blender's units and axes) at
    each of ``frames`` of the current scene."""
    scene = bpy.context.scene
    posed = []
    for frame in frames:
        scene.frame_set(frame)
        evaluated = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
        mesh = evaluated.to_mesh()
        co = np.empty(3 * len(mesh.vertices))
        mesh.vertices.foreach_get("co", co)
        world = np.array(evaluated.matrix_world)
        posed.append(co.reshape(-1, 3) @ world[:3, :3].T + world[:3, 3])
        evaluated.to_mesh_clear()
    return np.array(posed)
