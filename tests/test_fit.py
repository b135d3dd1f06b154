"""posecli fit: layouts on every body, keypoint files, the solver against synthetic truth (CMU
motion on tiny, SMPL's skeleton with its correctives, and on makehuman, random shapes), noise,
outliers, in-betweening, bad input, and the command closing the loop with `pose`."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from posecli import load_model
from posecli.cli import cli
from posecli.errors import PosecliError
from posecli.fit.layouts import LAYOUTS, layout_names, resolve, resolve_user
from posecli.fit.solve import FitOptions, _nearest, _noise, _solve_banded, fit
from posecli.kernels.rotations import matrix_to_rotvec
from posecli.model.smpl_tables import SMPL_JOINT_NAMES
from posecli.model.synthetic import random_model_arrays
from posecli.readers.keypoints import read_keypoints
from posecli.readers.native import model_from_arrays
from posecli.run.inputs import Retarget, read_input

ROOT = Path(__file__).resolve().parent.parent
WALK = ROOT / "tests" / "data" / "cmu_131_01_walk.bvh"


@pytest.fixture(scope="module")
def bodies():
    return {name: load_model(name, dtype="float64") for name in ("tiny", "makehuman")}


def truth(body, frames=None, seed=1, scale=0.7):
    """The CMU walk retargeted onto ``body`` with a random shape: (pose, betas, transl, out)."""
    seq = read_input(str(WALK), body, retarget=Retarget(None, None, ())).seq
    if frames is not None:
        seq = seq.select(frames)
    rng = np.random.default_rng(seed)
    betas = rng.normal(size=body.num_betas) * scale
    pose = matrix_to_rotvec(seq.rotations)
    f = len(pose)
    out = body.forward(pose, np.broadcast_to(betas, (f, body.num_betas)), seq.transl)
    return pose, betas, seq.transl, out


def posed(body, result):
    f = len(result.pose)
    return body.forward(result.pose, np.broadcast_to(result.betas, (f, body.num_betas)),
                        result.transl)


def mpjpe(a, b):
    return float(np.linalg.norm(a - b, axis=-1).mean())


# Layouts -------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def smpl_sized():
    arrays = random_model_arrays(seed=3)
    arrays["joint_names"] = np.array(SMPL_JOINT_NAMES)
    return model_from_arrays(arrays, source="synthetic", dtype=np.float64)


@pytest.mark.parametrize("layout", layout_names())
def test_every_layout_resolves_on_every_body(bodies, smpl_sized, layout):
    for body in (*bodies.values(), smpl_sized):
        kmap = resolve(layout, body)
        assert kmap.matrix.shape == (len(kmap.names), len(kmap.atoms))
        np.testing.assert_allclose(kmap.matrix.sum(axis=1), 1.0)
        if layout != "joints":
            assert kmap.names == tuple(n for n, _ in LAYOUTS[layout])


def test_landmarks_lie_where_their_names_say(bodies):
    for body in bodies.values():
        kmap = resolve("mediapipe33", body)
        rest = kmap.points(body.J_template[None], body.v_template[None])[0]
        at = dict(zip(kmap.names, rest, strict=True))
        parts = {p: body.J_template[j] for p, j in
                 __import__("posecli.motion.joint_maps", fromlist=["x"]).body_parts(
                     body.joint_names, body.parents).items()}
        head = parts["head"]
        assert at["nose"][2] > head[2] + 0.03 and abs(at["nose"][0]) < 0.02
        for side, sign in (("left", 1), ("right", -1)):
            for name in ("eye", "ear", "heel", "index", "shoulder", "wrist", "ankle"):
                assert sign * at[f"{side}_{name}"][0] > 0, (body.name, side, name)
            ankle = at[f"{side}_ankle"]
            assert at[f"{side}_heel"][2] < ankle[2] < at[f"{side}_foot_index"][2]
            assert at[f"{side}_heel"][1] < ankle[1]
            assert sign * (at[f"{side}_ear"][0] - at[f"{side}_eye"][0]) > 0  # ears outside eyes
        assert at["left_eye"][1] > at["mouth_left"][1]


def test_smpl_family_landmarks_are_smplx_vertices(smpl_sized):
    kmap = resolve("openpose25", smpl_sized)
    vertex = dict(zip(kmap.names, [kmap.atoms[int(np.argmax(r))] for r in kmap.matrix],
                      strict=True))
    assert vertex["Nose"] == ("vertex", 332) and vertex["LBigToe"] == ("vertex", 3216)
    assert vertex["Neck"] == ("joint", SMPL_JOINT_NAMES.index("neck"))


def test_user_layouts(bodies):
    body = bodies["tiny"]
    kmap = resolve_user({"hip_mid": {"joints": {"left_hip": 1, "right_hip": 1}},
                         "chin": {"vertex": 10}, "knee": "left_knee",
                         "pad": {"vertices": {1: 0.25, 2: 0.75}}}, body, "m.yaml")
    assert kmap.names == ("hip_mid", "chin", "knee", "pad")
    np.testing.assert_allclose(kmap.matrix.sum(axis=1), 1.0)
    for bad, message in (({"a": "left_knie"}, "did you mean left_knee"),
                         ({"a": {"vertex": 10**7}}, "vertex index below"),
                         ({"a": {"joints": {"neck": -1}}}, "positive weight"),
                         ({"a": {"bones": 1}}, "expected vertex, joints or vertices"),
                         ([1, 2], "expected a mapping")):
        with pytest.raises(PosecliError, match=message):
            resolve_user(bad, body, "m.yaml")


# The solver against synthetic truth --------------------------------------------------------
@pytest.fixture(scope="module")
def walks(bodies):
    return {"tiny": truth(bodies["tiny"]), "makehuman": truth(bodies["makehuman"])}


@pytest.mark.parametrize("name", ["tiny", "makehuman"])
def test_exact_keypoints_give_back_the_body(bodies, walks, name):
    body = bodies[name]
    pose, betas, transl, out = walks[name]
    kmap = resolve("joints", body)
    y = kmap.points(out.joints, out.vertices)
    result = fit(body, kmap, y, np.ones(y.shape[:2]))
    got = posed(body, result)
    assert mpjpe(got.joints, out.joints) <= 1e-3
    height = [np.ptp(body.shape(b)[0][:, 1]) for b in (betas, result.betas)]
    assert abs(height[0] - height[1]) <= 5e-3
    assert np.median(np.linalg.norm(got.vertices - out.vertices, axis=-1)) <= 15e-3
    assert result.mpjpe <= 1e-3 and result.errors.shape == y.shape[:2]


@pytest.mark.parametrize("name", ["tiny", "makehuman"])
def test_noise_and_outliers(bodies, walks, name):
    body = bodies[name]
    _, _, _, out = walks[name]
    kmap = resolve("joints", body)
    part = slice(0, 60)  # half a second at the clip's 120 frames per second
    out = type(out)(out.vertices[part], out.joints[part], out.transforms[part])
    y = kmap.points(out.joints, out.vertices)
    rng = np.random.default_rng(7)
    noisy = y + rng.normal(scale=0.02, size=y.shape)

    def acc(j):
        return float(np.linalg.norm(j[:-2] - 2 * j[1:-1] + j[2:], axis=-1).mean())

    got = posed(body, fit(body, kmap, noisy, np.ones(y.shape[:2]))).joints
    assert mpjpe(got, out.joints) <= 15e-3 < mpjpe(noisy, y)
    assert acc(got) <= 1.5 * acc(out.joints)
    wrong = rng.random(y.shape[:2]) < 0.05
    away = rng.normal(size=y.shape)
    away /= np.linalg.norm(away, axis=-1, keepdims=True)
    outliers = np.where(wrong[..., None], y + 0.5 * away, y)
    got = posed(body, fit(body, kmap, outliers, np.ones(y.shape[:2]))).joints
    assert mpjpe(got, out.joints) <= 20e-3


@pytest.mark.parametrize("layout", [n for n in layout_names() if n != "joints"])
@pytest.mark.parametrize("name", ["tiny", "makehuman"])
def test_each_layout_round_trips(bodies, walks, name, layout):
    body = bodies[name]
    _, _, _, out = walks[name]
    frames = slice(0, 30) if name == "makehuman" else slice(0, 60)
    kmap = resolve(layout, body)
    y = kmap.points(out.joints[frames], out.vertices[frames])
    result = fit(body, kmap, y, np.ones(y.shape[:2]))
    assert result.mpjpe <= 2e-3, (layout, result.mpjpe)


def test_missing_frames_are_filled_between_keyframes(bodies, walks):
    body = bodies["tiny"]
    _, _, _, out = walks["tiny"]
    kmap = resolve("smpl22", body)
    y = kmap.points(out.joints, out.vertices)
    conf = np.zeros(y.shape[:2])
    conf[::15] = 1.0
    y = np.where(conf[..., None] > 0, y, np.nan)
    result = fit(body, kmap, y, conf)
    gap = np.isnan(result.errors).all(axis=1)
    assert gap.sum() == len(y) - len(y[::15])
    got = posed(body, result).joints
    assert mpjpe(got[gap], out.joints[gap]) <= 0.08  # a 1 s walk cycle from 9 keyframes
    assert mpjpe(got[~gap], out.joints[~gap]) <= 5e-3


@pytest.mark.parametrize("every", [1, 15])
def test_the_sequence_in_windows_equals_it_whole(bodies, walks, monkeypatch, every):
    """Windows of 64 frames (the smallest) over the walk give the whole sequence's solution
    for noisy keypoints in every frame, and as good a one for exact keypoints in one frame of
    15 (gaps across windows)."""
    import posecli.fit.solve as solve

    body = bodies["tiny"]
    pose, betas, transl, _ = walks["tiny"]
    order = np.r_[0:120, 119:-1:-1, 0:120]  # the walk forward, back and forward: 360 frames
    out = body.forward(pose[order], np.broadcast_to(betas, (360, len(betas))), transl[order])
    kmap = resolve("smpl22", body)
    y = kmap.points(out.joints, out.vertices)
    if every == 1:
        y = y + np.random.default_rng(5).normal(size=y.shape) * 0.02
    conf = np.zeros(y.shape[:2])
    conf[::every] = 1.0
    conf[-1] = 1.0  # frames after the last keyframe are held by the priors alone
    y = np.where(conf[..., None] > 0, y, np.nan)
    whole = fit(body, kmap, y, conf)
    monkeypatch.setattr(solve, "_WINDOW_BYTES", 1)  # 64 frames a window
    assert solve._window_frames(75) == 64 and len(y) > 3 * 64
    windows = fit(body, kmap, y, conf)
    a, b = posed(body, whole).joints, posed(body, windows).joints
    if every == 1:  # a few millimetres at most, at the windows' edges, against 35 of noise
        assert np.linalg.norm(a - b, axis=2).max() <= 3e-3
        assert np.linalg.norm(a - b, axis=2).mean() <= 1e-4
        assert mpjpe(b, out.joints) <= 1.01 * mpjpe(a, out.joints)
    else:  # where the walk turns back, 15 frames apart, there is more than one answer
        assert mpjpe(b, out.joints) <= 1.1 * mpjpe(a, out.joints) + 5e-3


def test_banded_solve_equals_a_dense_solve():
    rng = np.random.default_rng(3)
    f, n = 9, 4
    a = rng.normal(size=(f * n, f * n)) * 0.1
    dense = a @ a.T + np.eye(f * n)
    band = np.abs(np.arange(f)[:, None] - np.arange(f)[None]) <= 2
    dense *= np.kron(band, np.ones((n, n)))
    blocks = dense.reshape(f, n, f, n).transpose(0, 2, 1, 3)
    diag = np.stack([blocks[t, t] for t in range(f)])
    off1 = np.stack([blocks[t, t + 1] for t in range(f - 1)])
    off2 = np.stack([blocks[t, t + 2] for t in range(f - 2)])
    rhs = rng.normal(size=(f, n))
    np.testing.assert_allclose(_solve_banded(diag, (off1, off2), rhs).ravel(),
                               np.linalg.solve(dense, rhs.ravel()), atol=1e-10)


def test_noise_estimate():
    rng = np.random.default_rng(0)
    t = np.linspace(0, 2, 200)[:, None, None]
    smooth = np.concatenate([np.sin(t), np.cos(t), t], axis=2).repeat(5, axis=1)
    conf = np.ones(smooth.shape[:2])
    assert _noise(smooth, conf) < 1e-4
    assert 0.015 < _noise(smooth + rng.normal(scale=0.02, size=smooth.shape), conf) < 0.025


def test_bad_options():
    for kwargs in ({"shape": "free"}, {"smooth": -1}, {"robust": float("nan")},
                   {"iterations": -2}):
        with pytest.raises(PosecliError):
            FitOptions(**kwargs)


# Keypoint files ------------------------------------------------------------------------------
def test_keypoint_files_of_every_kind(tmp_path):
    rng = np.random.default_rng(2)
    data = rng.normal(size=(4, 3, 3))
    names = ["a", "b", "c"]
    np.save(tmp_path / "k.npy", data)
    np.savez(tmp_path / "k.npz", keypoints=data, names=np.array(names), fps=np.array(25.0))
    (tmp_path / "k.json").write_text(json.dumps(
        {"fps": 50, "units": "cm", "frames": [dict(zip(names, f.tolist(), strict=True))
                                               for f in data]}))
    (tmp_path / "one.json").write_text(json.dumps(
        {"units": "m", "points": dict(zip(names, data[0].tolist(), strict=True))}))
    rows = ["frame,name,x,y,z"] + [f"{t},{n},{p[0]},{p[1]},{p[2]}" for t in range(4)
                                   for n, p in zip(names, data[t], strict=True)]
    (tmp_path / "k.csv").write_text("\n".join(rows) + "\n")
    got = read_keypoints(str(tmp_path / "k.npy"))
    np.testing.assert_allclose(got.positions, data)
    assert got.names is None and got.fps is None
    got = read_keypoints(str(tmp_path / "k.npz"))
    assert got.names == tuple(names) and got.fps == 25.0
    got = read_keypoints(str(tmp_path / "k.json"))
    np.testing.assert_allclose(got.positions, data * 0.01)
    assert got.fps == 50.0
    assert read_keypoints(str(tmp_path / "one.json")).positions.shape == (1, 3, 3)
    np.testing.assert_allclose(read_keypoints(str(tmp_path / "k.csv"), units="mm").positions,
                               data / 1000)
    up = read_keypoints(str(tmp_path / "k.npy"), up="z").positions
    np.testing.assert_allclose(up, np.stack([data[..., 0], data[..., 2], -data[..., 1]], -1))
    bvh = read_keypoints(str(WALK))
    assert bvh.positions.shape[1] == len(bvh.names) and bvh.fps > 0


def test_missing_keypoints_from_nan_and_zero_confidence(tmp_path):
    data = np.ones((2, 3, 4))
    data[0, 1, 3] = 0
    data[1, 2, 0] = np.nan
    np.save(tmp_path / "k.npy", data)
    got = read_keypoints(str(tmp_path / "k.npy"))
    assert got.confidence.tolist() == [[1, 0, 1], [1, 1, 0]]
    assert np.isnan(got.positions[0, 1]).all() and np.isnan(got.positions[1, 2]).all()


# The command ---------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def loop(tmp_path_factory, walks):
    """Keypoints written by `posecli pose --joints --keypoints h36m17` from a motion file."""
    here = tmp_path_factory.mktemp("fit")
    pose, betas, transl, _ = walks["tiny"]
    np.savez(here / "walk.npz", poses=pose[:20].reshape(20, -1), trans=transl[:20],
             betas=betas, mocap_framerate=np.array(30.0))
    return here


def test_pose_writes_a_layout_and_fit_reads_it_back(runner, loop):
    args = ["pose", "tiny", str(loop / "walk.npz"), "-o", str(loop / "m_{frame}.ply"),
            "--joints", str(loop / "kp.npy"), "--keypoints", "h36m17"]
    done = runner.invoke(cli, args)
    assert done.exit_code == 0, done.output
    kp = np.load(loop / "kp.npy")
    assert kp.shape == (20, 17, 3)
    done = runner.invoke(cli, ["fit", "tiny", str(loop / "kp.npy"), "--layout", "h36m17",
                               "-o", str(loop / "fit.glb"), "--save-motion",
                               str(loop / "fit.npz"), "--json-report", str(loop / "r.json")])
    assert done.exit_code == 0, done.output
    assert done.output.startswith("fit: 20 frames, keypoint error mean ")
    report = json.loads((loop / "r.json").read_text())
    assert report["frames"] == 20 and report["mpjpe"] < 2e-3
    assert len(report["per_keypoint"]) == 17
    motion = np.load(loop / "fit.npz")
    assert motion["poses"].shape == (20, 72) and (loop / "fit.glb").stat().st_size > 0
    # the fitted motion poses the same keypoints
    done = runner.invoke(cli, ["pose", "tiny", str(loop / "fit.npz"), "-o",
                               str(loop / "again_{frame}.ply"), "--joints",
                               str(loop / "again.npy"), "--keypoints", "h36m17"])
    assert done.exit_code == 0, done.output
    assert np.abs(np.load(loop / "again.npy") - kp).max() < 1e-2


def test_fit_through_a_real_process(loop, tmp_path):
    kp = np.load(loop / "kp.npy") if (loop / "kp.npy").exists() else None
    if kp is None:
        pytest.skip("needs the loop test's keypoints")
    np.save(tmp_path / "kp.npy", kp)
    done = subprocess.run([sys.executable, "-m", "posecli", "fit", "tiny", "kp.npy",
                           "--layout", "h36m17", "-o", "out/f_{frame:02d}.obj"], cwd=tmp_path,
                          capture_output=True, text=True, timeout=300,
                          env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})
    assert done.returncode == 0, done.stderr
    assert len(list((tmp_path / "out").glob("f_*.obj"))) == 20
    assert done.stderr.count("\n") == 1 and done.stdout == ""


BAD = {
    "wrong count for the layout": (lambda p: np.save(p, np.zeros((3, 5, 3))), ["--layout",
                                                                              "h36m17"],
                                   "5 keypoints per frame, the layout h36m17 has 17"),
    "all missing": (lambda p: np.save(p, np.full((3, 17, 3), np.nan)), ["--layout", "coco17"],
                    "every keypoint is missing"),
    "strings": (lambda p: np.save(p, np.array([["a", "b", "c"]])), [], "expected numbers"),
    "infinity": (lambda p: np.save(p, np.full((2, 22, 3), np.inf)), [],
                 "found infinity"),
    "a billion frames claimed": (lambda p: p.write_bytes(_npy_header((10**9, 22, 3))), [],
                                 "frames"),
    "17 without a layout": (lambda p: np.save(p, np.zeros((2, 17, 3))), [], "give --layout"),
    "unknown joint in a layout": (lambda p: np.save(p, np.zeros((2, 1, 3))),
                                  ["--layout", "LAYOUT"], "unknown joint"),
    "unknown layout": (lambda p: np.save(p, np.zeros((2, 22, 3))), ["--layout", "h36m32"],
                       "--layout: expected one of"),
}


def _npy_header(shape) -> bytes:
    import io

    out = io.BytesIO()
    np.lib.format.write_array_header_1_0(out, {"descr": "<f8", "fortran_order": False,
                                               "shape": shape})
    return out.getvalue() + bytes(64)


@pytest.mark.parametrize("case", BAD)
def test_bad_keypoints_give_one_line_and_no_file(runner, tmp_path, case):
    make, extra, message = BAD[case]
    make(tmp_path / "kp.npy")
    (tmp_path / "layout.yaml").write_text("a: no_such_joint\n")
    extra = [str(tmp_path / "layout.yaml") if e == "LAYOUT" else e for e in extra]
    done = runner.invoke(cli, ["fit", "tiny", str(tmp_path / "kp.npy"), "-o",
                               str(tmp_path / "out.glb"), *extra])
    assert done.exit_code == 1, done.output
    lines = done.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("posecli: error: ") and message in lines[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["kp.npy", "layout.yaml"]


def test_nothing_to_write_is_a_usage_error(runner, tmp_path):
    np.save(tmp_path / "kp.npy", np.zeros((2, 22, 3)))
    done = runner.invoke(cli, ["fit", "tiny", str(tmp_path / "kp.npy")])
    assert done.exit_code == 2 and "nothing to write" in done.output


# batch --fit ---------------------------------------------------------------------------------
def test_batch_fits_keypoint_files_as_fit_does(runner, loop, tmp_path):
    kp = np.load(loop / "kp.npy") if (loop / "kp.npy").exists() else None
    if kp is None:
        pytest.skip("needs the loop test's keypoints")
    for name, frames in (("a", slice(None)), ("b", slice(5, 15))):
        (tmp_path / name).mkdir()
        np.save(tmp_path / name / "kp.npy", kp[frames])
        done = runner.invoke(cli, ["fit", "tiny", str(tmp_path / name / "kp.npy"), "--layout",
                                   "h36m17", "--fps", "25", "-o", str(tmp_path / name /
                                                                     "kp.glb")])
        assert done.exit_code == 0, done.output
    paths = [str(tmp_path / n / "kp.npy") for n in ("a", "b")]
    for jobs in ("1", "2"):
        out = tmp_path / f"out{jobs}"
        done = runner.invoke(cli, ["batch", "tiny", *paths, "--fit", "h36m17", "--fps", "25",
                                   "-o", str(out / "{index}" / "{stem}.glb"), "-j", jobs, "-q"])
        assert done.exit_code == 0, done.output
        for i, n in enumerate(("a", "b")):
            assert (out / str(i) / "kp.glb").read_bytes() == \
                (tmp_path / n / "kp.glb").read_bytes()
    # --frames picks keypoint frames before the fit: the 5..15 of the whole file is file b
    done = runner.invoke(cli, ["batch", "tiny", paths[0], "--fit", "h36m17", "--fps", "25",
                               "--frames", "5:15", "-o", str(tmp_path / "c_{frame}.ply"),
                               "-q"])
    assert done.exit_code == 0, done.output
    assert len(list(tmp_path.glob("c_*.ply"))) == 10


def test_batch_fit_bad_inputs(runner, tmp_path):
    np.save(tmp_path / "good.npy", np.zeros((2, 22, 3)))
    np.save(tmp_path / "bad.npy", np.zeros((2, 5, 3)))
    args = ["batch", "tiny", str(tmp_path / "good.npy"), str(tmp_path / "bad.npy"), "--fit",
            "smpl22", "-o", str(tmp_path / "out" / "{stem}_{frame}.obj"), "-q"]
    done = runner.invoke(cli, args)
    assert done.exit_code == 1
    lines = done.output.strip().splitlines()
    assert len(lines) == 1 and "bad.npy: 5 keypoints per frame, the layout smpl22 has 22" \
        in lines[0]
    assert not (tmp_path / "out").exists()
    done = runner.invoke(cli, args + ["--keep-going"])
    assert done.exit_code == 1 and sorted(p.name for p in (tmp_path / "out").iterdir()) == \
        ["good_0.obj", "good_1.obj"]
    done = runner.invoke(cli, ["batch", "tiny", str(tmp_path / "good.npy"), "--units", "cm",
                               "-o", str(tmp_path / "x.obj")])
    assert done.exit_code == 2 and "--units applies to keypoint inputs" in done.output


@given(st.lists(st.booleans(), min_size=1, max_size=60))
def test_nearest_frame_with_keypoints(flags):
    """Frames without keypoints start from the nearest frame with some (the earlier of two as
    near), as a plain search over every pair finds it."""
    good = np.array(flags)
    if not good.any():
        good[len(good) // 2] = True
    idx = np.flatnonzero(good)
    plain = [min(idx, key=lambda k: (abs(k - f), k)) for f in range(len(good))]
    assert _nearest(good).tolist() == plain
