"""Run by the USD tests in a subprocess (Blender's bundled USD and usd-core stay apart):
import a USD file with ``bpy.ops.wm.usd_import`` and save the evaluated mesh in world space at
the given frames.

    python tests/_usd_blender.py FILE.usda OUT.npz 0,3,7

OUT holds ``vertices`` (F, V, 3) and the scene's ``frame_start``, ``frame_end``,
``shape_keys`` (the mesh's shape keys, the basis included) and ``bones`` (the armature's).
"""

from __future__ import annotations

import sys

import bpy
import numpy as np
from _blender import evaluated_vertices


def main(path: str, out: str, frames: list[int]) -> None:
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.wm.usd_import(filepath=path)
    scene = bpy.context.scene
    (body,) = [o for o in scene.objects if o.type == "MESH"]
    (armature,) = [o for o in scene.objects if o.type == "ARMATURE"]
    keys = body.data.shape_keys
    posed = evaluated_vertices(bpy, body, frames)
    np.savez(out, vertices=posed, frame_start=scene.frame_start,
             frame_end=scene.frame_end,
             shape_keys=len(keys.key_blocks) if keys else 0, bones=len(armature.data.bones))


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2], [int(f) for f in sys.argv[3].split(",")])
