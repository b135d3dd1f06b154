"""Read an FBX with ufbx in a child process: ``python tests/_ufbx.py FILE.fbx OUT.npz [T ...]``.

ufbx 0.0.5's Python wrappers crash when one is handed out again after it was released, so
each file is read in a process of its own that keeps every wrapper, copies what the tests need
into plain arrays and exits without a teardown: the skinned vertices at the times given (metres, the
file's axes), the skeleton, the settings, the blend shapes and the animation's keys.
"""

from __future__ import annotations

import gc
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np


def read(path: Path, times: np.ndarray, tmp_path: Path) -> dict:
    """What ufbx reads of ``path`` (see the module docstring) as a dict of arrays and lists."""
    import pytest

    pytest.importorskip("ufbx")
    out = tmp_path / (path.stem + ".ufbx.npz")
    arguments = [repr(float(t)) for t in times]
    subprocess.run([sys.executable, __file__, str(path), str(out), *arguments],
                   check=True)
    with np.load(out, allow_pickle=False) as data:
        facts = json.loads(str(data["facts"]))
        facts["frames"] = data["frames"]
    return facts


def _main(path: str, out: str, times: list[float]) -> None:
    import ufbx

    # Every wrapper stays referenced and the collector stays off until the process exits:
    # ufbx hands out a cached wrapper again after it was released, which crashes.
    gc.disable()
    scene = ufbx.load_file(path)
    nodes, shapes, curves = list(scene.nodes), list(scene.blend_shapes), list(scene.anim_curves)
    stacks, settings = list(scene.anim_stacks), scene.settings
    bones = [nd.bone for nd in nodes]
    parents = [nd.parent for nd in nodes]
    parent_bones = [None if p is None else p.bone for p in parents]
    axes = settings.axes
    sides = [axes.right, axes.up, axes.front]
    facts = {
        "tree": {nd.name: parents[k].name if parent_bones[k] is not None else None
                 for k, nd in enumerate(nodes) if bones[k] is not None},
        "fps": settings.frames_per_second, "unit_meters": settings.unit_meters,
        "axes": [side.name for side in sides],
        "blend_deformers": len(scene.blend_deformers),
        "blend_channels": len(scene.blend_channels),
        "blend_shapes": [shape.name for shape in shapes],
        "keys": sorted({len(curve.keyframes) for curve in curves}),
        "stacks": [[stack.time_begin, stack.time_end] for stack in stacks],
    }
    kept, frames = [], []
    for t in times:
        evaluated = ufbx.evaluate_scene(scene, scene.anim, t, evaluate_skinning=True)
        meshes = list(evaluated.meshes)
        positions = meshes[0].skinned_position
        kept.append((evaluated, meshes, positions))
        frames.append(np.array(memoryview(positions.values)))
    np.savez(out, frames=np.array(frames) * settings.unit_meters, facts=json.dumps(facts))
    sys.stdout.flush()
    os._exit(0)  # skip the interpreter's teardown, where ufbx's wrappers may crash


if __name__ == "__main__":
    _main(sys.argv[1], sys.argv[2], [float(t) for t in sys.argv[3:]])
