"""Binary FBX out: ufbx (and, by hand, Blender's importer) reading posecli's rigs evaluate to
posecli's own frames; the skeleton, units, axes and frame rate they report are the ones asked
for; the encoding of one node is checked byte for byte."""

from __future__ import annotations

import re
import struct
import subprocess
import sys
import zlib
from pathlib import Path

import numpy as np
import pytest
from _blender import evaluated_vertices
from _ufbx import read as ufbx_read

from posecli import PosecliError, load_model
from posecli.cli import cli
from posecli.kernels.axes import up_axis_convert
from posecli.kernels.rotations import rotvec_to_matrix
from posecli.model.synthetic import random_model_arrays, random_pose
from posecli.readers import model_from_arrays, model_to_arrays
from posecli.writers.fbx import skinned_fbx
from posecli.writers.fbx_binary import Int64, encode_document, node

ROOT = Path(__file__).resolve().parents[1]
TOLERANCE = 1e-5  # metres
FPS = 30.0


def _smpl_like(seed: int = 0):
    """An SMPL-family random model: SMPL's tree of 24 joints, 10 betas, 207 correctives."""
    return model_from_arrays(random_model_arrays(400, 24, 10, seed=seed), source="random",
                             name="smpl_like")


def _frames(model, n_frames: int = 5, seed: int = 0, scale: float = 0.5):
    rng = np.random.default_rng(seed)
    rotations = rotvec_to_matrix(random_pose(model.num_joints, (n_frames,), scale=scale,
                                             seed=seed))
    transl = rng.normal(scale=0.2, size=(n_frames, 3))
    betas = rng.normal(size=min(3, model.num_betas))
    return rotations, transl, np.arange(n_frames) / FPS, betas


def _without_correctives(model):
    arrays = model_to_arrays(model)
    arrays["posedirs"] = np.zeros((model.num_vertices, 3, 0))
    return model_from_arrays(arrays, source="test", name=model.name)


def _write(tmp_path, model, name="rig.fbx", **options):
    rotations, transl, times, betas = _frames(model, options.pop("n_frames", 5))
    path = tmp_path / name
    path.write_bytes(skinned_fbx(model, betas=betas, rotations=rotations, transl=transl,
                                 times=times, fps=FPS, **options))
    return path, (rotations, transl, times, betas)


def _check(tmp_path, model, reference=None, **options):
    """ufbx's skinned frames against ``reference.forward`` (default: ``model``) -> the scene and
    the largest difference in metres."""
    up = options.get("up", "y")
    path, (rotations, transl, times, betas) = _write(tmp_path, model, **options)
    scene = ufbx_read(path, times, tmp_path)
    want = (reference or model).forward(rotations, betas, transl,
                                        skinning=options.get("skinning", "lbs")).vertices
    return scene, float(np.abs(scene["frames"] - up_axis_convert(want, up)).max())


@pytest.mark.parametrize("units", ["m", "cm"])
def test_makehuman_lbs_frames_in_ufbx(tmp_path, units):
    model = load_model("makehuman", dtype=np.float64)
    scene, error = _check(tmp_path, model, skinning="lbs", units=units)
    height = float(np.ptp(model.v_template[:, 1]))
    assert error < (TOLERANCE if units == "m" else 1e-4 * height), error
    assert scene["unit_meters"] == (1.0 if units == "m" else 0.01)


def test_smpl_family_with_correctives_in_ufbx(tmp_path):
    """Five frames: one blend shape per frame (fewer than the used coefficients)."""
    model = _smpl_like()
    scene, error = _check(tmp_path, model, units="m")
    assert error < TOLERANCE
    assert scene["blend_deformers"] == 1
    assert scene["blend_channels"] == 5


def test_per_coefficient_correctives_in_ufbx(tmp_path):
    """More frames than coefficients in use: a blend shape per coefficient and a bias."""
    arrays = random_model_arrays(300, 4, 3, seed=2)
    model = model_from_arrays(arrays, source="random", name="small")
    scene, error = _check(tmp_path, model, units="m", n_frames=40)
    assert error < TOLERANCE
    assert "corrective_bias" in scene["blend_shapes"]
    assert scene["blend_channels"] == len(scene["blend_shapes"]) < 40


def test_correctives_none_leaves_them_out(tmp_path):
    model = _smpl_like()
    scene, error = _check(tmp_path, model, reference=_without_correctives(model),
                          correctives=False, units="m")
    assert error < TOLERANCE
    assert scene["blend_deformers"] == 0


@pytest.mark.parametrize("method", ["dqs", "cor"])
def test_other_skinning_methods_ride_on_blend_shapes(tmp_path, method):
    model = load_model("tiny", dtype=np.float64)
    _, error = _check(tmp_path, model, skinning=method, units="m", up="z")
    assert error < TOLERANCE


def test_skeleton_names_hierarchy_frames_and_rate(tmp_path):
    model = _smpl_like()
    path, (_, _, times, _) = _write(tmp_path, model, n_frames=7)
    scene = ufbx_read(path, times[:1], tmp_path)
    assert scene["tree"] == {name: model.joint_names[p] if p >= 0 else None
                             for name, p in zip(model.joint_names, model.parents, strict=True)}
    assert scene["fps"] == FPS
    ((begin, end),) = scene["stacks"]
    assert begin == 0.0 and end == pytest.approx(times[-1], abs=1e-9)
    assert scene["keys"] == [7]
    assert scene["unit_meters"] == 0.01  # centimetres by default


@pytest.mark.parametrize(("up", "axes"), [("y", ("POSITIVE_X", "POSITIVE_Y", "POSITIVE_Z")),
                                          ("z", ("POSITIVE_X", "POSITIVE_Z", "NEGATIVE_Y"))])
def test_axes_stated_in_global_settings(tmp_path, up, axes):
    path, (_, _, times, _) = _write(tmp_path, load_model("tiny"), up=up, n_frames=2)
    assert tuple(ufbx_read(path, times[:1], tmp_path)["axes"]) == axes


def test_custom_frame_rate(tmp_path):
    model = load_model("tiny")
    path = tmp_path / "odd.fbx"
    path.write_bytes(skinned_fbx(model, rotations=np.broadcast_to(np.eye(3), (3, 24, 3, 3)),
                                 times=np.arange(3) / 12.5, fps=12.5))
    assert ufbx_read(path, [0.0], tmp_path)["fps"] == 12.5


def test_one_node_byte_for_byte():
    """A node ``A`` with an int32 1 and a child ``B`` with an int64 2 and a compressed array,
    worked out by hand from the record layout."""
    values = np.arange(40, dtype=np.float64)  # 320 bytes: compressed
    packed = zlib.compress(values.tobytes(), 6)
    data = encode_document([node("A", 1, children=[node("B", Int64(2), values)])])
    magic = b"Kaydara FBX Binary  \x00\x1a\x00" + struct.pack("<I", 7400)
    b_props = b"L" + struct.pack("<q", 2) + b"d" + struct.pack("<III", 40, 1, len(packed)) + packed
    b_end = 27 + 13 + 1 + 5 + 13 + 1 + len(b_props)
    a_end = b_end + 13
    want = (magic + struct.pack("<IIIB", a_end, 1, 5, 1) + b"A" + b"I" + struct.pack("<i", 1)
            + struct.pack("<IIIB", b_end, 2, len(b_props), 1) + b"B" + b_props
            + b"\x00" * 13 + b"\x00" * 13)
    assert data[:len(want)] == want
    assert len(data) % 16 == 0
    assert data[-16:] == bytes.fromhex("f85a8c6adef5d97eece90ce3758f290b")
    assert struct.unpack("<I", data[-140:-136])[0] == 7400


@pytest.mark.parametrize(("options", "message"), [
    ({"units": "mm"}, "--fbx-units: expected 'cm' or 'm', found 'mm'"),
    ({"up": "x"}, "up: expected 'y' or 'z', found 'x'"),
    ({"rotations": np.zeros((2, 3))}, "pose: expected (..., 24, 3) axis-angle"),
    ({"times": [0.0, 0.0]}, "times: expected non-negative, strictly increasing"),
    ({"transl": np.full((1, 3), np.nan)}, "expected finite values"),
])
def test_bad_inputs(options, message):
    model = load_model("tiny")
    with pytest.raises(PosecliError, match=re.escape(message)):
        skinned_fbx(model, **options)


def test_cli_writes_an_animated_makehuman(tmp_path, runner):
    """The walk of ``tiny`` retargeted onto makehuman, through the command line."""
    from posecli.run.inputs import read_input

    walk, motion = tmp_path / "walk.fbx", tmp_path / "walk.npz"
    result = runner.invoke(cli, ["pose", "makehuman", str(ROOT / "configs/walk.yaml"),
                                 "--source-model", "tiny", "-o", str(walk), "--skinning", "lbs",
                                 "--save-motion", str(motion)])
    assert result.exit_code == 0, result.output
    model = load_model("makehuman", dtype=np.float64)
    seq = read_input(str(motion), model).seq
    scene = ufbx_read(walk, seq.times, tmp_path)
    want = model.forward(seq.rotations, seq.betas[0], seq.transl, skinning="lbs").vertices
    height = float(np.ptp(model.v_template[:, 1]))
    assert seq.num_frames > 10
    assert np.abs(scene["frames"] - want).max() < 1e-4 * height
    assert scene["fps"] == seq.fps
    assert scene["unit_meters"] == 0.01


@pytest.mark.parametrize(("args", "code", "message"), [
    (["-o", "walk.obj", "--fbx-units", "m"], 2, "--fbx-units applies to an FBX output"),
    (["-o", "w_{frame}.fbx"], 1, "a .fbx file holds the whole motion"),
    (["-o", "walk.glb", "--up", "z"], 2, "glTF is Y-up by definition"),
    (["-o", "walk.fbx", "--fbx-units", "km"], 2, "'km' is not one of"),
])
def test_cli_bad_usage(tmp_path, runner, args, code, message):
    args = [a if not a.startswith(("walk", "w_")) else str(tmp_path / a) for a in args]
    result = runner.invoke(cli, ["pose", "tiny", str(ROOT / "configs/walk.yaml"), *args])
    assert result.exit_code == code, result.output
    assert message in result.output
    assert "Traceback" not in result.output
    assert list(tmp_path.iterdir()) == []


def test_subprocess_z_up_fbx_to_stdout(tmp_path):
    done = subprocess.run([sys.executable, "-m", "posecli", "pose", "tiny",
                           str(ROOT / "configs/walk.yaml"), "-o", "-", "--format", "fbx",
                           "--up", "z"], capture_output=True, check=True, cwd=tmp_path)
    assert done.stdout.startswith(b"Kaydara FBX Binary  \x00")
    path = tmp_path / "walk.fbx"
    path.write_bytes(done.stdout)
    scene = ufbx_read(path, [0.0], tmp_path)
    assert scene["axes"][1] == "POSITIVE_Z"
    assert scene["unit_meters"] == 0.01


# Blender's importer, by hand (bpy in its own environment, not in any extra) -----------------
def blender_frames(path: Path, n_frames: int) -> tuple[object, np.ndarray]:
    """Blender's evaluated mesh (world space, metres, Blender's Z-up) at frames 1..n: its
    importer puts the file's first key at frame 1."""
    bpy = pytest.importorskip("bpy")
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.import_scene.fbx(filepath=str(path))
    (mesh,) = [o for o in bpy.data.objects if o.type == "MESH"]
    return bpy, evaluated_vertices(bpy, mesh, range(1, n_frames + 1))


@pytest.mark.parametrize(("which", "units", "up"), [
    ("makehuman", "cm", "y"), ("makehuman", "m", "y"), ("smpl_like", "cm", "y"),
    ("smpl_like", "m", "z")])
def test_blender_imports_the_same_frames(tmp_path, which, units, up, capsys):
    """Blender turns either file into its Z-up world facing -Y: posecli's frames with --up z."""
    pytest.importorskip("bpy")
    model = (load_model("makehuman", dtype=np.float64) if which == "makehuman"
             else _smpl_like())
    path, (rotations, transl, times, betas) = _write(tmp_path, model, skinning="lbs",
                                                     units=units, up=up, n_frames=6)
    bpy, got = blender_frames(path, len(times))
    want = up_axis_convert(model.forward(rotations, betas, transl, skinning="lbs").vertices, "z")
    error = float(np.abs(got - want).max())
    height = float(np.ptp(model.v_template[:, 1]))
    (armature,) = [o for o in bpy.data.objects if o.type == "ARMATURE"]
    bones = armature.data.bones
    with capsys.disabled():
        print(f"\n{which} ({units}, {up} up): posecli vs Blender over {len(times)} frames: "
              f"{error:.3g} m = {error / height:.3g} of the height")
    assert error < TOLERANCE
    assert sorted(b.name for b in bones) == sorted(model.joint_names)
    for j, name in enumerate(model.joint_names):
        parent = bones[name].parent
        want_parent = model.joint_names[model.parents[j]] if model.parents[j] >= 0 else None
        assert (parent.name if parent else None) == want_parent
    assert bpy.context.scene.render.fps / bpy.context.scene.render.fps_base == FPS
    action = armature.animation_data.action
    assert tuple(action.frame_range) == (1.0, float(len(times)))
    if model.num_pose_correctives:
        keys = [o for o in bpy.data.objects if o.type == "MESH"][0].data.shape_keys
        assert keys is not None and keys.animation_data.action is not None


def test_batch_writes_one_rig_per_input(tmp_path, runner):
    from posecli.run.inputs import read_input

    template = str(tmp_path / "out" / "{stem}.fbx")
    result = runner.invoke(cli, ["batch", "tiny", str(ROOT / "configs/walk.yaml"),
                                 str(ROOT / "configs/wave.yaml"), "-o", template, "--quiet"])
    assert result.exit_code == 0, result.output
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["walk.fbx", "wave.fbx"]
    model = load_model("tiny", dtype=np.float64)
    seq = read_input(str(ROOT / "configs/walk.yaml"), model).seq
    scene = ufbx_read(tmp_path / "out" / "walk.fbx", seq.times, tmp_path)
    want = model.forward(seq.rotations, seq.betas[0], seq.transl).vertices
    assert np.abs(scene["frames"] - want).max() < 1e-4 * float(np.ptp(model.v_template[:, 1]))


def test_a_failed_run_keeps_the_file_that_was_there(tmp_path, runner):
    target = tmp_path / "walk.fbx"
    target.write_bytes(b"before")
    spec = tmp_path / "bad.yaml"
    spec.write_text("pose:\n  left_elbo: [0, 0.5, 0]\n")
    result = runner.invoke(cli, ["pose", "tiny", str(spec), "-o", str(target)])
    assert result.exit_code == 1, result.output
    assert "left_elbo" in result.output and "Traceback" not in result.output
    assert len(result.output.strip().splitlines()) == 1
    assert target.read_bytes() == b"before"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.yaml", "walk.fbx"]


def test_a_single_pose_is_a_rig_with_one_key(tmp_path, runner):
    from posecli.run.inputs import read_input

    wave = tmp_path / "wave.fbx"
    result = runner.invoke(cli, ["pose", "tiny", str(ROOT / "configs/wave.yaml"), "-o", str(wave),
                                 "--fbx-units", "m"])
    assert result.exit_code == 0, result.output
    model = load_model("tiny", dtype=np.float64)
    seq = read_input(str(ROOT / "configs/wave.yaml"), model).seq
    scene = ufbx_read(wave, [0.0], tmp_path)
    want = model.forward(seq.rotations, seq.betas[0], seq.transl).vertices
    assert np.abs(scene["frames"] - want).max() < TOLERANCE
    assert scene["keys"] == [1]
    assert np.abs(want - model.v_template).max() > 0.1  # the pose moves the arm


def test_same_rig_same_bytes():
    model = _smpl_like()
    rotations, transl, times, betas = _frames(model, 3)
    first, second = (skinned_fbx(model, betas=betas, rotations=rotations, transl=transl,
                                 times=times) for _ in range(2))
    assert first == second


def test_examples_in_the_fbx_page_run(tmp_path, monkeypatch, runner):
    """Every `posecli` line of the FBX section of docs/engines.md runs and writes an FBX that
    ufbx reads in the units and axes the line asks for."""
    import shlex

    text = (ROOT / "docs" / "engines.md").read_text().split("\n## FBX\n", 1)[1].split("\n## ", 1)[0]
    commands = [line for line in text.splitlines() if line.startswith("posecli ")]
    assert len(commands) >= 4
    monkeypatch.chdir(tmp_path)
    for command in commands:
        words, _, redirect = command.partition(" > ")
        argv = [a.replace("configs/", str(ROOT / "configs") + "/")
                for a in shlex.split(words)[1:]]
        result = runner.invoke(cli, argv)
        assert result.exit_code == 0, (command, result.output)
        output = argv[argv.index("-o") + 1]
        if output == "-":
            output = redirect.strip()
            (tmp_path / output).write_bytes(result.stdout_bytes)
        scene = ufbx_read(tmp_path / output, [0.0], tmp_path)
        assert scene["unit_meters"] == (1.0 if "--fbx-units m" in command else 0.01), command
        assert scene["axes"][1] == ("POSITIVE_Z" if "--up z" in command else "POSITIVE_Y")
