"""USD out: usd-core's own UsdSkel evaluation (skinning and blend shapes) reproducing posecli's
frames, the rig's structure, usd-core's validators, .usdz packages, the CLI, Blender's USD
importer, and the one line without usd-core."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from posecli import PosecliError, load_model
from posecli.cli import cli
from posecli.kernels.rotations import rotvec_to_matrix
from posecli.model.synthetic import random_model_arrays, random_pose
from posecli.readers import model_from_arrays, model_to_arrays

ROOT = Path(__file__).resolve().parents[1]
TOLERANCE = 1e-5  # metres, UsdSkel's evaluation against BodyModel.forward at the frame times
# Posed bodies stay within about 2 m of the origin: float32 points carry them to ~2e-7 m.


@pytest.fixture
def usd():
    return pytest.importorskip("pxr")


def _smpl_like(correctives: bool = True, seed: int = 0, joints: int = 24):
    """An SMPL-family random model (SMPL's tree for 24 joints, else a shuffled one)."""
    arrays = random_model_arrays(400, joints, 5, pose_correctives=correctives, seed=seed)
    return model_from_arrays(arrays, source="random", name=f"random{joints}")


def _without_correctives(model):
    arrays = model_to_arrays(model)
    arrays["posedirs"] = np.zeros((model.num_vertices, 3, 0))
    return model_from_arrays(arrays, source="test", name=model.name)


def _frames(model, n_frames: int, seed: int = 0, fps: float = 30.0):
    rng = np.random.default_rng(seed)
    pose = random_pose(model.num_joints, (n_frames,), scale=0.5, seed=seed)
    transl = rng.normal(scale=0.2, size=(n_frames, 3))
    betas = rng.normal(size=min(3, model.num_betas)) * 0.5
    return pose, transl, np.arange(n_frames) / fps + 0.5, betas


def _to_z_up(points):
    """(x, y, z) -> (x, -z, y), written out here rather than taken from posecli."""
    return np.stack([points[..., 0], -points[..., 2], points[..., 1]], axis=-1)


def _evaluate(path, codes):
    """usd-core's UsdSkel evaluation of the one skinned mesh: blend shapes applied with
    UsdSkel.BlendShapeQuery, then UsdSkel.SkinningQuery.ComputeSkinnedPoints -> (T, V, 3)."""
    from pxr import Usd, UsdGeom, UsdSkel

    stage = Usd.Stage.Open(str(path))
    cache = UsdSkel.Cache()
    root = UsdSkel.Root(stage.GetDefaultPrim())
    assert root, "the default prim is a SkelRoot"
    cache.Populate(root, Usd.PrimDefaultPredicate)
    (binding,) = cache.ComputeSkelBindings(root, Usd.PrimDefaultPredicate)
    skel_query = cache.GetSkelQuery(binding.GetSkeleton())
    (query,) = binding.GetSkinningTargets()
    mesh = UsdGeom.Mesh(query.GetPrim())
    out = []
    for code in codes:
        time = Usd.TimeCode(float(code))
        points = mesh.GetPointsAttr().Get(time)
        if query.HasBlendShapes():
            shapes = UsdSkel.BlendShapeQuery(UsdSkel.BindingAPI(query.GetPrim()))
            weights = query.GetBlendShapeMapper().Remap(
                skel_query.GetAnimQuery().ComputeBlendShapeWeights(time))
            sub, shape_index, sub_index = shapes.ComputeSubShapeWeights(weights)
            assert shapes.ComputeDeformedPoints(
                sub, shape_index, sub_index, shapes.ComputeBlendShapePointIndices(),
                shapes.ComputeSubShapePointOffsets(), points)
        transforms = skel_query.ComputeSkinningTransforms(time)
        assert query.ComputeSkinnedPoints(transforms, points, time)
        out.append(np.array(points, dtype=np.float64))
    return np.array(out)


def _validation_errors(path):
    """What usd-core's checks (usdchecker's) report on the file: the validation framework of
    recent releases, else the ComplianceChecker of older ones."""
    from pxr import Usd, UsdUtils

    try:
        from pxr import UsdValidation
    except ImportError:
        checker = UsdUtils.ComplianceChecker(arkit=False, skipARKitRootLayerCheck=False)
        checker.CheckCompliance(str(path))
        return checker.GetErrors() + checker.GetFailedChecks()
    validators = UsdValidation.ValidationRegistry().GetOrLoadAllValidators()
    errors = UsdValidation.ValidationContext(validators).Validate(Usd.Stage.Open(str(path)))
    return [e.GetMessage() for e in errors]


def _write(tmp_path, model, n_frames=5, seed=0, fmt="usda", fps=30.0, **options):
    from posecli.writers.usd import skinned_usd

    pose, transl, times, betas = _frames(model, n_frames, seed, fps)
    data = skinned_usd(model, fmt=fmt, betas=betas, rotations=rotvec_to_matrix(pose),
                       transl=transl, times=times, fps=fps, **options)
    path = tmp_path / f"rig.{fmt}"
    path.write_bytes(data)
    return path, (pose, transl, times, betas)


def _check_against_forward(tmp_path, model, n_frames=5, seed=0, fmt="usda", up="y",
                           skinning="lbs", correctives=True, fps=30.0):
    path, (pose, transl, times, betas) = _write(
        tmp_path, model, n_frames, seed, fmt, fps, up=up, skinning=skinning,
        correctives=correctives)
    got = _evaluate(path, times * fps if n_frames > 1 else [0.0])
    reference = model if correctives else _without_correctives(model)
    want = reference.astype(np.float64).forward(pose, betas, transl, skinning=skinning).vertices
    want = _to_z_up(want) if up == "z" else want
    error = np.abs(got - want).max()
    assert error < TOLERANCE, error
    assert _validation_errors(path) == []
    return path


# usd-core's evaluation against posecli's frames --------------------------------------------
def test_makehuman_lbs(usd, tmp_path):
    _check_against_forward(tmp_path, load_model("makehuman"), n_frames=4)


@pytest.mark.parametrize("n_frames", [4, 300])  # a target per frame; a target per coefficient
def test_smpl_family_with_correctives(usd, tmp_path, n_frames):
    path = _check_against_forward(tmp_path, _smpl_like(), n_frames=n_frames)
    from pxr import Usd, UsdSkel

    stage = Usd.Stage.Open(str(path))
    anim = UsdSkel.Animation(stage.GetPrimAtPath("/body/Skeleton/Animation"))
    shapes = anim.GetBlendShapesAttr().Get()
    assert len(shapes) > 0
    assert len(anim.GetBlendShapeWeightsAttr().GetTimeSamples()) == n_frames


@pytest.mark.parametrize("fmt, up", [("usdc", "z"), ("usdz", "y"), ("usda", "z")])
def test_formats_and_up_axes(usd, tmp_path, fmt, up):
    _check_against_forward(tmp_path, _smpl_like(seed=3), n_frames=3, fmt=fmt, up=up)


def test_unsorted_tree_and_many_influences(usd, tmp_path):
    model = _smpl_like(joints=12, seed=5)  # a shuffled tree: parents after some children
    assert np.any(model.parents > np.arange(model.num_joints))
    arrays = model_to_arrays(model)
    rng = np.random.default_rng(1)
    w = rng.random((model.num_vertices, 12)) * (rng.random((model.num_vertices, 12)) < 0.6)
    w[:, 0] += 0.01
    arrays["weights"] = w / w.sum(axis=1, keepdims=True)
    _check_against_forward(tmp_path, model_from_arrays(arrays, source="t", name="dense"))


@pytest.mark.parametrize("skinning", ["dqs", "cor"])
def test_other_skinning_methods_ride_on_blend_shapes(usd, tmp_path, skinning):
    _check_against_forward(tmp_path, _smpl_like(seed=2), n_frames=3, skinning=skinning)


def test_correctives_none_leaves_them_out(usd, tmp_path):
    path = _check_against_forward(tmp_path, _smpl_like(), n_frames=3, correctives=False)
    assert b"BlendShape" not in path.read_bytes()


def test_single_pose_has_no_time_samples(usd, tmp_path):
    path = _check_against_forward(tmp_path, _smpl_like(), n_frames=1)
    from pxr import Usd, UsdSkel

    stage = Usd.Stage.Open(str(path))
    anim = UsdSkel.Animation(stage.GetPrimAtPath("/body/Skeleton/Animation"))
    assert anim.GetRotationsAttr().GetTimeSamples() == []
    assert anim.GetBlendShapeWeightsAttr().GetTimeSamples() == []


# Structure ----------------------------------------------------------------------------------
def test_rig_structure(usd, tmp_path):
    from pxr import Gf, Usd, UsdGeom, UsdSkel

    model = _smpl_like(joints=12, seed=5)
    path, (_, _, times, betas) = _write(tmp_path, model, n_frames=4, fps=24.0, up="z")
    stage = Usd.Stage.Open(str(path))
    assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    assert UsdGeom.GetStageUpAxis(stage) == "Z"
    assert stage.GetTimeCodesPerSecond() == 24.0
    assert stage.GetStartTimeCode() == pytest.approx(times[0] * 24)
    assert stage.GetEndTimeCode() == pytest.approx(times[-1] * 24)
    skel = UsdSkel.Skeleton(stage.GetPrimAtPath("/body/Skeleton"))
    joints = list(skel.GetJointsAttr().Get())
    assert UsdSkel.Topology(joints).Validate()[0]  # parents before children
    # Each joint's path is its chain of ancestors' names, root first.
    names = list(skel.GetJointNamesAttr().Get())
    for path_token, name in zip(joints, names, strict=True):
        j = model.joint_names.index(name)
        chain = []
        while j >= 0:
            chain.append(model.joint_names[j])
            j = int(model.parents[j])
        assert path_token == "/".join(reversed(chain))
    # bindTransforms: world rest transforms, the Z-up turn and the shaped joints.
    _, rest_joints = model.shape(betas)
    turn = Gf.Matrix4d(1, 0, 0, 0, 0, 0, 1, 0, 0, -1, 0, 0, 0, 0, 0, 1)  # (x, y, z) -> (x, -z, y)
    for matrix, name in zip(skel.GetBindTransformsAttr().Get(), names, strict=True):
        want = _to_z_up(np.asarray(rest_joints[model.joint_names.index(name)], dtype=float))
        assert np.allclose(np.array(matrix)[3, :3], want, atol=1e-12)
        assert np.allclose(np.array(matrix)[:3, :3], np.array(turn)[:3, :3])
    # restTransforms compose down the tree to the bindTransforms.
    world = {}
    for token, local in zip(joints, skel.GetRestTransformsAttr().Get(), strict=True):
        parent = token.rsplit("/", 1)[0] if "/" in token else None
        world[token] = local * world[parent] if parent else local  # row vectors
    for token, bind in zip(joints, skel.GetBindTransformsAttr().Get(), strict=True):
        assert np.allclose(np.array(world[token]), np.array(bind), atol=1e-12)
    mesh = stage.GetPrimAtPath("/body/Body")
    binding = UsdSkel.BindingAPI(mesh)
    indices = binding.GetJointIndicesPrimvar()
    assert indices.GetInterpolation() == "vertex"
    assert indices.GetElementSize() == int(np.count_nonzero(model.weights, axis=1).max())
    assert binding.GetGeomBindTransformAttr().Get() == Gf.Matrix4d(1)
    assert binding.GetSkeletonRel().GetTargets() == [skel.GetPath()]
    anim = UsdSkel.Animation(stage.GetPrimAtPath("/body/Skeleton/Animation"))
    assert UsdSkel.BindingAPI(skel.GetPrim()).GetAnimationSourceRel().GetTargets() == [
        anim.GetPath()]
    assert [c / 24 for c in anim.GetRotationsAttr().GetTimeSamples()] == pytest.approx(times)
    assert list(anim.GetScalesAttr().Get()) == [Gf.Vec3h(1, 1, 1)] * model.num_joints
    assert list(anim.GetJointsAttr().Get()) == joints
    assert len(UsdGeom.Mesh(mesh).GetNormalsAttr().Get()) == model.num_vertices
    # Every influence is kept: the weights read back equal the model's.
    w = np.zeros((model.num_vertices, model.num_joints))
    k = indices.GetElementSize()
    idx = np.array(indices.Get()).reshape(-1, k)
    wts = np.array(binding.GetJointWeightsPrimvar().Get()).reshape(-1, k)
    by_name = [model.joint_names.index(n) for n in names]
    np.add.at(w, (np.arange(model.num_vertices)[:, None], np.array(by_name)[idx]), wts)
    assert np.abs(w - model.weights).max() < 1e-6


def test_validators_catch_a_broken_file(usd, tmp_path):
    """The check the other tests rely on does fail: a skinned mesh without its SkelBindingAPI,
    on a stage without metersPerUnit."""
    path, _ = _write(tmp_path, _smpl_like(), n_frames=2)
    text = path.read_text()
    broken = text.replace("    metersPerUnit = 1\n", "").replace(
        'prepend apiSchemas = ["SkelBindingAPI"]', "")
    assert broken != text
    bad = tmp_path / "broken.usda"
    bad.write_text(broken)
    assert _validation_errors(bad)


def test_usdz_packs_one_crate_file(usd, tmp_path):
    path, _ = _write(tmp_path, _smpl_like(), n_frames=2, fmt="usdz")
    with zipfile.ZipFile(path) as archive:
        (info,) = archive.infolist()
        assert info.filename.endswith(".usdc")
        assert info.compress_type == zipfile.ZIP_STORED  # usdz: stored, 64-byte aligned
        assert archive.read(info.filename)[:8] == b"PXR-USDC"


def test_joint_names_become_valid_distinct_prim_names(usd, tmp_path):
    arrays = random_model_arrays(100, 5, 2, seed=4)
    arrays["joint_names"] = np.array(["root", "left hip", "left-hip", "1st", "root"])
    with pytest.raises(PosecliError):  # posecli itself refuses repeated names
        model_from_arrays(arrays, source="t", name="odd")
    arrays["joint_names"] = np.array(["root", "left hip", "left-hip", "1st", "Root"])
    model = model_from_arrays(arrays, source="t", name="odd")
    _check_against_forward(tmp_path, model, n_frames=2)


_T = [0.0, 0.1, 0.2]
_R = np.broadcast_to(np.eye(3), (3, 24, 3, 3))


@pytest.mark.parametrize("options, message", [
    ({"fmt": "usdx"}, "expected one of usda, usdc, usdz, found 'usdx'"),
    ({"fps": 0.0}, "fps: expected a positive frame rate"),
    ({"fps": float("nan")}, "fps: expected a positive frame rate"),
    ({"up": "x"}, "up: expected 'y' or 'z', found 'x'"),
    ({"times": [0.0, 0.2, 0.1]}, "strictly increasing"),
    ({"rotations": _R * 1.1}, "non-rotation at frame 0, joint pelvis"),
    ({"transl": np.zeros((2, 3))}, "transl: expected 3 frames"),
    ({"skinning": "xyz"}, "skinning"),
])
def test_bad_inputs(usd, options, message):
    from posecli.writers.usd import skinned_usd

    kwargs = {"rotations": _R, "times": _T, **options}
    with pytest.raises(PosecliError, match=message.replace("(", r"\(").replace(")", r"\)")):
        skinned_usd(load_model("tiny"), **kwargs)


# CLI ----------------------------------------------------------------------------------------
def test_cli_walk(usd, tmp_path):
    from pxr import Usd

    out = tmp_path / "walk.usda"
    result = CliRunner().invoke(cli, ["pose", "tiny", str(ROOT / "configs/walk.yaml"),
                                      "-o", str(out), "--correctives", "none"])
    assert result.exit_code == 0, result.output
    stage = Usd.Stage.Open(str(out))
    assert stage.GetTimeCodesPerSecond() == 30.0  # the timeline's fps
    assert stage.GetEndTimeCode() == 60.0  # two seconds
    assert b"BlendShape" not in out.read_bytes()


def test_cli_batch_one_rig_per_input_and_skinned_single_pose(usd, tmp_path):
    from pxr import Usd

    result = CliRunner().invoke(cli, ["batch", "tiny", str(ROOT / "configs/walk.yaml"),
                                      str(ROOT / "configs/wave.yaml"), "-o",
                                      str(tmp_path / "out" / "{stem}.usdc")])
    assert result.exit_code == 0, result.output
    walk, wave = (Usd.Stage.Open(str(tmp_path / "out" / f"{s}.usdc")) for s in ("walk", "wave"))
    assert (walk.GetStartTimeCode(), walk.GetEndTimeCode()) == (0.0, 60.0)
    assert wave.GetStartTimeCode() == wave.GetEndTimeCode() == 0.0  # a single pose
    single = tmp_path / "wave.usda"
    result = CliRunner().invoke(cli, ["pose", "tiny", str(ROOT / "configs/wave.yaml"), "-o",
                                      str(single), "--skinned"])
    assert result.exit_code == 0, result.output
    assert _validation_errors(single) == []


@pytest.mark.parametrize("argv, code, message", [
    (["-o", "{tmp}/walk_{{frame}}.usda"], 1, "holds the whole motion"),
    (["-o", "{tmp}/walk.usda", "--format", "usdc"], 1, "expected an extension matching"),
    (["-o", "{tmp}/walk.obj", "--skinned"], 2, ".usda, .usdc or .usdz"),
])
def test_cli_bad_usage(usd, tmp_path, argv, code, message):
    argv = [a.format(tmp=tmp_path) for a in argv]
    result = CliRunner().invoke(cli, ["pose", "tiny", str(ROOT / "configs/walk.yaml"), *argv])
    assert result.exit_code == code, result.output
    assert message in result.output
    assert len(result.output.strip().splitlines()) <= 3  # usage errors carry click's header
    assert not isinstance(result.exception, Exception) or isinstance(result.exception,
                                                                     SystemExit)
    assert list(tmp_path.iterdir()) == []


def test_subprocess_usdz_z_up(usd, tmp_path):
    out = tmp_path / "wave.usdz"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    proc = subprocess.run([sys.executable, "-m", "posecli", "pose", "makehuman",
                           str(ROOT / "configs/makehuman_wave.yaml"), "-o", str(out),
                           "--up", "z", "--skinning", "lbs"],
                          capture_output=True, env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert _validation_errors(out) == []
    from posecli.run.inputs import read_input

    model = load_model("makehuman").astype(np.float64)
    seq = read_input(str(ROOT / "configs/makehuman_wave.yaml"), model).seq
    assert seq.num_frames == 1
    want = model.forward(seq.rotations, seq.betas, seq.transl, skinning="lbs").vertices
    assert np.abs(_evaluate(out, [0.0]) - _to_z_up(want)).max() < TOLERANCE


def test_without_usd_core_one_line_naming_the_extra(tmp_path, monkeypatch):
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name == "pxr" else real(name, *a))
    out = tmp_path / "walk.usdz"
    result = CliRunner().invoke(cli, ["pose", "tiny", str(ROOT / "configs/walk.yaml"),
                                      "-o", str(out)])
    assert result.exit_code == 1
    (line,) = result.output.strip().splitlines()
    assert "pip install 'posecli[usd]'" in line and "walk.usdz" in line
    assert not out.exists()


# Blender's USD importer (optional) ----------------------------------------------------------
@pytest.mark.parametrize("name, skinning, up", [("makehuman", "lbs", "y"), ("smpl", "lbs", "z")])
def test_blender_imports_the_animation(usd, tmp_path, name, skinning, up):
    if importlib.util.find_spec("bpy") is None:
        pytest.skip("bpy (Blender as a Python module) is not installed")
    model = load_model("makehuman") if name == "makehuman" else _smpl_like()
    path, (pose, transl, times, betas) = _write(tmp_path, model, n_frames=6, fps=30.0,
                                                fmt="usdc", up=up, skinning=skinning)
    # Blender maps time codes to frames one to one (it keeps its scene's frame rate).
    frames = [int(round(t * 30)) for t in times[[0, 2, 5]]]
    out = tmp_path / "blender.npz"
    proc = subprocess.run([sys.executable, str(ROOT / "tests" / "_usd_blender.py"), str(path),
                           str(out), ",".join(map(str, frames))],
                          capture_output=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    got = np.load(out)
    assert (int(got["frame_start"]), int(got["frame_end"])) == (frames[0], frames[-1])
    assert int(got["bones"]) == model.num_joints
    assert int(got["shape_keys"]) == (0 if model.num_pose_correctives == 0 else 6 + 1)
    want = model.astype(np.float64).forward(pose[[0, 2, 5]], betas, transl[[0, 2, 5]],
                                            skinning=skinning).vertices
    # Blender is Z-up: it turns a Y-up stage into its own frame as --up z does.
    assert np.abs(got["vertices"] - _to_z_up(want)).max() < TOLERANCE


def _engines_page_usd_lines(start: str) -> list[str]:
    """The lines of the USD section of docs/engines.md that start with `start`."""
    text = (ROOT / "docs" / "engines.md").read_text().split("## USD", 1)[1].split("\n## ", 1)[0]
    return [line for line in text.splitlines() if line.startswith(start)]


def _run_page_command(command: str) -> Path:
    """A `posecli` line of the page, run in the current folder; the output it names."""
    import shlex

    argv = [a.replace("configs/", str(ROOT / "configs") + "/") for a in shlex.split(command)[1:]]
    result = CliRunner().invoke(cli, argv)
    assert result.exit_code == 0, (command, result.output)
    return Path(argv[argv.index("-o") + 1])


def test_examples_in_the_engines_page_run(usd, tmp_path, monkeypatch):
    """Every `posecli` line of the USD section of docs/engines.md runs and writes a valid file."""
    commands = _engines_page_usd_lines("posecli ")
    assert len(commands) >= 3
    monkeypatch.chdir(tmp_path)
    for command in commands:
        output = _run_page_command(command)
        assert _validation_errors(tmp_path / output) == [], command


def test_blender_line_of_the_engines_page_imports_a_rig(usd, tmp_path, monkeypatch):
    """The page's Blender line, run on the file the page's examples write, imports a mesh
    skinned to an armature."""
    if importlib.util.find_spec("bpy") is None:
        pytest.skip("bpy (Blender as a Python module) is not installed")
    import shlex

    (line,) = _engines_page_usd_lines("python -c ")
    code = shlex.split(line)[2]
    wanted = code.split("filepath='", 1)[1].split("'", 1)[0]
    monkeypatch.chdir(tmp_path)
    for command in _engines_page_usd_lines("posecli "):
        if command.split(" -o ", 1)[1].split()[0] == wanted:
            _run_page_command(command)
    # Blender's start-up scene has a mesh of its own: the imported one is skinned to the armature.
    check = ("\nassert any(m.type == 'ARMATURE' and m.object and m.object.type == 'ARMATURE'"
             " for o in bpy.data.objects for m in o.modifiers), bpy.data.objects[:]")
    proc = subprocess.run([sys.executable, "-c", code + check], cwd=tmp_path,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
