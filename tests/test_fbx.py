"""Binary FBX skeleton animations in: hand-worked scenes, curves, real files, hostile files."""

from __future__ import annotations

import json
import os
import struct
import subprocess
import sys
import zlib
from pathlib import Path

import numpy as np
import pytest
from _fbx import MAGIC, TICKS, Raw, encode, skeleton_scene

from posecli.cli import cli
from posecli.readers.fbx import fbx_motion, parse_fbx
from posecli.readers.fbx_curves import evaluate_curve, key_attributes

DATA = Path(__file__).parent / "data"
FLAIR, KENNEY, MAX = (DATA / n for n in ("mixamo_flair.fbx", "maya_kenney_character.fbx",
                                          "max_transformed_skin.fbx"))


def positions(data: bytes) -> np.ndarray:
    return fbx_motion(parse_fbx(data, "test.fbx")).world()[1]


CHAIN = [("Hips", None, {"Lcl Translation": (0, 100, 0)}),
         ("Spine", "Hips", {"Lcl Translation": (0, 10, 0)}),
         ("Head", "Spine", {"Lcl Translation": (0, 10, 0)})]


# --- Hand-worked scenes ---------------------------------------------------------------------

@pytest.mark.parametrize("version, compress", [(7400, False), (7500, False), (7500, True),
                                               (7700, True)])
def test_convention_chain_turning_about_x(version, compress):
    """Hips turn 0 -> 90 degrees about X over 1 s (linear keys), 30 fps: at angle a the spine
    is at (0, 1 + 0.1 cos a, 0.1 sin a) m, the head at twice that offset."""
    data = skeleton_scene(CHAIN, curves=[("Hips", "R", 0, [0, 1], [0, 90], 0x04)],
                          version=version, compress=compress)
    motion = fbx_motion(parse_fbx(data, "chain.fbx"))
    assert motion.num_frames == 31 and motion.fps == 30.0
    assert motion.names == ("Hips", "Spine", "Head") and motion.parents.tolist() == [-1, 0, 1]
    pos = motion.world()[1]
    h = np.sqrt(0.5)
    np.testing.assert_allclose(pos[0], [[0, 1, 0], [0, 1.1, 0], [0, 1.2, 0]], atol=1e-12)
    np.testing.assert_allclose(pos[15], [[0, 1, 0], [0, 1 + 0.1 * h, 0.1 * h],
                                         [0, 1 + 0.2 * h, 0.2 * h]], atol=1e-7)
    np.testing.assert_allclose(pos[30], [[0, 1, 0], [0, 1, 0.1], [0, 1, 0.2]], atol=1e-7)
    np.testing.assert_allclose(motion.offsets, [[0, 1, 0], [0, 0.1, 0], [0, 0.1, 0]],
                               atol=1e-12)


@pytest.mark.parametrize("order, expected", [(0, (0, 0, -1)), (3, (0, 1, 0))])
def test_convention_rotation_order(order, expected):
    """Lcl Rotation (90, 90, 0) on a joint whose child sits 1 m along its x axis:
    XYZ (0) is Rz Ry Rx, x -> x -> -z; YXZ (3) is Rz Rx Ry, x -> -z -> +y."""
    data = skeleton_scene([("A", None, {"Lcl Rotation": (90, 90, 0), "RotationOrder": order,
                                        "RotationActive": 1}),
                           ("B", "A", {"Lcl Translation": (100, 0, 0)})], stack=(0, 0))
    np.testing.assert_allclose(positions(data)[0, 1], expected, atol=1e-12)


def test_convention_pre_post_rotation_and_pivots():
    """PreRotation 90 about Z turns the child's x onto y; PostRotation -90 about Z undoes it
    for the grandchild only as far as its own axes go; a RotationPivot turns about itself."""
    data = skeleton_scene([
        ("A", None, {"PreRotation": (0, 0, 90), "RotationActive": 1}),
        ("B", "A", {"Lcl Translation": (100, 0, 0), "PostRotation": (0, 0, -90),
                    "RotationActive": 1}),
        ("C", "B", {"Lcl Translation": (100, 0, 0)}),
        ("D", "A", {"Lcl Translation": (0, 0, 100), "Lcl Rotation": (0, 0, 90),
                    "RotationPivot": (0, 10, 0)}),
        ("E", "D", {"Lcl Translation": (10, 10, 0)})], stack=(0, 0))
    pos = positions(data)[0]
    np.testing.assert_allclose(pos[1], [0, 1, 0], atol=1e-12)  # Rpre: x -> y
    # B's frame: Rpre_A Rpost_B^-1 = Rz(90) Rz(90): its x points along -x
    np.testing.assert_allclose(pos[2], [-1, 1, 0], atol=1e-12)
    # D: T Rp R Rp^-1 with T = (0, 0, 100) in A's frame (A turned 90 about Z); E at (10, 10, 0)
    # in D: Rp + R (p - Rp) = (0, 10, 0) + Rz90 (10, 0, 0) = (0, 20, 0), then through A's Rz90
    np.testing.assert_allclose(pos[4], [-0.2, 0, 1], atol=1e-12)


def test_convention_rotation_active_off_ignores_pre_rotation():
    data = skeleton_scene([("A", None, {"PreRotation": (0, 0, 90)}),
                           ("B", "A", {"Lcl Translation": (100, 0, 0)})], stack=(0, 0))
    np.testing.assert_allclose(positions(data)[0, 1], [1, 0, 0], atol=1e-12)


def test_convention_units_and_axes_of_globalsettings():
    """A Z-up, -Y front file in inches: file (0, -10, 100) is 2.54 m up and 0.254 m front."""
    settings = [("UpAxis", "int", 2), ("FrontAxis", "int", 1), ("FrontAxisSign", "int", -1),
                ("UnitScaleFactor", "double", 2.54)]
    data = skeleton_scene([("A", None, {"Lcl Translation": (0, -10, 100)}),
                           ("B", "A", {"Lcl Translation": (10, 0, 0)})], settings=settings,
                          stack=(0, 0))
    np.testing.assert_allclose(positions(data)[0], [[0, 2.54, 0.254], [0.254, 2.54, 0.254]],
                               atol=1e-12)


@pytest.mark.parametrize("inherit, head", [(1, [0.2, 0.2, 0]), (2, [0.2, 0.1, 0])])
def test_convention_inherit_type(inherit, head):
    """A scaled 2x; B 10 cm along its x, turned 90 about Z; C 10 cm along B's x. RSrs (1):
    C = 2 (10 + 0, 0 + 10) cm. Rrs (2): B is moved by A's scaling but not scaled, C = B +
    10 cm along y."""
    data = skeleton_scene([("A", None, {"Lcl Scaling": (2, 2, 2)}),
                           ("B", "A", {"Lcl Translation": (10, 0, 0), "Lcl Rotation": (0, 0, 90),
                                       "InheritType": inherit}),
                           ("C", "B", {"Lcl Translation": (10, 0, 0)})], stack=(0, 0))
    pos = positions(data)[0]
    np.testing.assert_allclose(pos[1], [0.2, 0, 0], atol=1e-12)
    np.testing.assert_allclose(pos[2], head, atol=1e-12)


def test_moving_child_joint_keeps_its_translation():
    data = skeleton_scene(CHAIN, curves=[("Spine", "T", 1, [0, 1], [10, 30], 0x04)])
    motion = fbx_motion(parse_fbx(data, "t.fbx"))
    assert motion.translations is not None
    np.testing.assert_allclose(motion.world()[1][30, 1:], [[0, 1.3, 0], [0, 1.4, 0]],
                               atol=1e-7)


def test_largest_joint_tree_is_the_skeleton():
    data = skeleton_scene(CHAIN + [("Prop", None, {"Lcl Translation": (5, 0, 0)})],
                          stack=(0, 0))
    assert fbx_motion(parse_fbx(data, "t.fbx")).names == ("Hips", "Spine", "Head")


# --- Curves -------------------------------------------------------------------------------

def ticks(seconds) -> np.ndarray:
    return np.round(np.asarray(seconds, dtype=np.float64) * TICKS).astype(np.int64)


def curve(times, values, flags, data=None, at=()):
    k = len(times)
    f, d = key_attributes(np.array([flags]), np.zeros(4, np.float32) if data is None else
                          np.asarray(data, np.float32), np.array([k]), k)
    return evaluate_curve(ticks(times), np.asarray(values, float), f, d, ticks(at))


def test_curve_linear_and_constant_exact():
    at = [-1, 0, 0.25, 0.5, 0.75, 1, 2]
    np.testing.assert_allclose(curve([0, 1], [2, 6], 0x04, at=at), [2, 2, 3, 4, 5, 6, 6])
    np.testing.assert_array_equal(curve([0, 1], [2, 6], 0x02, at=at), [2, 2, 2, 2, 2, 6, 6])
    np.testing.assert_array_equal(curve([0, 1], [2, 6], 0x102, at=at), [2, 2, 6, 6, 6, 6, 6])


def test_curve_cubic_is_hermite_with_the_stored_slopes():
    """Unweighted: the Hermite segment with tangents s0 dt, s1 dt (a plain formula)."""
    t0, t1, v0, v1, s0, s1 = 0.5, 2.5, 1.0, 3.0, 4.0, -2.0
    at = np.linspace(t0, t1, 9)
    x, dt = (at - t0) / (t1 - t0), t1 - t0
    h00, h10, h01, h11 = 2 * x**3 - 3 * x**2 + 1, x**3 - 2 * x**2 + x, -2 * x**3 + 3 * x**2, \
        x**3 - x**2
    want = h00 * v0 + h10 * s0 * dt + h01 * v1 + h11 * s1 * dt
    got = curve([t0, t1], [v0, v1], 0x08, [s0, s1, 0, 0], at)
    np.testing.assert_allclose(got, want, atol=2e-6)  # key times round to whole ticks


def test_curve_weighted_cubic_is_the_bezier_through_its_handles():
    """Weights 0.1 and 0.6 (0x03000000 flags, packed as 16-bit fractions of 9999): the Bezier
    with handles at x = 0.1 and 0.4, sampled densely and read back by interpolation."""
    w0, w1 = 999, 5999  # / 9999
    packed = struct.unpack("<f", struct.pack("<I", w0 | (w1 << 16)))[0]
    got = curve([0, 1], [0, 1], 0x03000008, [2.0, 0.5, packed, 0], [0.2, 0.5, 0.8])
    u = np.linspace(0, 1, 200001)
    a, b = w0 / 9999, w1 / 9999
    xs = 3 * (1 - u) ** 2 * u * a + 3 * (1 - u) * u**2 * (1 - b) + u**3
    ys = 3 * (1 - u) ** 2 * u * (2.0 * a) + 3 * (1 - u) * u**2 * (1 - 0.5 * b) + u**3
    np.testing.assert_allclose(got, np.interp([0.2, 0.5, 0.8], xs, ys), atol=1e-6)


# --- Real files -----------------------------------------------------------------------------

@pytest.mark.parametrize("path, joints, frames, fps, up, root", [
    (FLAIR, 65, 31, 30.0, "+y up, +z front", "mixamorig:Hips"),
    (KENNEY, 40, 21, 24.0, "+y up, +z front", "HipsCtrl"),
    (MAX, 5, 101, 30.0, "+z up, -y front", "Bone001"),
])
def test_info_describes_real_files(path, joints, frames, fps, up, root, runner):
    result = runner.invoke(cli, ["info", str(path), "--json"])
    assert result.exit_code == 0, result.output
    facts = json.loads(result.output)
    assert (facts["joints"], facts["frames"], facts["fps"]) == (joints, frames, fps)
    assert facts["up"].startswith(up) and facts["joint_names"][0] == root
    text = runner.invoke(cli, ["info", str(path)])
    assert text.exit_code == 0 and "joint tree (animated T R S, rotation order):" in text.output
    assert f"frames: {frames}" in text.output


def test_mixamo_plays_the_current_stack(runner):
    facts = json.loads(runner.invoke(cli, ["info", str(FLAIR), "--json"]).output)
    assert facts["stack"] == "mixamo.com" and facts["stacks"] == ["Take 001", "mixamo.com"]
    assert facts["channels_per_joint"][0] == ["T", "R"]


@pytest.mark.parametrize("path", [FLAIR, KENNEY])
def test_retarget_onto_makehuman_keeps_bone_directions(path):
    """Measured as the BVH retargets are (tests/test_retarget.py): the plan retarget_onto
    makes, bone directions of unbranched mapped chains, median < 2 and max < 10 degrees."""
    from test_retarget import check_directions

    from posecli.motion.joint_maps import body_parts, build_map, foot_joints
    from posecli.motion.retarget import plan_retarget
    from posecli.readers import load_model
    from posecli.readers.fbx import read_fbx
    from posecli.run.inputs import read_input

    model = load_model("makehuman", dtype=np.float64)
    source = read_fbx(path)
    read = read_input(str(path), model)
    assert "mixamo skeleton" in read.report[0]
    v_shaped, t_rest = model.shape()
    tp, sp = body_parts(model.joint_names, model.parents), body_parts(source.names,
                                                                      source.parents)
    s_rest = source.rest_joints()
    plan = plan_retarget(source.parents, s_rest, model.parents, t_rest,
                         build_map(model.joint_names, model.parents, source.names,
                                   source.parents),
                         target_feet=foot_joints(tp, model.parents, t_rest),
                         source_feet=foot_joints(sp, source.parents, s_rest),
                         target_floor=v_shaped[:, 1].min(),
                         legs=[[tp[f"{side}_{p}"] for p in ("thigh", "shin", "foot")]
                               for side in "lr"])
    check_directions(plan, model, read.seq, source)


def test_pose_from_fbx_in_a_subprocess(tmp_path):
    out = tmp_path / "flair.glb"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    run = subprocess.run([sys.executable, "-m", "posecli", "pose", "makehuman", str(FLAIR),
                          "-o", str(out)], capture_output=True, text=True, env=env, timeout=300)
    assert run.returncode == 0, run.stderr
    assert "retarget:" in run.stderr and out.stat().st_size > 10_000


def test_fbx_as_keypoints():
    from posecli.readers.fbx import read_fbx
    from posecli.readers.keypoints import read_keypoints

    points = read_keypoints(str(MAX))
    motion = read_fbx(MAX)
    assert points.names == motion.names and points.fps == 30.0
    np.testing.assert_array_equal(points.positions, motion.world()[1])
    with pytest.raises(ValueError, match="states its up axis"):
        read_keypoints(str(MAX), up="z")


def test_fbx_rejects_motion_up_and_bvh_scale(runner, tmp_path):
    result = runner.invoke(cli, ["pose", "makehuman", str(MAX), "-o", str(tmp_path / "a.glb"),
                                 "--motion-up", "z"])
    assert result.exit_code == 1 and "states its up axis" in result.output
    result = runner.invoke(cli, ["pose", "makehuman", str(MAX), "-o", str(tmp_path / "a.glb"),
                                 "--bvh-scale", "0.01"])
    assert result.exit_code == 2
    assert not list(tmp_path.iterdir())


# --- Hostile files --------------------------------------------------------------------------

def _valid() -> bytes:
    return skeleton_scene(CHAIN, curves=[("Hips", "R", 0, [0, 1], [0, 90], 0x04)])


def _lying_size(child: bool) -> bytes:
    """The first record (or the first child of GlobalSettings) claims to end near the end of
    the file: past its siblings (or past its parent)."""
    data = bytearray(_valid())
    at = len(MAGIC) + 4 if not child else data.index(b"\x07Version") - 24
    struct.pack_into("<Q", data, at, len(data) - 30)
    return bytes(data)


def _short_props() -> bytes:
    data = bytearray(_valid())
    struct.pack_into("<Q", data, len(MAGIC) + 4 + 16, 3)  # property bytes: 3, not what they are
    return bytes(data)


def _array_node(raw: Raw) -> bytes:
    """A joint animated by one curve whose KeyTime is ``raw``."""
    curve = ("AnimationCurve", [77, "\x00\x01AnimCurve", ""], [("KeyTime", [raw], [])])
    return encode([
        ("Objects", [], [("Model", [1, "A\x00\x01Model", "LimbNode"], []),
                         ("AnimationStack", [2, "S\x00\x01AnimStack", ""], []),
                         ("AnimationLayer", [3, "L\x00\x01AnimLayer", ""], []),
                         ("AnimationCurveNode", [4, "R\x00\x01AnimCurveNode", ""], []), curve]),
        ("Connections", [], [("C", ["OO", 1, 0], []), ("C", ["OO", 3, 2], []),
                             ("C", ["OO", 4, 3], []), ("C", ["OP", 4, 1, "Lcl Rotation"], []),
                             ("C", ["OP", 77, 4, "d|X"], [])])])


def _bomb(count: int, inflated: int) -> bytes:
    packed = zlib.compress(b"\0" * inflated, 9)
    return _array_node(Raw(b"l", struct.pack("<III", count, 1, len(packed)) + packed))


def _cycle() -> bytes:
    return encode([("Objects", [], [("Model", [1, "A\x00\x01Model", "LimbNode"], []),
                                    ("Model", [2, "B\x00\x01Model", "LimbNode"], [])]),
                   ("Connections", [], [("C", ["OO", 1, 2], []), ("C", ["OO", 2, 1], [])])])


def _deep(levels: int) -> bytes:
    node = ("Leaf", [1], [])
    for _ in range(levels):
        node = ("N", [], [node])
    return encode([node])


HOSTILE = [  # (name, bytes, environment, words of the message)
    ("empty", lambda: b"", {}, "expected a binary FBX file"),
    ("not FBX", lambda: b"solid cube\n", {}, "expected a binary FBX file"),
    ("ASCII FBX", lambda: b"; FBX 7.4.0 project file\nFBXHeaderExtension:  {\n", {},
     "an ASCII FBX file"),
    ("FBX 6", lambda: MAGIC + struct.pack("<I", 6100), {}, "found 6100"),
    ("magic only", lambda: MAGIC, {}, "truncated"),
    ("truncated", lambda: _valid()[:700], {}, "truncated"),
    ("truncated at a record end", lambda: _valid()[:len(MAGIC) + 4], {}, "truncated"),
    ("node lies about its size", lambda: _lying_size(False), {}, "node 'Creator'"),
    ("child ends past its parent", lambda: _lying_size(True), {},
     "lies outside its enclosing list"),
    ("properties lie about their size", _short_props, {}, "before the end of its record"),
    ("zlib bomb past the deflate ratio", lambda: _bomb(10**9, 1000), {},
     "more than zlib can inflate"),
    ("zlib bomb past the key bound", lambda: _bomb(1_000_000, 8_000_000),
     {"POSECLI_MAX_FBX_KEYS": "100000"}, "POSECLI_MAX_FBX_KEYS"),
    ("zlib stream longer than declared", lambda: _bomb(10, 8_000), {}, "inflates to more"),
    ("1e9 keys claimed, raw", lambda: _array_node(Raw(b"l", struct.pack("<III", 10**9, 0, 16)
                                                   + b"\0" * 16)), {}, "declares 16"),
    ("1e9 keys claimed, compressed", lambda: _array_node(Raw(b"l", struct.pack(
        "<III", 10**9, 1, 1000) + b"x" * 1000)), {}, "more than zlib can inflate"),
    ("bad array encoding", lambda: _array_node(Raw(b"l", struct.pack("<III", 1, 7, 8)
                                                   + b"\0" * 8)), {}, "found 7"),
    ("bad property type", lambda: _array_node(Raw(b"Q", b"")), {}, "expected a type code"),
    ("cycle in connections", _cycle, {}, "cycle"),
    ("nesting too deep", lambda: _deep(150), {}, "POSECLI_MAX_NESTING"),
    ("too many nodes", _valid, {"POSECLI_MAX_FBX_NODES": "10"}, "POSECLI_MAX_FBX_NODES"),
    ("file too big", _valid, {"POSECLI_MAX_FILE_BYTES": "100"}, "POSECLI_MAX_FILE_BYTES"),
    ("no skeleton", lambda: encode([("Objects", [], [])]), {}, "expected a skeleton"),
    ("keys not increasing", lambda: skeleton_scene(CHAIN, curves=[
        ("Hips", "R", 0, [1, 0], [0, 90], 0x04)]), {}, "increasing key times"),
    ("broken zlib", lambda: _array_node(Raw(b"l", struct.pack("<III", 2, 1, 5) + b"xxxxx")),
     {}, "broken"),
]


@pytest.mark.parametrize("name, make, env, words", HOSTILE, ids=[h[0] for h in HOSTILE])
@pytest.mark.parametrize("command", ["info", "pose"])
def test_hostile_fbx_one_line_exit_1(name, make, env, words, command, runner, tmp_path,
                                     monkeypatch):
    for key, value in env.items():
        monkeypatch.setenv(key, value)
    path = tmp_path / "bad.fbx"
    path.write_bytes(make())
    out = tmp_path / "out.glb"
    args = ["info", str(path)] if command == "info" else ["pose", "makehuman", str(path), "-o",
                                                          str(out)]
    result = runner.invoke(cli, args)
    assert result.exit_code == 1, (result.output, result.exception)
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("posecli: error: "), result.output
    assert str(path) in lines[0] and words in lines[0], lines[0]
    assert "Traceback" not in result.output and not out.exists()


def test_hostile_fbx_in_a_subprocess(tmp_path):
    path = tmp_path / "bomb.fbx"
    path.write_bytes(_bomb(10**9, 1000))
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    run = subprocess.run([sys.executable, "-m", "posecli", "info", str(path)],
                         capture_output=True, text=True, env=env, timeout=120)
    assert run.returncode == 1 and run.stdout == ""
    assert run.stderr.count("\n") == 1 and "more than zlib can inflate" in run.stderr


def doc_commands() -> list[str]:
    text = (Path(__file__).parent.parent / "docs" / "fbx-in.md").read_text()
    blocks = [b.split("\n```", 1)[0] for b in text.split("\n```\n")[1::2]]
    return [line for b in blocks for line in b.splitlines() if line.strip()]


def test_docs_shell_examples_run(tmp_path):
    """The shell examples of docs/fbx-in.md, run from a folder whose tests/data is this one."""
    commands = doc_commands()
    assert len(commands) >= 5
    (tmp_path / "tests").mkdir()
    (tmp_path / "tests" / "data").symlink_to(DATA)
    script = f'posecli() {{ "{sys.executable}" -m posecli "$@"; }}\nset -e\n' + "\n".join(commands)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    run = subprocess.run(["bash", "-c", script], cwd=tmp_path, env=env, capture_output=True,
                         text=True, timeout=600)
    assert run.returncode == 0, run.stderr
    assert (tmp_path / "flair.glb").is_file() and (tmp_path / "kenney.glb").is_file()
