"""posecli against the real smplx package, in every run: smplx's outputs on seeded synthetic
models of each family are stored in tests/data/smplx_golden.npz (written by
tools/make_smplx_golden.py with torch and smplx installed); here posecli poses the same models
with the same inputs."""

from __future__ import annotations

import numpy as np
import pytest

from posecli import load_model
from posecli.model.families import family_keypoints, resolve_family_inputs

import golden_cases as gc

TOL = 1e-5  # float32 on both sides


@pytest.fixture(scope="module")
def golden():
    with np.load(gc.GOLDEN) as data:
        return {k: data[k] for k in data}


def _posecli_inputs(name: str, x: dict) -> dict:
    family = gc.CASES[name][0]
    zeros = np.zeros((gc.BATCH, 90), np.float32)
    if family == "smpl":
        return {"pose_vector": np.concatenate([x["global_orient"], x["body_pose"]], 1),
                "betas": x["betas"]}
    if family == "smplh":
        pose = np.concatenate([x["global_orient"], x["body_pose"], zeros], 1)
        return {"pose": pose.reshape(gc.BATCH, 52, 3), "betas": x["betas"],
                "left_hand_pca": x["left_hand_pose"], "right_hand_pca": x["right_hand_pose"]}
    if family == "smplx":
        pose = np.concatenate([x["global_orient"], x["body_pose"], x["jaw_pose"],
                               x["leye_pose"], x["reye_pose"], zeros], 1)
        return {"pose": pose.reshape(gc.BATCH, 55, 3), "betas": x["betas"],
                "expression": x["expression"], "left_hand_pca": x["left_hand_pose"],
                "right_hand_pca": x["right_hand_pose"]}
    return {"pose_vector": np.concatenate([x["global_orient"], x["hand_pose"]], 1),
            "betas": x["betas"]}


@pytest.mark.parametrize("name", list(gc.CASES))
def test_matches_the_smplx_package(golden, tmp_path, name):
    path, raw = gc.model_file(name, tmp_path)
    assert gc.fingerprint(raw) == str(golden[f"{name}/fingerprint"]), (
        "the synthetic model changed: rerun tools/make_smplx_golden.py with smplx installed")
    x = gc.inputs(name)
    model = load_model(path)
    pose, betas = resolve_family_inputs(model, **_posecli_inputs(name, x))
    out = model.forward(pose=pose, betas=betas, transl=x["transl"])
    vertices = out.vertices[:, ::gc.VERTEX_STEP]
    err = float(np.abs(vertices - golden[f"{name}/vertices"]).max())
    assert err < TOL, f"{name} vertices: max error {err:.3g} m"
    if gc.CASES[name][0] == "mano":
        points = out.joints  # smplx's MANO returns the 16 joints only
    else:
        _, points = family_keypoints(model, out.vertices, out.joints)
    expected = golden[f"{name}/joints"]
    assert points.shape == expected.shape
    err = float(np.abs(points - expected).max())
    assert err < TOL, f"{name} joints and keypoints: max error {err:.3g} m"
