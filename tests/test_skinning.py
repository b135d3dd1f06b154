"""Skinning methods: lbs, dqs and cor against plain loop implementations, identities, the
makehuman measures, and the CLI's handling of --skinning."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from posecli.cli import cli
from posecli.errors import PosecliError
from posecli.kernels import parallel
from posecli.kernels.cor import cor_centers
from posecli.kernels.dqs import DualQuatSkinner
from posecli.kernels.ordered import influences
from posecli.model.synthetic import random_model_arrays
from posecli.readers import load_model
from posecli.readers.native import model_from_arrays, model_to_arrays
from tests.conftest import make_model

ROOT = Path(__file__).resolve().parent.parent
METHODS = ("lbs", "dqs", "cor")


# Plain implementations: loops over vertices, joints and triangles, quaternions written out ----
def qmul(a, b):
    a0, av, b0, bv = a[0], a[1:], b[0], b[1:]
    return np.concatenate([[a0 * b0 - av @ bv], a0 * bv + b0 * av + np.cross(av, bv)])


def qconj(q):
    return np.concatenate([q[:1], -q[1:]])


def quat_wxyz(matrix):
    x, y, z, w = Rotation.from_matrix(matrix).as_quat()
    return np.array([w, x, y, z])


def skinning_transforms(model, pose, betas=None):
    """A_j = G_j [I | -J_j] (4x4 each) from the plain forward kinematics."""
    _, rest = model.shape(betas)
    rot = model.pose_to_matrices(pose)
    world = []
    for j in range(model.num_joints):
        local = np.eye(4)
        local[:3, :3] = rot[j]
        p = model.parents[j]
        local[:3, 3] = rest[j] - (rest[p] if p >= 0 else 0)
        world.append(local)
    order = []
    done = set()
    while len(order) < model.num_joints:
        for j in range(model.num_joints):
            if j not in done and (model.parents[j] < 0 or model.parents[j] in done):
                order.append(j)
                done.add(j)
    g = [None] * model.num_joints
    for j in order:
        p = model.parents[j]
        g[j] = world[j] if p < 0 else g[p] @ world[j]
    out = []
    for j in range(model.num_joints):
        unbind = np.eye(4)
        unbind[:3, 3] = -rest[j]
        out.append(g[j] @ unbind)
    return np.array(out), rot


def posed_rest(model, rot, betas=None):
    v, _ = model.shape(betas)
    v = np.array(v, dtype=np.float64)
    if model.num_pose_correctives:
        feature = np.concatenate([(rot[j] - np.eye(3)).ravel() for j in
                                  range(1, model.num_joints)])
        for i in range(model.num_vertices):
            v[i] += model.posedirs[i] @ feature
    return v


def plain_dqs(model, pose, betas=None):
    a, rot = skinning_transforms(model, pose, betas)
    vp = posed_rest(model, rot, betas)
    dq = []
    for j in range(model.num_joints):
        q = quat_wxyz(a[j, :3, :3])
        dq.append((q, 0.5 * qmul(np.concatenate([[0.0], a[j, :3, 3]]), q)))
    out = np.empty_like(vp)
    for i in range(model.num_vertices):
        w = model.weights[i]
        m = int(np.argmax(w))
        b0, be = np.zeros(4), np.zeros(4)
        for j in range(model.num_joints):
            s = -1.0 if dq[j][0] @ dq[m][0] < 0 else 1.0
            b0 += w[j] * s * dq[j][0]
            be += w[j] * s * dq[j][1]
        norm = np.linalg.norm(b0)
        r, d = b0 / norm, be / norm
        rotated = qmul(qmul(r, np.concatenate([[0.0], vp[i]])), qconj(r))[1:]
        out[i] = rotated + 2 * qmul(d, qconj(r))[1:]
    return out


def plain_centres(vertices, faces, weights, sigma=0.1):
    out = np.array(vertices, dtype=np.float64)
    n_j = weights.shape[1]
    for i in range(len(vertices)):
        num, den = np.zeros(3), 0.0
        for t in faces:
            wt = weights[t].mean(axis=0)
            a, b, c = vertices[t]
            area = 0.5 * np.linalg.norm(np.cross(b - a, c - a))
            s = 0.0
            for j in range(n_j):
                for k in range(n_j):
                    if j != k:
                        wp = weights[i]
                        s += (wp[j] * wp[k] * wt[j] * wt[k]
                              * np.exp(-((wp[j] * wt[k] - wp[k] * wt[j]) ** 2) / sigma ** 2))
            num += s * area * (a + b + c) / 3
            den += s * area
        if den > 0:
            out[i] = num / den
    return out


def plain_cor(model, pose, centres):
    a, rot = skinning_transforms(model, pose)
    vp = posed_rest(model, rot)
    quats = [quat_wxyz(a[j, :3, :3]) for j in range(model.num_joints)]
    out = np.empty_like(vp)
    for i in range(model.num_vertices):
        w = model.weights[i]
        m = int(np.argmax(w))
        q = sum(w[j] * (-1 if quats[j] @ quats[m] < 0 else 1) * quats[j]
                for j in range(model.num_joints))
        r = Rotation.from_quat([q[1], q[2], q[3], q[0]]).as_matrix()
        p = centres[i]
        lbs_p = sum(w[j] * (a[j, :3, :3] @ p + a[j, :3, 3]) for j in range(model.num_joints))
        out[i] = r @ vp[i] + (lbs_p - r @ p)
    return out


def small_mesh_model(seed=0, single=4):
    """A small random model whose first ``single`` vertices have one influence."""
    arrays = random_model_arrays(30, 5, 2, seed=seed, faces=40)
    w = arrays["weights"]
    w[:single] = np.eye(5)[np.arange(single) % 5]
    return model_from_arrays(arrays, source="synthetic", dtype=np.float64)


# Against the plain implementations --------------------------------------------------------------
@pytest.mark.parametrize("seed", [0, 1])
def test_dqs_matches_plain_loops(seed):
    model = make_model(40, 6, 3, seed=seed)
    rng = np.random.default_rng(seed)
    pose = rng.normal(scale=1.2, size=(model.num_joints, 3))
    betas = rng.normal(size=3)
    got = model.forward(pose, betas, skinning="dqs").vertices
    np.testing.assert_allclose(got, plain_dqs(model, pose, betas), atol=1e-6)


@pytest.mark.parametrize("seed", [0, 3])
def test_cor_centres_and_vertices_match_plain_loops(seed):
    model = small_mesh_model(seed)
    centres = cor_centers(model.v_template, model.faces, model.weights)
    want = plain_centres(model.v_template, model.faces, model.weights)
    np.testing.assert_allclose(centres, want, atol=1e-6)
    # single-influence vertices keep their rest position (no similar triangle)
    np.testing.assert_array_equal(centres[:4], model.v_template[:4])
    pose = np.random.default_rng(seed).normal(scale=1.2, size=(model.num_joints, 3))
    got = model.forward(pose, skinning="cor").vertices
    np.testing.assert_allclose(got, plain_cor(model, pose, want), atol=1e-6)
    lbs = model.forward(pose, skinning="lbs").vertices
    np.testing.assert_allclose(got[:4], lbs[:4], atol=1e-9)  # rigid where one influence


def test_cor_with_shape_moves_centres_with_the_joints():
    model = small_mesh_model(2)
    betas = np.array([0.5, -1.0])
    centres = cor_centers(model.v_template, model.faces, model.weights)
    _, rest0 = model.shape()
    _, rest = model.shape(betas)
    moved = centres + model.weights @ (rest - rest0)
    pose = np.random.default_rng(2).normal(scale=0.8, size=(model.num_joints, 3))
    shaped = model_from_arrays({**model_to_arrays(model)}, source="s", dtype=np.float64)
    a, rot = skinning_transforms(shaped, pose, betas)
    vp = posed_rest(shaped, rot, betas)
    want = []
    for i in range(model.num_vertices):
        w = model.weights[i]
        m = int(np.argmax(w))
        qs = [quat_wxyz(a[j, :3, :3]) for j in range(model.num_joints)]
        q = sum(w[j] * (-1 if qs[j] @ qs[m] < 0 else 1) * qs[j] for j in range(len(qs)))
        r = Rotation.from_quat([q[1], q[2], q[3], q[0]]).as_matrix()
        lbs_p = sum(w[j] * (a[j, :3, :3] @ moved[i] + a[j, :3, 3]) for j in range(len(qs)))
        want.append(r @ (vp[i] - moved[i]) + lbs_p)
    got = model.forward(pose, betas, skinning="cor").vertices
    np.testing.assert_allclose(got, np.array(want), atol=1e-6)


# Identities ----------------------------------------------------------------------------------
@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_rest_pose_is_the_rest_mesh(method, dtype):
    model = make_model(50, 6, 3, seed=4, dtype=dtype)
    for pose in (None, np.zeros((3, model.num_joints, 3))):
        out = model.forward(pose, skinning=method)
        np.testing.assert_allclose(out.vertices, np.broadcast_to(
            model.v_template, out.vertices.shape), atol=1e-6)
    body = load_model("makehuman")
    np.testing.assert_allclose(body.forward(skinning=method).vertices, body.v_template,
                               atol=1e-6)


def test_dqs_equals_lbs_where_the_influences_share_one_transform():
    """Joints come in pairs with one transform; every vertex is weighted within one pair."""
    rng = np.random.default_rng(5)
    n_v, pairs = 200, 4
    weights = np.zeros((n_v, 2 * pairs))
    pair = rng.integers(0, pairs, n_v)
    share = rng.random(n_v)
    weights[np.arange(n_v), 2 * pair] = share
    weights[np.arange(n_v), 2 * pair + 1] = 1 - share
    skinner = DualQuatSkinner(influences(weights))
    b = 7
    a = np.zeros((b, 2 * pairs, 4, 4))
    a[..., 3, 3] = 1
    rot = Rotation.random(b * pairs, random_state=6).as_matrix().reshape(b, pairs, 3, 3)
    a[:, 0::2, :3, :3] = a[:, 1::2, :3, :3] = rot
    a[:, 0::2, :3, 3] = a[:, 1::2, :3, 3] = rng.normal(size=(b, pairs, 3))
    points = rng.normal(size=(b, n_v, 3))
    out = np.empty((b, n_v, 3))
    state = skinner.prepare(a[:, :, :3], None, np.float64)
    skinner(state, points.reshape(b, 3 * n_v), None, out, 0, n_v)
    # lbs[b, v, c] = sum_j w_vj (A[b, j, c, :3] p[b, v, :] + A[b, j, c, 3])
    lbs = (np.einsum("vj,bjcd,bvd->bvc", weights, a[:, :, :3, :3], points)
           + np.einsum("vj,bjc->bvc", weights, a[:, :, :3, 3]))
    np.testing.assert_allclose(out, lbs, atol=1e-9)


def test_dqs_equals_lbs_for_a_chain_whose_child_joint_stays_at_rest():
    arrays = random_model_arrays(60, 3, 0, parents=np.array([-1, 0, 1]), seed=7,
                                 pose_correctives=False)
    w = np.zeros((60, 3))
    w[:, 1] = np.random.default_rng(7).random(60)
    w[:, 2] = 1 - w[:, 1]
    arrays["weights"] = w
    model = model_from_arrays(arrays, source="chain", dtype=np.float64)
    rng = np.random.default_rng(8)
    pose = rng.normal(size=(10, 3, 3))
    pose[:, 2] = 0  # joint 2 keeps joint 1's transform
    for method in ("dqs", "cor"):
        np.testing.assert_allclose(model.forward(pose, skinning=method).vertices,
                                   model.forward(pose, skinning="lbs").vertices, atol=1e-9)


@pytest.mark.parametrize("method", ["dqs", "cor"])
def test_batches_chunks_translation_and_tiles_agree(method, monkeypatch):
    model = make_model(80, 6, 3, seed=9)
    rng = np.random.default_rng(9)
    pose = rng.normal(size=(2, 5, model.num_joints, 3))
    betas = rng.normal(size=(2, 5, 3))
    transl = rng.normal(size=(2, 5, 3))
    full = model.forward(pose, betas, transl, skinning=method)
    one = model.forward(pose[1, 3], betas[1, 3], transl[1, 3], skinning=method)
    np.testing.assert_allclose(full.vertices[1, 3], one.vertices, atol=1e-9)
    chunked = model.forward(pose, betas, transl, skinning=method, chunk_size=3)
    np.testing.assert_allclose(chunked.vertices, full.vertices, atol=1e-9)
    no_t = model.forward(pose, betas, skinning=method)
    np.testing.assert_allclose(full.vertices, no_t.vertices + transl[..., None, :], atol=1e-9)
    import posecli.kernels.forward as fwd

    monkeypatch.setattr(fwd, "_MIN_SPLIT", 1)  # vertex ranges split over the threads
    parallel.set_threads(3)
    try:
        split = make_model(80, 6, 3, seed=9).forward(pose[0, 0], betas[0, 0], transl[0, 0],
                                                     skinning=method)
    finally:
        parallel.set_threads(parallel._default())
    np.testing.assert_array_equal(split.vertices, full.vertices[0, 0])


def test_lbs_is_unchanged_by_the_argument():
    model = make_model(50, 6, 3, seed=10)
    pose = np.random.default_rng(10).normal(size=(4, model.num_joints, 3))
    np.testing.assert_array_equal(model.forward(pose).vertices,
                                  model.forward(pose, skinning="lbs").vertices)


# Defaults, bad values, stored centres -----------------------------------------------------------
def test_defaults_per_model():
    assert load_model("makehuman").default_skinning == "cor"
    assert load_model("tiny").default_skinning == "lbs"
    assert make_model().default_skinning == "lbs"


@pytest.mark.parametrize("bad", ["xyz", "LBS", "", 3, None.__class__])
def test_bad_method_is_one_clear_error(bad):
    with pytest.raises(PosecliError, match="skinning: expected one of lbs, dqs, cor"):
        make_model().forward(skinning=bad)


def test_cor_without_faces_is_one_clear_error():
    arrays = random_model_arrays(20, 4, 0, seed=1)
    arrays["f"] = np.zeros((0, 3), dtype=np.int32)
    model = model_from_arrays(arrays, source="nofaces", dtype=np.float64)
    with pytest.raises(PosecliError, match="centres of rotation"):
        model.forward(skinning="cor")
    model.forward(skinning="dqs")


def test_makehuman_ships_its_centres_and_they_are_the_computed_ones():
    body = load_model("makehuman", dtype=np.float64)
    assert body.cor_centers is not None
    fresh = cor_centers(body.v_template, body.faces, body.weights)
    np.testing.assert_allclose(body.cor_centers, fresh, atol=2e-6)


def test_centres_round_trip_through_the_native_file():
    model = small_mesh_model(4)
    assert model.cor_centers is None
    model.forward(skinning="cor")  # computed once, kept
    arrays = model_to_arrays(model)
    assert arrays["cor_centers"].shape == (model.num_vertices, 3)
    again = model_from_arrays(arrays, source="again", dtype=np.float64)
    np.testing.assert_array_equal(again.cor_centers, arrays["cor_centers"])
    assert model_to_arrays(make_model()).get("cor_centers") is None


@pytest.mark.parametrize("value, message", [
    (np.zeros((3, 3)), "expected shape"),
    (np.full((30, 3), np.nan), "finite"),
    (np.zeros((30, 2)), "expected shape"),
])
def test_bad_stored_centres_are_refused(value, message):
    arrays = random_model_arrays(30, 5, 2, seed=0, faces=40)
    arrays["cor_centers"] = value
    with pytest.raises(PosecliError, match=f"cor_centers.*{message}"):
        model_from_arrays(arrays, source="bad.npz")


def test_bad_metadata_skinning_is_refused():
    arrays = random_model_arrays(30, 5, 2, seed=0, faces=40)
    arrays["metadata"] = np.array('{"skinning": "fancy"}')
    with pytest.raises(PosecliError, match="skinning.*expected one of lbs, dqs, cor"):
        model_from_arrays(arrays, source="bad.npz")


# The makehuman measures ----------------------------------------------------------------
@pytest.fixture(scope="module")
def figures():
    sys.path.insert(0, str(ROOT / "tools"))
    import skinning_figures

    return skinning_figures.figures(load_model("makehuman", dtype=np.float64))


@pytest.mark.parametrize("degrees", [90, 150])
def test_twist_keeps_the_wrist_ring(figures, degrees):
    wrist = figures[f"handtwist{degrees} wrist ring area"]
    for method in ("dqs", "cor"):
        assert abs(wrist[method] - 1) < 0.10, (method, wrist)
    assert wrist["lbs"] < 0.7  # the candy wrapper that the other two remove
    elbow = figures[f"twist{degrees} elbow ring area"]
    assert elbow["dqs"] > elbow["lbs"] and elbow["cor"] > elbow["lbs"]


def test_overhead_arm_loses_less_shoulder_volume(figures):
    volume = figures["overhead shoulder volume"]
    assert volume["cor"] > volume["lbs"] and volume["dqs"] > volume["lbs"]


# CLI ---------------------------------------------------------------------------------
def spec(tmp_path, text="pose:\n  lowerarm_l: [0, 90, 0]\ndegrees: true\n"):
    path = tmp_path / "pose.yaml"
    path.write_text(text)
    return str(path)


@pytest.mark.parametrize("method", METHODS)
def test_cli_mesh_matches_forward(runner, tmp_path, method):
    out = tmp_path / f"{method}.obj"
    result = runner.invoke(cli, ["pose", "makehuman", spec(tmp_path), "-o", str(out),
                                 "--skinning", method])
    assert result.exit_code == 0, result.output
    verts = np.array([[float(x) for x in line.split()[1:4]] for line in
                      out.read_text().splitlines() if line.startswith("v ")])
    body = load_model("makehuman")
    pose = np.zeros((body.num_joints, 3))
    pose[body.joint_names.index("lowerarm_l")] = [0, np.pi / 2, 0]
    want = body.forward(pose, skinning=method).vertices
    np.testing.assert_allclose(verts, want, atol=2e-5)


def test_cli_bad_method_is_a_usage_error_and_no_file(runner, tmp_path):
    out = tmp_path / "x.obj"
    result = runner.invoke(cli, ["pose", "tiny", spec(tmp_path, "pose: {}\n"), "-o", str(out),
                                 "--skinning", "xyz"])
    assert result.exit_code == 2
    assert "xyz" in result.output and not out.exists()


@pytest.mark.parametrize("method", ["dqs", "cor"])
def test_gltf_rig_plays_back_the_method(tmp_path, method):
    """three.js evaluates the animated rig at the frame times: the method's vertices."""
    from posecli.writers.gltf_skin import skinned_gltf

    from _gltf import assert_valid, evaluate

    model = model_from_arrays(random_model_arrays(300, 12, 4, seed=3), source="random",
                              name="random")
    rng = np.random.default_rng(3)
    pose = rng.normal(scale=0.7, size=(4, 12, 3))
    transl = rng.normal(scale=0.2, size=(4, 3))
    times = np.array([0.0, 0.5, 1.0, 1.5])
    betas = rng.normal(size=3)
    path = tmp_path / "rig.glb"
    path.write_bytes(skinned_gltf(model, betas=betas, rotations=pose, transl=transl,
                                  times=times, skinning=method))
    (report,) = assert_valid(path)
    assert report["numWarnings"] == 0, report["messages"][:5]
    got = evaluate(path, np.float32(times), tmp_path / "rig.f32")
    want = model.forward(pose, betas, transl, skinning=method).vertices
    # float32 offsets, turned by the blended rotations of strongly posed random joints
    assert np.abs(got - want).max() < 5e-5
    lbs = model.forward(pose, betas, transl, skinning="lbs").vertices
    assert np.abs(got - lbs).max() > 1e-3  # the morph targets do carry a difference


def test_makehuman_animated_glb_by_the_cli_plays_back_cor(tmp_path):
    from _gltf import assert_valid, evaluate

    anim = tmp_path / "anim.yaml"
    anim.write_text("degrees: true\nfps: 2\nkeyframes:\n  - time: 0\n    pose: {}\n"
                    "  - time: 1\n    pose:\n      upperarm_l: [0, 0, 120]\n"
                    "      hand_l: [0, 80, 0]\n")
    out = tmp_path / "anim.glb"
    proc = subprocess.run([sys.executable, "-m", "posecli", "pose", "makehuman", str(anim),
                           "-o", str(out)], capture_output=True, text=True,
                          env={"PYTHONPATH": str(ROOT), "PATH": ""})
    assert proc.returncode == 0, proc.stderr
    assert_valid(out)
    got = evaluate(out, [0.0, 0.5, 1.0], tmp_path / "anim.f32")
    body = load_model("makehuman")
    frames = tmp_path / "f_{frame}.obj"
    proc = subprocess.run([sys.executable, "-m", "posecli", "pose", "makehuman", str(anim),
                           "-o", str(frames)], capture_output=True, text=True,
                          env={"PYTHONPATH": str(ROOT), "PATH": ""})
    assert proc.returncode == 0, proc.stderr
    for k in range(3):
        text = (tmp_path / f"f_{k}.obj").read_text().splitlines()
        verts = np.array([[float(x) for x in line.split()[1:4]] for line in text
                          if line.startswith("v ")])
        assert verts.shape == (body.num_vertices, 3)
        assert np.abs(got[k] - verts).max() < 2e-5


def test_gltf_rig_where_linear_blending_collapses_is_refused(tmp_path):
    arrays = random_model_arrays(40, 2, 0, parents=np.array([-1, 0]), seed=1,
                                 pose_correctives=False)
    arrays["weights"] = np.full((40, 2), 0.5)
    path = tmp_path / "pair.npz"
    np.savez(path, **arrays)
    spec_file = tmp_path / "half.yaml"
    spec_file.write_text("pose:\n  joint_1: [180, 0, 0]\ndegrees: true\n")
    out = tmp_path / "rig.glb"
    proc = subprocess.run([sys.executable, "-m", "posecli", "pose", str(path), str(spec_file),
                           "-o", str(out), "--skinning", "dqs", "--skinned"],
                          capture_output=True, text=True, env={"PYTHONPATH": str(ROOT),
                                                               "PATH": ""})
    assert proc.returncode == 1
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "collapses" in lines[0], proc.stderr
    assert not out.exists()


def test_static_gltf_of_one_pose_takes_any_method(runner, tmp_path):
    out = tmp_path / "one.glb"
    result = runner.invoke(cli, ["pose", "makehuman", spec(tmp_path), "-o", str(out),
                                 "--skinning", "dqs"])
    assert result.exit_code == 0, result.output
    assert out.stat().st_size > 0


def test_shipped_centres_are_reproducible():
    proc = subprocess.run([sys.executable, str(ROOT / "tools" / "add_cor_centers.py"), "--check"],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr


@pytest.mark.parametrize("jobs", ["1", "2"])
def test_batch_takes_the_method(runner, tmp_path, jobs):
    first = spec(tmp_path)
    out = tmp_path / "out" / "{stem}.obj"
    result = runner.invoke(cli, ["batch", "makehuman", first, "-o", str(out), "-q",
                                 "--skinning", "dqs", "-j", jobs])
    assert result.exit_code == 0, result.output
    text = (tmp_path / "out" / "pose.obj").read_text().splitlines()
    verts = np.array([[float(x) for x in line.split()[1:4]] for line in text
                      if line.startswith("v ")])
    body = load_model("makehuman")
    pose = np.zeros((body.num_joints, 3))
    pose[body.joint_names.index("lowerarm_l")] = [0, np.pi / 2, 0]
    np.testing.assert_allclose(verts, body.forward(pose, skinning="dqs").vertices, atol=2e-5)
    assert np.abs(verts - body.forward(pose, skinning="lbs").vertices).max() > 1e-3


def test_convert_stores_the_centres(runner, tmp_path):
    source = tmp_path / "small.npz"
    np.savez(source, **random_model_arrays(30, 5, 2, seed=0, faces=40))
    plain, with_centres = tmp_path / "plain.npz", tmp_path / "centres.npz"
    assert runner.invoke(cli, ["convert", str(source), str(plain)]).exit_code == 0
    result = runner.invoke(cli, ["convert", str(source), str(with_centres), "--cor-centers"])
    assert result.exit_code == 0, result.output
    with np.load(plain) as z:
        assert "cor_centers" not in z.files
    with np.load(with_centres) as z:
        model = load_model(str(source), dtype=np.float64)
        want = cor_centers(model.v_template, model.faces, model.weights)
        np.testing.assert_allclose(z["cor_centers"], want, atol=1e-12)
    again = load_model(str(with_centres), dtype=np.float64)
    np.testing.assert_allclose(again.forward(np.ones((5, 3)) * 0.3, skinning="cor").vertices,
                               load_model(str(source), dtype=np.float64).forward(
                                   np.ones((5, 3)) * 0.3, skinning="cor").vertices, atol=1e-9)


@pytest.mark.parametrize("kernels", ["compiled", "numpy"])
def test_dqs_flips_a_whole_antipodal_dual_quaternion(kernels, monkeypatch):
    """A forearm twisted 150 degrees and a hand twisted 150 more (300 in all) about one axis
    line: the hand's quaternion, taken with w >= 0, is that of -60 degrees, antipodal to the
    forearm's (dot cos 105 < 0). Flipped whole, the blend of 75 and 150 half-degrees is a
    rotation of 225 degrees about the same line; worked by hand below."""
    import posecli.kernels.dqs as dqs

    if kernels == "numpy":
        monkeypatch.setattr(dqs, "compiled_module", lambda: None)
    elif dqs.compiled_module() is None:
        pytest.skip("the compiled kernels are not built")
    c = np.array([0.2, 1.0, -0.3])  # a point of the common axis line, the axis +X

    def about_c(degrees):
        t = np.radians(degrees)
        r = np.array([[1, 0, 0], [0, np.cos(t), -np.sin(t)], [0, np.sin(t), np.cos(t)]])
        return np.hstack([r, (c - r @ c)[:, None]])  # p -> R (p - c) + c

    skin = np.stack([about_c(150.0), about_c(300.0)])[None]  # (1, 2, 3, 4)
    skinner = DualQuatSkinner(influences(np.array([[0.5, 0.5], [0.5, 0.5], [0.5, 0.5]])))
    points = c + np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 2.0], [0.7, 0.0, 0.0]])
    out = np.empty((1, 3, 3))
    skinner(skinner.prepare(skin, None, np.float64), points.reshape(1, 9), None, out, 0, 3)
    h = np.sqrt(0.5)  # cos 225 = sin 225 = -h
    want = c + np.array([[0.0, -h, -h], [0.0, 2 * h, -2 * h], [0.7, 0.0, 0.0]])
    np.testing.assert_allclose(out[0], want, atol=1e-12)
