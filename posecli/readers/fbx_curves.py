"""FBX animation curves evaluated at given times (pure array functions, no I/O).

A curve is K keys: times in ticks (1/46,186,158,000 s), float values, and per key the
interpolation of the segment that starts there (``KeyAttrFlags``, shared by runs of keys as
``KeyAttrRefCount`` says) with four floats of data (``KeyAttrDataFloat``: the key's right
slope, the next key's left slope, both per second, then the two tangent weights packed as
16-bit fractions of 9999, then a velocity posecli does not use).

Segments, as the FBX SDK defines them, from key ``a`` at ``(t0, v0)`` to key ``b`` at ``(t1, v1)``,
``dt = t1 - t0`` seconds:
- constant (flag 0x02): ``v0``, or after ``t0`` ``v1`` with "constant next" (0x100);
- linear (0x04): ``v0 + (v1 - v0) x``, ``x = (t - t0) / dt``;
- cubic (0x08): the Bezier curve through ``(0, v0)``, ``(w0, v0 + s0 w0 dt)``,
  ``(1 - w1, v1 - s1 w1 dt)``, ``(1, v1)`` in ``(x, value)``, with ``s0`` the right slope of ``a``,
  ``s1`` the left slope of ``b`` and ``w0, w1`` the tangent weights (1/3 unless the key is
  weighted, flags 0x01000000 and 0x02000000): with both weights 1/3 it is the cubic Hermite
  segment with tangents ``s0 dt`` and ``s1 dt``.
Before the first key a curve holds its first value, after the last its last.
"""

from __future__ import annotations

import numpy as np

__all__ = ["TICKS_PER_SECOND", "evaluate_curve", "key_attributes"]

TICKS_PER_SECOND = 46_186_158_000
CONSTANT, LINEAR, CUBIC, CONSTANT_NEXT = 0x02, 0x04, 0x08, 0x100
WEIGHTED_RIGHT, WEIGHTED_NEXT_LEFT = 0x01000000, 0x02000000
_BISECTIONS = 52  # halvings of [0, 1] that pin the Bezier parameter to a double's precision


def key_attributes(flags: np.ndarray, data: np.ndarray, refcount: np.ndarray, keys: int
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Per-key flags (K,) int and data (K, 4) float from the shared attribute runs; a key that
    no run covers takes the last run's attributes, as the FBX SDK reads such files.

    flags : (A,) int;  data : (4 A,) float32 (the packed weights are kept as their bits, in a
    float64 column they round-trip exactly);  refcount : (A,) int
    """
    runs = np.repeat(np.arange(len(flags)), np.maximum(refcount, 0))[:keys]
    if len(runs) < keys:
        runs = np.concatenate([runs, np.full(keys - len(runs), len(flags) - 1)])
    table = np.asarray(data, dtype=np.float32).reshape(-1, 4)
    weights = table[:, 2].view(np.uint32)
    out = table.astype(np.float64)
    out[:, 2] = (weights & 0xFFFF) / 9999.0
    out[:, 3] = (weights >> 16) / 9999.0
    return np.asarray(flags, dtype=np.int64)[runs], out[runs]


def evaluate_curve(times: np.ndarray, values: np.ndarray, flags: np.ndarray, data: np.ndarray,
                   at: np.ndarray) -> np.ndarray:
    """The curve's value at each of ``at``.

    times : (K,) int ticks, increasing;  values : (K,) float;  flags : (K,) int and data (K, 4)
    float per key, as :func:`key_attributes` gives them (data columns: right slope, next left
    slope, right weight, next left weight);  at : (N,) int ticks  ->  (N,) float64
    """
    values = np.asarray(values, dtype=np.float64)
    if len(times) == 1:
        return np.full(len(at), values[0])
    seg = np.clip(np.searchsorted(times, at, side="right") - 1, 0, len(times) - 2)
    t0, t1 = times[seg], times[seg + 1]
    v0, v1 = values[seg], values[seg + 1]
    x = np.clip((at - t0) / np.maximum(t1 - t0, 1), 0.0, 1.0)
    f = flags[seg]
    out = v0 + (v1 - v0) * x  # linear
    cubic = (f & CUBIC) != 0
    if cubic.any():
        dt = (t1 - t0)[cubic] / TICKS_PER_SECOND
        w0 = np.where(f[cubic] & WEIGHTED_RIGHT, data[seg[cubic], 2], 1.0 / 3.0)
        w1 = np.where(f[cubic] & WEIGHTED_NEXT_LEFT, data[seg[cubic], 3], 1.0 / 3.0)
        c0 = v0[cubic] + data[seg[cubic], 0] * w0 * dt
        c1 = v1[cubic] - data[seg[cubic], 1] * w1 * dt
        u = _bezier_parameter(x[cubic], w0, 1.0 - w1)
        out[cubic] = _bezier(v0[cubic], c0, c1, v1[cubic], u)
    constant = ((f & CONSTANT) != 0) & ~cubic
    later = (f[constant] & CONSTANT_NEXT).astype(bool) & (at[constant] > t0[constant])
    out[constant] = np.where(later, v1[constant], v0[constant])
    out[at < times[0]] = values[0]
    out[at >= times[-1]] = values[-1]
    return out


def _bezier(p0, p1, p2, p3, u):
    s = 1.0 - u
    return s * s * s * p0 + 3 * s * s * u * p1 + 3 * s * u * u * p2 + u * u * u * p3


def _bezier_parameter(x: np.ndarray, x1: np.ndarray, x2: np.ndarray) -> np.ndarray:
    """The u in [0, 1] where the Bezier ``0, x1, x2, 1`` reaches ``x`` (increasing for control
    abscissae in [0, 1]): exactly ``x`` for 1/3 and 2/3, else by bisection."""
    uniform = np.isclose(x1, 1.0 / 3.0, rtol=0, atol=1e-12) & np.isclose(x2, 2.0 / 3.0, rtol=0,
                                                                          atol=1e-12)
    lo, hi = np.zeros_like(x), np.ones_like(x)
    for _ in range(_BISECTIONS):
        mid = 0.5 * (lo + hi)
        below = _bezier(0.0, x1, x2, 1.0, mid) < x
        lo, hi = np.where(below, mid, lo), np.where(below, hi, mid)
    return np.where(uniform, x, 0.5 * (lo + hi))
