"""Every built-in model is one closed surface wound outward with its soles on the floor, and the
example specs in configs/ put the body on the floor (y = 0)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from posecli.kernels.isosurface import marching_cubes
from posecli.model.smpl_tables import SMPL_JOINT_NAMES, SMPL_PARENTS
from posecli.model.synthetic import humanoid_arrays
from posecli.readers import load_model
from posecli.readers.builtin import BUILTINS
from posecli.run.inputs import read_input

CONFIGS = Path(__file__).resolve().parent.parent / "configs"


def edge_manifold_problems(faces: np.ndarray) -> list[str]:
    """What keeps ``faces`` from being a closed, consistently wound 2-manifold (edge-wise):
    every directed edge must appear exactly once and its reverse exactly once."""
    faces = np.asarray(faces, dtype=np.int64)
    directed = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    problems = []
    if np.any(directed[:, 0] == directed[:, 1]):
        problems.append("a face repeats a vertex")
    n = int(faces.max()) + 1
    key = directed[:, 0] * n + directed[:, 1]
    unique, counts = np.unique(key, return_counts=True)
    if np.any(counts > 1):
        a, b = divmod(int(unique[counts > 1][0]), n)
        problems.append(f"directed edge {a}->{b} in {int(counts.max())} faces (winding flips)")
    reverse = directed[:, 1] * n + directed[:, 0]
    missing = ~np.isin(reverse, unique)
    if np.any(missing):
        a, b = directed[np.argmax(missing)]
        problems.append(f"edge {a}->{b} has no opposite (a hole), {int(missing.sum())} such")
    return problems


def signed_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Sum of the signed tetrahedra (origin, face): positive when the faces wind outward."""
    v = np.asarray(vertices, dtype=np.float64)[faces]
    return float(np.einsum("fi,fi->f", v[:, 0], np.cross(v[:, 1], v[:, 2])).sum() / 6)


def test_edge_check_catches_holes_and_flips():
    tetra = np.array([[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]])
    assert edge_manifold_problems(tetra) == []
    assert "a hole" in edge_manifold_problems(tetra[:3])[0]
    flipped = tetra.copy()
    flipped[0] = flipped[0, ::-1]
    assert any("winding" in p for p in edge_manifold_problems(flipped))
    points = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]])
    assert signed_volume(points, tetra) == pytest.approx(1 / 6)
    assert signed_volume(points, tetra[:, ::-1]) == pytest.approx(-1 / 6)


@pytest.fixture(scope="module", params=sorted(BUILTINS))
def builtin(request):
    return load_model(request.param, dtype="float64")


def test_closed_outward_surface(builtin):
    assert edge_manifold_problems(builtin.faces) == []
    assert signed_volume(builtin.v_template, builtin.faces) > 0.03  # m^3: an adult-sized body
    assert np.min(builtin.v_template[:, 1]) == pytest.approx(0.0, abs=1e-6)  # soles on y = 0


def test_face_normals_point_away_from_their_body_part(builtin):
    """For each joint's part (the vertices it moves most), cut a slab across its middle
    (across its principal axis); where the slab is a ring around the part, its faces farthest
    from the slab's centroid face away from it."""
    v, f = builtin.v_template, builtin.faces
    part = np.argmax(builtin.weights, axis=1)
    normals = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    centres = v[f].mean(axis=1)
    checked = 0
    for j in range(builtin.num_joints):
        mine = np.flatnonzero((part[f] == j).all(axis=1))
        points = v[part == j]
        if len(points) < 60:  # too small a piece of skin to have an inside of its own
            continue
        centroid = points.mean(axis=0)
        axis = np.linalg.svd(points - centroid, full_matrices=False)[2][0]
        extent = np.ptp((points - centroid) @ axis)
        slab = mine[np.abs((centres[mine] - centroid) @ axis) < 0.15 * extent]
        inner = points[np.abs((points - centroid) @ axis) < 0.15 * extent]
        if len(slab) < 8:
            continue
        local = inner.mean(axis=0)
        rays = centres[slab] - local
        if np.linalg.norm((rays / np.linalg.norm(rays, axis=1, keepdims=True)).mean(0)) > 0.5:
            continue  # a patch of skin (a shoulder blade's), not a ring around the part
        far = slab[np.argsort(-np.linalg.norm(centres[slab] - local, axis=1))[:4]]
        away = np.einsum("fi,fi->f", normals[far], centres[far] - local)
        assert np.all(away > 0), builtin.joint_names[j]
        checked += 1
    assert checked >= 10


def test_trimesh_agrees_the_surface_is_closed_and_outward(builtin):
    trimesh = pytest.importorskip("trimesh")
    mesh = trimesh.Trimesh(builtin.v_template, builtin.faces, process=False)
    assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0
    assert mesh.volume == pytest.approx(signed_volume(builtin.v_template, builtin.faces))
    assert len(mesh.split(only_watertight=False)) == 1  # one body, not pieces


def test_posed_surface_stays_outward(builtin):
    pose = np.random.default_rng(3).normal(scale=0.3, size=(builtin.num_joints, 3))
    posed = builtin.forward(pose=pose).vertices
    assert signed_volume(posed, builtin.faces) > 0.5 * signed_volume(builtin.v_template,
                                                                     builtin.faces)


def test_weights_are_rows_of_a_partition_of_unity(builtin):
    w = builtin.weights
    assert np.all(w >= 0)
    np.testing.assert_allclose(w.sum(axis=1), 1.0, atol=1e-6)


# --- the tiny body


@pytest.fixture(scope="module")
def tiny_arrays():
    return humanoid_arrays()


def test_tiny_layout(tiny_arrays):
    a = tiny_arrays
    assert 1000 <= len(a["v_template"]) <= 3000
    assert list(a["joint_names"]) == list(SMPL_JOINT_NAMES)
    assert list(a["parents"]) == list(SMPL_PARENTS)
    assert list(a["shape_names"]) == ["height", "girth", "arm_span", "leg_length"]
    assert a["posedirs"].shape == (len(a["v_template"]), 3, 9 * 23)
    assert np.abs(a["posedirs"]).max() > 0


def test_tiny_is_built_the_same_every_time(tiny_arrays):
    again = humanoid_arrays()
    for key, value in tiny_arrays.items():
        np.testing.assert_array_equal(again[key], value, err_msg=key)


def test_tiny_joints_sit_where_they_were_placed(tiny_arrays):
    from posecli.model.synthetic import _TINY_JOINTS

    joints = tiny_arrays["J_regressor"] @ tiny_arrays["v_template"]
    np.testing.assert_allclose(joints, _TINY_JOINTS, atol=0.005)
    assert np.all(tiny_arrays["J_regressor"] >= 0)
    np.testing.assert_allclose(tiny_arrays["J_regressor"].sum(axis=1), 1.0)


@pytest.mark.parametrize("joint", SMPL_JOINT_NAMES[1:])
def test_tiny_weights_blend_smoothly_across_joints(tiny_arrays, joint):
    """Near each joint the skin is shared by the joint and its parent, and along every mesh
    edge the weights change little."""
    w = tiny_arrays["weights"]
    j = SMPL_JOINT_NAMES.index(joint)
    p = SMPL_PARENTS[j]
    shared = (w[:, j] > 0.25) & (w[:, p] > 0.25)
    assert shared.sum() >= 4
    f = tiny_arrays["f"]
    jumps = np.abs(w[f[:, 0]] - w[f[:, 1]]).max(axis=1)
    assert jumps.max() < 0.5


def test_tiny_shape_parameters_keep_the_soles_on_the_floor():
    model = load_model("tiny", dtype="float64")
    for k in range(4):
        betas = np.zeros(4)
        betas[k] = 1.0
        low = model.forward(pose=np.zeros((24, 3)), betas=betas).vertices[:, 1].min()
        assert low == pytest.approx(0.0, abs=2e-3), model.shape_names[k]
    top = model.v_template[:, 1].max()
    tall = model.forward(pose=np.zeros((24, 3)), betas=[1.0, 0, 0, 0]).vertices[:, 1].max()
    assert tall - top == pytest.approx(0.10 * top / 1.54, rel=1e-3)  # +10 cm at the head


# --- marching cubes on fields other than the body


@pytest.mark.parametrize("seed", range(6))
def test_marching_cubes_gives_closed_outward_surfaces(seed):
    rng = np.random.default_rng(seed)
    axis = np.linspace(-1, 1, 24)
    grid = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), axis=-1)
    centres, radii = rng.uniform(-0.6, 0.6, (8, 3)), rng.uniform(0.05, 0.35, 8)
    field = np.min(np.linalg.norm(grid[..., None, :] - centres, axis=-1) - radii, axis=-1)
    field += 0.04 * rng.normal(size=field.shape)  # noise: many ambiguous cube faces
    field[[0, -1]] = field[:, [0, -1]] = field[:, :, [0, -1]] = 1.0
    vertices, faces = marching_cubes(field, np.array([-1.0, -1, -1]), np.full(3, axis[1] - axis[0]))
    assert len(faces) > 100
    assert edge_manifold_problems(faces) == []
    assert signed_volume(vertices, faces) > 0


def test_marching_cubes_sphere_volume():
    axis = np.linspace(-1, 1, 41)
    grid = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), axis=-1)
    field = np.linalg.norm(grid - 0.013, axis=-1) - 0.7
    vertices, faces = marching_cubes(field, np.array([-1.0, -1, -1]), np.full(3, 0.05))
    assert edge_manifold_problems(faces) == []
    assert signed_volume(vertices, faces) == pytest.approx(4 / 3 * np.pi * 0.7 ** 3, rel=0.02)
    np.testing.assert_allclose(np.linalg.norm(vertices - 0.013, axis=1), 0.7, atol=0.01)


# --- the example specs stand (or sit) on the floor


def _model_for(config: Path) -> str:
    return "makehuman" if config.name.startswith("makehuman") else "tiny"


@pytest.mark.parametrize("config", sorted(CONFIGS.glob("*.yaml")), ids=lambda p: p.name)
def test_configs_touch_the_floor(config):
    name = _model_for(config)
    if name not in BUILTINS:
        pytest.skip(f"built-in model {name} is not installed")
    model = load_model(name)
    seq = read_input(str(config), model).seq
    lowest = min(
        float(model.forward(pose=seq.rotations[k:k + 64].astype(model.dtype),
                            betas=seq.betas[k:k + 64],
                            transl=seq.transl[k:k + 64]).vertices[..., 1].min())
        for k in range(0, seq.num_frames, 64))
    assert lowest == pytest.approx(0.0, abs=0.01), f"{config.name} on {name}: {lowest:+.4f} m"
