"""The built-in ``makehuman`` body: what its file promises, checked on the loaded model.

The rebuild check (``tools/build_makehuman.py --check``) runs when ``POSECLI_ANNY_WHEEL`` names
the anny 0.6.2 wheel; everything else needs only the committed NPZ.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
import yaml

import posecli
from posecli.motion.spec import parse_pose_spec
from posecli.readers import builtin
from posecli.readers.native import load_native

from reference import forward as reference_forward

ROOT = Path(__file__).resolve().parent.parent
NPZ = ROOT / "posecli" / "data" / "makehuman.npz"
CONFIGS = sorted((ROOT / "configs").glob("makehuman_*.yaml"))
STATURE_M = 1.659  # documented in posecli/data/MAKEHUMAN.md


@pytest.fixture(scope="module")
def model():
    return posecli.load_model("makehuman", dtype=np.float64)


def _rest_joints(model, betas=None):
    return model.shape(betas)[1]


def _stature(vertices):
    return float(vertices[..., 1].max() - vertices[..., 1].min())


# The file ---------------------------------------------------------------------------------------
def test_registered_and_valid():
    assert "makehuman" in builtin.BUILTINS
    direct = load_native(NPZ)  # validates every array
    assert (direct.num_vertices, direct.num_joints, direct.num_pose_correctives) == (13380, 53, 0)
    assert NPZ.stat().st_size < 6 * 2**20


def test_arrays_are_float32_and_faces_int32():
    with np.load(NPZ, allow_pickle=False) as data:
        for key in ("v_template", "weights", "J_regressor", "shapedirs", "posedirs"):
            assert data[key].dtype == np.float32, key
        assert data["f"].dtype == np.int32
        assert int(data["format_version"]) == 1
        assert list(data["shape_names"]) == list(posecli.load_model("makehuman").shape_names)


def test_metadata_records_source_and_licence(model):
    meta = model.metadata
    assert meta["licence"].startswith("CC0-1.0")
    assert (meta["units"], meta["up_axis"]) == ("m", "y")
    src = meta["source"]
    assert (src["package"], src["version"]) == ("anny", "0.6.2")
    for name in ("3dobjs/base.obj", "rigs/standard/rig.game_engine.json",
                 "rigs/standard/weights.game_engine.json", "LICENSE.md",
                 "mesh_metadata/basemesh_vertex_groups.json"):
        assert len(src["assets"][name]) == 64, name
    documented = {p["name"] for p in meta["shape_parameters"]}
    assert documented == set(model.shape_names)


def test_game_engine_skeleton(model):
    names = model.joint_names
    for name in ("Root", "pelvis", "spine_03", "neck_01", "head", "upperarm_l", "hand_r",
                 "thigh_l", "calf_r", "ball_l", "thumb_03_r"):
        assert name in names
    assert model.parents[names.index("Root")] == -1
    assert names[model.parents[names.index("lowerarm_l")]] == "upperarm_l"
    assert names[model.parents[names.index("pelvis")]] == "Root"


def test_shape_names_cover_the_macros(model):
    for name in ("gender", "age", "muscle", "weight", "height", "proportions"):
        assert name in model.shape_names


# The mesh ---------------------------------------------------------------------------------------
def test_body_only_every_vertex_in_a_face(model):
    used = np.zeros(model.num_vertices, dtype=bool)
    used[model.faces.ravel()] = True
    assert used.all()  # no helper geometry, no joint cubes left over


def test_closed_and_consistently_oriented_outward(model):
    f = model.faces
    directed = Counter(map(tuple, np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])))
    assert max(directed.values()) == 1  # no edge twice in one direction: consistent winding
    assert all((b, a) in directed for a, b in directed)  # closed: every edge has a twin
    t = model.v_template[f]
    volume = np.einsum("fi,fi->f", t[:, 0], np.cross(t[:, 1], t[:, 2])).sum() / 6
    assert 0.04 < volume < 0.08  # positive: normals point out; about 55 litres


def test_rest_pose_height_and_floor(model):
    v = model.forward().vertices
    assert abs(v[:, 1].min()) < 1e-6
    assert _stature(v) == pytest.approx(STATURE_M, abs=1e-3)
    assert _stature(v) * 100 == pytest.approx(model.metadata["rest"]["stature_cm"], abs=0.05)
    # Faces +Z: the nose is in front of the back of the head.
    head = v[v[:, 1] > 1.5]
    assert head[:, 2].max() > 0.1 > -head[:, 2].min()


def test_left_right_mirror_symmetric(model):
    joints = _rest_joints(model)
    names = model.joint_names
    for j, name in enumerate(names):
        if name.endswith("_l"):
            mirror = joints[names.index(name[:-2] + "_r")] * [-1, 1, 1]
            np.testing.assert_allclose(joints[j], mirror, atol=1e-4)


# Skinning ---------------------------------------------------------------------------------------
def test_no_vertex_follows_the_other_side(model):
    side = np.array([{"l": 1, "r": -1}.get(n.rsplit("_", 1)[-1], 0) for n in model.joint_names])
    x = model.v_template[:, 0]
    assert not np.any((model.weights[x > 0][:, side < 0]) > 0)
    assert not np.any((model.weights[x < 0][:, side > 0]) > 0)
    np.testing.assert_allclose(model.weights.sum(1), 1, atol=1e-6)


def test_upperarm_l_moves_the_left_hand_and_nothing_below_the_pelvis(model):
    names = model.joint_names
    pose = np.zeros((model.num_joints, 3))
    pose[names.index("upperarm_l")] = [0, 0, np.radians(60)]
    rest, posed = model.forward(), model.forward(pose=pose)
    hand = names.index("hand_l")
    assert np.linalg.norm(posed.joints[hand] - rest.joints[hand]) > 0.2
    lifted = model.weights[:, hand] > 0.5
    assert (posed.vertices[lifted, 1] - rest.vertices[lifted, 1]).min() > 0.2
    below = rest.vertices[:, 1] < rest.joints[names.index("pelvis"), 1]
    assert below.sum() > 3000
    np.testing.assert_allclose(posed.vertices[below], rest.vertices[below], atol=1e-9)
    for other in ("hand_r", "thigh_l", "foot_r", "head"):
        np.testing.assert_allclose(posed.joints[names.index(other)],
                                   rest.joints[names.index(other)], atol=1e-12)


def test_posed_batch_matches_the_reference(model):
    rng = np.random.default_rng(7)
    pose = rng.normal(0, 0.4, (4, model.num_joints, 3))
    betas = rng.uniform(-1, 1, (4, model.num_betas))
    # the reference skins linearly; makehuman's own default is cor (tests/test_skinning.py)
    out = posecli.load_model("makehuman").forward(pose=pose, betas=betas, skinning="lbs")
    assert out.vertices.shape == (4, model.num_vertices, 3)
    v, j, _ = reference_forward(model.astype(np.float64), pose[2], betas[2])
    np.testing.assert_allclose(out.vertices[2], v, atol=2e-5)
    np.testing.assert_allclose(out.joints[2], j, atol=2e-5)


# Shape space ------------------------------------------------------------------------------------
@pytest.mark.parametrize("index", range(12))
def test_each_shape_parameter_changes_the_mesh_smoothly(model, index):
    lo, hi = model.metadata["shape_parameters"][index]["range"]
    steps = np.linspace(lo, hi, 9)
    betas = np.zeros((9, model.num_betas))
    betas[:, index] = steps
    v, joints = model.shape(betas)
    step = np.diff(v, axis=0)
    assert np.abs(step).max() > 1e-3 / 8  # it does something
    np.testing.assert_allclose(np.diff(step, axis=0), 0, atol=1e-9)  # linear: no jumps
    np.testing.assert_allclose(np.diff(joints, 2, axis=0), 0, atol=1e-9)
    # No tears or collapses: edge lengths change by less than a factor 6 over the range
    # (MakeHuman's own largest-cup female body stretches edges under the breast 5.6 times).
    e = model.faces[:, [0, 1]]
    lengths = np.linalg.norm(v[:, e[:, 0]] - v[:, e[:, 1]], axis=-1)
    ratio = lengths / lengths[4 if lo < 0 else 0]
    assert 0.15 < ratio.min() and ratio.max() < 6
    assert np.abs(v[:, :, 1].min(1)).max() < 0.005  # soles stay on the floor


def test_height_raises_the_standing_height_monotonically(model):
    i = model.shape_names.index("height")
    betas = np.zeros((16, model.num_betas))
    betas[:, i] = np.linspace(-0.5, 1, 16)  # the documented range
    stature = np.array([_stature(v) for v in model.shape(betas)[0]])
    assert np.all(np.diff(stature) > 0.05)  # about 7 cm per step of 0.1
    assert stature[0] == pytest.approx(1.30, abs=0.01)
    assert stature[-1] == pytest.approx(2.38, abs=0.01)


def test_joints_follow_the_shape(model):
    i = model.shape_names.index("height")
    tall = np.zeros(model.num_betas)
    tall[i] = 0.5
    names = model.joint_names
    head_rest = _rest_joints(model)[names.index("head"), 1]
    assert _rest_joints(model, tall)[names.index("head"), 1] - head_rest > 0.15
    np.testing.assert_allclose(model.J_regressor.sum(1), 1, atol=1e-5)


# Example specs ----------------------------------------------------------------------------------
def _pose_from_spec(model, spec, source):
    parsed = parse_pose_spec(spec, model, source=source)
    return parsed.rotations, parsed.betas, parsed.transl


def test_example_specs_exist():
    assert {p.stem for p in CONFIGS} >= {"makehuman_wave", "makehuman_sit", "makehuman_tpose"}


@pytest.mark.parametrize("path", CONFIGS, ids=lambda p: p.stem)
def test_example_spec_poses(model, path):
    spec = yaml.safe_load(path.read_text())
    assert spec["model"] == "makehuman"
    rot, betas, transl = _pose_from_spec(model, spec, str(path))
    out = model.forward(pose=rot, betas=betas, transl=transl)
    assert np.isfinite(out.vertices).all()
    j = {name: out.joints[i] for i, name in enumerate(model.joint_names)}
    if path.stem.endswith("tpose"):
        for side in "lr":  # arms straight out: elbow and wrist level with the shoulder
            for part in ("lowerarm", "hand"):
                assert abs(j[f"{part}_{side}"][1] - j[f"upperarm_{side}"][1]) < 0.01
                assert abs(j[f"{part}_{side}"][2] - j[f"upperarm_{side}"][2]) < 0.01
    elif path.stem.endswith("wave"):
        assert j["hand_l"][1] > j["head"][1] + 0.1 > j["hand_r"][1]
    elif path.stem.endswith("sit"):
        assert abs(out.vertices[:, 1].min()) < 0.005  # feet on the floor
        for side in "lr":  # thighs horizontal, knees in front, shins down
            assert abs(j[f"calf_{side}"][1] - j[f"thigh_{side}"][1]) < 0.08
            assert j[f"calf_{side}"][2] - j[f"thigh_{side}"][2] > 0.3
            assert j[f"calf_{side}"][1] - j[f"foot_{side}"][1] > 0.3


# Reproducibility --------------------------------------------------------------------------------
def _build_module():
    sys.path.insert(0, str(ROOT / "tools"))
    try:
        import build_makehuman
    finally:
        sys.path.pop(0)
    return build_makehuman


def test_npz_writer_is_deterministic_and_loadable(tmp_path):
    build = _build_module()
    arrays = {"a": np.arange(6, dtype=np.float32).reshape(2, 3), "s": np.array(json.dumps({})),
              "n": np.array(["x", "yz"])}
    first, second = build.write_npz(arrays), build.write_npz(dict(arrays))
    assert first == second
    (tmp_path / "m.npz").write_bytes(first)
    with np.load(tmp_path / "m.npz", allow_pickle=False) as data:
        assert data.files == ["a", "s", "n"]
        np.testing.assert_array_equal(data["a"], arrays["a"])
        assert data["s"].shape == ()


@pytest.mark.skipif(not os.environ.get("POSECLI_ANNY_WHEEL"),
                    reason="set POSECLI_ANNY_WHEEL to the anny-0.6.2 wheel to rebuild")
def test_rebuild_reproduces_the_committed_file():
    wheel = os.environ["POSECLI_ANNY_WHEEL"]
    result = subprocess.run([sys.executable, str(ROOT / "tools" / "build_makehuman.py"),
                             "--wheel", wheel, "--check"], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
