"""The fixed-order kernels (posecli/kernels/ordered.py): the compiled module's every variant gives
the NumPy code's bits on any shape; the element-wise functions are accurate; the safety net
refuses a compiled module that computes another bit."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from posecli.kernels import ordered

compiled = pytest.importorskip("posecli.kernels._ordered")


def _variants():
    names = ["generic"]
    try:
        compiled.set_variant("avx2")
        names.append("avx2")
    except ValueError:
        pass
    compiled.set_variant(names[-1])
    return names


VARIANTS = _variants()


@pytest.fixture(params=VARIANTS)
def variant(request):
    before = compiled.variant()
    compiled.set_variant(request.param)
    yield request.param
    compiled.set_variant("avx2" if before == "avx2" else "generic")


@settings(max_examples=60, deadline=None)
@given(rows=st.integers(1, 40), columns=st.integers(1, 300), frames=st.integers(1, 14),
       dtype=st.sampled_from([np.float32, np.float64]), seed=st.integers(0, 2**32 - 1),
       data=st.data())
def test_compiled_blend_equals_numpy_bit_for_bit(rows, columns, frames, dtype, seed, data):
    rng = np.random.default_rng(seed)
    panels = ordered.pack_panels(rng.normal(size=columns).astype(dtype),
                                 rng.normal(size=(columns, rows)).astype(dtype))
    coeffs = rng.normal(size=(frames, rows)).astype(dtype)
    coeffs[:, rng.random(rows) < 0.3] = 0
    cols = np.array(data.draw(st.lists(st.integers(0, rows - 1), max_size=2 * rows)),
                    dtype=np.int64)
    count = panels.packed.shape[0]
    p0 = data.draw(st.integers(0, count))
    p1 = data.draw(st.integers(p0, count))
    mine = np.full((frames, panels.padded), 7, dtype=dtype)
    want = mine.copy()
    for name in VARIANTS:
        compiled.set_variant(name)
        compiled.blend(coeffs, cols, panels.packed, panels.base, mine, frames, rows, count, p0,
                       p1, dtype == np.float64)
        ordered._blend_numpy(panels, coeffs, cols, want, p0, p1)
        assert mine.tobytes() == want.tobytes(), name


@settings(max_examples=60, deadline=None)
@given(vertices=st.integers(1, 90), joints=st.integers(1, 12), frames=st.integers(1, 6),
       dtype=st.sampled_from([np.float32, np.float64]), seed=st.integers(0, 2**32 - 1),
       translate=st.booleans(), data=st.data())
def test_compiled_lbs_equals_numpy_bit_for_bit(vertices, joints, frames, dtype, seed, translate,
                                              data):
    rng = np.random.default_rng(seed)
    w = rng.random((vertices, joints)) * (rng.random((vertices, joints)) < 0.4)
    w[np.arange(vertices), rng.integers(0, joints, vertices)] += 0.5
    infl = ordered.influences(w.astype(dtype))
    skin = rng.normal(size=(frames, joints, 16)).astype(dtype)
    posed = rng.normal(size=(frames, 3 * vertices + 5)).astype(dtype)
    transl = rng.normal(size=(frames, 3)).astype(dtype) if translate else None
    v0 = data.draw(st.integers(0, vertices))
    v1 = data.draw(st.integers(v0, vertices))
    want = np.full((frames, vertices, 3), 3, dtype=dtype)
    ordered._lbs_numpy(skin, infl, posed, transl, want, v0, v1)
    for name in VARIANTS:
        compiled.set_variant(name)
        mine = np.full_like(want, 3)
        compiled.lbs(skin, infl.offsets, infl.joints, infl.weights, posed,
                     b"" if transl is None else transl, mine, frames, joints, vertices,
                     posed.shape[1], v0, v1, transl is not None, dtype == np.float64)
        assert mine.tobytes() == want.tobytes(), name


def test_a_frame_alone_and_among_others_in_the_compiled_blend(variant):
    """The rows kernels (6 and 3 frames at a time) and the one-row kernel agree."""
    rng = np.random.default_rng(1)
    panels = ordered.pack_panels(rng.normal(size=999).astype(np.float32),
                                 rng.normal(size=(999, 50)).astype(np.float32))
    coeffs = rng.normal(size=(13, 50)).astype(np.float32)
    cols = np.arange(50, dtype=np.int64)
    many = ordered.blend(panels, coeffs, cols, np.empty((13, panels.padded), np.float32))
    for k in range(13):
        one = ordered.blend(panels, coeffs[k:k + 1], cols, np.empty((1, panels.padded),
                                                                    np.float32))
        assert one.tobytes() == many[k:k + 1].tobytes()


@pytest.mark.parametrize("call", [
    lambda: compiled.blend(np.zeros((2, 3)), np.array([3]), np.zeros((1, 3, 8)), np.zeros(8),
                           np.zeros((2, 8)), 2, 3, 1, 0, 1, True),
    lambda: compiled.blend(np.zeros((2, 3)), np.array([0]), np.zeros((1, 3, 8)), np.zeros(8),
                           np.zeros((1, 8)), 2, 3, 1, 0, 1, True),
    lambda: compiled.blend(np.zeros((2, 3)), np.array([0]), np.zeros((1, 3, 8)), np.zeros(8),
                           np.zeros((2, 8)), 2, 3, 1, 0, 2, True),
    lambda: compiled.lbs(np.zeros((1, 2, 16)), np.array([0, 1]), np.array([2]), np.ones(1),
                         np.zeros((1, 3)), b"", np.zeros((1, 1, 3)), 1, 2, 1, 3, 0, 1, False,
                         True),
    lambda: compiled.lbs(np.zeros((1, 2, 16)), np.array([0, 0]), np.array([0]), np.ones(1),
                         np.zeros((1, 3)), b"", np.zeros((1, 1, 3)), 1, 2, 1, 3, 0, 1, False,
                         True),
    lambda: compiled.lbs(np.zeros((1, 2, 16)), np.array([0, 1]), np.array([0]), np.ones(1),
                         np.zeros((1, 2)), b"", np.zeros((1, 1, 3)), 1, 2, 1, 3, 0, 1, False,
                         True),
], ids=["column", "short-out", "panels", "joint", "no-influence", "short-posed"])
def test_compiled_kernels_refuse_arguments_out_of_range(call):
    with pytest.raises(ValueError):
        call()


def test_a_compiled_module_that_differs_by_one_bit_is_not_used():
    class OneUlpOff:
        @staticmethod
        def blend(coeffs, cols, packed, base, out, *args):
            compiled.blend(coeffs, cols, packed, base, out, *args)
            out.view(np.uint32 if out.dtype == np.float32 else np.uint64)[0, 0] ^= 1

        lbs = staticmethod(compiled.lbs)

    assert ordered._self_check(compiled)
    assert not ordered._self_check(OneUlpOff)


def test_convention_outputs_have_no_negative_zero():
    panels = ordered.pack_panels(np.array([-0.0, 1.0]), np.array([[0.0], [-1.0]]))
    out = ordered.blend(panels, np.array([[1.0]]), np.array([0]), np.empty((1, 8)))
    assert not np.signbit(out[0, 0]) and out[0, 1] == 0 and not np.signbit(out[0, 1])


# Element-wise functions -------------------------------------------------------------------------
@pytest.mark.parametrize(("x", "ulps"), [
    (np.concatenate([np.linspace(-40, 40, 400_001), [0.0, -0.0, 1e-300, np.pi, -np.pi / 2]]), 1),
    (np.random.default_rng(0).uniform(-1e5, 1e5, 10_000), 2),  # far beyond any angle of a pose
])
def test_sincos_within_an_ulp_or_two_of_libm(x, ulps):
    s, c = ordered.sincos(x)
    for mine, ref in ((s, np.sin(x)), (c, np.cos(x))):
        assert (np.abs(mine - ref) / np.spacing(np.maximum(np.abs(ref), 1e-300))).max() <= ulps
    assert ordered.sincos(np.array([0.0]))[1][0] == 1.0
    assert np.isnan(ordered.sincos(np.array([np.nan, np.inf]))[0]).all()


def test_exp_within_one_ulp_of_libm():
    x = np.concatenate([np.linspace(-700, 700, 200_001), np.linspace(-1, 1, 100_001)])
    ref = np.exp(x)
    assert (np.abs(ordered.exp(x) - ref) / np.spacing(ref)).max() <= 1.0
    assert ordered.exp(np.array([0.0]))[0] == 1.0
    np.testing.assert_array_equal(ordered.exp(np.array([-1e4, 1e4])), [0.0, np.inf])


@given(st.lists(st.floats(-1e6, 1e6), min_size=0, max_size=300))
def test_tree_sum_is_close_to_the_exact_sum(values):
    got = ordered.tree_sum(np.array(values, dtype=np.float64))
    exact = math.fsum(values)
    assert abs(got - exact) <= 1e-12 * max(1.0, sum(abs(v) for v in values))


def test_tree_sum_pairs_neighbours_whatever_the_batch():
    x = np.random.default_rng(2).normal(size=(37, 5))
    whole = ordered.tree_sum(x, axis=0)
    for k in range(5):
        assert ordered.tree_sum(x[:, k]) == whole[k]
    assert ordered.tree_sum(np.zeros((0, 3))).shape == (3,)


def test_compose_matmul3_apply3_and_regress_against_numpy():
    rng = np.random.default_rng(3)
    a, b = rng.normal(size=(2, 4, 7, 3, 4))

    def full(m):
        return np.concatenate([m, np.broadcast_to([0, 0, 0, 1.0], m.shape[:-2] + (1, 4))], -2)

    np.testing.assert_allclose(ordered.compose(a, b), (full(a) @ full(b))[..., :3, :],
                               atol=1e-13)
    np.testing.assert_allclose(ordered.matmul3(a[..., :3], b[..., :3]),
                               a[..., :3] @ b[..., :3], atol=1e-13)
    np.testing.assert_allclose(ordered.apply3(a[..., :3], b[..., 0, :3]),
                               np.einsum("...ij,...j->...i", a[..., :3], b[..., 0, :3]),
                               atol=1e-13)
    reg = rng.random((5, 40)) * (rng.random((5, 40)) < 0.3)
    vals = rng.normal(size=(40, 3, 2))
    np.testing.assert_allclose(ordered.regress(reg, vals), np.einsum("jv,vab->jab", reg, vals),
                               atol=1e-13)
