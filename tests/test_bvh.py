"""BVH in and out: the parser against a plain reader written here, round trips through posecli's
own files for every rotation order, other readers (pybvh, bvhio, Blender), bad files."""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from posecli.cli import cli
from posecli.errors import PosecliError
from posecli.kernels.euler import TAIT_BRYAN, matrix_to_euler
from posecli.kernels.rotations import euler_to_matrix
from posecli.readers import load_model
from posecli.readers.bvh import guess_units, guess_up, parse_bvh, read_bvh, read_bvh_file
from posecli.run.inputs import read_input
from posecli.run.outputs import OutputPlan, write_sequence

ROOT = Path(__file__).resolve().parents[1]
CLIPS = sorted((ROOT / "tests" / "data").glob("*.bvh"))
CASES = [("tiny", "configs/walk.yaml"), ("makehuman", "configs/makehuman_wave.yaml")]
CHANNELS = ["Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation"]


# A plain, independent reader and forward kinematics: tokens, loops, its own matrices --------
def _axis(axis: str, degrees: float) -> list[list[float]]:
    t = math.radians(degrees)
    c, s = math.cos(t), math.sin(t)
    return {"X": [[1, 0, 0], [0, c, -s], [0, s, c]], "Y": [[c, 0, s], [0, 1, 0], [-s, 0, c]],
            "Z": [[c, -s, 0], [s, c, 0], [0, 0, 1]]}[axis]


def _mul(a, b):
    return [[sum(a[i][k] * b[k][j] for k in range(3)) for j in range(3)] for i in range(3)]


def _apply(a, v):
    return [sum(a[i][k] * v[k] for k in range(3)) for i in range(3)]


def plain_fk(text: str) -> tuple[list[str], np.ndarray]:
    """Joint names and world positions (F, J, 3) of a BVH text, the obvious way."""
    tokens = text.split()
    i = 0
    joints = []  # (name, parent, offset, channels)
    stack = []
    while tokens[i] != "MOTION":
        t = tokens[i]
        if t in ("ROOT", "JOINT"):
            joints.append([tokens[i + 1], stack[-1] if stack else -1, None, []])
            stack.append(len(joints) - 1)
            i += 3
        elif t == "End":
            stack.append(None)
            i += 3
        elif t == "OFFSET":
            if stack[-1] is not None:
                joints[stack[-1]][2] = [float(x) for x in tokens[i + 1:i + 4]]
            i += 4
        elif t == "CHANNELS":
            n = int(tokens[i + 1])
            joints[stack[-1]][3] = tokens[i + 2:i + 2 + n]
            i += 2 + n
        elif t == "}":
            stack.pop()
            i += 1
        else:
            i += 1
    frames = int(tokens[i + 2])
    values = [float(x) for x in tokens[i + 6:]]
    width = sum(len(j[3]) for j in joints)
    out = np.zeros((frames, len(joints), 3))
    for f in range(frames):
        row = values[f * width:(f + 1) * width]
        k = 0
        world = []
        for j, (_, parent, offset, channels) in enumerate(joints):
            local = list(offset)
            rot = [[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]]
            for name in channels:
                if name.endswith("position"):
                    local["XYZ".index(name[0])] = row[k]  # a position channel replaces the offset
                else:
                    rot = _mul(rot, _axis(name[0], row[k]))
                k += 1
            if parent < 0:
                world.append((rot, local))
            else:
                prot, ppos = world[parent]
                moved = _apply(prot, local)
                world.append((_mul(prot, rot), [ppos[c] + moved[c] for c in range(3)]))
            out[f, j] = world[j][1]
    return [j[0] for j in joints], out


def synthetic_bvh(seed: int, *, crlf: bool = False, tabs: bool = True) -> str:
    """A random skeleton with a random subset and order of channels on every joint (none,
    positions only, rotations before positions, positions on non-root joints, constant and
    moving), odd whitespace and a Frame Time with many digits."""
    rng = np.random.default_rng(seed)
    count = 9
    parents = [-1] + [int(rng.integers(0, j)) for j in range(1, count)]
    layouts = []
    for _ in range(count):
        k = int(rng.integers(0, 7))
        layouts.append([CHANNELS[c] for c in rng.permutation(6)[:k]])
    layouts[1] = ["Zrotation", "Xrotation", "Yrotation", "Xposition", "Yposition", "Zposition"]
    layouts[2] = ["Xposition", "Zposition"]
    ind = "\t" if tabs else "  "
    lines = ["HIERARCHY"]

    def emit(j: int, depth: int) -> None:
        pad = ind * depth
        lines.append(f"{pad}{'ROOT' if j == 0 else 'JOINT'} j{j}_{'ab'[j % 2]}")
        lines.append(f"{pad}{{")
        offset = rng.normal(0, 0.3, 3)
        lines.append(f"{pad}{ind}OFFSET {offset[0]:.6f}\t{offset[1]:.6f}  {offset[2]:.6f}")
        chans = layouts[j]
        lines.append(f"{pad}{ind}CHANNELS {len(chans)} {' '.join(chans)}".rstrip())
        kids = [c for c in range(count) if parents[c] == j]
        for c in kids:
            emit(c, depth + 1)
        if not kids:
            lines.extend([f"{pad}{ind}End Site", f"{pad}{ind}{{",
                          f"{pad}{ind}{ind}OFFSET 0 0.1 0", f"{pad}{ind}}}"])
        lines.append(f"{pad}}}")

    emit(0, 0)
    frames = 7
    width = sum(len(c) for c in layouts)
    values = rng.uniform(-180, 180, (frames, width))
    col = sum(len(c) for c in layouts[:2])
    values[:, col:col + 2] = [0.25, -0.5]  # joint 2's position channels never move
    lines += ["MOTION", f"Frames: {frames}", "Frame Time: 0.0333333333333"]
    lines += [" ".join(f"{v:.6f}" for v in row) for row in values]
    return ("\r\n" if crlf else "\n").join(lines) + "\n"


@pytest.mark.parametrize("seed", range(6))
def test_parser_equals_plain_fk_on_every_channel_layout(seed):
    text = synthetic_bvh(seed, crlf=seed % 2 == 1, tabs=seed % 3 != 0)
    names, expected = plain_fk(text)
    motion = read_bvh_from_text(text, scale=1.0)
    assert list(motion.names) == names
    _, positions = motion.world()
    assert np.abs(positions - expected).max() < 1e-9


def read_bvh_from_text(text: str, **kwargs):
    from posecli.readers.bvh import bvh_motion

    return bvh_motion(parse_bvh(text.encode(), "synthetic.bvh"), **kwargs)


@pytest.mark.parametrize("clip", CLIPS, ids=lambda p: p.name)
def test_real_clips_equal_plain_fk(clip):
    names, expected = plain_fk(clip.read_text())
    motion = read_bvh(clip, scale=1.0)
    assert list(motion.names) == names and motion.fps == 60.0
    assert np.abs(motion.world()[1] - expected).max() < 1e-9


def test_real_clip_units_and_up_guess():
    bvh = read_bvh_file(CLIPS[0])
    assert guess_up(bvh)[0] == "+y"
    name, metres = guess_units(bvh)
    assert name.startswith("CMU") and metres == pytest.approx(0.0254 / 0.45)


# Euler angles ------------------------------------------------------------------------------
@pytest.mark.parametrize("order", TAIT_BRYAN)
def test_convention_euler_round_trip_including_gimbal_lock(order):
    rng = np.random.default_rng(1)
    angles = rng.uniform(-np.pi, np.pi, (400, 3))
    angles[:, 1] = rng.uniform(-np.pi / 2, np.pi / 2, 400)
    angles[:100, 1] = np.where(np.arange(100) % 2, np.pi / 2, -np.pi / 2)  # locked exactly
    angles[100:200, 1] = np.pi / 2 - 10.0 ** rng.uniform(-15, -3, 100)  # nearly locked
    for o in (order, order.lower()):
        matrices = euler_to_matrix(angles, o)
        back = matrix_to_euler(matrices, o)
        assert np.abs(euler_to_matrix(back, o) - matrices).max() < 1e-12
        assert np.abs(back[200:] - angles[200:]).max() < 1e-9  # unique away from the lock
        assert back.shape == (400, 3)
    assert matrix_to_euler(np.eye(3), order).shape == (3,)
    assert np.array_equal(matrix_to_euler(np.eye(3), order), np.zeros(3))


@pytest.mark.parametrize("axes", [(), (0,), (2, 1), (2, 0, 1), (1, 1), (0, 2, 0, 1)])
def test_axes_to_matrix_is_the_product_of_its_turns(axes):
    from posecli.kernels.euler import axes_to_matrix, axis_matrix

    angles = np.random.default_rng(3).uniform(-4, 4, (2, 5, len(axes)))
    expected = np.broadcast_to(np.eye(3), (2, 5, 3, 3))
    for k, axis in enumerate(axes):
        expected = expected @ axis_matrix(axis, angles[..., k])
    assert np.abs(axes_to_matrix(angles, axes) - expected).max() < 1e-15


# Round trips through posecli's own files ----------------------------------------------------
@pytest.fixture(scope="module")
def timelines():
    out = {}
    for name, config in CASES:
        model = load_model(name)
        seq = read_input(str(ROOT / config), model).seq
        joints = model.forward(pose=seq.rotations.astype(model.dtype), betas=seq.betas,
                               transl=seq.transl).joints
        out[name] = (model, seq, joints)
    # and a random motion of a shaped body: any rotation, gimbal lock of every order included
    from posecli.kernels.rotations import rotvec_to_matrix
    from posecli.motion.sequence import Sequence

    model = load_model("makehuman")
    rng = np.random.default_rng(7)
    rotations = rotvec_to_matrix(rng.normal(0, 1.5, (12, model.num_joints, 3)))
    for k, order in enumerate(TAIT_BRYAN):  # frame k: every joint at 90 degrees about axis 2
        rotations[k] = euler_to_matrix(np.array([0.3, np.pi / 2, -1.1]), order)
    betas = np.broadcast_to(rng.normal(0, 1, model.num_betas), (12, model.num_betas))
    seq = Sequence(np.arange(12) / 24, rotations, betas.copy(), rng.normal(0, 0.5, (12, 3)),
                   24.0, True)
    joints = model.forward(pose=rotations.astype(model.dtype), betas=seq.betas,
                           transl=seq.transl).joints
    out["makehuman-random"] = (model, seq, joints)
    return out


@pytest.mark.parametrize("order", TAIT_BRYAN)
@pytest.mark.parametrize("name", [c[0] for c in CASES] + ["makehuman-random"])
def test_round_trip_every_order(timelines, tmp_path, name, order):
    model, seq, joints = timelines[name]
    path = tmp_path / "motion.bvh"
    write_sequence(model, seq, OutputPlan(str(path), "bvh", bvh_order=order))
    text = path.read_text()
    assert f"CHANNELS 3 {' '.join(a + 'rotation' for a in order)}" in text
    motion = read_bvh(path)
    index = [motion.names.index(n) for n in model.joint_names]
    assert np.abs(motion.world()[1][:, index] - joints).max() < 1e-5
    # and back onto the model: the same joints, the same file
    back = read_input(str(path), model).seq
    again = model.forward(pose=back.rotations.astype(model.dtype), betas=back.betas,
                          transl=back.transl).joints
    assert np.abs(again - joints).max() < 1e-5


def test_centimetres_and_z_up_files(timelines, tmp_path):
    model, seq, joints = timelines["tiny"]
    cm, z_up = tmp_path / "cm.bvh", tmp_path / "zup.bvh"
    write_sequence(model, seq, OutputPlan(str(cm), "bvh", bvh_scale=0.01))  # m per unit
    write_sequence(model, seq, OutputPlan(str(z_up), "bvh", up="z"))
    assert guess_units(read_bvh_file(cm))[0] == "centimetres"
    bvh = read_bvh_file(z_up)
    assert guess_up(bvh)[0] == "+z"
    for path, up in ((cm, "y"), (z_up, "z")):
        motion = read_bvh(path, up=up)
        index = [motion.names.index(n) for n in model.joint_names]
        assert np.abs(motion.world()[1][:, index] - joints).max() < 1e-5
        # the Z-up rest skeleton turned upright is the model's again, and a BVH written from
        # frames read from a BVH keeps its units (centimetres, metres): the same file comes back
        again = tmp_path / f"again_{up}.bvh"
        write_sequence(model, read_input(str(path), model, motion_up=up).seq,
                       OutputPlan(str(again), "bvh", up=up))
        assert again.read_bytes() == path.read_bytes()


@pytest.mark.parametrize("name", [c[0] for c in CASES])
def test_other_readers_agree(timelines, tmp_path, name):
    pybvh = pytest.importorskip("pybvh")
    bvhio = pytest.importorskip("bvhio")
    model, seq, joints = timelines[name]
    path = tmp_path / "motion.bvh"
    write_sequence(model, seq, OutputPlan(str(path), "bvh", bvh_order="YZX"))
    order = [model.joint_names.index(n) for n in read_bvh(path).names]
    theirs = pybvh.read_bvh_file(path).joint_positions()
    assert np.abs(theirs - joints[:, order]).max() < 1e-5
    root = bvhio.readAsHierarchy(str(path))
    for f in (0, seq.num_frames // 2, seq.num_frames - 1):
        root.loadPose(f)
        for joint, _, _ in root.layout():
            mine = joints[f, model.joint_names.index(joint.Name)]
            assert np.abs(np.array(joint.PositionWorld) - mine).max() < 1e-5  # glm: float32


# Blender's importer, the reference reader: by hand (pip install bpy, not in any extra) ------
def blender_heads(path: Path) -> tuple[list[str], np.ndarray]:
    bpy = pytest.importorskip("bpy")
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.import_anim.bvh(filepath=str(path), axis_forward="-Z", axis_up="Y",
                            rotate_mode="NATIVE", global_scale=1.0)
    obj = bpy.context.selected_objects[0]
    scene = bpy.context.scene
    frames = read_bvh_file(path).num_frames
    names = [b.name for b in obj.pose.bones]
    heads = np.zeros((frames, len(names), 3))
    for f in range(frames):
        scene.frame_set(1 + f)  # the importer puts the file's first frame at frame 1
        for j, bone in enumerate(obj.pose.bones):
            heads[f, j] = obj.matrix_world @ bone.head
    return names, heads


@pytest.mark.parametrize("clip", CLIPS, ids=lambda p: p.name)
def test_blender_reads_the_same_joints(clip, capsys):
    pytest.importorskip("bpy")
    from posecli.kernels.axes import up_axis_rotation

    names, heads = blender_heads(clip)
    # axis_up='Y', axis_forward='-Z' turns the Y-up file into Blender's Z-up world
    heads = heads @ up_axis_rotation("z")  # back: x = C^T x_blender, as rows
    motion = read_bvh(clip, scale=1.0)
    mine = motion.world()[1][:, [motion.names.index(n) for n in names]]
    height = float(np.ptp(motion.rest_joints()[:, 1]))
    error = float(np.abs(heads - mine).max())
    with capsys.disabled():
        print(f"\n{clip.name}: posecli vs Blender, largest joint difference over "
              f"{motion.num_frames} frames: {error:.3g} units = {error / height:.3g} of the height")
    assert error < 1e-4 * height


@pytest.mark.parametrize("order", ["ZXY", "YXZ"])
def test_blender_reads_posecli_files(timelines, tmp_path, order):
    pytest.importorskip("bpy")
    from posecli.kernels.axes import up_axis_rotation

    model, seq, joints = timelines["makehuman"]
    path = tmp_path / "wave.bvh"
    write_sequence(model, seq, OutputPlan(str(path), "bvh", bvh_order=order))
    names, heads = blender_heads(path)
    heads = heads @ up_axis_rotation("z")
    mine = joints[:, [model.joint_names.index(n) for n in names]]
    assert np.abs(heads - mine).max() < 1e-5


# The command line --------------------------------------------------------------------------
def test_cli_info_pose_and_batch(tmp_path):
    runner = CliRunner()
    clip = str(CLIPS[0])
    result = runner.invoke(cli, ["info", clip])
    assert result.exit_code == 0, result.output
    for expected in ("frames: 120", "fps: 60.0", "CMU units", "up: +y", "Hips  Xposition "
                     "Yposition Zposition Zrotation Yrotation Xrotation"):
        assert expected in result.output
    walk = tmp_path / "walk.bvh"
    result = runner.invoke(cli, ["pose", "tiny", str(ROOT / "configs/walk.yaml"), "-o", str(walk),
                                 "--bvh-order", "xyz", "--joints", str(tmp_path / "a{frame}.npy")])
    assert result.exit_code == 0, result.output
    assert "CHANNELS 3 Xrotation Yrotation Zrotation" in walk.read_text()
    back = tmp_path / "back.bvh"
    result = runner.invoke(cli, ["pose", "tiny", str(walk), "-o", str(back), "--bvh-order",
                                 "XYZ", "--joints", str(tmp_path / "b{frame}.npy")])
    assert result.exit_code == 0, result.output
    assert back.read_bytes() == walk.read_bytes()
    for k in range(61):
        a, b = (np.load(tmp_path / f"{s}{k}.npy")["position"] for s in "ab")
        assert np.abs(a - b).max() < 1e-5
    # another model's skeleton is retargeted (tests/test_retarget.py checks how)
    result = runner.invoke(cli, ["pose", "makehuman", str(walk), "-o", str(tmp_path / "m.glb")])
    assert result.exit_code == 0 and "retarget:" in result.output
    out = tmp_path / "out"
    out.mkdir()
    result = runner.invoke(cli, ["batch", "tiny", str(back), str(ROOT / "configs/wave.yaml"),
                                 "-o", str(out / "{stem}.bvh"), "-q", "--bvh-order", "XYZ"])
    assert result.exit_code == 0, result.output
    assert (out / "back.bvh").read_bytes() == walk.read_bytes()  # what pose writes
    assert read_bvh_file(out / "wave.bvh").num_frames == 1
    result = runner.invoke(cli, ["batch", "tiny", str(back), "-o", str(out / "{stem}_{frame}.obj"),
                                 "-q", "--frames", "0:2"])
    assert result.exit_code == 0, result.output
    assert sorted(p.name for p in out.glob("*.obj")) == ["back_0.obj", "back_1.obj"]


def test_cli_refusals(tmp_path):
    runner = CliRunner()
    walk = str(ROOT / "configs/walk.yaml")
    result = runner.invoke(cli, ["pose", "tiny", walk, "-o", str(tmp_path / "x_{frame}.bvh")])
    assert result.exit_code == 1 and "without {frame}" in result.output
    result = runner.invoke(cli, ["pose", "tiny", walk, "-o", str(tmp_path / "x.obj"),
                                 "--bvh-scale", "2"])
    assert result.exit_code == 2
    assert not list(tmp_path.iterdir())


def test_subprocess_stdout_and_info_json(tmp_path):
    run = subprocess.run(
        [sys.executable, "-m", "posecli", "pose", "tiny", str(ROOT / "configs/wave.yaml"), "-o",
         "-", "--format", "bvh"], capture_output=True, check=True,
        env={**os.environ, "PYTHONPATH": str(ROOT)})
    motion = parse_bvh(run.stdout, "<stdout>")
    assert motion.num_frames == 1 and motion.names[0] == "pelvis"
    run = subprocess.run([sys.executable, "-m", "posecli", "info", str(CLIPS[0]), "--json"],
                         capture_output=True, check=True, env={**os.environ,
                                                               "PYTHONPATH": str(ROOT)})
    import json

    facts = json.loads(run.stdout)
    assert facts["joints"] == 31 and facts["channels"] == 96 and facts["frames"] == 120


# Bad files: one line naming the file and the line, exit 1, nothing written -----------------
GOOD = """HIERARCHY
ROOT hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT spine
  {
    OFFSET 0 10 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    End Site
    {
      OFFSET 0 5 0
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.033333
0 90 0 0 0 0 0 0 0
0 91 0 10 0 0 0 0 0
"""


def _edit(old: str, new: str) -> str:
    assert old in GOOD
    return GOOD.replace(old, new, 1)


BAD = [
    ("missing closing brace", _edit("    }\n  }\n}", "    }\n  }"), "line 15"),
    ("missing opening brace", _edit("  JOINT spine\n  {", "  JOINT spine"), "line 7"),
    ("stray closing brace", _edit("MOTION", "}\nMOTION"), "line 16"),
    ("channel count and columns", _edit("0 90 0 0 0 0 0 0 0\n", "0 90 0 0 0 0 0 0 0 0 0 0\n"),
     "line 19"),
    ("not a number", _edit("0 91 0 10", "0 91 0 ten"), "line 20"),
    ("NaN", _edit("0 91 0 10", "0 91 0 nan"), "line 20"),
    ("frames count disagrees", _edit("Frames: 2", "Frames: 3"), "line 17"),
    ("zero frames", _edit("Frames: 2", "Frames: 0"), "line 17"),
    ("huge claimed count", _edit("Frames: 2", "Frames: 99999999999999"), "line 17"),
    ("unknown channel", _edit("CHANNELS 3 Zrotation", "CHANNELS 3 Wrotation"), "line 9"),
    ("duplicate channel", _edit("CHANNELS 3 Zrotation Xrotation", "CHANNELS 3 Zrotation "
                                "Zrotation"), "line 9"),
    ("channel count over 6", _edit("CHANNELS 3", "CHANNELS 7"), "line 9"),
    ("duplicate joint names", _edit("JOINT spine", "JOINT hips"), "line 6"),
    ("short offset", _edit("OFFSET 0 10 0", "OFFSET 0 10"), "line 9"),
    ("no hierarchy", GOOD.replace("HIERARCHY\n", "", 1), "line 1"),
    ("no motion", GOOD.split("MOTION")[0], "line 16"),
    ("bad frame time", _edit("Frame Time: 0.033333", "Frame Time: 0"), "line 18"),
    ("second root", _edit("MOTION", "ROOT again\n{\n OFFSET 0 0 0\n}\nMOTION"), "line 16"),
    ("empty file", "", "line 1"),
    # digits of other scripts pass str.isdigit but not int() or float()
    ("superscript channel count", _edit("CHANNELS 3 Z", "CHANNELS \u00b3 Z"), "line 9"),
    ("Arabic-Indic channel count", _edit("CHANNELS 3 Z", "CHANNELS \u0663 Z"), "line 9"),
    ("5,000-digit channel count", _edit("CHANNELS 3 Z", "CHANNELS " + "3" * 5000 + " Z"),
     "line 9"),
    ("Arabic-Indic offset", _edit("OFFSET 0 10 0", "OFFSET 0 \u0661\u0660 0"), "line 8"),
    ("superscript frame count, Latin-1", _edit("Frames: 2", "Frames: \u00b2").encode("latin-1"),
     "line 17"),
    ("superscript frame count, UTF-8", _edit("Frames: 2", "Frames: \u00b2"), "line 17"),
    ("overflowing frame value", _edit("0 91 0 10", "0 91 0 1e999"), "line 20"),
    ("overflowing negative frame value", _edit("0 90 0 0", "-1e400 90 0 0"), "line 19"),
    ("overflowing offset", _edit("OFFSET 0 10 0", "OFFSET 0 1e999 0"), "line 8"),
]


@pytest.mark.parametrize("text,where", [b[1:] for b in BAD], ids=[b[0] for b in BAD])
def test_bad_bvh(tmp_path, text, where):
    path = tmp_path / "bad.bvh"
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    runner = CliRunner()
    for args in (["info", str(path)], ["pose", "tiny", str(path), "-o",
                                       str(tmp_path / "out.obj")]):
        result = runner.invoke(cli, args)
        assert result.exit_code == 1, result.output
        assert result.exception is None or isinstance(result.exception, SystemExit)
        lines = result.output.strip().splitlines()
        assert len(lines) == 1, result.output
        assert lines[0].startswith(f"posecli: error: {path}: {where}:"), lines[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.bvh"]


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.data())
def test_mangled_files_give_one_error_or_parse(data):
    """Any edit of a good file parses or raises PosecliError, never anything else."""
    text = GOOD.encode()
    for _ in range(data.draw(st.integers(1, 4))):
        at = data.draw(st.integers(0, len(text)))
        cut = data.draw(st.integers(0, 8))
        insert = data.draw(st.sampled_from([b"", b"{", b"}", b" ", b"\n", b"\r\n", b"x", b"-",
                                            b".", b"9", b"nan", b"JOINT a", b"End Site",
                                            b"CHANNELS 2 Xrotation", b"OFFSET 1 2 3", b"\xff",
                                            "\u00b3".encode(), b"\xb2", b"1e999"]))
        text = text[:at] + insert + text[at + cut:]
    try:
        bvh = parse_bvh(text, "mangled.bvh")
    except PosecliError as exc:
        assert str(exc).startswith("mangled.bvh: ") and "\n" not in str(exc)
        return
    from posecli.readers.bvh import bvh_motion

    try:
        motion = bvh_motion(bvh)
    except PosecliError:  # a tree the skeleton refuses
        return
    assert np.isfinite(motion.world()[1]).all()


def test_byte_order_mark_and_cr_line_ends():
    for text in (b"\xef\xbb\xbf" + GOOD.encode(), GOOD.replace("\n", "\r").encode()):
        bvh = parse_bvh(text, "odd.bvh")
        assert bvh.names == ("hips", "spine") and bvh.num_frames == 2


def test_blender_reads_an_offset_with_position_channels_the_same(tmp_path):
    """A root whose OFFSET repeats its first position: Blender's importer places it at its
    position channels, and so does posecli."""
    pytest.importorskip("bpy")
    from posecli.kernels.axes import up_axis_rotation

    path = tmp_path / "offset.bvh"
    path.write_text(GOOD.replace("OFFSET 0 0 0", "OFFSET 1 90 0", 1))
    names, heads = blender_heads(path)
    motion = read_bvh(path, scale=1.0)
    mine = motion.world()[1][:, [motion.names.index(n) for n in names]]
    assert np.abs(heads @ up_axis_rotation("z") - mine).max() < 1e-4


def test_info_notes_an_offset_with_position_channels(tmp_path):
    runner = CliRunner()
    plain, offset = tmp_path / "plain.bvh", tmp_path / "offset.bvh"
    plain.write_text(GOOD)
    offset.write_text(GOOD.replace("OFFSET 0 0 0", "OFFSET 1 90 0", 1))
    assert "note:" not in runner.invoke(cli, ["info", str(plain)]).output
    result = runner.invoke(cli, ["info", str(offset)])
    assert "note: 1 joint(s) (hips) have both an OFFSET and position channels" in result.output
    # as Blender's importer reads it: the root stands at its position channels
    assert np.allclose(read_bvh(offset, scale=1.0).root_positions[1], [0, 91, 0])


def test_bad_bvh_limits(tmp_path, monkeypatch):
    path = tmp_path / "big.bvh"
    path.write_text(GOOD)
    runner = CliRunner()
    monkeypatch.setenv("POSECLI_MAX_JOINTS", "1")
    result = runner.invoke(cli, ["info", str(path)])
    assert result.exit_code == 1 and f"{path}: line 6: joints: 2 exceeds" in result.output
    monkeypatch.delenv("POSECLI_MAX_JOINTS")
    monkeypatch.setenv("POSECLI_MAX_FILE_BYTES", "100")
    result = runner.invoke(cli, ["pose", "tiny", str(path), "-o", str(tmp_path / "x.obj")])
    assert result.exit_code == 1 and "exceeds the limit" in result.output
    assert len(result.output.strip().splitlines()) == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["big.bvh"]


def _big_skeleton(count: int, chain: bool) -> str:
    """``count`` joints, each a child of the one before (``chain``) or of the root."""
    lines = ["HIERARCHY", "ROOT j0", "{", "OFFSET 0 0 0",
             "CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation"]
    for j in range(1, count):
        lines += [f"JOINT j{j}", "{", "OFFSET 0 1 0", "CHANNELS 3 Zrotation Xrotation Yrotation"]
        lines += [] if chain else ["}"]
    lines += ["}"] * (count - 1 if chain else 0)
    row = " ".join(["0"] * (3 * count + 3))
    return "\n".join(lines + ["}", "MOTION", "Frames: 2", "Frame Time: 0.04", row, row, ""])


@pytest.mark.parametrize("chain", [False, True], ids=["broad", "deep"])
def test_a_hundred_thousand_joints_parse(tmp_path, chain):
    """An 8 MB file of 100,000 joints under a raised joint bound: parsing, the description and
    the joint tree take time and memory in proportion to the joints (a name check against all
    earlier names, or an indentation as deep as the tree, took hours or gigabytes). The
    timeout only detects a hang; nothing is timed."""
    count = 100_000
    path = tmp_path / "big.bvh"
    path.write_text(_big_skeleton(count, chain))
    proc = subprocess.run([sys.executable, "-m", "posecli", "info", str(path)], cwd=tmp_path,
                          capture_output=True, timeout=600,
                          env={**os.environ, "PYTHONPATH": str(ROOT),
                               "POSECLI_MAX_JOINTS": "1000000"})
    assert proc.returncode == 0, proc.stderr.decode()[-2000:]
    out = proc.stdout.decode()
    assert "joints: 100000\n" in out and "channels: 300003\n" in out
    height = count - 1 if chain else 1
    assert f"height: {height} file units" in out
    tree = out.split("joint tree (channels):\n", 1)[1].splitlines()
    assert len(tree) == count and max(map(len, tree)) < 200
    assert tree[-1].split()[-4:] == ["j99999", "Zrotation", "Xrotation", "Yrotation"]


# MakeHuman 1.x's convention: position channels on every joint, added to the OFFSET ----------
SIX = "CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation"
ADDED = f"""HIERARCHY
ROOT hips
{{
  OFFSET 0 100 0
  {SIX}
  JOINT spine
  {{
    OFFSET 0 10 0
    {SIX}
    JOINT head
    {{
      OFFSET 0 20 0
      {SIX}
      End Site
      {{
        OFFSET 0 5 0
      }}
    }}
  }}
  JOINT leg
  {{
    OFFSET 10 -50 0
    {SIX}
    End Site
    {{
      OFFSET 0 -40 0
    }}
  }}
}}
MOTION
Frames: 2
Frame Time: 0.04
0 0 0 0 0 0  0 0 0 0 0 0  0 0 0 0 0 0  0 0 0 0 0 0
5 0 0 0 0 0  0 0 0 90 0 0  0.1 0 0 0 0 0  0 0 0.05 0 0 0
"""
# Worked by hand. Frame 0 is the rest pose, the OFFSETs added up. Frame 1: hips at its OFFSET
# plus (5, 0, 0); spine 10 above it, turned 90 degrees about Z; head's local (0.1, 20, 0)
# turned by that, Rz(90) (x, y) = (-y, x): (-20, 0.1, 0) from the spine; leg's local
# (10, -50, 0.05) from the unturned hips.
ADDED_WORLD = np.array([
    [[0, 100, 0], [0, 110, 0], [0, 130, 0], [10, 50, 0]],
    [[5, 100, 0], [5, 110, 0], [5 - 20, 110.1, 0], [15, 50, 0.05]],
])


def test_added_position_channels_read_as_the_exporter_meant(tmp_path):
    path = tmp_path / "makehuman.bvh"
    path.write_text(ADDED)
    motion = read_bvh(path, scale=1.0)
    assert motion.names == ("hips", "spine", "head", "leg")
    np.testing.assert_allclose(motion.world()[1], ADDED_WORLD, atol=1e-9)
    np.testing.assert_allclose(motion.rest_joints(), ADDED_WORLD[0], atol=1e-12)
    result = CliRunner().invoke(cli, ["info", str(path)])
    assert result.exit_code == 0, result.output
    notes = [line for line in result.output.splitlines() if line.startswith("note:")]
    assert notes == ["note: 3 joint(s) (spine, head, leg) have position channels that stay near "
                     "zero while their OFFSETs do not (MakeHuman 1.x's convention): posecli adds "
                     "every joint's position channels to its OFFSET, as the exporter meant "
                     "(Blender's importer and bvhio put the joints at the channels, collapsing "
                     "the skeleton onto its root)"]


def _rows(text: str, rows: list[str]) -> str:
    head = text.split("Frame Time: 0.04\n")[0]
    return head + "Frame Time: 0.04\n" + "\n".join(rows) + "\n"


REPLACED = [
    # the channels repeat the OFFSETs (the leg's moves a little): they replace them
    ("channels equal to the OFFSETs",
     ["0 100 0 0 0 0  0 10 0 0 0 0  0 20 0 0 0 0  10 -50 0 0 0 0",
      "5 100 0 0 0 0  0 10 0 90 0 0  0 20 0 0 0 0  10 -50 1 0 0 0"]),
    # one non-root joint moves further than 1 % of its OFFSET from zero: not near zero
    ("one joint moves away", ["0 100 0 0 0 0  0 0 0 0 0 0  0 0 0 0 0 0  0 0 0 0 0 0",
                              "5 100 0 0 0 0  0 0 0 90 0 0  0 0 0 0 0 0  0 0.6 0 0 0 0"]),
]


@pytest.mark.parametrize("rows", [r[1] for r in REPLACED], ids=[r[0] for r in REPLACED])
def test_position_channels_that_do_not_stay_near_zero_replace_the_offset(tmp_path, rows):
    path = tmp_path / "replaced.bvh"
    path.write_text(_rows(ADDED, rows))
    values = np.array([[float(v) for v in row.split()] for row in rows])
    names, expected = plain_fk(path.read_text())  # the replacing reader written above
    motion = read_bvh(path, scale=1.0)
    np.testing.assert_allclose(motion.world()[1], expected, atol=1e-9)
    assert values[1, 19] != 0 and names == list(motion.names)
    result = CliRunner().invoke(cli, ["info", str(path)])
    assert "MakeHuman" not in result.output
    assert "note: 4 joint(s) (hips, spine, head ...) have both an OFFSET" in result.output


def test_blender_collapses_a_file_with_added_position_channels(tmp_path):
    """What the note says of Blender's importer: it puts every joint at its channels."""
    pytest.importorskip("bpy")
    from posecli.kernels.axes import up_axis_rotation

    path = tmp_path / "makehuman.bvh"
    path.write_text(ADDED)
    names, heads = blender_heads(path)
    heads = heads @ up_axis_rotation("z")
    assert names == ["hips", "spine", "head", "leg"]
    np.testing.assert_allclose(heads[0], 0, atol=1e-3)  # all four at the origin at rest
    np.testing.assert_allclose(heads, plain_fk(ADDED)[1], atol=1e-3)  # the replacing reading
    assert np.abs(heads - ADDED_WORLD).max() > 50  # not posecli's


def test_docs_page_examples_run(tmp_path):
    """docs/bvh-position-channels.md: its shell blocks run as written and print what the page
    says they print."""
    import re
    import shutil

    pytest.importorskip("PIL")  # the GIF example
    page = (ROOT / "docs" / "bvh-position-channels.md").read_text()
    blocks = re.findall(r"^```(\w*)\n(.*?)^```", page, re.S | re.M)
    shell = [text for lang, text in blocks if lang == "sh"]
    printed = [text for lang, text in blocks if not lang]
    assert len(shell) == 2 and len(printed) == 1
    shutil.copytree(ROOT / "configs", tmp_path / "configs")
    outputs = []
    for text in shell:
        script = f'posecli() {{ "{sys.executable}" -m posecli "$@"; }}\nset -e\n{text}'
        done = subprocess.run(["bash", "-c", script], cwd=tmp_path, capture_output=True,
                              text=True, timeout=300, env={**os.environ, "PYTHONPATH": str(ROOT)})
        assert done.returncode == 0, done.stderr
        outputs.append(done)
    assert outputs[0].stdout == printed[0]
    said = " ".join(page.split("That prints `", 1)[1].split("`", 1)[0].split())
    assert outputs[1].stderr == f"{said}\n" and outputs[1].stdout == "refused, exit 1\n"
    assert not (tmp_path / "slow.gif").exists()
    motion = read_bvh(tmp_path / "added.bvh", scale=1.0)
    np.testing.assert_allclose(motion.world()[1][1], [[5, 100, 0], [5.1, 110, 0]], atol=1e-9)


TWO_JOINTS = ("HIERARCHY\nROOT hips\n{\n  OFFSET 0 0 0\n  CHANNELS 6 Xposition Yposition Zposition "
              "Zrotation Xrotation Yrotation\n  JOINT head\n  {\n    OFFSET 0 50 0\n    CHANNELS 3 "
              "Zrotation Xrotation Yrotation\n    End Site\n    {\n      OFFSET 0 10 0\n    }\n"
              "  }\n}\nMOTION\nFrames: 1\nFrame Time: 0.1\n0 90 0 0 0 0 10 0 0\n")


@pytest.mark.parametrize("kwargs, message", [
    ({"up": "x"}, "up: expected 'y' or 'z', found 'x'"),
    ({"up": "Z"}, "up: expected 'y' or 'z', found 'Z'"),
    ({"scale": 0.0}, "scale: expected a positive number (metres per file unit), found 0.0"),
    ({"scale": -1}, "scale: expected a positive number (metres per file unit), found -1"),
    ({"scale": math.inf}, "scale: expected a positive number (metres per file unit), found inf"),
    ({"scale": math.nan}, "scale: expected a positive number (metres per file unit), found nan"),
])
def test_bvh_motion_errors_name_its_own_arguments(kwargs, message):
    from posecli.readers.bvh import bvh_motion

    bvh = parse_bvh(TWO_JOINTS.encode(), "two.bvh")
    with pytest.raises(PosecliError) as caught:
        bvh_motion(bvh, **kwargs)
    assert str(caught.value) == message


@pytest.mark.parametrize("kwargs, message", [
    ({"order": "XYX"}, f"order: expected one of {', '.join(TAIT_BRYAN)}, found 'XYX'"),
    ({"scale": 0}, "scale: expected a positive number (file units per metre), found 0"),
    ({"scale": "100"}, "scale: expected a positive number (file units per metre), found '100'"),
    ({"up": "x"}, "up: expected 'y' or 'z', found 'x'"),
])
def test_export_bvh_errors_name_its_own_arguments(kwargs, message):
    from posecli.readers.bvh import bvh_motion
    from posecli.writers.bvh import export_bvh

    motion = bvh_motion(parse_bvh(TWO_JOINTS.encode(), "two.bvh"), scale=0.01)
    with pytest.raises(PosecliError) as caught:
        export_bvh(motion, **kwargs)
    assert str(caught.value) == message


@pytest.mark.parametrize("scale, metres", [(None, 0.0254 / 0.45), ("0.01", 0.01)])
def test_bvh_to_bvh_keeps_the_files_units(tmp_path, scale, metres):
    # the CMU walk is in CMU units (1/0.45 inch, guessed): the model's skeleton is written in
    # them too, by pose and by batch alike; --bvh-scale is metres per file unit both ways
    walk = str(ROOT / "tests" / "data" / "cmu_131_01_walk.bvh")
    extra = [] if scale is None else ["--bvh-scale", scale]
    runner = CliRunner()
    one = runner.invoke(cli, ["pose", "tiny", walk, "-o", str(tmp_path / "walk.bvh"),
                              "--frames", "0:3", *extra])
    assert one.exit_code == 0, one.output
    many = runner.invoke(cli, ["batch", "tiny", walk, "-o", str(tmp_path / "b" / "{stem}.bvh"),
                               "--frames", "0:3", *extra])
    assert many.exit_code == 0, many.output
    data = (tmp_path / "walk.bvh").read_bytes()
    assert (tmp_path / "b" / "cmu_131_01_walk.bvh").read_bytes() == data
    bvh = parse_bvh(data, "walk.bvh")
    tiny = load_model("tiny", dtype=np.float64)
    _, rest = tiny.shape()  # a retarget keeps the model's shape
    names = list(tiny.joint_names)
    for j in range(1, len(names)):  # every bone's length, file units times metres per unit
        k = list(bvh.names).index(names[j])
        bone = np.linalg.norm(rest[j] - rest[tiny.parents[j]])
        assert abs(np.linalg.norm(bvh.offsets[k]) * metres - bone) < 1e-6 * max(bone, 1.0)


def test_a_bvh_from_other_inputs_is_in_metres_unless_told(tmp_path):
    runner = CliRunner()
    walk = str(ROOT / "configs" / "walk.yaml")
    tiny = load_model("tiny", dtype=np.float64)
    _, rest = tiny.shape()
    knee = list(tiny.joint_names).index("left_knee")
    bone = np.linalg.norm(rest[knee] - rest[tiny.parents[knee]])
    for extra, metres in (([], 1.0), (["--bvh-scale", "0.01"], 0.01)):
        out = tmp_path / f"w{len(extra)}.bvh"
        done = runner.invoke(cli, ["pose", "tiny", walk, "-o", str(out), *extra])
        assert done.exit_code == 0, done.output
        bvh = read_bvh_file(out)
        offset = bvh.offsets[list(bvh.names).index("left_knee")]
        assert abs(np.linalg.norm(offset) * metres - bone) < 1e-7


def test_a_z_up_file_is_turned_y_up_by_default(timelines, tmp_path):
    # posecli writes a Z-up file of tiny's walk; pose reads it back Y-up without being told
    # (the guess: root to head along +Z), says so, and gives what --motion-up z gives
    model, seq, joints = timelines["tiny"]
    z_up = tmp_path / "zup.bvh"
    write_sequence(model, seq, OutputPlan(str(z_up), "bvh", up="z"))
    runner = CliRunner()
    outs = {}
    for up in ("auto", "z", "y"):
        out = tmp_path / f"{up}.bvh"
        done = runner.invoke(cli, ["pose", "tiny", str(z_up), "-o", str(out), "--motion-up", up])
        assert done.exit_code == 0, done.output
        outs[up] = out.read_bytes()
        noted = "stands along +Z" in done.stderr
        assert noted == (up == "auto"), done.stderr
    assert outs["auto"] == outs["z"] != outs["y"]
    # and the guessed file's joints are the walk's, Y-up
    motion = read_bvh(tmp_path / "auto.bvh")
    index = [motion.names.index(n) for n in model.joint_names]
    assert np.abs(motion.world()[1][:, index] - joints).max() < 1e-5


def test_decimetres_are_guessed(timelines, tmp_path):
    # a 1.6 m body in decimetres (MakeHuman 1.0's unit) is 16 units tall: CMU units would make
    # it 0.9 m, decimetres 1.6 m
    model, seq, _ = timelines["tiny"]
    dm = tmp_path / "dm.bvh"
    write_sequence(model, seq, OutputPlan(str(dm), "bvh", bvh_scale=0.1))
    assert guess_units(read_bvh_file(dm)) == ("decimetres", 0.1)
