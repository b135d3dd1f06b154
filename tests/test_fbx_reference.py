"""posecli's FBX animations against two independent readers: ufbx (evaluates the scene at any
time, in the test extra) and Blender's FBX importer (``bpy``, optional: run by hand, e.g.
``POSECLI_SHOW_FIGURES=1 python -m pytest -s tests/test_fbx_reference.py`` in a Python with
Blender as a module, ``pip install bpy``); and a file Blender's exporter writes, against
Blender's own pose.

Joint world positions per frame, in metres and Y-up, must agree within 1e-4 of the rest
skeleton's height. ufbx is compared at every frame. Blender's importer resamples every curve
linearly at the union of its keys, so it is compared at the frames where every curve has a key
or lies beyond its keys (where any interpolation gives the key's value).
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from posecli.readers.fbx import fbx_motion, read_fbx_file
from posecli.readers.fbx_curves import TICKS_PER_SECOND
from posecli.readers.fbx_scene import Curve

DATA = Path(__file__).parent / "data"
FILES = [DATA / n for n in ("mixamo_flair.fbx", "maya_kenney_character.fbx",
                            "max_transformed_skin.fbx")]

# ufbx's Python binding may crash while collecting its objects: the scene is read in a child
# process that writes the positions and leaves without tearing anything down.
UFBX_SCRIPT = textwrap.dedent("""
    import gc, os, sys
    import numpy as np
    import ufbx
    gc.disable()
    path, stack, times, names, out = sys.argv[1:6]
    scene = ufbx.load_file(path, target_axes=ufbx.axes_right_handed_y_up,
                           target_unit_meters=1.0)
    anim = next(s for s in scene.anim_stacks if s.name == stack).anim
    names = names.split("|")
    result = np.zeros((len(times.split(",")), len(names), 3))
    keep = []
    for f, t in enumerate(times.split(",")):
        evaluated = ufbx.evaluate_scene(scene, anim, float(t))
        keep.append(evaluated)
        nodes = {n.name: n for n in evaluated.nodes}
        for j, name in enumerate(names):
            m = nodes[name].node_to_world
            result[f, j] = (m.c3.x, m.c3.y, m.c3.z)
    np.save(out, result)
    sys.stdout.flush()
    os._exit(0)
""")


def posecli_positions(path: Path):
    fbx = read_fbx_file(path)
    motion = fbx_motion(fbx)
    height = float(np.ptp(motion.rest_joints()[:, 1]))
    return fbx, motion.world()[1], height


@pytest.mark.parametrize("path", FILES, ids=[p.name for p in FILES])
def test_joint_positions_match_ufbx(path, tmp_path):
    pytest.importorskip("ufbx")
    fbx, pos, height = posecli_positions(path)
    out = tmp_path / "ufbx.npy"
    times = ",".join(repr(float(t) / TICKS_PER_SECOND) for t in fbx.ticks)
    run = subprocess.run([sys.executable, "-c", UFBX_SCRIPT, str(path), fbx.scene.stack, times,
                          "|".join(fbx.names), str(out)], capture_output=True, text=True,
                         timeout=300)
    assert run.returncode == 0, run.stderr
    ref = np.load(out)
    err = np.linalg.norm(ref - pos, axis=-1)
    assert err.max() < 1e-4 * height, (err.max(), height)
    assert np.ptp(ref, axis=0).max() > 0.05 * height  # the joints move: not a static compare


def scaled_rig(inherit: int) -> bytes:
    from _fbx import skeleton_scene

    return skeleton_scene(
        [("A", None, {"Lcl Rotation": (0, 0, 30)}),
         ("B", "A", {"Lcl Translation": (10, 5, 0), "Lcl Rotation": (0, 40, 0),
                     "InheritType": inherit, "PreRotation": (10, 0, 0), "RotationActive": 1,
                     "RotationPivot": (1, 2, 3), "ScalingPivot": (0, 1, 0)}),
         ("C", "B", {"Lcl Translation": (10, 0, 3), "RotationOrder": 4, "RotationActive": 1})],
        curves=[("A", "S", 0, [0, 1], [2, 4], 0x04), ("A", "S", 1, [0, 1], [3, 3], 0x04),
                ("A", "S", 2, [0, 1], [1, 1], 0x04),
                ("C", "R", 0, [0, 0.5, 1], [0, 50, 20], 0x08),
                ("C", "R", 1, [0, 1], [10, -30], 0x02), ("C", "R", 2, [0, 1], [0, 45], 0x04)])


@pytest.mark.parametrize("inherit", [1, 2])
def test_scaled_rig_with_pivots_matches_ufbx(inherit, tmp_path):
    """Non-uniform animated scaling above a joint that inherits it (RSrs) or not (Rrs),
    pivots, a pre-rotation, a ZXY order, and cubic, constant and linear keys."""
    path = tmp_path / "rig.fbx"
    path.write_bytes(scaled_rig(inherit))
    test_joint_positions_match_ufbx(path, tmp_path)


def keyed_frames(fbx) -> np.ndarray:
    """Frames at which every curve has a key or lies outside its keys."""
    curves = [c for entries in fbx.scene.animated.values() for c in entries
              if isinstance(c, Curve)]
    ok = np.ones(len(fbx.ticks), dtype=bool)
    for c in curves:
        inside = (fbx.ticks > c.times[0]) & (fbx.ticks < c.times[-1])
        ok &= ~inside | np.isin(fbx.ticks, c.times)
    return np.flatnonzero(ok)


def blender_positions(path: Path, stack: str, seconds: np.ndarray, names) -> np.ndarray:
    """Blender's pose-bone heads in world space, Z-up turned to Y-up: (x, y, z) -> (x, z, -y)."""
    import bpy

    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.import_scene.fbx(filepath=str(path))
    scene = bpy.context.scene
    armature = max((o for o in scene.objects if o.type == "ARMATURE"),
                   key=lambda o: len(o.data.bones))
    action = next(a for a in bpy.data.actions if f"|{stack}" in a.name)
    armature.animation_data.action = action
    out = np.zeros((len(seconds), len(names), 3))
    for f, t in enumerate(seconds):
        frame = t * scene.render.fps + 1.0  # the importer's keys: t * fps + its offset of 1
        whole = int(np.floor(frame + 1e-9))
        scene.frame_set(whole, subframe=frame - whole)
        for j, name in enumerate(names):
            p = armature.matrix_world @ armature.pose.bones[name].head
            out[f, j] = (p.x, p.z, -p.y)
    return out


@pytest.mark.parametrize("path", FILES, ids=[p.name for p in FILES])
def test_joint_positions_match_blender(path):
    pytest.importorskip("bpy")
    fbx, pos, height = posecli_positions(path)
    frames = keyed_frames(fbx)
    assert len(frames) >= 2
    ref = blender_positions(path, fbx.scene.stack, fbx.ticks[frames] / TICKS_PER_SECOND,
                            fbx.names)
    err = np.linalg.norm(ref - pos[frames], axis=-1)
    if os.environ.get("POSECLI_SHOW_FIGURES"):
        print(f"\n{path.name}: {len(frames)} frames, largest distance {err.max():.3g} m, "
              f"{err.max() / height:.3g} of the height {height:.3g} m")
    assert err.max() < 1e-4 * height, (err.max(), height)


def test_blender_exported_animation_matches_blender(tmp_path):
    """A fourth tool: an armature animated in Blender (bones turned and the root moved, keys
    every frame), exported by Blender's FBX exporter, read back by posecli against the pose
    Blender itself evaluates."""
    bpy = pytest.importorskip("bpy")
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.render.fps, scene.frame_start, scene.frame_end = 24, 1, 13
    bpy.ops.object.armature_add(enter_editmode=True)
    arm = bpy.context.object
    bones = arm.data.edit_bones
    root = bones[0]
    root.name, root.head, root.tail = "hips", (0, 0, 1), (0, 0, 1.2)
    prev = root
    for k, name in enumerate(("spine", "neck", "head")):
        b = bones.new(name)
        b.head, b.tail, b.parent = prev.tail, (0.05 * k, 0, 1.4 + 0.2 * k), prev
        b.use_connect = True
        prev = b
    leg = bones.new("thigh")
    leg.head, leg.tail, leg.parent = (0.1, 0, 1), (0.12, 0.05, 0.5), root
    bpy.ops.object.mode_set(mode="POSE")
    for f in range(1, 14):
        t = (f - 1) / 12
        for k, pb in enumerate(arm.pose.bones):
            pb.rotation_mode = "XYZ"
            pb.rotation_euler = (0.6 * np.sin(3 * t + k), 0.3 * t * k, -0.4 * t)
            pb.keyframe_insert("rotation_euler", frame=f)
        arm.pose.bones["hips"].location = (0.2 * t, 0.5 * t, 0.1 * np.sin(6 * t))
        arm.pose.bones["hips"].keyframe_insert("location", frame=f)
    bpy.ops.object.mode_set(mode="OBJECT")
    names = [b.name for b in arm.pose.bones]
    expected = np.zeros((13, len(names), 3))
    for f in range(13):
        scene.frame_set(f + 1)
        for j, n in enumerate(names):
            p = arm.matrix_world @ arm.pose.bones[n].head
            expected[f, j] = (p.x, p.z, -p.y)
    path = tmp_path / "blender.fbx"
    bpy.ops.export_scene.fbx(filepath=str(path), bake_anim=True, add_leaf_bones=False)
    fbx, pos, height = posecli_positions(path)
    assert fbx.scene.creator.startswith("Blender")
    order = [fbx.names.index(n) for n in names]
    frames = np.round(fbx.ticks / TICKS_PER_SECOND * 24).astype(int)  # Blender's, from 0
    keep = np.isin(frames, np.arange(13))
    err = np.linalg.norm(pos[keep][:, order] - expected[frames[keep]], axis=-1)
    if os.environ.get("POSECLI_SHOW_FIGURES"):
        print(f"\nBlender export: {keep.sum()} frames, largest distance {err.max():.3g} m")
    assert keep.sum() >= 12 and err.max() < 1e-4 * height, (err.max(), height)
