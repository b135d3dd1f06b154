"""Every fast path of the forward pass against the straightforward reference (tests/reference.py):
kernels one by one, then the whole pass on random models, batch shapes, chunking, dtypes,
bounded memory and thread safety."""

from __future__ import annotations

import subprocess
import sys
import threading
import tracemalloc

import numpy as np
import pytest

import posecli.kernels.forward as pipeline
from posecli.errors import PosecliError
from posecli.kernels import ordered, parallel
from posecli.kernels.blendshapes import blend
from posecli.kernels.kinematics import chain_schedule, compose_chains, depth_order, tree_levels
from posecli.kernels.rotations import rotvec_to_matrix
from posecli.model.body import BodyModel
from posecli.model.synthetic import random_model_arrays
from posecli.readers.native import model_from_arrays

from reference import forward_batch, rodrigues, world_transforms

TOL = 1e-9  # float64; the contract is 1e-6, the fast paths reach about 1e-14


def build(dtype=np.float64, **kwargs) -> BodyModel:
    return model_from_arrays(random_model_arrays(**kwargs), source="synthetic", dtype=dtype)


def dense_weights_model(seed=4) -> BodyModel:
    """Every vertex influenced by every joint (no top-4 sparsity to lean on)."""
    arrays = random_model_arrays(40, 7, 3, seed=seed)
    w = np.random.default_rng(seed).random((40, 7)) + 0.05
    arrays["weights"] = w / w.sum(axis=1, keepdims=True)
    return model_from_arrays(arrays, source="synthetic", dtype=np.float64)


def loose_weights_model() -> BodyModel:
    """Weights whose rows sum to 1 only within the reader's tolerance, kept as they are."""
    m = build(num_vertices=30, num_joints=5, num_betas=2, seed=8)
    scale = 1 + 5e-5 * np.random.default_rng(0).uniform(-1, 1, size=(30, 1))
    return BodyModel(v_template=m.v_template, faces=m.faces, weights=m.weights * scale,
                     parents=m.parents, J_regressor=m.J_regressor, shapedirs=m.shapedirs,
                     posedirs=m.posedirs, joint_names=m.joint_names, shape_names=m.shape_names)


MODELS = {
    "smpl-tree": lambda: build(num_vertices=60, num_joints=24, num_betas=10),
    "unsorted-parents": lambda: build(num_vertices=50, num_joints=9, num_betas=4, seed=3),
    "single-joint": lambda: build(num_vertices=20, num_joints=1, num_betas=2),
    "chain-50": lambda: build(num_vertices=120, num_joints=50, num_betas=3,
                              parents=np.arange(-1, 49)),
    "no-correctives": lambda: build(num_vertices=40, num_joints=6, num_betas=2,
                                    pose_correctives=False),
    "no-betas": lambda: build(num_vertices=40, num_joints=6, num_betas=0),
    "all-joints-influence": dense_weights_model,
    "weights-not-normalised": loose_weights_model,
}


def inputs(model, batch, seed=1):
    rng = np.random.default_rng(seed)
    return (rng.normal(scale=0.8, size=batch + (model.num_joints, 3)),
            rng.normal(size=batch + (model.num_betas,)), rng.normal(size=batch + (3,)))


def check(out, ref, tol=TOL):
    for got, want in zip((out.vertices, out.joints, out.transforms), ref, strict=True):
        assert got.shape == want.shape
        np.testing.assert_allclose(got, want, atol=tol, rtol=0)


# Kernels ---------------------------------------------------------------------------------------
def test_rotvec_to_matrix_matches_plain_rodrigues():
    rng = np.random.default_rng(0)
    r = rng.normal(size=(200, 3))
    r[:40] *= 10.0 ** rng.uniform(-12, -3, size=(40, 1))  # both sides of the series threshold
    r[40] = 0.0
    r[41] = [np.pi, 0, 0]
    r[42] = np.array([1.0, -2.0, 0.5]) / np.linalg.norm([1.0, -2.0, 0.5]) * (np.pi - 1e-7)
    got = rotvec_to_matrix(r)
    want = np.stack([rodrigues(v) for v in r])
    np.testing.assert_allclose(got, want, atol=1e-14, rtol=0)
    np.testing.assert_array_equal(got[40], np.eye(3))
    out = np.empty((4, 50, 3, 3))
    assert rotvec_to_matrix(r.reshape(4, 50, 3), out=out) is out
    np.testing.assert_array_equal(out.reshape(200, 3, 3), got)


def test_rotvec_to_matrix_float32_stays_float32():
    r = np.random.default_rng(1).normal(size=(30, 3))
    got = rotvec_to_matrix(r.astype(np.float32))
    assert got.dtype == np.float32
    np.testing.assert_allclose(got, np.stack([rodrigues(v) for v in r]), atol=2e-6)


TREES = {
    "smpl": np.array([-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19,
                      20, 21]),
    "chain-50": np.arange(-1, 49),
    "star": np.array([-1] + [0] * 9),
    "unsorted": np.array([3, 3, 0, -1, 1, 2, 5]),
    "single": np.array([-1]),
}


@pytest.mark.parametrize("tree", TREES)
def test_pointer_jumping_composes_like_the_recursion(tree):
    parents = TREES[tree]
    n = len(parents)
    rng = np.random.default_rng(2)
    rot = rotvec_to_matrix(rng.normal(size=(3, n, 3)))
    joints = rng.normal(size=(3, n, 3))
    local = np.zeros((3, n, 3, 4))
    local[:, :, :, :3] = rot
    has_parent = parents >= 0
    offsets = joints.copy()
    offsets[:, has_parent] -= joints[:, parents[has_parent]]
    local[:, :, :, 3] = offsets
    got = compose_chains(local, chain_schedule(parents))
    for b in range(3):
        want = np.stack(world_transforms(rot[b], joints[b], parents))
        np.testing.assert_allclose(got[b], want[:, :3], atol=1e-12)
    depth = max(len(tree_levels(parents)) - 1, 0)
    assert len(chain_schedule(parents)) == (depth).bit_length()


@pytest.mark.parametrize("tree", TREES)
def test_depth_order_puts_parents_first_and_makes_steps_slices(tree):
    parents = TREES[tree]
    order = depth_order(parents)
    assert sorted(order.tolist()) == list(range(len(parents)))
    position = np.argsort(order)
    renumbered = np.where(parents[order] < 0, -1, position[np.maximum(parents[order], 0)])
    assert all(p < j for j, p in enumerate(renumbered))
    assert all(isinstance(s, slice) for s, _ in chain_schedule(renumbered))


def test_chain_schedule_refuses_a_cycle():
    with pytest.raises(PosecliError, match="cycle"):
        chain_schedule(np.array([-1, 2, 1]))


def test_shape_blend_is_base_plus_each_direction_in_turn():
    m = build(num_vertices=30, num_joints=4, num_betas=5)
    betas = np.random.default_rng(3).normal(size=(2, 5))
    got = blend(m.v_template, m.shapedirs, betas)
    for b in range(2):
        want = np.zeros_like(m.v_template)
        for k in range(5):  # the documented order, term by term, the template last
            want = want + m.shapedirs[:, :, k] * betas[b, k]
        np.testing.assert_array_equal(got[b], want + m.v_template)


def test_blend_product_matches_a_column_loop():
    rng = np.random.default_rng(4)
    rows, base = rng.normal(size=(9, 70)), rng.normal(size=70)
    panels = ordered.pack_panels(base, rows.T)
    coeffs = rng.normal(size=(5, 9))
    cols = np.array([2, 0, 7, 8], dtype=np.int64)
    out = ordered.blend(panels, coeffs, cols, np.empty((5, panels.padded)))
    for b in range(5):
        want = np.zeros(70)
        for q in cols:
            want = want + coeffs[b, q] * rows[q]
        np.testing.assert_array_equal(out[b, :70], want + base)


def test_skinning_kernel_matches_a_vertex_loop():
    rng = np.random.default_rng(4)
    n, v, j = 3, 25, 6
    a = rng.normal(size=(n, j, 3, 4))
    w = rng.random((v, j)) * (rng.random((v, j)) < 0.6)
    w[:, 1] += 0.1
    p = rng.normal(size=(n, v, 3))
    t = rng.normal(size=(n, 3))
    columns = np.zeros((n, j, 4, 4))
    columns[..., :3] = a.transpose(0, 1, 3, 2)  # the kernel's layout: by columns
    out = ordered.lbs(columns.reshape(n, j, 16), ordered.influences(w), p.reshape(n, 3 * v), t,
                      np.empty((n, v, 3)))
    for b in range(n):
        for k in range(v):
            m = sum(w[k, i] * a[b, i] for i in range(j))
            np.testing.assert_allclose(out[b, k], m[:, :3] @ p[b, k] + m[:, 3] + t[b],
                                       atol=1e-13)


# The whole forward pass ---------------------------------------------------------------------------
@pytest.mark.parametrize("name", MODELS)
def test_forward_matches_reference(name):
    model = MODELS[name]()
    pose, betas, transl = inputs(model, (3,))
    check(model.forward(pose, betas, transl), forward_batch(model, pose, betas, transl))


def test_unsorted_case_really_is_unsorted():
    parents = MODELS["unsorted-parents"]().parents
    assert any(p > j for j, p in enumerate(parents))
    assert parents[0] != -1  # joint 0 is not the root: the pose feature still leaves out joint 0


@pytest.mark.parametrize("batch", [(), (1,), (2, 3), (0,)])
def test_batch_shapes(batch):
    model = MODELS["unsorted-parents"]()
    pose, betas, transl = inputs(model, batch)
    out = model.forward(pose, betas, transl)
    assert out.vertices.shape == batch + (model.num_vertices, 3)
    assert out.joints.shape == batch + (model.num_joints, 3)
    assert out.transforms.shape == batch + (model.num_joints, 4, 4)
    if 0 not in batch:
        check(out, forward_batch(model, pose, betas, transl))


def test_inputs_broadcast_against_each_other():
    model = MODELS["smpl-tree"]()
    rng = np.random.default_rng(5)
    pose = rng.normal(size=(2, 1, 24, 3))
    betas = rng.normal(size=(3, 10))
    transl = rng.normal(size=(2, 3, 3))
    out = model.forward(pose, betas, transl)
    assert out.vertices.shape == (2, 3, 60, 3)
    check(out, forward_batch(model, pose, betas, transl))


@pytest.mark.parametrize("which", ["flat", "matrices", "no-pose", "no-betas", "no-transl",
                                   "short-betas", "nothing"])
def test_every_input_form(which):
    model = MODELS["unsorted-parents"]()
    pose, betas, transl = inputs(model, (4,))
    ref_pose, ref_betas = pose, betas
    if which == "flat":
        pose = pose.reshape(4, -1)
    elif which == "matrices":
        pose = ref_pose = np.stack([[rodrigues(r) for r in frame] for frame in pose])
    elif which == "no-pose":
        pose = ref_pose = None
    elif which == "no-betas":
        betas = ref_betas = None
    elif which == "no-transl":
        transl = None
    elif which == "short-betas":
        betas = ref_betas = betas[:, :2]
    elif which == "nothing":
        pose = betas = transl = ref_pose = ref_betas = None
    check(model.forward(pose, betas, transl), forward_batch(model, ref_pose, ref_betas, transl))


@pytest.mark.parametrize("moving", [[], [3], [2, 3, 7], [5, 23], [1, 2, 3, 4, 5, 6, 22, 23]])
@pytest.mark.parametrize("with_betas", [True, False])
def test_joints_at_rest_are_left_out_exactly(moving, with_betas):
    model = MODELS["smpl-tree"]()
    pose, betas, transl = inputs(model, (3,))
    keep = np.zeros((3, 24, 1))
    for frame, j in enumerate(moving):  # each frame turns its own joints, plus the root
        keep[frame % 3, j] = 1
    keep[:, 0] = 1
    pose = pose * keep
    betas = betas if with_betas else None
    out = model.forward(pose, betas, transl)
    check(out, forward_batch(model, pose, betas, transl))
    np.testing.assert_allclose(out.vertices, model.forward(pose, betas, transl,
                                                           chunk_size=1).vertices, atol=1e-12)


@pytest.mark.parametrize(("moving", "columns"), [
    ([], []),
    ([1], [(19, 28)]),
    ([1, 2, 3, 5], [(19, 46), (55, 64)]),
    ([22], [(208, 217)]),
    (list(range(12, 23)), [(118, 217)]),
])
@pytest.mark.parametrize("with_betas", [True, False])
def test_only_live_columns_are_read(monkeypatch, moving, columns, with_betas):
    model = MODELS["smpl-tree"]()  # 10 betas, then 9 feature columns per joint 1..23
    seen = []
    product = ordered.blend
    monkeypatch.setattr(ordered, "blend", lambda panels, coeffs, cols, *a: seen.append(
        cols.tolist()) or product(panels, coeffs, cols, *a))
    pose = np.zeros((2, 24, 3))
    for k, j in enumerate(moving):  # joint j + 1 turned in one of the two frames
        pose[k % 2, j + 1] = [0.1, 0.2, 0.3]
    betas = np.ones((2, 10)) if with_betas else None
    model.forward(pose, betas)
    want = (list(range(10)) if with_betas else []) + \
        [c for lo, hi in columns for c in range(lo, hi)]
    assert seen == [want]


@pytest.mark.parametrize("chunk", [1, 2, 3, 5, 11, 64])
def test_chunked_equals_unchunked(chunk):
    model = MODELS["smpl-tree"]()
    pose, betas, transl = inputs(model, (11,))
    whole = model.forward(pose, betas, transl)
    part = model.forward(pose, betas, transl, chunk_size=chunk)
    for a, b in zip((whole.vertices, whole.joints, whole.transforms),
                    (part.vertices, part.joints, part.transforms), strict=True):
        np.testing.assert_allclose(a, b, atol=1e-12, rtol=0)
    check(part, forward_batch(model, pose, betas, transl))


@pytest.mark.parametrize("threads", [2, 3, 7])
@pytest.mark.parametrize("method", ["lbs", "dqs", "cor"])
def test_columns_and_vertices_split_over_threads_give_the_same_bits(monkeypatch, threads, method):
    model = MODELS["unsorted-parents"]()
    pose, betas, transl = inputs(model, (3,))
    whole = model.forward(pose, betas, transl, skinning=method)
    monkeypatch.setattr(pipeline, "_MIN_SPLIT", 1)
    parallel.set_threads(threads)
    try:
        for k in range(3):  # one frame at a time: its columns and vertices are split
            part = model.forward(pose[k], betas[k], transl[k], skinning=method)
            np.testing.assert_array_equal(part.vertices, whole.vertices[k])
        frames = model.forward(pose, betas, transl, skinning=method, chunk_size=1)
    finally:
        parallel.set_threads(parallel._default())
    np.testing.assert_array_equal(frames.vertices, whole.vertices)


@pytest.mark.parametrize("name", ["smpl-tree", "unsorted-parents", "weights-not-normalised"])
def test_float32_path(name):
    model = MODELS[name]()
    pose, betas, transl = inputs(model, (3,))
    out = model.astype(np.float32).forward(pose, betas, transl)
    assert out.vertices.dtype == out.joints.dtype == out.transforms.dtype == np.float32
    check(out, forward_batch(model, pose, betas, transl), tol=5e-5)


def test_outputs_are_fresh_arrays_and_inputs_untouched():
    model = MODELS["smpl-tree"]()
    pose, betas, transl = inputs(model, (2,))
    keep = pose.copy(), betas.copy(), transl.copy()
    a = model.forward(pose, betas, transl)
    b = model.forward(pose, betas, transl)
    for x, y in ((pose, keep[0]), (betas, keep[1]), (transl, keep[2])):
        np.testing.assert_array_equal(x, y)
    assert a.vertices is not b.vertices and not np.shares_memory(a.vertices, b.vertices)
    assert a.vertices.flags.c_contiguous and a.vertices.flags.writeable
    np.testing.assert_array_equal(a.transforms[..., 3, :], np.broadcast_to([0, 0, 0, 1],
                                                                            (2, 24, 4)))
    assert not np.signbit(a.vertices[a.vertices == 0]).any()


def test_concurrent_callers_do_not_share_scratch():
    model = MODELS["smpl-tree"]()
    batches = [inputs(model, (9,), seed=s) for s in range(4)]
    expected = [model.forward(*args).vertices for args in batches]
    got: dict = {}

    def work(i):
        for _ in range(20):
            got[i] = model.forward(*batches[i]).vertices

    threads = [threading.Thread(target=work, args=(i,)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for i in range(4):
        np.testing.assert_array_equal(got[i], expected[i])


def test_long_batch_memory_stays_near_the_output():
    # 72 MB of vertices against scratch bounded by the chunk (a few MB).
    model = build(np.float32, num_vertices=2000, num_joints=8, num_betas=4, seed=9)
    pose, betas, transl = (a.astype(np.float32) for a in inputs(model, (3000,)))
    model.forward(pose[:1], betas[:1], transl[:1])  # plan built outside the measurement
    tracemalloc.start()
    try:
        out = model.forward(pose, betas, transl)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 1.5 * out.vertices.nbytes, (peak, out.vertices.nbytes)


@pytest.mark.parametrize("bad", [0, -3, 2.5, True, "8", None])
def test_bad_chunk_size(bad):
    model = MODELS["single-joint"]()
    if bad is None:
        model.forward(chunk_size=bad)
        return
    with pytest.raises(PosecliError, match="chunk_size: expected a positive integer"):
        model.forward(chunk_size=bad)


def test_batches_that_do_not_broadcast():
    model = MODELS["unsorted-parents"]()
    with pytest.raises(PosecliError, match="batch shapes that broadcast.*pose \\(2,\\).*betas "
                                           "\\(3,\\)"):
        model.forward(np.zeros((2, 9, 3)), np.zeros((3, 4)))


def test_pose_path_imports_nothing_heavy():
    code = ("import sys, numpy as np, posecli\n"
            "m = posecli.load_model('tiny')\n"
            "m.forward(np.zeros((2, 24, 3)), np.zeros(4), np.zeros(3))\n"
            "print(sorted(k for k in ('scipy', 'torch', 'trimesh', 'threadpoolctl', 'smplx')"
            " if k in sys.modules))\n")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                            check=True)
    assert result.stdout.strip() == "[]"
