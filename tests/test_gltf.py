"""Static glTF writer: Khronos validator, read-back through trimesh, layout details."""

from __future__ import annotations

import io
import json

import numpy as np
import pytest

from posecli import PosecliError, load_model
from posecli.model.synthetic import random_pose
from posecli.writers import EXPORTERS, FORMATS, MULTI_FILE, Mesh
from posecli.writers.gltf import export_glb, export_gltf

import _gltf
from _gltf import accessor_array, assert_valid, parse_glb, validate


@pytest.fixture(scope="module")
def posed_tiny() -> Mesh:
    model = load_model("tiny")
    out = model.forward(random_pose(model.num_joints, seed=3), betas=[0.5, -1.0],
                        transl=[0.1, 0.2, -0.3])
    return Mesh(out.vertices, model.faces)


def _write_gltf(mesh: Mesh, folder, name: str):
    files = export_gltf(mesh, name=name)
    for file_name, data in files.items():
        (folder / file_name).write_bytes(data)
    return folder / f"{name}.gltf", files


def test_registry_has_both_forms():
    assert EXPORTERS["glb"] is export_glb and MULTI_FILE["gltf"] is export_gltf
    assert {"glb", "gltf"} <= set(FORMATS)


def test_validator_accepts_glb_and_gltf(posed_tiny, tmp_path):
    glb = tmp_path / "tiny.glb"
    glb.write_bytes(export_glb(posed_tiny))
    gltf, files = _write_gltf(posed_tiny, tmp_path, "tiny")
    assert list(files) == ["tiny.gltf", "tiny.bin"]  # main file first
    reports = assert_valid(glb, gltf)
    assert all(r["numWarnings"] == 0 for r in reports), reports


def test_validator_reports_a_broken_file(posed_tiny, tmp_path):
    # The harness must be able to fail: a POSITION max that is too small is an error.
    doc, payload = parse_glb(export_glb(posed_tiny))
    doc["accessors"][doc["meshes"][0]["primitives"][0]["attributes"]["POSITION"]]["max"] = [0] * 3
    (tmp_path / "bad.gltf").write_text(json.dumps({**doc, "buffers": [
        {"byteLength": len(payload), "uri": "bad.bin"}]}))
    (tmp_path / "bad.bin").write_bytes(payload)
    (report,) = validate(tmp_path / "bad.gltf")
    assert report["numErrors"] > 0
    assert any(m["code"] == "ACCESSOR_MAX_MISMATCH" for m in report["messages"])


def test_missing_node_modules_fail_with_the_install_command(monkeypatch, tmp_path):
    monkeypatch.setattr(_gltf, "NODE_DIR", tmp_path)
    with pytest.raises(pytest.fail.Exception, match="npm ci --prefix tests/node"):
        validate(tmp_path / "any.glb")


@pytest.mark.parametrize("form", ["glb", "gltf"])
def test_trimesh_reads_back_exact_vertices_and_faces(posed_tiny, tmp_path, form):
    import trimesh

    if form == "glb":
        scene = trimesh.load(io.BytesIO(export_glb(posed_tiny)), file_type="glb", process=False)
    else:
        path, _ = _write_gltf(posed_tiny, tmp_path, "tiny")
        scene = trimesh.load(str(path), process=False)
    (geom,) = scene.geometry.values()
    np.testing.assert_array_equal(geom.vertices, posed_tiny.vertices.astype(np.float32))
    np.testing.assert_array_equal(geom.faces, posed_tiny.faces)


def test_layout_bounds_normals_and_alignment(posed_tiny):
    doc, payload = parse_glb(export_glb(posed_tiny, name="body", unknown_option=True))
    assert doc["asset"] == {"version": "2.0", "generator": "posecli"}
    assert len(doc["scenes"]) == len(doc["nodes"]) == len(doc["meshes"]) == 1
    assert doc["buffers"] == [{"byteLength": len(payload)}]
    assert all(v["byteOffset"] % 4 == 0 for v in doc["bufferViews"])
    prim = doc["meshes"][0]["primitives"][0]
    pos_acc = doc["accessors"][prim["attributes"]["POSITION"]]
    expected = posed_tiny.vertices.astype(np.float32)
    assert pos_acc["min"] == expected.min(axis=0).tolist()
    assert pos_acc["max"] == expected.max(axis=0).tolist()
    np.testing.assert_array_equal(accessor_array(doc, payload, prim["attributes"]["POSITION"]),
                                  expected)
    normals = accessor_array(doc, payload, prim["attributes"]["NORMAL"]).astype(np.float64)
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1, atol=1e-6)
    np.testing.assert_allclose(normals, posed_tiny.with_normals().normals, atol=1e-6)
    assert doc["accessors"][prim["indices"]]["componentType"] == 5123  # uint16
    np.testing.assert_array_equal(accessor_array(doc, payload, prim["indices"]),
                                  posed_tiny.faces.reshape(-1))


def test_gltf_names_its_buffer_by_relative_uri(posed_tiny, tmp_path):
    path, files = _write_gltf(posed_tiny, tmp_path, "my body")
    doc = json.loads(files["my body.gltf"])
    assert doc["buffers"][0]["uri"] == "my%20body.bin"
    assert doc["buffers"][0]["byteLength"] == len(files["my body.bin"])
    assert_valid(path)


@pytest.mark.parametrize("vertices, faces", [
    ([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], [[0, 1, 2]]),  # one triangle
    ([[0.5, -0.25, 2.0]], [[0, 0, 0]]),  # one vertex, one (degenerate) triangle
    ([[0.5, -0.25, 2.0]], np.zeros((0, 3), dtype=int)),  # one vertex, no face: a point
], ids=["triangle", "degenerate", "point"])
def test_smallest_meshes(tmp_path, vertices, faces):
    mesh = Mesh(np.array(vertices), np.array(faces))
    (tmp_path / "m.glb").write_bytes(export_glb(mesh))
    path, _ = _write_gltf(mesh, tmp_path, "m")
    assert_valid(tmp_path / "m.glb", path)
    doc, payload = parse_glb(export_glb(mesh))
    prim = doc["meshes"][0]["primitives"][0]
    assert prim["mode"] == (4 if len(mesh.faces) else 0)
    np.testing.assert_array_equal(accessor_array(doc, payload, prim["attributes"]["POSITION"]),
                                  np.float32(vertices))


@pytest.mark.parametrize("num_vertices, component", [(65534, 5123), (65535, 5125),
                                                     (70001, 5125)])
def test_index_width(tmp_path, num_vertices, component):
    rng = np.random.default_rng(num_vertices)
    vertices = rng.normal(size=(num_vertices, 3))
    faces = np.concatenate([np.arange(num_vertices - num_vertices % 3).reshape(-1, 3),
                            [[num_vertices - 1, 0, 1]]])
    mesh = Mesh(vertices, faces)
    data = export_glb(mesh)
    doc, payload = parse_glb(data)
    prim = doc["meshes"][0]["primitives"][0]
    assert doc["accessors"][prim["indices"]]["componentType"] == component
    np.testing.assert_array_equal(accessor_array(doc, payload, prim["indices"]),
                                  faces.reshape(-1))
    if num_vertices > 65535:
        import trimesh

        (tmp_path / "big.glb").write_bytes(data)
        assert_valid(tmp_path / "big.glb")
        (geom,) = trimesh.load(io.BytesIO(data), file_type="glb", process=False).geometry.values()
        np.testing.assert_array_equal(geom.vertices, vertices.astype(np.float32))
        np.testing.assert_array_equal(geom.faces, faces)


@pytest.mark.parametrize("vertices, faces, message", [
    (np.zeros((0, 3)), np.zeros((0, 3), dtype=int), "V >= 1"),
    (np.zeros((3, 2)), [[0, 1, 2]], "shape (V, 3)"),
    ([[np.nan, 0, 0], [0, 0, 0], [1, 1, 1]], [[0, 1, 2]], "finite"),
    ([[0, 0, 0], [0, 0, 0], [1, 1, 1]], [[0, 1, 3]], "face indices in 0..2"),
    ([[0, 0, 0], [0, 0, 0], [1, 1, 1]], [[0, 1, -1]], "face indices in 0..2"),
    ([[0, 0, 0], [0, 0, 0], [1, 1, 1]], [[0.0, 1.0, 2.0]], "integer faces"),
])
def test_bad_meshes(vertices, faces, message):
    mesh = Mesh(np.asarray(vertices, dtype=float), np.asarray(faces))
    with pytest.raises(PosecliError, match="glTF: .*" + message.replace("(", r"\(")
                       .replace(")", r"\)")):
        export_glb(mesh)


@pytest.mark.parametrize("name", ["", "a/b", "..", None, "a\\b"])
def test_bad_gltf_names(posed_tiny, name):
    with pytest.raises(PosecliError, match="file stem"):
        export_gltf(posed_tiny, name=name)
