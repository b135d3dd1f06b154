"""The fit's compiled per-frame stages (posecli/kernels/_fit.h through posecli.fit.compiled)
against the NumPy code of posecli.fit.solve, an independent implementation of the same
mathematics: random poses beyond the human limits with outliers and missing keypoints, the CMU
walk, whole fits, the thread count, the fallback, and bad arguments to the compiled functions."""

from __future__ import annotations

import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from posecli import load_model
from posecli.fit import compiled, solve
from posecli.fit.layouts import resolve
from posecli.fit.problem import Body
from posecli.fit.solve import FitOptions, fit
from posecli.kernels import parallel
from posecli.kernels.ordered import compiled_module
from posecli.kernels.rotations import matrix_to_rotvec, rotvec_to_matrix
from posecli.run.inputs import Retarget, read_input

ROOT = Path(__file__).resolve().parent.parent
WALK = ROOT / "tests" / "data" / "cmu_131_01_walk.bvh"

pytestmark = pytest.mark.skipif(
    compiled_module() is None or not hasattr(compiled_module(), "fit_lm"),
    reason="the compiled module is not built (or POSECLI_KERNELS=numpy)")

# Limits that matter: kappa far above the default, so that the limit terms shape the result.
OPTIONS = FitOptions(limits=0.5, robust=0.15, stiffness=1e-4, twist=1e-3)


@pytest.fixture(scope="module")
def bodies():
    return {name: load_model(name, dtype="float64") for name in ("tiny", "makehuman")}


def problem(model, layout, seed, frames=40):
    """A body at a random shape, and keypoints of random poses (some beyond the human
    limits) with outliers 50 cm off, missing keypoints and one frame without any; the start
    is a perturbation of the truth."""
    rng = np.random.default_rng(seed)
    betas = rng.normal(size=model.num_betas) * 0.5
    kmap = resolve(layout, model)
    body = Body.at(model, kmap, betas)
    n = model.num_joints
    pose = rng.normal(scale=0.6, size=(frames, n, 3))
    transl = rng.normal(scale=0.3, size=(frames, 3))
    y = body.keypoints(pose, transl)
    k = y.shape[1]
    wrong = rng.random((frames, k)) < 0.08
    away = rng.normal(size=y.shape)
    y = np.where(wrong[..., None], y + 0.5 * away / np.linalg.norm(away, axis=2, keepdims=True),
                 y)
    conf = rng.uniform(0.5, 1.0, size=(frames, k))
    missing = rng.random((frames, k)) < 0.1
    conf[missing] = 0.0
    y[missing] = np.nan
    conf[3] = 0.0
    y[3] = np.nan
    start = pose + rng.normal(scale=0.3, size=pose.shape)
    return body, start, transl + rng.normal(scale=0.05, size=transl.shape), y, conf


def close(a, b, rel=1e-9):
    scale = max(1.0, float(np.abs(b).max()))
    assert np.abs(a - b).max() <= rel * scale, float(np.abs(a - b).max())


CASES = [("tiny", "joints", 1), ("tiny", "smpl22", 2), ("makehuman", "joints", 3),
         ("makehuman", "smpl24", 4)]


@pytest.mark.parametrize(("name", "layout", "seed"), CASES)
def test_levenberg_marquardt_equals_numpy(bodies, monkeypatch, name, layout, seed):
    body, pose, transl, y, conf = problem(bodies[name], layout, seed)
    prior = solve._priors(body, OPTIONS)
    fast = compiled.kernels(body, prior, OPTIONS.robust, OPTIONS.limits)
    assert fast is not None
    numpy_only(monkeypatch)  # the reference below all in NumPy
    # the case is what it claims: limits exceeded, robust weights far below 1 somewhere
    assert np.any(solve._excess(body, pose) != 0)
    want_p, want_t = solve._lm(body, pose.copy(), transl.copy(), y, conf, prior, OPTIONS)
    got_p, got_t = pose.copy(), transl.copy()
    fast.lm(got_p, got_t, y, conf, OPTIONS.iterations, solve._DAMPING, solve._RTOL,
            solve._ATOL)
    assert np.abs(want_p - pose).max() > 0.1  # the solve moved the frames far
    np.testing.assert_array_equal(got_p[3], pose[3])  # no keypoint: left as it was
    close(got_p, want_p)
    close(got_t, want_t)
    trusted = solve._trusted(body, want_p, want_t, y, conf, OPTIONS.robust)
    assert np.any(trusted < 0.1 * conf)  # outliers were down-weighted


@pytest.mark.parametrize(("name", "layout", "seed"), CASES)
def test_costs_and_shape_step_equal_numpy(bodies, monkeypatch, name, layout, seed):
    body, pose, transl, y, conf = problem(bodies[name], layout, seed)
    prior = solve._priors(body, OPTIONS)
    fast = compiled.kernels(body, prior, OPTIONS.robust, OPTIONS.limits)
    points, jac = fast.keypoints(pose, transl, shape=True)
    numpy_only(monkeypatch)
    close(points, body.keypoints(pose, transl))
    close(jac, body.shape_jacobian(pose, transl))
    assert np.abs(jac).max() > 0.01  # the shape moves the keypoints
    want = solve._frame_cost(body, pose, transl, y, conf, prior, OPTIONS.robust, OPTIONS.limits)
    close(fast.costs(pose, transl, y, conf), want)
    got = fast.schur(pose, transl, y, conf, 1e-3)
    want = solve._eliminated(body, pose, transl, y, conf, prior, 1e-3, OPTIONS)
    for a, b in zip(got, want, strict=True):
        assert a.shape == b.shape
        close(a, b, 1e-8)


def walk(model, layout="joints", frames=None):
    seq = read_input(str(WALK), model, retarget=Retarget(None, None, ())).seq
    if frames is not None:
        seq = seq.select(frames)
    rng = np.random.default_rng(5)
    betas = rng.normal(size=model.num_betas) * 0.7
    pose = matrix_to_rotvec(seq.rotations)
    f = len(pose)
    out = model.forward(pose, np.broadcast_to(betas, (f, model.num_betas)), seq.transl)
    kmap = resolve(layout, model)
    return kmap, kmap.points(out.joints, out.vertices)


def numpy_only(monkeypatch):
    monkeypatch.setattr(compiled, "kernels", lambda *args: None)


@pytest.mark.parametrize(("name", "layout", "smooth"), [("tiny", "smpl22", 0.0),
                                                          ("makehuman", "joints", 0.0),
                                                          ("tiny", "joints", 10.0)])
def test_whole_fits_of_a_real_clip_equal_numpy(bodies, monkeypatch, name, layout, smooth):
    model = bodies[name]
    kmap, y = walk(model, layout)
    rng = np.random.default_rng(8)
    noisy = y + rng.normal(scale=0.01, size=y.shape)
    wrong = rng.random(y.shape[:2]) < 0.05  # outliers 50 cm off
    away = rng.normal(size=y.shape)
    noisy[wrong] += 0.5 * (away / np.linalg.norm(away, axis=2, keepdims=True))[wrong]
    conf = np.ones(y.shape[:2])
    options = FitOptions(smooth=smooth)
    got = fit(model, kmap, noisy, conf, options)
    numpy_only(monkeypatch)
    want = fit(model, kmap, noisy, conf, options)
    close(got.pose, want.pose, 1e-8)
    close(got.transl, want.transl, 1e-8)
    close(got.betas, want.betas, 1e-8)
    assert float(np.linalg.norm(got.fitted - y, axis=2).mean()) < 0.02  # near the truth


def test_same_bytes_for_any_thread_count(bodies):
    model = bodies["tiny"]
    kmap, y = walk(model, "smpl22")
    before = parallel.thread_count()
    try:
        results = []
        for threads in (1, 2, 3):
            parallel.set_threads(threads)
            res = fit(model, kmap, y, np.ones(y.shape[:2]), FitOptions(smooth=0.0))
            results.append(np.concatenate([res.pose.ravel(), res.transl.ravel(), res.betas]))
    finally:
        parallel.set_threads(before)
    assert results[0].tobytes() == results[1].tobytes() == results[2].tobytes()


def test_layouts_with_vertices_take_the_numpy_code(bodies):
    for name, layout in (("tiny", "coco17"), ("makehuman", "h36m17")):
        model = bodies[name]
        body = Body.at(model, resolve(layout, model), np.zeros(model.num_betas))
        assert compiled.kernels(body, solve._priors(body, OPTIONS), 0.15, 1e-3) is None


def test_without_the_compiled_code_the_fit_is_the_same(tmp_path):
    """POSECLI_KERNELS=numpy in a process of its own: the NumPy code, the same fit to
    rounding."""
    script = (
        "import sys, numpy as np\n"
        "sys.path.insert(0, sys.argv[1])\n"
        "from test_fit_compiled import walk\n"
        "from posecli import load_model\n"
        "from posecli.fit.solve import fit, FitOptions\n"
        "from posecli.kernels.ordered import kernels_in_use\n"
        "m = load_model('tiny', dtype='float64')\n"
        "kmap, y = walk(m, 'smpl22', frames=range(40))\n"
        "r = fit(m, kmap, y, np.ones(y.shape[:2]), FitOptions(smooth=0.0))\n"
        "np.save(sys.argv[2], np.concatenate([r.pose.ravel(), r.transl.ravel(), r.betas]))\n"
        "print(kernels_in_use())\n")
    out = {}
    for kernels in ("numpy", ""):
        env = dict(os.environ, POSECLI_KERNELS=kernels)
        path = tmp_path / f"{kernels or 'compiled'}.npy"
        done = subprocess.run([sys.executable, "-c", script, str(ROOT / "tests"), str(path)],
                              env=env, capture_output=True, text=True, timeout=300, check=True)
        out[kernels or "compiled"] = (done.stdout.strip(), np.load(path))
    assert out["numpy"][0] == "numpy"
    assert out["compiled"][0].startswith("compiled")
    close(out["compiled"][1], out["numpy"][1], 1e-8)


def _arguments(body):
    fast = compiled.kernels(body, solve._priors(body, OPTIONS), 0.15, 1e-3)
    f, k = 2, len(body.kmap.names)
    frames = (np.zeros((f, len(fast.problem[0]), 3)), np.zeros((f, 3)), np.zeros((f, k, 3)),
              np.ones((f, k)))
    return fast, list(fast.problem), frames


N = 24  # tiny's joints
# what is wrong: (index in the problem tuple, the value put there)
BAD_PROBLEMS = {
    "order repeats a joint": (1, np.zeros(N, dtype=np.int64)),
    "a child before its parent": (1, np.arange(N)[::-1].copy()),
    "a parent out of range": (0, np.full(N, N, dtype=np.int64)),
    "a keypoint's joint out of range": (3, np.array([N], dtype=np.int64)),
    "a keypoint's joint negative": (3, np.array([-1], dtype=np.int64)),
    "moving joints not ascending": (4, np.array([2, 1], dtype=np.int64)),
    "a moving joint out of range": (4, np.array([N], dtype=np.int64)),
    "rest joints too short": (2, np.zeros((N - 1, 3))),
    "limit frames too short": (6, np.zeros((1, 3, 3))),
    "no joints": (0, np.zeros(0, dtype=np.int64)),
}


@pytest.mark.parametrize("case", sorted(BAD_PROBLEMS))
def test_bad_problems_raise_and_touch_nothing(bodies, case):
    body = Body.at(bodies["tiny"], resolve("smpl22", bodies["tiny"]), np.zeros(4))
    fast, prob, (pose, transl, y, conf) = _arguments(body)
    assert len(fast.problem[0]) == N  # the body's parents
    index, value = BAD_PROBLEMS[case]
    prob[index] = value
    pose0 = pose.copy()
    with pytest.raises(ValueError, match="fit: |expected at least"):
        fast.module.fit_lm(tuple(prob), pose, transl, y, conf, 2, 5, 1e-4, 1e-3, 1e-10)
    with pytest.raises(ValueError, match="fit: |expected at least"):
        fast.module.fit_cost(tuple(prob), pose, transl, y, conf, np.empty(2), 2)
    np.testing.assert_array_equal(pose, pose0)


@pytest.mark.parametrize(("what", "frames"), [("pose", 0), ("transl", 1), ("keypoints", 2),
                                               ("confidence", 3)])
def test_short_frame_arrays_raise(bodies, what, frames):
    body = Body.at(bodies["tiny"], resolve("smpl22", bodies["tiny"]), np.zeros(4))
    fast, prob, arrays = _arguments(body)
    arrays = list(arrays)
    arrays[frames] = arrays[frames][:1].copy()
    with pytest.raises(ValueError, match=what):
        fast.module.fit_lm(tuple(prob), *arrays, 2, 5, 1e-4, 1e-3, 1e-10)
    out = np.empty(2)
    with pytest.raises(ValueError, match=what):
        fast.module.fit_cost(tuple(prob), *arrays, out, 2)
    with pytest.raises(ValueError, match="sums"):
        fast.module.fit_schur(tuple(prob), fast.dirs, *_arguments(body)[2],
                              np.empty((2, 1000)), np.empty(1), 2, fast.dirs.shape[2], 1e-3)
    with pytest.raises(ValueError, match="dirs"):
        fast.module.fit_schur(tuple(prob), fast.dirs[:1].copy(), *_arguments(body)[2],
                              np.empty((2, 1000)), np.empty(1000), 2, fast.dirs.shape[2],
                              1e-3)


def test_options_reach_the_compiled_code(bodies, monkeypatch):
    """Each option changes the compiled result as it changes the NumPy one (a term the
    compiled code dropped would pass the other tests only where it is small)."""
    body, pose, transl, y, conf = problem(bodies["makehuman"], "joints", 9, frames=12)
    base = OPTIONS
    kernels = compiled.kernels
    numpy_only(monkeypatch)
    for change in (dict(robust=0.0), dict(limits=0.0), dict(stiffness=1e-2), dict(twist=0.1),
                   dict(iterations=1)):
        options = replace(base, **change)
        prior = solve._priors(body, options)
        fast = kernels(body, prior, options.robust, options.limits)
        want = solve._lm(body, pose.copy(), transl.copy(), y, conf, prior, options)[0]
        got = pose.copy()
        fast.lm(got, transl.copy(), y, conf, options.iterations, solve._DAMPING, solve._RTOL,
                solve._ATOL)
        close(got, want)


def test_one_weighted_bone_of_several_turns_the_least():
    """A joint with several bones of which the weights leave one: the smallest rotation onto
    it (a Procrustes fit would leave the turn about that bone to rounding, and the two paths
    above would part there), the same for inputs a rounding apart."""
    bones = np.array([[0.0, 0.1, 0.0], [0.08, 0.05, 0.0], [-0.08, 0.05, 0.01]])
    rng = np.random.default_rng(3)
    seen = rng.normal(size=(6, 3, 3))
    w = np.zeros((6, 3))
    w[np.arange(6), np.arange(6) % 3] = rng.uniform(0.2, 1.0, size=6)
    got = solve._turns(bones, seen, w)
    wobbled = solve._turns(bones, seen * (1 + 1e-13), w * (1 + 1e-13))
    for f in range(6):
        c = f % 3
        a = bones[c] / np.linalg.norm(bones[c])
        b = seen[f, c] / np.linalg.norm(seen[f, c])
        axis = np.cross(a, b)
        angle = np.arctan2(np.linalg.norm(axis), a @ b)
        want = rotvec_to_matrix(axis / np.linalg.norm(axis) * angle)
        np.testing.assert_allclose(got[f], want, atol=1e-12)
    np.testing.assert_allclose(wobbled, got, atol=1e-11)
    both = np.ones((1, 3))  # several bones weighted: Procrustes, not the first bone's turn
    assert np.abs(solve._turns(bones, seen[:1], both) - got[:1]).max() > 1e-3
