"""posecli/kernels/ordered.py and parallel.py against plain implementations written here: the
behaviours wrong versions of them got past the rest of the suite with (tools/mutants.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from posecli.kernels import ordered, parallel


def test_sincos_against_libm_in_every_quadrant_and_far_out():
    """math.sin / math.cos (correctly rounded in practice) at every quadrant of several turns
    and at arguments up to 1e5, where the reduction's third part of pi/2 matters."""
    x = np.concatenate([np.linspace(-13.0, 13.0, 4001), np.linspace(9.0e4, 1.0e5, 4001)])
    sin, cos = ordered.sincos(x)
    want_sin = np.array([math.sin(v) for v in x])
    want_cos = np.array([math.cos(v) for v in x])
    # within two units in the last place of the larger of the value and 2**-30
    for got, want in ((sin, want_sin), (cos, want_cos)):
        ulp = np.spacing(np.maximum(np.abs(want), 2.0 ** -30))
        assert np.max(np.abs(got - want) / ulp) <= 2.0


def test_exp_against_libm():
    x = np.linspace(-700.0, 700.0, 20001)
    want = np.array([math.exp(v) for v in x])
    assert np.max(np.abs(ordered.exp(x) - want) / np.spacing(want)) <= 1.0


def test_compose_is_the_product_of_4x4_matrices():
    rng = np.random.default_rng(1)
    a, b = rng.normal(size=(5, 3, 4)), rng.normal(size=(5, 3, 4))

    def full(m):
        out = np.zeros((4, 4))
        out[:3], out[3, 3] = m, 1.0
        return out
    want = np.stack([(full(x) @ full(y))[:3] for x, y in zip(a, b, strict=True)])
    np.testing.assert_allclose(ordered.compose(a, b), want, atol=1e-12)


@pytest.mark.parametrize("count", [1, 2, 3, 5, 7, 8, 13])
def test_tree_sum_of_small_integers_is_exact(count):
    values = np.arange(1.0, count + 1.0)
    assert ordered.tree_sum(values) == count * (count + 1) / 2


def test_regress_is_the_dense_product():
    rng = np.random.default_rng(2)
    reg = rng.random((4, 30)) * (rng.random((4, 30)) < 0.4)
    values = rng.normal(size=(30, 3))
    np.testing.assert_allclose(ordered.regress(reg, values), reg @ values, atol=1e-12)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("columns", [5, 16, 21, 37])
def test_blend_of_packed_panels_is_coefficients_times_rows_plus_base(dtype, columns):
    """Column counts that are and are not whole panels (16 float32 or 8 float64 each)."""
    rng = np.random.default_rng(columns)
    rows = rng.normal(size=(6, columns)).astype(dtype)
    base = rng.normal(size=columns).astype(dtype)
    coeffs = rng.normal(size=(3, 6)).astype(dtype)
    panels = ordered.pack_panels(base, rows.T)
    out = np.empty((3, panels.padded), dtype)
    ordered.blend(panels, coeffs, np.arange(6, dtype=np.int64), out)
    want = coeffs.astype(np.float64) @ rows.astype(np.float64) + base
    tol = 1e-5 if dtype == np.float32 else 1e-12
    np.testing.assert_allclose(out[:, :columns], want, atol=tol)


@pytest.mark.parametrize("numpy_code", [False, True])
def test_lbs_moves_by_the_blended_transforms_translation_too(numpy_code, monkeypatch):
    if numpy_code:
        monkeypatch.setattr(ordered, "_compiled", None)
    rng = np.random.default_rng(3)
    n, n_j, n_v = 2, 4, 9
    weights = rng.random((n_v, n_j)) * (rng.random((n_v, n_j)) < 0.7)
    weights[:, 0] += 0.1
    weights /= weights.sum(axis=1, keepdims=True)
    mats = rng.normal(size=(n, n_j, 3, 4))
    # skin[b, j, 4 d + c] = A[b, j, c, d] (by columns, the last row of each column 0)
    skin = np.zeros((n, n_j, 4, 4))
    skin[:, :, :, :3] = np.swapaxes(mats, -1, -2)
    skin = np.ascontiguousarray(skin.reshape(n, n_j, 16))
    points = rng.normal(size=(n, n_v, 3))
    out = np.empty((n, n_v, 3))
    ordered.lbs(skin, ordered.influences(weights), np.ascontiguousarray(points.reshape(n, -1)),
                None, out, 0, n_v)
    # want[b, v, c] = sum_j w[v, j] (A[b, j, c, :3] p[b, v] + A[b, j, c, 3])
    want = (np.einsum("vj,bjcd,bvd->bvc", weights, mats[..., :3], points)
            + np.einsum("vj,bjc->bvc", weights, mats[..., 3]))
    np.testing.assert_allclose(out, want, atol=1e-12)


# parallel ------------------------------------------------------------------------------------

@pytest.mark.parametrize("text, want", [("3", 3), ("1", 1), ("12", 12), ("0", None),
                                        ("-2", None), ("abc", None), ("", None), ("9999", None),
                                        ("\u00b3", None)])
def test_posecli_threads_is_read(monkeypatch, text, want):
    monkeypatch.setattr(parallel.os, "sched_getaffinity", lambda pid: {0, 1, 2, 3, 4},
                        raising=False)
    monkeypatch.setenv("POSECLI_THREADS", text)
    assert parallel._default() == (5 if want is None else want)


def test_default_threads_are_at_most_eight(monkeypatch):
    monkeypatch.delenv("POSECLI_THREADS", raising=False)
    monkeypatch.setattr(parallel.os, "sched_getaffinity", lambda pid: set(range(64)),
                        raising=False)
    assert parallel._default() == 8


@pytest.fixture
def threads():
    before = parallel.thread_count()
    yield parallel.set_threads
    parallel.set_threads(before)


def test_set_threads_below_one_means_one(threads):
    threads(0)
    assert parallel.thread_count() == 1
    threads(-3)
    assert parallel.thread_count() == 1


@pytest.mark.parametrize("count", [1, 2, 3])
def test_run_runs_every_task_and_raises_a_workers_error(threads, count):
    threads(count)
    done = []
    parallel.run([lambda k=k: done.append(k) for k in range(5)])
    assert sorted(done) == [0, 1, 2, 3, 4]

    def fail():
        raise ValueError("task 3")
    tasks = [lambda: None, lambda: None, lambda: None, fail, lambda: None]
    with pytest.raises(ValueError, match="task 3"):
        parallel.run(tasks)
