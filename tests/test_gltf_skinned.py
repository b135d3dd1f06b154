"""Skinned, animated glTF: the Khronos validator, three.js reproducing posecli's frames, the rig's
structure, and the two encodings of pose correctives as bounded morph weights."""

from __future__ import annotations

import json

import numpy as np
import pytest

from posecli import PosecliError, load_model
from posecli.kernels.rotations import rotvec_to_matrix
from posecli.model.synthetic import random_model_arrays, random_pose
from posecli.readers import model_from_arrays
from posecli.writers.gltf_skin import corrective_targets, joint_influences, skinned_gltf

from _gltf import accessor_array, assert_valid, evaluate, parse_glb

TOLERANCE = 1e-5  # metres, three.js against BodyModel.forward at the frame times


def _model(influences: int | None = None, correctives: bool = True, seed: int = 0):
    """A small random model (unsorted tree) with ``influences`` non-zero weights per vertex."""
    arrays = random_model_arrays(300, 12, 4, pose_correctives=correctives, seed=seed)
    if influences is not None:
        rng = np.random.default_rng(seed + 1)
        w = np.zeros((300, 12))
        for row in w:
            row[rng.choice(12, size=influences, replace=False)] = rng.random(influences) + 0.05
        arrays["weights"] = w / w.sum(axis=1, keepdims=True)
    return model_from_arrays(arrays, source="random", name=f"random{influences}")


def _frames(model, n_frames: int, seed: int = 0, scale: float = 0.6):
    rng = np.random.default_rng(seed)
    pose = random_pose(model.num_joints, (n_frames,), scale=scale, seed=seed)
    transl = rng.normal(scale=0.2, size=(n_frames, 3))
    times = 0.25 + np.cumsum(rng.uniform(0.02, 0.1, size=n_frames))
    betas = rng.normal(size=min(3, model.num_betas))
    return pose, transl, times, betas


def _check_against_forward(model, tmp_path, n_frames=6, seed=0, every=1, manual=False,
                           **options):
    pose, transl, times, betas = _frames(model, n_frames, seed)
    data = skinned_gltf(model, betas=betas, rotations=rotvec_to_matrix(pose), transl=transl,
                        times=times, **options)
    path = tmp_path / "anim.glb"
    path.write_bytes(data)
    (report,) = assert_valid(path)
    assert report["numWarnings"] == 0, report["messages"][:5]
    picked = np.arange(0, n_frames, every)
    times32 = np.float32(times[picked])
    got = evaluate(path, times32, tmp_path / "anim.f32", manual=manual)
    reference = model if options.get("correctives", True) else _without_correctives(model)
    want = reference.forward(pose[picked], betas, transl[picked]).vertices
    error = np.abs(got - want).max()
    assert error < TOLERANCE, error
    doc, payload = parse_glb(data)
    _assert_morph_weights_bounded(doc, payload)
    return doc, payload


def _assert_morph_weights_bounded(doc, payload):
    """Every morph weight in the file, default and animated, lies in [0, 1]."""
    weights = list(doc["meshes"][0].get("weights", []))
    for channel in doc.get("animations", [{}])[0].get("channels", []):
        if channel["target"]["path"] == "weights":
            sampler = doc["animations"][0]["samplers"][channel["sampler"]]
            weights += accessor_array(doc, payload, sampler["output"]).tolist()
    assert all(0 <= w <= 1 for w in weights)


def _without_correctives(model):
    from posecli.readers import model_to_arrays

    arrays = model_to_arrays(model)
    arrays["posedirs"] = np.zeros((model.num_vertices, 3, 0))
    return model_from_arrays(arrays, source="test", name=model.name)


def test_tiny_with_correctives_per_frame_targets(tmp_path):
    doc, _ = _check_against_forward(load_model("tiny"), tmp_path, n_frames=6)
    names = doc["meshes"][0]["extras"]["targetNames"]
    assert 0 < len(names) <= 6 and names[0].startswith("corrective_frame_")


def test_tiny_with_correctives_per_coefficient_targets(tmp_path):
    # More frames than used coefficients: one target per coefficient and a bias target.
    doc, _ = _check_against_forward(load_model("tiny"), tmp_path, n_frames=80, every=13)
    names = doc["meshes"][0]["extras"]["targetNames"]
    assert names[-1] == "corrective_bias" and "left_knee_yy" in names and len(names) < 80


def test_three_path_and_manual_path_agree(tmp_path):
    # evaluate.mjs sums the skinning itself for more than four influences; check that sum
    # against three.js's own on a model with four.
    _check_against_forward(_model(influences=4), tmp_path, manual=True)


@pytest.mark.parametrize("influences", [1, 3, 4, 5, 9])
def test_random_models_without_correctives(tmp_path, influences):
    doc, _ = _check_against_forward(_model(influences, correctives=False), tmp_path)
    attributes = doc["meshes"][0]["primitives"][0]["attributes"]
    sets = -(-influences // 4)
    assert {f"JOINTS_{s}" for s in range(sets)} <= set(attributes)
    assert f"JOINTS_{sets}" not in attributes and "targets" not in doc["meshes"][0]["primitives"][0]


def test_more_than_four_influences_with_correctives(tmp_path):
    _check_against_forward(_model(influences=7, seed=4), tmp_path, n_frames=4)


def test_correctives_none_leaves_them_out(tmp_path):
    doc, _ = _check_against_forward(load_model("tiny"), tmp_path, correctives=False)
    assert "targets" not in doc["meshes"][0]["primitives"][0]
    assert all(c["target"]["path"] != "weights" for c in doc["animations"][0]["channels"])


def test_single_pose_is_posed_rig_without_animation(tmp_path):
    model = load_model("tiny")
    pose, transl, _, betas = _frames(model, 1, seed=5)
    data = skinned_gltf(model, betas=betas, rotations=pose, transl=transl[0], times=[0.0])
    (tmp_path / "one.glb").write_bytes(data)
    assert_valid(tmp_path / "one.glb")
    doc, _ = parse_glb(data)
    assert "animations" not in doc and doc["meshes"][0]["weights"] == [1.0]
    got = evaluate(tmp_path / "one.glb", [0.0], tmp_path / "one.f32")
    want = model.forward(pose, betas, transl).vertices
    assert np.abs(got - want).max() < TOLERANCE


def test_rig_structure(tmp_path):
    model = _model(influences=6, seed=2)
    pose, transl, times, betas = _frames(model, 5, seed=2)
    data = skinned_gltf(model, betas=betas, rotations=pose, transl=transl, times=times)
    doc, payload = parse_glb(data)
    _, rest_joints = model.shape(betas)
    nodes, (skin,) = doc["nodes"], doc["skins"]
    assert skin["joints"] == list(range(model.num_joints))
    # Rest world transform of every joint node, walking up the parents: pure translations.
    parent_of = {c: p for p, n in enumerate(nodes) for c in n.get("children", [])}
    assert [parent_of.get(j, -1) for j in range(model.num_joints)] == model.parents.tolist()
    ibm = accessor_array(doc, payload, skin["inverseBindMatrices"]).reshape(-1, 4, 4)
    for j in range(model.num_joints):
        assert "rotation" not in nodes[j]
        world, k = np.zeros(3), j
        while k >= 0:
            world += nodes[k]["translation"]
            k = parent_of.get(k, -1)
        np.testing.assert_allclose(world, rest_joints[j], atol=1e-6)
        # Column-major storage: the matrix is the transpose of what is read row by row.
        np.testing.assert_allclose(ibm[j].T, np.block([[np.eye(3), -world[:, None]],
                                                       [np.zeros((1, 3)), 1]]), atol=1e-6)
    attributes = doc["meshes"][0]["primitives"][0]["attributes"]
    total = sum(accessor_array(doc, payload, attributes[f"WEIGHTS_{s}"]).astype(np.float64)
                for s in range(2))
    np.testing.assert_allclose(total.sum(axis=1), 1, atol=1e-7)
    root = int(model.levels[0][0])
    (translation,) = [c for c in doc["animations"][0]["channels"]
                      if c["target"]["path"] == "translation"]
    assert translation["target"]["node"] == root
    sampler = doc["animations"][0]["samplers"][translation["sampler"]]
    np.testing.assert_allclose(accessor_array(doc, payload, sampler["output"]),
                               rest_joints[root] + transl, atol=1e-6)
    assert doc["scenes"][0]["nodes"] == [model.num_joints, root]


def test_gltf_with_bin_validates(tmp_path):
    model = load_model("tiny")
    pose, transl, times, betas = _frames(model, 3)
    files = skinned_gltf(model, betas=betas, rotations=pose, transl=transl, times=times,
                         binary=False, name="walk")
    assert list(files) == ["walk.gltf", "walk.bin"]
    for file_name, data in files.items():
        (tmp_path / file_name).write_bytes(data)
    assert json.loads(files["walk.gltf"])["buffers"][0]["uri"] == "walk.bin"
    assert_valid(tmp_path / "walk.gltf")


@pytest.mark.parametrize("n_frames", [1, 3, 40])
def test_corrective_targets_reproduce_offsets_with_bounded_weights(n_frames):
    rng = np.random.default_rng(n_frames)
    dirs = rng.normal(size=(20, 3, 18))
    dirs[:, :, [2, 7]] = 0  # unused columns
    feats = rng.uniform(-2, 2, size=(n_frames, 18))
    feats[:, 5] = 0  # a coefficient the animation never moves
    feats[:, 9] = np.abs(feats[:, 9])  # one that never goes negative
    targets, weights, rest, names = corrective_targets(dirs, feats, tuple(map(str, range(18))))
    assert len(names) == len(targets) == weights.shape[1] == len(rest)
    assert len(targets) == min(n_frames, 16)
    assert weights.min() >= 0 and weights.max() <= 1 and rest.min() >= 0 and rest.max() <= 1
    for t in range(n_frames):
        want = sum(dirs[:, :, p] * feats[t, p] for p in range(18))
        np.testing.assert_allclose(np.tensordot(weights[t], targets, axes=1), want, atol=1e-12)
    np.testing.assert_allclose(np.tensordot(rest, targets, axes=1), 0, atol=1e-12)


def test_corrective_targets_when_nothing_moves():
    targets, weights, rest, names = corrective_targets(np.ones((4, 3, 9)), np.zeros((3, 9)),
                                                       tuple("abcdefghi"))
    assert targets.shape == (0, 4, 3) and weights.shape == (3, 0) and names == []


@pytest.mark.parametrize("n_joints, k", [(3, 1), (3, 3), (10, 4), (10, 6), (300, 9)])
def test_joint_influences(n_joints, k):
    rng = np.random.default_rng(k)
    w = np.zeros((500, n_joints))
    for row in w:
        row[rng.choice(n_joints, size=k, replace=False)] = rng.random(k) ** 4 + 1e-6
    w /= w.sum(axis=1, keepdims=True)
    joints, weights = joint_influences(w)
    assert joints.shape == weights.shape == (500, 4 * -(-k // 4))
    assert joints.dtype == (np.uint8 if n_joints <= 256 else np.uint16)
    assert np.all(joints[weights == 0] == 0)
    assert np.all(np.diff(weights[:, 1:], axis=1) <= 0)  # strongest first after the fix-up
    sums = weights.astype(np.float64).sum(axis=1)
    assert np.abs(sums - 1).max() <= 6e-8
    back = np.zeros_like(w)
    for v in range(500):  # plain scatter back, slot by slot
        for s in range(joints.shape[1]):
            back[v, joints[v, s]] += weights[v, s]
    np.testing.assert_allclose(back, w, atol=1e-7)


_T = [0.0, 0.1, 0.2]
_R = np.broadcast_to(np.eye(3), (3, 24, 3, 3))


@pytest.mark.parametrize("options, message", [
    ({"times": None}, "times: expected"),
    ({"times": [0.0, 0.1]}, "expected 2 frames"),
    ({"times": [0.0, 0.2, 0.1]}, "strictly increasing"),
    ({"times": [-0.1, 0.0, 0.1]}, "non-negative"),
    ({"times": [0.0, 1.0, 1.0 + 1e-9]}, "as float32"),
    ({"rotations": _R * 1.1}, "non-rotation at frame 0, joint pelvis"),
    ({"rotations": _R * np.array([1, 1, -1])}, "non-rotation"),
    ({"rotations": np.zeros((3, 24, 4))}, "rotations|pose"),
    ({"rotations": np.full((3, 24, 3), np.nan)}, "finite"),
    ({"transl": np.zeros((3, 2))}, "transl: expected"),
    ({"transl": np.zeros((2, 3))}, "transl: expected 3 frames"),
    ({"binary": False, "name": "a/b"}, "file stem"),
    ({"betas": np.zeros(9)}, "betas"),
])
def test_bad_inputs(options, message):
    kwargs = {"rotations": _R, "times": _T, **options}
    with pytest.raises(PosecliError, match=message):
        skinned_gltf(load_model("tiny"), **kwargs)
