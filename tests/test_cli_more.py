"""CLI features built on the family readers and IK: keypoints, up axis, convert, info, IK specs
and --save-spec."""

import json
from pathlib import Path

import numpy as np
import pytest
import yaml

import posecli
from posecli.cli.app import cli
from posecli.kernels.axes import up_axis_convert

from smpl_files import family_arrays, write_npz, write_pkl


@pytest.fixture(scope="module")
def smpl_pkl(tmp_path_factory):
    folder = tmp_path_factory.mktemp("smpl")
    return write_pkl(folder / "SMPL_NEUTRAL.pkl", family_arrays("smpl", num_betas=10))


@pytest.fixture(scope="module")
def smplx_npz(tmp_path_factory):
    folder = tmp_path_factory.mktemp("smplx")
    return write_npz(folder / "SMPLX_NEUTRAL.npz", family_arrays("smplx", num_betas=400))


def test_keypoints_smplx_for_smpl(runner, tmp_path, smpl_pkl):
    spec = tmp_path / "p.yaml"
    spec.write_text("pose: {left_elbow: [0, 0, 1]}")
    out = tmp_path / "k.json"
    result = runner.invoke(cli, ["pose", str(smpl_pkl), str(spec), "-o", str(tmp_path / "m.ply"),
                                 "--joints", str(out), "--keypoints", "smplx"])
    assert result.exit_code == 0, result.output
    points = json.loads(out.read_text())["points"]
    assert len(points) == 45 and list(points)[24] == "nose"
    model = posecli.load_model(smpl_pkl)
    pose = np.zeros((24, 3))
    pose[model.joint_names.index("left_elbow")] = [0, 0, 1]
    verts = model.forward(pose=pose).vertices
    np.testing.assert_allclose(points["nose"], verts[332], atol=1e-6)


def test_keypoints_need_a_family_mesh(runner, tmp_path):
    spec = tmp_path / "p.yaml"
    spec.write_text("{}")
    result = runner.invoke(cli, ["pose", "tiny", str(spec), "-o", str(tmp_path / "m.ply"),
                                 "--joints", str(tmp_path / "k.json"), "--keypoints", "smplx"])
    assert result.exit_code == 1 and result.stderr.startswith("posecli: error: ")
    assert "SMPL" in result.stderr and not (tmp_path / "m.ply").exists()


def test_up_z(runner, tmp_path):
    import trimesh

    spec = tmp_path / "p.yaml"
    spec.write_text("pose: {left_knee: [1, 0, 0]}")
    ys, zs = tmp_path / "y.ply", tmp_path / "z.ply"
    for path, up in ((ys, "y"), (zs, "z")):
        result = runner.invoke(cli, ["pose", "tiny", str(spec), "-o", str(path), "--up", up])
        assert result.exit_code == 0, result.output
    y = trimesh.load(ys, process=False).vertices
    z = trimesh.load(zs, process=False).vertices
    np.testing.assert_allclose(z, up_axis_convert(y, "z"), atol=1e-7)
    np.testing.assert_allclose(z[:, 2], y[:, 1], atol=1e-7)  # up is now +Z
    result = runner.invoke(cli, ["pose", "tiny", str(spec), "-o", str(tmp_path / "a.glb"),
                                 "--up", "z"])
    assert result.exit_code == 2


def test_convert_and_info(runner, tmp_path, smpl_pkl, smplx_npz):
    out = tmp_path / "smpl.npz"
    result = runner.invoke(cli, ["convert", str(smpl_pkl), str(out)])
    assert result.exit_code == 0, result.output
    a, b = posecli.load_model(smpl_pkl), posecli.load_model(out)
    for key in ("v_template", "weights", "J_regressor", "shapedirs", "posedirs"):
        np.testing.assert_array_equal(getattr(a, key), getattr(b, key))
    facts = json.loads(runner.invoke(cli, ["info", str(smplx_npz), "--json"]).output)
    assert facts["joints"] == 55 and facts["family"] == "smplx"
    text = runner.invoke(cli, ["info", str(smplx_npz)]).output
    assert "flat_hand_mean" in text and "expression" in text
    bad = runner.invoke(cli, ["convert", str(smpl_pkl), str(tmp_path / "x.obj")])
    assert bad.exit_code == 1 and "expected an output path ending in .npz" in bad.stderr


def test_family_spec_keys(runner, tmp_path, smplx_npz):
    spec = tmp_path / "p.yaml"
    spec.write_text("betas: [0.5]\nexpression: [1.0, -0.5]\nleft_hand_pca: [0.3, 0.2]\n"
                    "flat_hand_mean: true\npose: {jaw: [0.2, 0, 0]}\n")
    out = tmp_path / "m.ply"
    result = runner.invoke(cli, ["pose", str(smplx_npz), str(spec), "-o", str(out)])
    assert result.exit_code == 0, result.output
    from posecli.model.families import resolve_family_inputs

    model = posecli.load_model(smplx_npz)
    pose = np.zeros((55, 3))
    pose[model.joint_names.index("jaw")] = [0.2, 0, 0]
    aa, betas = resolve_family_inputs(model, pose=pose, betas=[0.5], expression=[1.0, -0.5],
                                      left_hand_pca=[0.3, 0.2], flat_hand_mean=True)
    import trimesh

    got = trimesh.load(out, process=False).vertices
    np.testing.assert_allclose(got, model.forward(pose=aa, betas=betas).vertices, atol=1e-6)
    spec.write_text("expression: [1, 2, 3]\n")
    bad = runner.invoke(cli, ["pose", "tiny", str(spec), "-o", str(out)])
    assert bad.exit_code == 1 and "expression" in bad.stderr and str(spec) in bad.stderr


IK_SPEC = """\
degrees: true
pose: {left_elbow: [0, -30, 0]}
ik:
  solver: lm
  targets:
    left_wrist: [0.45, 1.25, 0.2]
    right_ankle: {position: [-0.12, 0.1, 0.05], weight: 2.0}
  fixed: [pelvis]
  tolerance: 1.0e-4
"""


def test_ik_pose_and_save_spec_reproduce_exactly(runner, tmp_path):
    spec = tmp_path / "ik.yaml"
    spec.write_text(IK_SPEC)
    solved = tmp_path / "solved.yaml"
    first, second = tmp_path / "a.ply", tmp_path / "b.ply"
    result = runner.invoke(cli, ["pose", "tiny", str(spec), "-o", str(first), "--save-spec",
                                 str(solved), "--joints", str(tmp_path / "j.json")])
    assert result.exit_code == 0, result.output
    assert "ik: lm, 2 targets" in result.stderr and "left_wrist" in result.stderr
    doc = yaml.safe_load(solved.read_text())
    assert "ik" not in doc and len(doc["pose"]) == 24
    again = runner.invoke(cli, ["pose", "tiny", str(solved), "-o", str(second)])
    assert again.exit_code == 0, again.output
    assert first.read_bytes() == second.read_bytes()
    joints = json.loads((tmp_path / "j.json").read_text())["points"]
    np.testing.assert_allclose(joints["left_wrist"], [0.45, 1.25, 0.2], atol=2e-4)


def test_ik_unreachable_is_reported_not_raised(runner, tmp_path):
    spec = tmp_path / "ik.yaml"
    spec.write_text("ik: {targets: {left_wrist: [3.0, 1.4, 0.0]}}\n")
    result = runner.invoke(cli, ["pose", "tiny", str(spec), "-o", str(tmp_path / "a.obj")])
    assert result.exit_code == 0, result.output
    assert "not reached" in result.stderr


def test_ik_keyframes_warm_started(runner, tmp_path):
    spec = tmp_path / "ik.yaml"
    spec.write_text("fps: 2\nkeyframes:\n"
                    "  - {time: 0, ik: {targets: {left_wrist: [0.5, 1.3, 0.2]}}}\n"
                    "  - {time: 1, ik: {targets: {left_wrist: [0.4, 1.5, 0.3]}}}\n")
    solved = tmp_path / "solved.yaml"
    result = runner.invoke(cli, ["pose", "tiny", str(spec), "-o", str(tmp_path / "f{frame}.obj"),
                                 "--save-spec", str(solved), "--joints",
                                 str(tmp_path / "j{frame}.json")])
    assert result.exit_code == 0, result.output
    assert "ik keyframe 0" in result.stderr and "ik keyframe 1" in result.stderr
    last = json.loads((tmp_path / "j2.json").read_text())["points"]["left_wrist"]
    np.testing.assert_allclose(last, [0.4, 1.5, 0.3], atol=2e-4)
    doc = yaml.safe_load(solved.read_text())
    assert all("ik" not in k for k in doc["keyframes"])


def test_ik_bad_target_names_file_and_key(runner, tmp_path):
    spec = tmp_path / "ik.yaml"
    spec.write_text("ik: {targets: {left_wristt: [0, 1, 0]}}\n")
    result = runner.invoke(cli, ["pose", "tiny", str(spec), "-o", str(tmp_path / "a.obj")])
    assert result.exit_code == 1
    assert result.stderr.startswith(f"posecli: error: {spec}: ik.targets.left_wristt")
    assert "left_wrist" in result.stderr



@pytest.mark.parametrize("rig", ["walk.glb", "walk.usda"])
def test_joints_beside_a_rig_output(runner, tmp_path, rig):
    """--joints with an animated rig output writes the points it writes beside frame files."""
    if rig.endswith(".usda"):
        pytest.importorskip("pxr")
    walk = str(Path(__file__).resolve().parents[1] / "configs" / "walk.yaml")
    for out, points in ((rig, "a.json"), ("f_{frame}.ply", "b.json")):
        done = runner.invoke(cli, ["pose", "tiny", walk, "-o", str(tmp_path / out), "--joints",
                                   str(tmp_path / points), "--keypoints", "h36m17"])
        assert done.exit_code == 0, done.output
    a = json.loads((tmp_path / "a.json").read_text())
    assert a == json.loads((tmp_path / "b.json").read_text())
    assert len(a["names"]) == 17 and len(a["frames"]) == 61
