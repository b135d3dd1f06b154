"""Arithmetic in a fixed order: the same bits on every machine, by construction.

Every value posecli's forward pass computes is a chain of IEEE 754 operations (``+ - * /`` and
``sqrt``, each correctly rounded) whose order is written here and depends only on the model, never
on the CPU, the BLAS library, the number of threads, the batch or the frames beside it. Nothing
here calls BLAS (whose sums run in an order of the library's choosing, with or without fused
multiply-adds), a NumPy reduction (whose pairwise blocking and vector width are NumPy's), or a
library ``sin``/``cos`` (whose last bit differs between libm builds and NumPy's SIMD paths).

- :func:`sincos`: Cody-Waite reduction by pi/2 and fdlibm's minimax polynomials, in float64.
- :func:`blend`: ``out[b, w] = ((0 + c[b, q_1] B[q_1, w]) + c[b, q_2] B[q_2, w] + ...) + base[w]``,
  the terms in the order of the columns ``q`` given, each product rounded before it is added, the
  large constant (the template) last, so that only one sum rounds at its magnitude.
- :func:`lbs`: ``T = w_1 A_{j_1} + w_2 A_{j_2} + ...`` over a vertex's influences in increasing
  joint order, then ``out_c = ((T_c0 x + T_c1 y) + T_c2 z) + T_c3``, then ``+ transl_c``.
- :func:`compose`: products of 3x4 rigid transforms, each entry ``(a0 b0 + a1 b1) + a2 b2``.

Every output ends with ``+ 0`` (or the blend's ``+ base``, ``+0`` where the base is zero), which
turns ``-0`` into ``+0``. That makes leaving out a term whose
coefficient is zero exact (it could only change the sign of a zero), so the columns of joints at
rest can be skipped in one chunk of frames and not in another with the same result.

:func:`blend` and :func:`lbs` run in the compiled module ``posecli.kernels._ordered`` where it
was built (a C file written to these same orders, with fused multiply-adds disabled), else in
the NumPy code below; both give the same bits, which :func:`self_check` confirms before the
compiled code is first used (``POSECLI_KERNELS=numpy`` forces the NumPy code).
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

__all__ = ["PANEL_BYTES", "Influences", "Panels", "apply3", "blend", "compiled_module", "compose",
           "exp", "influences", "kernels_in_use", "lbs", "matmul3", "pack_panels", "regress",
           "sincos", "tree_sum"]

# Columns of a packed basis come in panels of 64 bytes (16 float32 or 8 float64): one cache line
# a row (measured faster than panels of 256 bytes, at one frame and at many).
PANEL_BYTES = 64

# fdlibm (k_sin.c, k_cos.c, e_rem_pio2.c): pi/2 in three parts (the first two with 33 bits, so
# k * part is exact for |k| < 2**20) and the minimax coefficients on [-pi/4, pi/4].
_PIO2 = (1.57079632673412561417e+00, 6.07710050630396597660e-11, 2.02226624879595063154e-21)
_TWO_OVER_PI = 6.36619772367581382433e-01
_SIN = (-1.66666666666666324348e-01, 8.33333333332248946124e-03, -1.98412698298579493134e-04,
        2.75573137070700676789e-06, -2.50507602534068634195e-08, 1.58969099521155010221e-10)
_COS = (4.16666666666666019037e-02, -1.38888888888741095749e-03, 2.48015872894767294178e-05,
        -2.75573143513906633035e-07, 2.08757232129817482790e-09, -1.13596475577881948265e-11)


def sincos(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(sin x, cos x)`` in float64, within about one unit in the last place for
    ``|x| < 2**20 pi / 2`` (and deterministic, if less accurate, beyond).

    x : (...) float, radians  ->  two (...) float64 arrays
    """
    with np.errstate(invalid="ignore"):  # NaN and inf in, NaN out
        return _sincos(np.asarray(x, dtype=np.float64))


def _sincos(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    k = np.rint(x * _TWO_OVER_PI)
    r = x - k * _PIO2[0]
    r = r - k * _PIO2[1]
    r = r - k * _PIO2[2]
    z = r * r
    # sin r = r + r^3 (S1 + z (S2 + ... + z S6))
    p = _SIN[5]
    for c in _SIN[4:0:-1]:
        p = p * z + c
    s = r + (z * r) * (_SIN[0] + z * p)
    # cos r = w + (((1 - w) - z / 2) + z^2 (C1 + ... + z^5 C6)),  w = 1 - z / 2
    q = _COS[5]
    for c in _COS[4::-1]:
        q = q * z + c
    hz = 0.5 * z
    w = 1.0 - hz
    c = w + (((1.0 - w) - hz) + (z * z) * q)
    quadrant = np.asarray(np.nan_to_num(np.fmod(k, 4.0)), dtype=np.int64) & 3
    sin = np.choose(quadrant, (s, c, -s, -c))
    cos = np.choose(quadrant, (c, -s, -c, s))
    return sin + 0.0, cos + 0.0


# fdlibm (e_exp.c): ln 2 in two parts and the minimax coefficients of the remainder.
_LN2 = (6.93147180369123816490e-01, 1.90821492927058770002e-10)
_INV_LN2 = 1.44269504088896338700e+00
_EXP = (1.66666666666666019037e-01, -2.77777777770155933842e-03, 6.61375632143793436117e-05,
        -1.65339022054652515390e-06, 4.13813679705723846039e-08)


def exp(x: np.ndarray) -> np.ndarray:
    """``e**x`` in float64, within about one unit in the last place (0 below -745, inf above
    709.8), the same bits everywhere.  x : (...) float  ->  (...) float64"""
    x = np.clip(np.asarray(x, dtype=np.float64), -746.0, 710.0)
    k = np.rint(x * _INV_LN2)
    hi = x - k * _LN2[0]
    lo = k * _LN2[1]
    r = hi - lo
    z = r * r
    p = _EXP[4]
    for c in _EXP[3::-1]:
        p = p * z + c
    c = r - z * p
    y = 1.0 - ((lo - (r * c) / (2.0 - c)) - hi)
    with np.errstate(over="ignore"):
        return np.ldexp(y, k.astype(np.int64)) + 0.0


# 3x4 rigid transforms ----------------------------------------------------------------------
def compose(a: np.ndarray, b: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """``[Ra | ta] [Rb | tb] = [Ra Rb | Ra tb + ta]`` for 3x4 transforms, in a fixed order:
    ``out[i, j] = (a[i, 0] b[0, j] + a[i, 1] b[1, j]) + a[i, 2] b[2, j]`` (``+ a[i, 3]`` for
    ``j = 3``).

    a, b : (..., 3, 4) float, broadcasting;  out : (..., 3, 4), may be ``b`` (not ``a``)
    """
    first = a[..., :, 0:1] * b[..., 0:1, :]
    first += a[..., :, 1:2] * b[..., 1:2, :]
    first += a[..., :, 2:3] * b[..., 2:3, :]
    first[..., 3] += a[..., 3]
    if out is None:
        return first
    out[...] = first
    return out


def matmul3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a @ b`` for 3x3 matrices: ``out[i, j] = (a[i, 0] b[0, j] + a[i, 1] b[1, j]) +
    a[i, 2] b[2, j]``.  a, b : (..., 3, 3), broadcasting  ->  (..., 3, 3)"""
    out = a[..., :, 0:1] * b[..., 0:1, :]
    out += a[..., :, 1:2] * b[..., 1:2, :]
    out += a[..., :, 2:3] * b[..., 2:3, :]
    return out


def apply3(a: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``a @ x`` for 3x3 matrices and 3-vectors: ``out[i] = (a[i, 0] x0 + a[i, 1] x1) +
    a[i, 2] x2``.  a : (..., 3, 3);  x : (..., 3), broadcasting  ->  (..., 3)"""
    out = a[..., 0] * x[..., None, 0]
    out += a[..., 1] * x[..., None, 1]
    out += a[..., 2] * x[..., None, 2]
    return out


def tree_sum(terms: np.ndarray, axis: int = 0) -> np.ndarray:
    """The sum along ``axis`` by a fixed pairwise tree (adjacent pairs, a zero appended to an odd
    level), ``+ 0`` at the end: what NumPy's own reductions do in an order of their choosing.

    terms : (..., n, ...) float  ->  the array without ``axis``
    """
    x = np.moveaxis(np.asarray(terms), axis, 0)
    if x.shape[0] == 0:
        return np.zeros(x.shape[1:], dtype=x.dtype)
    while x.shape[0] > 1:
        if x.shape[0] % 2:
            x = np.concatenate([x, np.zeros_like(x[:1])])
        x = x[0::2] + x[1::2]
    return x[0] + 0.0


def regress(regressor: np.ndarray, values: np.ndarray) -> np.ndarray:
    """``out[j, ...] = sum_v regressor[j, v] values[v, ...]`` over the regressor's non-zero
    entries of joint ``j`` (increasing ``v``), each product rounded, summed by :func:`tree_sum`:
    the joint regression in an order fixed by the regressor alone.

    regressor : (J, V) float;  values : (V, ...) float  ->  (J, ...) float
    """
    reg = np.asarray(regressor)
    vals = np.asarray(values)
    dtype = np.result_type(reg, vals)
    out = np.zeros((reg.shape[0],) + vals.shape[1:], dtype=dtype)
    extra = (None,) * (vals.ndim - 1)
    for j in range(reg.shape[0]):
        nz = np.flatnonzero(reg[j])
        if nz.size:
            out[j] = tree_sum(reg[j, nz][(slice(None),) + extra] * vals[nz], axis=0)
    return out


# The blend product -------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Panels:
    """A basis ``(Q, N)`` packed for :func:`blend`: panel ``p`` holds columns ``p W .. p W + W``
    of every row, contiguously (``W = PANEL_BYTES / itemsize``), zero beyond ``N``.

    packed : (panels, Q, W);  base : (panels W,) the constant row, ``+ 0`` applied
    """

    packed: np.ndarray
    base: np.ndarray
    columns: int

    @property
    def width(self) -> int:
        return self.packed.shape[2]

    @property
    def padded(self) -> int:
        return self.packed.shape[0] * self.packed.shape[2]


def _aligned_empty(shape: tuple[int, ...], dtype: np.dtype) -> np.ndarray:
    """An empty array whose data starts on a 64-byte boundary (whole panels in whole lines)."""
    dtype = np.dtype(dtype)
    count = int(np.prod(shape))
    raw = np.empty(count * dtype.itemsize + PANEL_BYTES, dtype=np.uint8)
    start = -raw.ctypes.data % PANEL_BYTES
    return raw[start:start + count * dtype.itemsize].view(dtype).reshape(shape)


def pack_panels(base: np.ndarray, *blocks: np.ndarray) -> Panels:
    """Pack ``base (N,)`` and the rows of ``blocks`` (each ``(N, k_i)``: value ``[n, q]`` of row
    ``q`` at column ``n``; their rows one after the other, one dtype, float32 or float64) for
    :func:`blend`, in one copy."""
    dtype = blocks[0].dtype if blocks else np.asarray(base).dtype
    width = PANEL_BYTES // dtype.itemsize
    n = base.shape[0]
    q = sum(b.shape[1] for b in blocks)
    count = -(-n // width)
    full = n // width
    packed = _aligned_empty((count, q, width), dtype)
    if count > full:
        packed[full] = 0
    row = 0
    for block in blocks:
        k = block.shape[1]
        # packed[p, row + j, e] = block[p W + e, j]
        packed[:full, row:row + k] = block[:full * width].reshape(full, width, k).transpose(0, 2, 1)
        if count > full:
            packed[full, row:row + k, :n - full * width] = block[full * width:].T
        row += k
    flat = np.zeros(count * width, dtype=dtype)
    flat[:n] = base
    flat += 0.0
    packed.flags.writeable = False
    flat.flags.writeable = False
    return Panels(packed=packed, base=flat, columns=n)


def blend(panels: Panels, coeffs: np.ndarray, cols: np.ndarray, out: np.ndarray,
          p0: int = 0, p1: int | None = None) -> np.ndarray:
    """``out[b, w] = (sum_i coeffs[b, cols[i]] rows[cols[i], w]) + base[w]``, the sum in the
    order of ``cols`` starting from zero, for the columns of panels ``p0:p1``.

    coeffs : (n, Q) C-contiguous, the panels' dtype;  cols : (k,) int64, in [0, Q)
    out : (n, panels W) C-contiguous, written (only panels p0:p1) and returned
    """
    count = panels.packed.shape[0]
    p1 = count if p1 is None else p1
    n, q = coeffs.shape
    if _compiled is not None:
        _compiled.blend(coeffs, cols, panels.packed, panels.base, out, n, q, count, p0, p1,
                        coeffs.dtype == np.float64)
        return out
    return _blend_numpy(panels, coeffs, cols, out, p0, p1)


def _blend_numpy(panels, coeffs, cols, out, p0, p1):
    width = panels.width
    view = out.reshape(out.shape[0], -1, width)[:, p0:p1]
    view[...] = 0
    if view.size == 0:
        return out
    term = np.empty_like(view)
    for q in cols.tolist():
        # term[b, p, e] = coeffs[b, q] packed[p, q, e]
        np.multiply(coeffs[:, q, None, None], panels.packed[None, p0:p1, q, :], out=term)
        view += term
    view += panels.base.reshape(-1, width)[p0:p1]
    return out


# Linear blend skinning ---------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Influences:
    """Skinning weights as compressed rows, joints increasing within a vertex.

    offsets : (V + 1,) int64;  joints : (nnz,) int64;  weights : (nnz,) float
    groups : per number of influences ``m``, ``(m, vertices (n_m,), first (n_m,))`` where
    ``first`` is the position of each vertex's first influence (for the NumPy code)
    """

    offsets: np.ndarray
    joints: np.ndarray
    weights: np.ndarray
    groups: tuple[tuple[int, np.ndarray, np.ndarray], ...]

    @property
    def num_vertices(self) -> int:
        return self.offsets.shape[0] - 1


def influences(weights: np.ndarray, joint_index: np.ndarray | None = None) -> Influences:
    """The non-zero entries of ``weights (V, J)``, each vertex's in increasing (model) joint
    order; ``joint_index (J,)`` renames the joints (for a renumbered plan), order unchanged."""
    w = np.asarray(weights)
    rows, cols = np.nonzero(w)  # row-major: a vertex's joints increase
    counts = np.bincount(rows, minlength=w.shape[0])
    offsets = np.zeros(w.shape[0] + 1, dtype=np.int64)
    np.cumsum(counts, out=offsets[1:])
    joints = cols.astype(np.int64) if joint_index is None else \
        np.asarray(joint_index, dtype=np.int64)[cols]
    groups = []
    for m in np.unique(counts).tolist():
        verts = np.flatnonzero(counts == m)
        groups.append((int(m), verts, offsets[verts]))
    arrays = (offsets, joints, np.ascontiguousarray(w[rows, cols]))
    for a in arrays:
        a.flags.writeable = False
    return Influences(*arrays, groups=tuple(groups))


def lbs(skin: np.ndarray, infl: Influences, posed: np.ndarray, transl: np.ndarray | None,
        out: np.ndarray, v0: int = 0, v1: int | None = None) -> np.ndarray:
    """Linear blend skinning of vertices ``v0:v1`` in the order stated in the module docstring.

    skin : (n, J, 16) C-contiguous, ``A_j = G_j [I | -J_j]`` by columns: entry ``(c, d)`` at
    ``4 d + c``, zero at ``4 d + 3``
    posed : (n, L) C-contiguous with ``L >= 3 V``, the posed rest vertices ``x, y, z`` in turn
    transl : (n, 3) C-contiguous or None;  out : (n, V, 3) C-contiguous, written and returned
    """
    n, n_j, _ = skin.shape
    n_v = infl.num_vertices
    v1 = n_v if v1 is None else v1
    if _compiled is not None:
        _compiled.lbs(skin, infl.offsets, infl.joints, infl.weights, posed,
                      b"" if transl is None else transl, out, n, n_j, n_v, posed.shape[1], v0,
                      v1, transl is not None, skin.dtype == np.float64)
        return out
    return _lbs_numpy(skin, infl, posed, transl, out, v0, v1)


def _lbs_numpy(skin, infl, posed, transl, out, v0, v1):
    n_v = infl.num_vertices
    points = posed[:, :3 * n_v].reshape(posed.shape[0], n_v, 3)
    for m, verts, first in infl.groups:
        if v0 != 0 or v1 != n_v:
            keep = (verts >= v0) & (verts < v1)
            verts, first = verts[keep], first[keep]
        if not verts.size:
            continue
        # t[b, i, r] = w[first_i] A[b, joint[first_i], r], then + w[first_i + k] A[b, ...] ...
        t = infl.weights[first][None, :, None] * skin[:, infl.joints[first]]
        for k in range(1, m):
            t += infl.weights[first + k][None, :, None] * skin[:, infl.joints[first + k]]
        p = points[:, verts]
        # moved[b, i, c] = ((T[c, 0] x + T[c, 1] y) + T[c, 2] z) + T[c, 3]
        moved = t[..., 0:3] * p[..., 0:1]
        moved += t[..., 4:7] * p[..., 1:2]
        moved += t[..., 8:11] * p[..., 2:3]
        moved += t[..., 12:15]
        if transl is not None:
            moved += transl[:, None, :]
        moved += 0.0
        out[:, verts] = moved
    return out


# The compiled module -----------------------------------------------------------------------
def _self_check(module) -> bool:
    """Whether the compiled kernels give the NumPy code's bits on awkward sizes (row and panel
    counts that exercise every kernel shape and edge)."""
    rng = np.random.default_rng(12345)
    for dtype in (np.float32, np.float64):
        rows = rng.normal(size=(37, 203)).astype(dtype)
        panels = pack_panels(rng.normal(size=203).astype(dtype), rows.T)
        cols = np.array([0, 3, 4, 5, 17, 36, 1], dtype=np.int64)
        for n in (1, 2, 3, 5, 6, 7, 13):
            coeffs = rng.normal(size=(n, 37)).astype(dtype)
            coeffs[:, 4] = 0
            mine = np.empty((n, panels.padded), dtype)
            want = np.empty_like(mine)
            module.blend(coeffs, cols, panels.packed, panels.base, mine, n, 37,
                         panels.packed.shape[0], 0, panels.packed.shape[0],
                         dtype == np.float64)
            _blend_numpy(panels, coeffs, cols, want, 0, panels.packed.shape[0])
            if mine.tobytes() != want.tobytes():
                return False
        w = rng.random((41, 6)) * (rng.random((41, 6)) < 0.5)
        w[:, 2] += 0.1
        infl = influences(w.astype(dtype))  # any non-negative weights
        skin = rng.normal(size=(3, 6, 16)).astype(dtype)
        posed = rng.normal(size=(3, 130)).astype(dtype)
        transl = rng.normal(size=(3, 3)).astype(dtype)
        for t in (None, transl):
            mine = np.empty((3, 41, 3), dtype)
            want = np.empty_like(mine)
            module.lbs(skin, infl.offsets, infl.joints, infl.weights, posed,
                       b"" if t is None else t, mine, 3, 6, 41, 130, 0, 41, t is not None,
                       dtype == np.float64)
            _lbs_numpy(skin, infl, posed, t, want, 0, 41)
            if mine.tobytes() != want.tobytes():
                return False
    return True


def _load_compiled():
    if os.environ.get("POSECLI_KERNELS", "").lower() == "numpy":
        return None
    try:
        from posecli.kernels import _ordered
    except ImportError:
        return None
    return _ordered if _self_check(_ordered) else None


_compiled = _load_compiled()


def compiled_module():
    """The compiled module ``posecli.kernels._ordered`` when in use, else None."""
    return _compiled


def kernels_in_use() -> str:
    """``"compiled (avx2)"``, ``"compiled (vector)"`` ... or ``"numpy"``."""
    return "numpy" if _compiled is None else f"compiled ({_compiled.variant()})"
