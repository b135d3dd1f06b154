"""SMPL-family files as users have them: reading, family inputs, keypoints, conversion.

Every family is checked against an independent numpy transcription of smplx's formulation
(tests/smplx_reference.py) at 1e-5 in float32, on synthetic files written in each family's
exact layout (tests/smpl_files.py). An optional test compares with the real smplx package.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from posecli import PosecliError, load_model
from posecli.kernels.axes import up_axis_convert, up_axis_rotation
from posecli.model.families import (
    FAMILIES,
    describe_family,
    family_keypoints,
    family_of,
    resolve_family_inputs,
)
from posecli.run.convert import convert_model

import smpl_files as sf
import smplx_reference as ref

TOL = 1e-5


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """name -> (path, raw arrays as written). Built once: the SMPL-X file is 230 MB."""
    d = tmp_path_factory.mktemp("family")
    out = {}

    def add(name, family, betas, writer, filename, seed, **kw):
        raw = sf.family_arrays(family, num_betas=betas, seed=seed)
        out[name] = (writer(d / filename, raw, **kw), raw)

    add("smpl", "smpl", 10, sf.write_pkl, "SMPL_NEUTRAL.pkl", 1)
    add("smpl300", "smpl", 300, sf.write_pkl, "SMPL_MALE.pkl", 2)
    add("smpl_npz", "smpl", 10, sf.write_npz, "SMPL_FEMALE.npz", 3)
    add("smplh", "smplh", 16, sf.write_npz, "SMPLH_MALE.npz", 4)
    add("amass", "smplh", 16, sf.write_npz, "model.npz", 5,
        drop=("hands_componentsl", "hands_meanl", "hands_coeffsl", "hands_componentsr",
              "hands_meanr", "hands_coeffsr"))
    add("smplx", "smplx", 400, sf.write_npz, "SMPLX_NEUTRAL.npz", 6)
    add("smplx20", "smplx", 20, sf.write_npz, "SMPLX_MALE.npz", 7)
    add("mano", "mano", 10, sf.write_pkl, "MANO_RIGHT.pkl", 8)
    for name in ("amass",):
        raw = out[name][1]
        for key in [k for k in raw if k.startswith("hands_")]:
            del raw[key]
    return out


def _close(actual, expected, what):
    err = float(np.max(np.abs(np.asarray(actual, np.float64) - expected)))
    assert err < TOL, f"{what}: max error {err:.3g}"


def _pose(rng, batch, n, scale=0.4):
    return (scale * rng.standard_normal((batch, n))).astype(np.float32)


def _run(model, transl, **inputs):
    pose, betas = resolve_family_inputs(model, **inputs)
    out = model.forward(pose=pose, betas=betas, transl=transl)
    names, points = family_keypoints(model, out.vertices, out.joints)
    return out, names, points


def _ref_keypoints(family, raw, verts, joints):
    fam = FAMILIES[family]
    parts = [joints, verts[:, list(fam.keypoint_ids)]]
    if family == "smplx":
        parts.append(ref.landmarks(raw, verts))
    return np.concatenate(parts, axis=1)


@pytest.mark.parametrize("name", ["smpl", "smpl300", "smpl_npz"])
def test_smpl_matches_reference(files, name):
    path, raw = files[name]
    model = load_model(path)
    s = raw["shapedirs"].shape[-1]
    assert model.num_betas == s  # all of the file's betas, 300 in SMPL 1.1 files
    rng = np.random.default_rng(10)
    pose, betas, transl = _pose(rng, 2, 72), _pose(rng, 2, s, 1.0), _pose(rng, 2, 3)
    out, names, points = _run(model, transl, pose_vector=pose, betas=betas)
    v, j = ref.forward("smpl", raw, betas=betas, global_orient=pose[:, :3],
                       body_pose=pose[:, 3:], transl=transl, batch=2)
    _close(out.vertices, v, "vertices")
    _close(out.joints, j, "joints")
    _close(points, _ref_keypoints("smpl", raw, v, j), "keypoints")
    assert len(names) == 45 and names[24:27] == ("nose", "right_eye", "left_eye")
    assert model.joint_names[0] == "pelvis" and model.joint_names[23] == "right_hand"


def test_smpl_betas_never_truncated(files):
    model = load_model(files["smpl300"][0])
    with pytest.raises(PosecliError, match="300 shape coefficients, found 301"):
        resolve_family_inputs(model, betas=np.zeros(301))
    _, b = resolve_family_inputs(model, betas=np.ones(300))
    assert b.shape == (300,) and np.all(b == 1)


@pytest.mark.parametrize("flat", [False, True])
@pytest.mark.parametrize("pca", [False, True])
def test_smplh_matches_reference(files, pca, flat):
    path, raw = files["smplh"]
    model = load_model(path)
    assert model.num_betas == 16
    rng = np.random.default_rng(11)
    body, betas, transl = _pose(rng, 2, 66), _pose(rng, 2, 16, 1.0), _pose(rng, 2, 3)
    n = 6 if pca else 45
    lh, rh = _pose(rng, 2, n), _pose(rng, 2, n)
    if pca:
        inputs = {"pose": np.concatenate([body, np.zeros((2, 90), np.float32)], 1)
                  .reshape(2, 52, 3), "left_hand_pca": lh, "right_hand_pca": rh}
    else:
        inputs = {"pose_vector": np.concatenate([body, lh, rh], axis=1)}
    out, names, points = _run(model, transl, betas=betas, flat_hand_mean=flat, **inputs)
    v, j = ref.forward("smplh", raw, betas=betas, global_orient=body[:, :3],
                       body_pose=body[:, 3:], left_hand_pose=lh, right_hand_pose=rh,
                       use_pca=pca, flat_hand_mean=flat, transl=transl, batch=2)
    _close(out.vertices, v, "vertices")
    _close(points, _ref_keypoints("smplh", raw, v, j), "keypoints")
    assert len(names) == 73 and names[22] == "left_index1" and names[-1] == "right_pinky"


def test_amass_model_npz(files):
    path, raw = files["amass"]
    model = load_model(path)
    assert family_of(model).name == "smplh" and "hands_meanl" not in model.extras
    rng = np.random.default_rng(12)
    pose, betas = _pose(rng, 3, 156), _pose(rng, 3, 16, 1.0)
    out, _, _ = _run(model, None, pose_vector=pose, betas=betas)
    raw = {**raw, "hands_meanl": np.zeros(45), "hands_meanr": np.zeros(45)}
    v, _ = ref.forward("smplh", raw, betas=betas, global_orient=pose[:, :3],
                       body_pose=pose[:, 3:66], left_hand_pose=pose[:, 66:111],
                       right_hand_pose=pose[:, 111:], batch=3)
    _close(out.vertices, v, "vertices")
    with pytest.raises(PosecliError, match="holds no hand PCA"):
        resolve_family_inputs(model, left_hand_pca=[0.1, 0.2])


@pytest.mark.parametrize("name,start", [("smplx", 300), ("smplx20", 10)])
def test_smplx_matches_reference(files, name, start):
    path, raw = files[name]
    model = load_model(path)
    meta = model.metadata
    assert (meta["family"], meta["expression_start"]) == ("smplx", start)
    rng = np.random.default_rng(13)
    n_betas, n_expr = (300, 100) if start == 300 else (10, 10)
    body, jaw, eyes = _pose(rng, 2, 66), _pose(rng, 2, 3), _pose(rng, 2, 6)
    lh, rh = _pose(rng, 2, 12), _pose(rng, 2, 12)
    betas, expr, transl = _pose(rng, 2, n_betas, 1.0), _pose(rng, 2, n_expr, 1.0), _pose(rng, 2, 3)
    pose = np.concatenate([body, jaw, eyes, np.zeros((2, 90), np.float32)], 1).reshape(2, 55, 3)
    out, names, points = _run(model, transl, pose=pose, betas=betas, expression=expr,
                              left_hand_pca=lh, right_hand_pca=rh)
    v, j = ref.forward("smplx", raw, betas=betas, expression=expr, global_orient=body[:, :3],
                       body_pose=body[:, 3:], jaw_pose=jaw, leye_pose=eyes[:, :3],
                       reye_pose=eyes[:, 3:], left_hand_pose=lh, right_hand_pose=rh,
                       use_pca=True, transl=transl, batch=2)
    _close(out.vertices, v, "vertices")
    _close(out.joints, j, "joints")
    _close(points, _ref_keypoints("smplx", raw, v, j), "keypoints and landmarks")
    assert len(names) == 55 + 21 + 51
    assert names[22:25] == ("jaw", "left_eye_smplhf", "right_eye_smplhf")
    assert names[76] == "right_eye_brow1" and names[-1] == "right_lip_3"
    assert model.shape_names[start] == "expression_0"


def test_smplx_expression_limits(files):
    model = load_model(files["smplx20"][0])
    with pytest.raises(PosecliError, match="10 expression components, found 11"):
        resolve_family_inputs(model, expression=np.zeros(11))
    with pytest.raises(PosecliError, match="10 shape coefficients"):
        resolve_family_inputs(model, betas=np.zeros(11))
    _, b = resolve_family_inputs(model, betas=[1.0], expression=[2.0, 3.0])
    assert b[0] == 1 and b[10] == 2 and b[11] == 3 and np.count_nonzero(b) == 3


@pytest.mark.parametrize("pca", [False, True])
def test_mano_matches_reference(files, pca):
    path, raw = files["mano"]
    model = load_model(path)
    assert family_of(model).name == "mano" and model.num_joints == 16
    rng = np.random.default_rng(14)
    orient, hand, betas = _pose(rng, 2, 3), _pose(rng, 2, 9 if pca else 45), _pose(rng, 2, 10)
    if pca:
        inputs = {"pose": np.concatenate([orient, np.zeros((2, 45), np.float32)], 1)
                  .reshape(2, 16, 3), "hand_pca": hand}
    else:
        inputs = {"pose_vector": np.concatenate([orient, hand], 1)}
    out, names, points = _run(model, None, betas=betas, **inputs)
    v, j = ref.forward("mano", raw, betas=betas, global_orient=orient, hand_pose=hand,
                       use_pca=pca, batch=2)
    _close(out.vertices, v, "vertices")
    _close(points, _ref_keypoints("mano", raw, v, j), "joints and tips")
    assert names[0] == "wrist" and names[-1] == "pinky_tip"


@pytest.mark.parametrize("name", ["smpl", "smplh", "amass", "smplx20", "mano"])
def test_convert_is_lossless(files, tmp_path, name):
    path, _ = files[name]
    dst = tmp_path / "native.npz"
    convert_model(path, dst)
    a, b = load_model(path, dtype=np.float64), load_model(dst, dtype=np.float64)
    for key in ("v_template", "J_regressor", "shapedirs", "posedirs", "faces", "parents"):
        np.testing.assert_array_equal(getattr(a, key), getattr(b, key), err_msg=key)
    # Reading renormalises each vertex's weights to sum 1, which may move the last bit.
    np.testing.assert_allclose(a.weights, b.weights, rtol=0, atol=4e-16)
    assert a.joint_names == b.joint_names and a.shape_names == b.shape_names
    assert dict(a.metadata) == dict(b.metadata)
    assert sorted(a.extras) == sorted(b.extras)
    for key in a.extras:
        np.testing.assert_array_equal(a.extras[key], b.extras[key], err_msg=key)
    with np.load(dst, allow_pickle=False) as data:  # readable without pickle
        assert data["v_template"].dtype == np.float64
        assert json.loads(str(data["metadata"]))["family"] == family_of(a).name


def test_convert_rejects_bad_destination(files, tmp_path):
    with pytest.raises(PosecliError, match="ending in .npz"):
        convert_model(files["mano"][0], tmp_path / "out.obj")


def test_info_describes_the_family(files):
    info = describe_family(load_model(files["smplx"][0]))
    assert info["family"] == "SMPL-X"
    assert info["pose_vector"].startswith("165 = global_orient 3 | body_pose 63 | jaw_pose 3")
    assert "300 shape" in info["betas"] and "100 expression" in info["betas"]
    assert "300:400" in info["betas"]
    assert "45 PCA components" in info["left_hand"]
    assert info["flat_hand_mean"].startswith("false by default")
    assert "51 face landmarks" in info["keypoints"]
    assert info["units"] == "m" and info["up_axis"].startswith("y")
    tiny = describe_family(load_model("tiny"))
    assert "not the 6890-vertex" in tiny["family"] and "keypoints" not in tiny


def test_family_input_errors(files):
    smpl = load_model(files["smpl"][0])
    mano = load_model(files["mano"][0])
    smplx = load_model(files["smplx20"][0])
    cases = [
        (smpl, {"pose_vector": np.zeros(71)}, "expected 72 numbers"),
        (smpl, {"pose_vector": np.zeros(72), "pose": np.zeros((24, 3))}, "not both"),
        (smpl, {"expression": [0.1]}, "no expression"),
        (smpl, {"left_hand_pca": [0.1]}, "no such hand"),
        (mano, {"left_hand_pca": [0.1]}, "MANO takes 'hand_pca'"),
        (smplx, {"hand_pca": [0.1]}, "left_hand_pca"),
        (smplx, {"left_hand_pca": np.zeros(46)}, "45 hand PCA components, found 46"),
        (smplx, {"pose": np.full((55, 3), 0.1), "left_hand_pca": [0.1]}, "also rotated"),
        (smplx, {"pose": np.zeros((54, 3))}, "expected"),
        (smpl, {"betas": [np.nan]}, "finite"),
    ]
    for model, kwargs, message in cases:
        with pytest.raises(PosecliError, match=message):
            resolve_family_inputs(model, **kwargs)


def test_matrices_and_batches_resolve_like_axis_angle(files):
    model = load_model(files["smplh"][0])
    rng = np.random.default_rng(15)
    aa = 0.5 * rng.standard_normal((2, 3, 52, 3))
    from posecli.kernels.rotations import rotvec_to_matrix
    p1, b1 = resolve_family_inputs(model, pose=aa, betas=rng.standard_normal((3, 4)))
    p2, _ = resolve_family_inputs(model, pose=rotvec_to_matrix(aa))
    assert p1.shape == (2, 3, 52, 3) and b1.shape == (3, 16)
    np.testing.assert_allclose(p1, p2, atol=1e-5)
    mean = model.extras["hands_meanl"].reshape(15, 3)
    np.testing.assert_allclose(p1[..., 22:37, :], aa[..., 22:37, :] + mean, atol=1e-6)


def test_up_axis():
    pts = np.array([[1.0, 2.0, 3.0], [0.0, 1.0, 0.0]])
    np.testing.assert_array_equal(up_axis_convert(pts, "z"), [[1, -3, 2], [0, 0, 1]])
    np.testing.assert_array_equal(up_axis_convert(pts, "y"), pts)
    rot = up_axis_rotation("z")
    np.testing.assert_allclose(pts @ rot.T, up_axis_convert(pts))
    assert np.isclose(np.linalg.det(rot), 1.0)
    with pytest.raises(PosecliError, match="'y' or 'z'"):
        up_axis_convert(pts, "x")


def test_keypoints_need_the_family_mesh():
    model = load_model("tiny")
    out = model.forward()
    with pytest.raises(PosecliError, match="6890-vertex"):
        family_keypoints(model, out.vertices, out.joints)


# Wrong-family, truncated and corrupted files: one clear line each ------------------------------
def _one_line(exc, path):
    msg = str(exc.value)
    assert "\n" not in msg and str(path) in msg
    return msg


def test_wrong_family_files(files, tmp_path):
    raw = sf.family_arrays("smpl", num_betas=10, seed=20)
    lmk = sf.family_arrays("smplx", num_betas=20, seed=20)
    raw.update(lmk_faces_idx=lmk["lmk_faces_idx"] % 13776, lmk_bary_coords=lmk["lmk_bary_coords"])
    path = sf.write_npz(tmp_path / "SMPLX_FAKE.npz", raw)
    with pytest.raises(PosecliError) as exc:
        load_model(path)
    assert "belongs to a SMPL-X file" in _one_line(exc, path)

    mano = dict(files["mano"][1])
    mano["hands_componentsl"] = mano.pop("hands_components")
    mano["hands_meanl"] = mano.pop("hands_mean")
    path = sf.write_pkl(tmp_path / "MANO_LEFT.pkl", mano)
    with pytest.raises(PosecliError) as exc:
        load_model(path)
    assert "SMPL+H file" in _one_line(exc, path)

    raw = sf.family_arrays("mano", num_betas=10, seed=21)
    raw["bs_style"] = "dqbs"
    path = sf.write_pkl(tmp_path / "MANO_DQ.pkl", raw)
    with pytest.raises(PosecliError) as exc:
        load_model(path)
    assert "expected 'lbs'" in _one_line(exc, path)


def test_declared_family_must_match(files, tmp_path):
    dst = tmp_path / "mano.npz"
    convert_model(files["mano"][0], dst)
    with np.load(dst) as data:
        arrays = dict(data)
    meta = json.loads(str(arrays["metadata"]))
    arrays["metadata"] = np.array(json.dumps({**meta, "family": "smpl"}))
    np.savez(dst, **arrays)
    with pytest.raises(PosecliError) as exc:
        load_model(dst)
    assert "metadata says SMPL" in _one_line(exc, dst)


@pytest.mark.parametrize("name", ["mano", "smpl_npz"])
def test_truncated_and_corrupted_files(files, tmp_path, name):
    path, _ = files[name]
    data = path.read_bytes()
    for label, blob in [("truncated", data[:len(data) // 2]), ("tiny", data[:40]),
                        ("corrupted", data[:2] + bytes(range(7, 71)) + data[66:]),
                        ("scrambled", data[:1000] + bytes(range(256)) * 40 + data[11240:])]:
        bad = tmp_path / f"{label}{path.suffix}"
        bad.write_bytes(blob)
        with pytest.raises(PosecliError) as exc:
            load_model(bad)
        _one_line(exc, bad)


# The real smplx package, where it is installed --------------------------------------------------
def _smplx():
    torch = pytest.importorskip("torch")
    smplx = pytest.importorskip("smplx")
    return torch, smplx


def test_against_the_smplx_package(files):
    torch, smplx = _smplx()
    from smplx.utils import Struct

    from posecli.readers.smpl import read_source

    rng = np.random.default_rng(16)

    def t(x):
        return torch.tensor(np.asarray(x, np.float32))

    # SMPL from the chumpy pickle: smplx gets the arrays the safe reader produced.
    path, _ = files["smpl"]
    struct = Struct(**read_source(path))
    body = smplx.SMPL(model_path=str(path), data_struct=struct, num_betas=10)
    pose, betas = _pose(rng, 1, 72), _pose(rng, 1, 10, 1.0)
    with torch.no_grad():
        res = body(betas=t(betas), global_orient=t(pose[:, :3]), body_pose=t(pose[:, 3:]))
    model = load_model(path)
    out, _, points = _run(model, None, pose_vector=pose, betas=betas)
    _close(out.vertices, res.vertices.numpy(), "smplx SMPL vertices")
    _close(points, res.joints.numpy(), "smplx SMPL joints")

    # SMPL-X from its npz, PCA hands, expression, mean hand pose on.
    path, _ = files["smplx"]
    body = smplx.SMPLX(model_path=str(path), num_betas=300, num_expression_coeffs=100,
                       use_pca=True, num_pca_comps=6, flat_hand_mean=False)
    body_pose, lh, rh = _pose(rng, 1, 66), _pose(rng, 1, 6), _pose(rng, 1, 6)
    betas, expr, jaw = _pose(rng, 1, 300, 1.0), _pose(rng, 1, 100, 1.0), _pose(rng, 1, 3)
    with torch.no_grad():
        res = body(betas=t(betas), expression=t(expr), global_orient=t(body_pose[:, :3]),
                   body_pose=t(body_pose[:, 3:]), jaw_pose=t(jaw), left_hand_pose=t(lh),
                   right_hand_pose=t(rh))
    model = load_model(path)
    pose = np.zeros((1, 55, 3), np.float32)
    pose[:, :22] = body_pose.reshape(1, 22, 3)
    pose[:, 22] = jaw
    out, _, points = _run(model, None, pose=pose, betas=betas, expression=expr,
                          left_hand_pca=lh, right_hand_pca=rh)
    _close(out.vertices, res.vertices.numpy(), "smplx SMPL-X vertices")
    _close(points, res.joints.numpy(), "smplx SMPL-X joints and landmarks")

    # MANO from its chumpy pickle.
    path, _ = files["mano"]
    body = smplx.MANO(model_path=str(path), data_struct=Struct(**read_source(path)),
                      use_pca=False, flat_hand_mean=False)
    pose = _pose(rng, 1, 48)
    with torch.no_grad():
        res = body(global_orient=t(pose[:, :3]), hand_pose=t(pose[:, 3:]))
    out, _, _ = _run(load_model(path), None, pose_vector=pose)
    _close(out.vertices, res.vertices.numpy(), "smplx MANO vertices")
    _close(out.joints, res.joints.numpy(), "smplx MANO joints")


def test_family_tables():
    from posecli.kernels.kinematics import tree_levels

    counts = {"smpl": 24, "smplh": 52, "smplx": 55, "mano": 16}
    for name, fam in FAMILIES.items():
        assert len(fam.joint_names) == len(fam.parents) == counts[name]
        assert len(set(fam.joint_names)) == counts[name]
        tree_levels(np.array(fam.parents))
        assert all(p < j for j, p in enumerate(fam.parents))  # smplx walks joints in order
        assert sum(c for _, _, c in fam.layout) == counts[name]
        assert len(fam.keypoint_ids) == len(fam.keypoint_names)
        assert max(fam.keypoint_ids) < fam.num_vertices
    smplh, smplx = FAMILIES["smplh"], FAMILIES["smplx"]
    assert smplh.joint_names[37] == "right_index1" and smplh.parents[37] == 21
    assert smplx.joint_names[25] == "left_index1" and smplx.parents[25] == 20
    assert smplx.parents[22:25] == (15, 15, 15) and smplx.parents[39] == 38
    assert FAMILIES["mano"].parents[13] == 0 and FAMILIES["mano"].joint_names[13] == "thumb1"


def test_convert_builtin(tmp_path):
    dst = tmp_path / "tiny.npz"
    convert_model("tiny", dst)
    a, b = load_model("tiny"), load_model(dst)
    np.testing.assert_array_equal(a.forward().vertices, b.forward().vertices)
    assert b.joint_names == a.joint_names and b.shape_names == a.shape_names
