import io
import json
import os
import subprocess
import sys

import numpy as np
import pytest
import trimesh

import posecli
from posecli.cli.app import cli
from posecli.model.synthetic import random_model_arrays

WAVE = """\
degrees: true
betas: [0.5]
transl: [0.1, 0, 0]
pose:
  left_shoulder: {euler: [0, 0, 70], order: XYZ}
  left_elbow: [0, 0, 45]
  neck: {quat_wxyz: [0.995, 0.0998, 0, 0]}
"""


@pytest.fixture
def wave(tmp_path):
    path = tmp_path / "wave.yaml"
    path.write_text(WAVE)
    return path


def expected_vertices(model="tiny", text=WAVE, dtype=np.float32):
    from posecli.motion.spec import load_document, parse_pose_spec

    body = posecli.load_model(model, dtype=dtype)
    spec = parse_pose_spec(load_document(text, "x"), body, "x")
    return body, body.forward(pose=spec.rotations, betas=spec.betas, transl=spec.transl)


def ok(result):
    assert result.exit_code == 0, result.output
    assert result.exception is None or isinstance(result.exception, SystemExit)
    return result


@pytest.mark.parametrize("ext", ["obj", "ply", "glb", "gltf"])
def test_pose_writes_each_format(runner, tmp_path, wave, ext):
    out = tmp_path / f"posed.{ext}"
    ok(runner.invoke(cli, ["pose", "tiny", str(wave), "-o", str(out)]))
    body, expected = expected_vertices()
    mesh = trimesh.load(out, process=False, force="mesh")
    np.testing.assert_allclose(mesh.vertices, expected.vertices, atol=1e-6 if ext == "obj" else 0)
    np.testing.assert_array_equal(mesh.faces, body.faces)
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == []


def test_ascii_ply_and_normals(runner, tmp_path, wave):
    out = tmp_path / "a.ply"
    ok(runner.invoke(cli, ["pose", "tiny", str(wave), "-o", str(out), "--ascii", "--normals"]))
    assert out.read_bytes().startswith(b"ply\nformat ascii 1.0\n")
    mesh = trimesh.load(out, process=False)
    _, expected = expected_vertices()
    np.testing.assert_allclose(mesh.vertices, expected.vertices, atol=0)


def test_stdin_to_stdout(runner):
    result = ok(runner.invoke(cli, ["pose", "tiny", "-", "-o", "-", "--format", "ply"],
                              input=WAVE))
    mesh = trimesh.load(io.BytesIO(result.stdout_bytes), file_type="ply", process=False)
    _, expected = expected_vertices()
    np.testing.assert_allclose(mesh.vertices, expected.vertices, atol=0)


@pytest.mark.parametrize("ext", ["json", "npy", "csv"])
def test_joints_file(runner, tmp_path, wave, ext):
    joints = tmp_path / f"joints.{ext}"
    ok(runner.invoke(cli, ["pose", "tiny", str(wave), "-o", str(tmp_path / "m.obj"),
                           "--joints", str(joints)]))
    body, expected = expected_vertices()
    if ext == "json":
        points = json.loads(joints.read_text())["points"]
        assert list(points) == list(body.joint_names)
        got = np.array(list(points.values()))
    elif ext == "npy":
        rec = np.load(joints, allow_pickle=False)
        assert list(rec["name"]) == list(body.joint_names)
        got = rec["position"]
    else:
        lines = joints.read_text().splitlines()
        assert lines[0] == "name,x,y,z"
        assert [ln.split(",")[0] for ln in lines[1:]] == list(body.joint_names)
        got = np.array([[float(x) for x in ln.split(",")[1:]] for ln in lines[1:]])
    np.testing.assert_allclose(got, expected.joints, atol=1e-7)


def test_smpl_sized_model_obj_matches_api(runner, tmp_path):
    arrays = random_model_arrays(6890, 24, 10, seed=11)
    arrays["joint_names"] = np.array(posecli.model.smpl_tables.SMPL_JOINT_NAMES)
    model_path = tmp_path / "smplish.npz"
    np.savez(model_path, **arrays)
    spec = tmp_path / "p.yaml"
    spec.write_text(WAVE.replace("betas: [0.5]", "betas: [0.5, -0.3, 0.2]"))
    out = tmp_path / "o.obj"
    ok(runner.invoke(cli, ["pose", str(model_path), str(spec), "-o", str(out)]))
    _, expected = expected_vertices(str(model_path), spec.read_text())
    mesh = trimesh.load(out, process=False)
    np.testing.assert_allclose(mesh.vertices, expected.vertices, atol=1e-6)


def test_float64_option(runner, tmp_path, wave):
    out = tmp_path / "d.ply"
    ok(runner.invoke(cli, ["pose", "tiny", str(wave), "-o", str(out), "--dtype", "float64"]))
    _, expected = expected_vertices(dtype=np.float64)
    mesh = trimesh.load(out, process=False)
    np.testing.assert_allclose(mesh.vertices, expected.vertices, atol=1e-6)


def test_info_models_version_help(runner):
    result = ok(runner.invoke(cli, ["info", "tiny"]))
    assert "vertices: 2957" in result.output and "joint tree:" in result.output
    facts = json.loads(ok(runner.invoke(cli, ["info", "tiny", "--json"])).output)
    assert facts["joints"] == 24 and facts["joint_names"][0] == "pelvis"
    lines = ok(runner.invoke(cli, ["models"])).output.splitlines()
    assert any(line.split()[0] == "tiny" for line in lines)
    assert posecli.__version__ in ok(runner.invoke(cli, ["--version"])).output
    assert "Examples" in ok(runner.invoke(cli, ["pose", "--help"])).output


def test_info_on_file_reports_size(runner, tmp_path):
    path = tmp_path / "m.npz"
    np.savez(path, **random_model_arrays(30, 3, 2))
    facts = json.loads(ok(runner.invoke(cli, ["info", str(path), "--json"])).output)
    assert facts["file_size"] == path.stat().st_size and facts["vertices"] == 30


def _bad_model(tmp_path):
    arrays = random_model_arrays(30, 3, 2)
    arrays["weights"] = arrays["weights"] * 2
    path = tmp_path / "bad.npz"
    np.savez(path, **arrays)
    return str(path)


BAD_RUNS = [
    # (id, argv builder, spec text, exit code, message fragment)
    ("missing model", lambda d, s: ["pose", str(d / "none.npz"), s, "-o", str(d / "o.obj")],
     WAVE, 1, "none.npz: no such file"),
    ("unknown builtin", lambda d, s: ["pose", "tinny", s, "-o", str(d / "o.obj")], WAVE, 1,
     "did you mean tiny"),
    ("bad model", lambda d, s: ["pose", _bad_model(d), s, "-o", str(d / "o.obj")], WAVE, 1,
     "bad.npz: key 'weights': expected each vertex's weights to sum to 1"),
    ("missing spec", lambda d, s: ["pose", "tiny", str(d / "none.yaml"), "-o", str(d / "o.obj")],
     WAVE, 1, "none.yaml: no such pose spec"),
    ("yaml error", lambda d, s: ["pose", "tiny", s, "-o", str(d / "o.obj")], "pose: [1,\n", 1,
     "line 2, column 1: YAML syntax error"),
    ("unknown joint", lambda d, s: ["pose", "tiny", s, "-o", str(d / "o.obj")],
     "pose: {left_elbo: [0, 0, 0]}", 1, "did you mean left_elbow"),
    ("nan", lambda d, s: ["pose", "tiny", s, "-o", str(d / "o.ply")],
     "transl: [0, .nan, 0]", 1, "expected a finite number"),
    ("too many betas", lambda d, s: ["pose", "tiny", s, "-o", str(d / "o.obj")],
     "betas: [1, 2, 3, 4, 5, 6]", 1, "has 4 shape parameters, found 6"),
    ("bad quaternion", lambda d, s: ["pose", "tiny", s, "-o", str(d / "o.obj")],
     "pose: {neck: {quat_xyzw: [0, 0, 0, 2]}}", 1, "expected a unit quaternion"),
    ("a file where the output folder would be",  # a missing folder is created instead
     lambda d, s: ["pose", "tiny", s, "-o", str(d / "spec.yaml" / "o.obj")], WAVE, 1,
     "a file stands where a folder is expected"),
    ("unknown extension", lambda d, s: ["pose", "tiny", s, "-o", str(d / "o.xyz")], WAVE, 1,
     "unknown output format"),
    ("bad joints extension",
     lambda d, s: ["pose", "tiny", s, "-o", str(d / "o.obj"), "--joints", str(d / "j.txt")],
     WAVE, 1, "unknown joints format"),
    ("stdout without format", lambda d, s: ["pose", "tiny", s, "-o", "-"], WAVE, 2,
     "--format is required"),
    ("missing argument", lambda d, s: ["pose", "tiny"], WAVE, 2, "Missing argument"),
    ("bad option value",
     lambda d, s: ["pose", "tiny", s, "-o", str(d / "o.obj"), "--dtype", "float16"], WAVE, 2,
     "Invalid value"),
]


@pytest.mark.parametrize("argv,spec,code,message", [c[1:] for c in BAD_RUNS],
                         ids=[c[0] for c in BAD_RUNS])
def test_bad_input_cli(runner, tmp_path, argv, spec, code, message):
    spec_path = tmp_path / "spec.yaml"
    spec_path.write_text(spec)
    args = argv(tmp_path, str(spec_path))
    before = set(tmp_path.rglob("*"))
    result = runner.invoke(cli, args)
    assert result.exit_code == code, result.output
    assert message in result.stderr
    assert "Traceback" not in result.output
    if code == 1:
        assert result.stderr.startswith("posecli: error: ")
        assert len(result.stderr.strip().splitlines()) == 1
    assert set(tmp_path.rglob("*")) == before  # no output, no temporary file left behind


def test_failed_write_leaves_old_file_intact(runner, tmp_path, wave, monkeypatch):
    out = tmp_path / "o.ply"
    out.write_bytes(b"previous")

    def boom(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr("posecli.io.write.os.replace", boom)
    result = runner.invoke(cli, ["pose", "tiny", str(wave), "-o", str(out)])
    assert result.exit_code == 1 and "No space left on device" in result.stderr
    assert out.read_bytes() == b"previous"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["o.ply", "wave.yaml"]


def run(*args, stdin=None):
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    return subprocess.run([sys.executable, "-m", "posecli", *args], input=stdin,
                          capture_output=True, env=env, timeout=120)


def test_subprocess_pipeline(tmp_path, wave):
    proc = run("pose", "tiny", "-", "-o", "-", "--format", "obj", stdin=WAVE.encode())
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == b""
    mesh = trimesh.load(io.BytesIO(proc.stdout), file_type="obj", process=False)
    _, expected = expected_vertices()
    np.testing.assert_allclose(mesh.vertices, expected.vertices, atol=1e-6)


def test_subprocess_error_is_one_line(tmp_path):
    spec = tmp_path / "s.yaml"
    spec.write_text("pose: {left_elbo: [0, 0, 0]}")
    proc = run("pose", "tiny", str(spec), "-o", str(tmp_path / "x.obj"))
    assert proc.returncode == 1
    lines = proc.stderr.decode().strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"posecli: error: {spec}: pose.left_elbo")
    assert not (tmp_path / "x.obj").exists()


def test_subprocess_usage_error_exit_2():
    proc = run("pose")
    assert proc.returncode == 2 and b"Usage" in proc.stderr
