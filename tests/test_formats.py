"""Output formats: the extension and --format must agree; the formats trimesh writes (STL, OFF)
read back with the same vertices and faces, and trimesh stays off the start-up path."""

from __future__ import annotations

import io
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import posecli
from posecli.cli import cli
from posecli.errors import PosecliError
from posecli.writers import FORMATS, NEEDS_TRIMESH, format_of

ROOT = Path(__file__).resolve().parent.parent
WAVE = ROOT / "configs" / "wave.yaml"


def _env() -> dict:
    return {**os.environ, "PYTHONPATH": str(ROOT)}


@pytest.mark.parametrize(("path", "explicit", "expected"), [
    ("a.obj", None, "obj"),
    ("out/A.PLY", None, "ply"),
    ("a.stl", None, "stl"),
    ("a.off", None, "off"),
    ("-", "glb", "glb"),
    ("-", "STL", "stl"),
    ("a.obj", "obj", "obj"),
    ("A.GLB", "glb", "glb"),
    ("noext", "ply", "ply"),             # no extension: any format
    ("out/{stem}.ply", "ply", "ply"),
    ("out.d/mesh", "obj", "obj"),        # a dot in a folder is no extension
    ("mesh.data", "obj", "obj"),         # an extension naming no format: --format decides
])
def test_format_of(path, explicit, expected):
    assert format_of(path, explicit) == expected


@pytest.mark.parametrize(("path", "explicit"), [
    ("a.obj", "glb"), ("a.glb", "gltf"), ("a.gltf", "glb"), ("dir/a.PLY", "obj"),
    ("a.stl", "off"), ("out/{stem}_{frame:05d}.ply", "obj"),
])
def test_format_contradicting_the_extension_is_an_error(path, explicit):
    with pytest.raises(PosecliError) as err:
        format_of(path, explicit)
    message = str(err.value)
    assert "\n" not in message and path in message
    assert f"--format {explicit}" in message and Path(path).suffix in message


def test_unknown_extension_without_format():
    with pytest.raises(PosecliError, match="unknown output format"):
        format_of("a.xyz")


def test_registry_knows_the_trimesh_formats():
    assert {"stl", "off"} <= set(FORMATS) and NEEDS_TRIMESH == {"stl", "off"}
    assert "3mf" not in FORMATS  # its exporter needs networkx and lxml, not installed with trimesh


def test_pose_refuses_a_contradicting_format(runner, tmp_path):
    out = tmp_path / "a.obj"
    result = runner.invoke(cli, ["pose", "tiny", str(WAVE), "-o", str(out), "--format", "glb"])
    assert result.exit_code == 1
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("posecli: error: ")
    assert "a.obj" in lines[0] and "--format glb" in lines[0] and "'.obj'" in lines[0]
    assert not out.exists()


def test_batch_refuses_a_contradicting_format(runner, tmp_path):
    result = runner.invoke(cli, ["batch", "tiny", str(WAVE), "-q", "-o",
                                 str(tmp_path / "{stem}.obj"), "--format", "ply"])
    assert result.exit_code == 1
    assert "--format ply" in result.output and "'.obj'" in result.output
    assert list(tmp_path.iterdir()) == []


def test_format_with_stdout_and_ext_template_still_work(runner, tmp_path):
    result = runner.invoke(cli, ["pose", "tiny", str(WAVE), "-o", "-", "--format", "ply"])
    assert result.exit_code == 0 and result.stdout_bytes.startswith(b"ply\n")
    result = runner.invoke(cli, ["batch", "tiny", str(WAVE), "-q", "-o",
                                 str(tmp_path / "{stem}.{ext}"), "--format", "obj"])
    assert result.exit_code == 0, result.output
    assert (tmp_path / "wave.obj").exists()


# --- formats written by trimesh


@pytest.fixture(scope="module")
def posed():
    model = posecli.load_model("tiny")
    from posecli.run.inputs import read_input

    seq = read_input(str(WAVE), model).seq
    out = model.forward(pose=seq.rotations[0].astype(np.float32), betas=seq.betas[0],
                        transl=seq.transl[0])
    return out.vertices.astype(np.float32), model.faces


@pytest.mark.parametrize(("name", "options"), [
    ("body.stl", []), ("body.stl", ["--ascii"]), ("body.off", []),
])
def test_trimesh_reads_back_the_same_mesh(runner, tmp_path, posed, name, options):
    trimesh = pytest.importorskip("trimesh")
    out = tmp_path / name
    result = runner.invoke(cli, ["pose", "tiny", str(WAVE), "-o", str(out), *options])
    assert result.exit_code == 0, result.output
    vertices, faces = posed
    if name.endswith(".stl"):
        data = out.read_bytes()
        if options:
            assert data.startswith(b"solid")
        else:  # header, count, then 50 bytes per triangle
            assert len(data) == 84 + 50 * len(faces)
        back = trimesh.load(out, process=False)
        # STL stores each triangle's corners: compare triangle by triangle
        np.testing.assert_allclose(back.vertices[back.faces], vertices[faces], rtol=0,
                                   atol=2e-7)
    else:
        back = trimesh.load(out, process=False)
        np.testing.assert_allclose(back.vertices, vertices, rtol=0, atol=2e-7)
        np.testing.assert_array_equal(back.faces, faces)


def test_stl_to_stdout_equals_the_file(runner, tmp_path):
    pytest.importorskip("trimesh")
    out = tmp_path / "a.stl"
    assert runner.invoke(cli, ["pose", "tiny", str(WAVE), "-o", str(out)]).exit_code == 0
    result = runner.invoke(cli, ["pose", "tiny", str(WAVE), "-o", "-", "--format", "stl"])
    assert result.exit_code == 0 and result.stdout_bytes == out.read_bytes()


def test_missing_trimesh_names_the_extra(runner, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "trimesh", None)  # import trimesh -> ImportError
    out = tmp_path / "a.stl"
    result = runner.invoke(cli, ["pose", "tiny", str(WAVE), "-o", str(out)])
    assert result.exit_code == 1
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and "posecli[formats]" in lines[0] and "a.stl" in lines[0]
    assert not out.exists()


def test_obj_pose_does_not_import_trimesh(tmp_path):
    code = (
        "import sys\n"
        "import posecli.cli\n"
        "from click.testing import CliRunner\n"
        f"r = CliRunner().invoke(posecli.cli.cli, ['pose', 'tiny', {str(WAVE)!r}, '-o', "
        f"{str(tmp_path / 'a.obj')!r}])\n"
        "assert r.exit_code == 0, r.output\n"
        "heavy = sorted(m for m in ('trimesh', 'scipy') if m in sys.modules)\n"
        "print(','.join(heavy) or 'none')\n"
    )
    done = subprocess.run([sys.executable, "-c", code], env=_env(), capture_output=True,
                          text=True)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "none"
    assert (tmp_path / "a.obj").exists()


def test_stl_written_by_a_real_process_reads_back(tmp_path, posed):
    trimesh = pytest.importorskip("trimesh")
    out = tmp_path / "p.stl"
    done = subprocess.run([sys.executable, "-m", "posecli", "pose", "tiny", str(WAVE), "-o",
                           str(out)], env=_env(), capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    back = trimesh.load(io.BytesIO(out.read_bytes()), file_type="stl", process=False)
    vertices, faces = posed
    np.testing.assert_allclose(back.vertices[back.faces], vertices[faces], rtol=0, atol=2e-7)


def test_rig_registry_names_every_rig_writer_format():
    """The registry imports the rig writers on first use; its formats are theirs."""
    from posecli.writers import RIG_EXPORTERS
    from posecli.writers.fbx import EXPORTERS as FBX
    from posecli.writers.usd import EXPORTERS as USD

    assert set(RIG_EXPORTERS) == set(FBX) | set(USD)
