/* Fixed-order kernels of the forward pass: the same IEEE operations, in the same order, for every
 * element, whatever the CPU, the compiler's vector width, the batch or the thread.
 *
 * Each output element is one chain of separately rounded products and sums, written out below
 * and in posecli/kernels/ordered.py, whose NumPy code is the reference these kernels must equal
 * bit for bit (checked when the module is first used, and by tests/test_ordered.py). What makes
 * that hold by construction:
 *   - no fused multiply-add: built with -ffp-contract=off (GCC, Clang) or /fp:precise (MSVC), and
 *     the pragmas below; every product is rounded before it is added;
 *   - no reassociation: no -ffast-math; vector lanes run over independent output elements, never
 *     over the terms of one sum, so a wider vector changes nothing;
 *   - a sum's terms come in a fixed order that depends only on the model (the coefficient
 *     columns, a vertex's influences), never on the rows beside it or on how work is split.
 * Out-of-range arguments raise ValueError; nothing is read or written outside the buffers.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <stdint.h>
#include <string.h>
#include <math.h>

#if defined(__clang__)
#pragma STDC FP_CONTRACT OFF
#elif defined(_MSC_VER)
#pragma fp_contract(off)
#endif

#if defined(__GNUC__) || defined(__clang__)
#define HAVE_VECTORS 1
#else
#define HAVE_VECTORS 0
#endif

#if HAVE_VECTORS && (defined(__x86_64__) || defined(__i386__)) && !defined(__APPLE__)
#define DISPATCH_AVX2 1
#else
#define DISPATCH_AVX2 0
#endif

/* One panel row: 64 bytes, one cache line (16 floats or 8 doubles), two vectors of 32 bytes. */
#define PANEL_BYTES 64

/* ------------------------------------------------------------------------------------------ */
/* The kernels, once per element type and instruction set (see _ordered_kernels.h).           */

#define REAL float
#define REAL_IS_FLOAT 1
#define SFX f32
#define TARGET
#define VARIANT generic
#include "_ordered_kernels.h"
#undef VARIANT
#undef TARGET
#if DISPATCH_AVX2
#define TARGET __attribute__((target("avx2")))
#define VARIANT avx2
#include "_ordered_kernels.h"
#undef VARIANT
#undef TARGET
#endif
#undef SFX
#undef REAL_IS_FLOAT
#undef REAL

#define REAL double
#define REAL_IS_FLOAT 0
#define SFX f64
#define TARGET
#define VARIANT generic
#include "_ordered_kernels.h"
#undef VARIANT
#undef TARGET
#if DISPATCH_AVX2
#define TARGET __attribute__((target("avx2")))
#define VARIANT avx2
#include "_ordered_kernels.h"
#undef VARIANT
#undef TARGET
#endif
#undef SFX
#undef REAL

/* ------------------------------------------------------------------------------------------ */
/* sin, cos and Rodrigues in float64, as posecli/kernels/ordered.py (sincos) and rotations.py   */
/* (rotvec_to_matrix) compute them.                                                            */

static const double PIO2[3] = {1.57079632673412561417e+00, 6.07710050630396597660e-11,
                               2.02226624879595063154e-21};
static const double TWO_OVER_PI = 6.36619772367581382433e-01;
static const double SIN_C[6] = {-1.66666666666666324348e-01, 8.33333333332248946124e-03,
                                -1.98412698298579493134e-04, 2.75573137070700676789e-06,
                                -2.50507602534068634195e-08, 1.58969099521155010221e-10};
static const double COS_C[6] = {4.16666666666666019037e-02, -1.38888888888741095749e-03,
                                2.48015872894767294178e-05, -2.75573143513906633035e-07,
                                2.08757232129817482790e-09, -1.13596475577881948265e-11};

static void sincos_fixed(double x, double *sn, double *cs)
{
    double k = nearbyint(x * TWO_OVER_PI);
    double r = x - k * PIO2[0];
    r = r - k * PIO2[1];
    r = r - k * PIO2[2];
    double z = r * r;
    double p = SIN_C[5];
    for (int i = 4; i >= 1; i--) p = p * z + SIN_C[i];
    double s = r + (z * r) * (SIN_C[0] + z * p);
    double q = COS_C[5];
    for (int i = 4; i >= 0; i--) q = q * z + COS_C[i];
    double hz = 0.5 * z, w = 1.0 - hz;
    double c = w + (((1.0 - w) - hz) + (z * z) * q);
    double f = fmod(k, 4.0);
    if (f != f) f = 0.0;
    double si, co;
    switch (((int)f) & 3) {
    case 0: si = s; co = c; break;
    case 1: si = c; co = -s; break;
    case 2: si = -s; co = -c; break;
    default: si = -c; co = s; break;
    }
    *sn = si + 0.0;
    *cs = co + 0.0;
}

static void rodrigues(const double *v, double *m)
{
    double x = v[0], y = v[1], z = v[2];
    double t2 = (x * x + y * y) + z * z;
    double theta = sqrt(t2);
    int small = theta < 1e-4;
    double s, w;
    sincos_fixed(0.5 * theta, &s, &w);
    double ratio = small ? (0.5 - t2 / 48.0) + (t2 * t2) / 3840.0 : s / theta;
    double vx = x * ratio, vy = y * ratio, vz = z * ratio;
    double xx = vx * vx, yy = vy * vy, zz = vz * vz;
    double xy = vx * vy, xz = vx * vz, yz = vy * vz;
    double wx = w * vx, wy = w * vy, wz = w * vz;
    m[0] = (1.0 - 2.0 * (yy + zz)) + 0.0;
    m[1] = 2.0 * (xy - wz) + 0.0;
    m[2] = 2.0 * (xz + wy) + 0.0;
    m[3] = 2.0 * (xy + wz) + 0.0;
    m[4] = (1.0 - 2.0 * (xx + zz)) + 0.0;
    m[5] = 2.0 * (yz - wx) + 0.0;
    m[6] = 2.0 * (xz - wy) + 0.0;
    m[7] = 2.0 * (yz + wx) + 0.0;
    m[8] = (1.0 - 2.0 * (xx + yy)) + 0.0;
}

#define REAL float
#define SFX f32
#include "_ordered_skeleton.h"
#include "_ordered_skinning.h"
#undef SFX
#undef REAL
#define REAL double
#define SFX f64
#include "_ordered_skeleton.h"
#include "_ordered_skinning.h"
#undef SFX
#undef REAL_IS_FLOAT
#undef REAL

static int use_avx2 = 0;

#include "_fit.h"

/* ------------------------------------------------------------------------------------------ */
/* Argument checks                                                                             */

static int need(const Py_buffer *b, Py_ssize_t count, Py_ssize_t item, const char *name)
{
    if (count < 0 || b->len < count * item) {
        PyErr_Format(PyExc_ValueError, "%s: expected at least %zd bytes, found %zd", name,
                     count * item, b->len);
        return 0;
    }
    return 1;
}

static void release(Py_buffer *bufs, int count)
{
    for (int i = 0; i < count; i++)
        if (bufs[i].obj != NULL) PyBuffer_Release(&bufs[i]);
}

/* blend(coeffs, cols, packed, base, out, n, q, panels, p0, p1, double) */
static PyObject *py_blend(PyObject *self, PyObject *args)
{
    Py_buffer b[5];
    Py_ssize_t n, q, panels, p0, p1;
    int dbl;
    memset(b, 0, sizeof b);
    if (!PyArg_ParseTuple(args, "y*y*y*y*w*nnnnnp", &b[0], &b[1], &b[2], &b[3], &b[4], &n, &q,
                          &panels, &p0, &p1, &dbl))
        return NULL;
    Py_ssize_t item = dbl ? 8 : 4, width = PANEL_BYTES / item, k = b[1].len / 8;
    const int64_t *cols = (const int64_t *)b[1].buf;
    int ok = n >= 0 && q >= 0 && panels >= 0 && 0 <= p0 && p0 <= p1 && p1 <= panels;
    if (!ok) PyErr_SetString(PyExc_ValueError, "blend: sizes out of range");
    ok = ok && need(&b[0], n * q, item, "coeffs") && need(&b[2], panels * q * width, item, "packed")
         && need(&b[3], panels * width, item, "base") && need(&b[4], n * panels * width, item, "out");
    for (Py_ssize_t i = 0; ok && i < k; i++) {
        if (cols[i] < 0 || cols[i] >= q) {
            PyErr_Format(PyExc_ValueError, "blend: column %lld out of range", (long long)cols[i]);
            ok = 0;
        }
    }
    void *pc = NULL;
    if (ok) {
        /* packed coefficients (n rounded up to 6 rows, k each), then one scratch row */
        pc = PyMem_Malloc((size_t)((n + 6) * k + panels * width + 1) * (size_t)item);
        if (pc == NULL) {
            PyErr_NoMemory();
            ok = 0;
        }
    }
    if (ok) {
        Py_BEGIN_ALLOW_THREADS
        if (dbl) {
#if DISPATCH_AVX2
            if (use_avx2) blend_f64_avx2(b[0].buf, cols, k, b[2].buf, q, b[3].buf, b[4].buf, n, panels, p0, p1, pc,
                (char *)pc + (size_t)((n + 6) * k) * (size_t)item);
            else
#endif
            blend_f64_generic(b[0].buf, cols, k, b[2].buf, q, b[3].buf, b[4].buf, n, panels, p0, p1, pc,
                (char *)pc + (size_t)((n + 6) * k) * (size_t)item);
        } else {
#if DISPATCH_AVX2
            if (use_avx2) blend_f32_avx2(b[0].buf, cols, k, b[2].buf, q, b[3].buf, b[4].buf, n, panels, p0, p1, pc,
                (char *)pc + (size_t)((n + 6) * k) * (size_t)item);
            else
#endif
            blend_f32_generic(b[0].buf, cols, k, b[2].buf, q, b[3].buf, b[4].buf, n, panels, p0, p1, pc,
                (char *)pc + (size_t)((n + 6) * k) * (size_t)item);
        }
        Py_END_ALLOW_THREADS
    }
    PyMem_Free(pc);
    release(b, 5);
    if (!ok) return NULL;
    Py_RETURN_NONE;
}

/* lbs(A, offsets, joints, weights, posed, transl, out, n, j, v, ldp, v0, v1, has_transl, double) */
static PyObject *py_lbs(PyObject *self, PyObject *args)
{
    Py_buffer b[7];
    Py_ssize_t n, nj, nv, ldp, v0, v1;
    int has_t, dbl;
    memset(b, 0, sizeof b);
    if (!PyArg_ParseTuple(args, "y*y*y*y*y*y*w*nnnnnnpp", &b[0], &b[1], &b[2], &b[3], &b[4],
                          &b[5], &b[6], &n, &nj, &nv, &ldp, &v0, &v1, &has_t, &dbl))
        return NULL;
    Py_ssize_t item = dbl ? 8 : 4;
    const int64_t *offsets = (const int64_t *)b[1].buf, *joints = (const int64_t *)b[2].buf;
    Py_ssize_t nnz = b[2].len / 8;
    int ok = n >= 0 && nj > 0 && nv >= 0 && 0 <= v0 && v0 <= v1 && v1 <= nv && ldp >= 3 * nv;
    if (!ok) PyErr_SetString(PyExc_ValueError, "lbs: sizes out of range");
    ok = ok && need(&b[0], n * nj * 16, item, "transforms") && need(&b[1], nv + 1, 8, "offsets")
         && need(&b[3], nnz, item, "weights") && need(&b[4], n * ldp, item, "posed")
         && (!has_t || need(&b[5], n * 3, item, "transl")) && need(&b[6], n * nv * 3, item, "out");
    if (ok && (offsets[0] != 0 || offsets[nv] > nnz)) {
        PyErr_SetString(PyExc_ValueError, "lbs: offsets out of range");
        ok = 0;
    }
    for (Py_ssize_t v = 0; ok && v < nv; v++) {
        if (offsets[v + 1] <= offsets[v]) {
            PyErr_Format(PyExc_ValueError, "lbs: vertex %zd has no influence", v);
            ok = 0;
        }
    }
    for (Py_ssize_t i = 0; ok && i < nnz; i++) {
        if (joints[i] < 0 || joints[i] >= nj) {
            PyErr_Format(PyExc_ValueError, "lbs: joint %lld out of range", (long long)joints[i]);
            ok = 0;
        }
    }
    if (ok) {
        const void *t = has_t ? b[5].buf : NULL;
        Py_BEGIN_ALLOW_THREADS
        if (dbl) {
#if DISPATCH_AVX2
            if (use_avx2) lbs_f64_avx2(b[0].buf, offsets, joints, b[3].buf, b[4].buf, t, b[6].buf, n, nj, nv, ldp, v0, v1);
            else
#endif
            lbs_f64_generic(b[0].buf, offsets, joints, b[3].buf, b[4].buf, t, b[6].buf, n, nj, nv, ldp, v0, v1);
        } else {
#if DISPATCH_AVX2
            if (use_avx2) lbs_f32_avx2(b[0].buf, offsets, joints, b[3].buf, b[4].buf, t, b[6].buf, n, nj, nv, ldp, v0, v1);
            else
#endif
            lbs_f32_generic(b[0].buf, offsets, joints, b[3].buf, b[4].buf, t, b[6].buf, n, nj, nv, ldp, v0, v1);
        }
        Py_END_ALLOW_THREADS
    }
    release(b, 7);
    if (!ok) return NULL;
    Py_RETURN_NONE;
}

/* skeleton(mode, rot, betas, transl, template, dirs, parents, order, step_starts, step_joints,
 *          step_anc, coeffs, skin, rest, transforms, joints, n, j, s, feature, has_betas,
 *          has_transl, double) */
static PyObject *py_skeleton(PyObject *self, PyObject *args)
{
    Py_buffer b[16];
    int mode, feature, has_b, has_t, dbl;
    Py_ssize_t n, nj, ns;
    memset(b, 0, sizeof b);
    if (!PyArg_ParseTuple(args, "iy*y*y*y*y*y*y*y*y*y*w*w*w*w*w*nnnpppp", &mode, &b[0], &b[1],
                          &b[2], &b[3], &b[4], &b[5], &b[6], &b[7], &b[8], &b[9], &b[10], &b[11],
                          &b[12], &b[13], &b[14], &n, &nj, &ns, &feature, &has_b, &has_t, &dbl))
        return NULL;
    Py_ssize_t item = dbl ? 8 : 4, q = ns + (feature ? 9 * (nj - 1) : 0);
    Py_ssize_t steps = b[7].len / 8 - 1, total = b[8].len / 8;
    const int64_t *parents = b[5].buf, *order = b[6].buf, *starts = b[7].buf;
    const int64_t *sj = b[8].buf, *sa = b[9].buf;
    int ok = n >= 0 && nj > 0 && ns >= 0 && mode >= 0 && mode <= 2 && steps >= 0;
    if (!ok) PyErr_SetString(PyExc_ValueError, "skeleton: sizes out of range");
    ok = ok && (mode != 1 || need(&b[0], n * nj * 3, 8, "rotvecs"))
         && (mode != 2 || need(&b[0], n * nj * 9, item, "matrices"))
         && (!has_b || need(&b[1], n * ns, item, "betas"))
         && (!has_t || need(&b[2], n * 3, item, "transl")) && need(&b[3], nj * 3, item, "template")
         && need(&b[4], ns * nj * 3, item, "dirs") && need(&b[5], nj, 8, "parents")
         && need(&b[6], nj, 8, "order") && need(&b[9], total, 8, "ancestors")
         && need(&b[10], n * q, item, "coeffs") && need(&b[11], n * nj * 16, item, "skin")
         && need(&b[12], n * nj * 3, item, "rest")
         && need(&b[13], n * nj * 16, item, "transforms")
         && need(&b[14], n * nj * 3, item, "joints");
    for (Py_ssize_t i = 0; ok && i < nj; i++)
        if (parents[i] >= i || parents[i] < -1 || order[i] < 0 || order[i] >= nj) {
            PyErr_SetString(PyExc_ValueError, "skeleton: joints out of order");
            ok = 0;
        }
    for (Py_ssize_t s = 0; ok && s <= steps; s++)
        if (starts[s] < 0 || starts[s] > total || (s > 0 && starts[s] < starts[s - 1])) {
            PyErr_SetString(PyExc_ValueError, "skeleton: schedule out of range");
            ok = 0;
        }
    for (Py_ssize_t k = 0; ok && k < total; k++)
        if (sj[k] <= 0 || sj[k] >= nj || sa[k] < 0 || sa[k] >= sj[k]) {
            PyErr_SetString(PyExc_ValueError, "skeleton: schedule out of range");
            ok = 0;
        }
    void *scratch = NULL;
    if (ok) {
        scratch = PyMem_Malloc((size_t)nj * 21 * (size_t)item);
        if (scratch == NULL) {
            PyErr_NoMemory();
            ok = 0;
        }
    }
    if (ok) {
        Py_BEGIN_ALLOW_THREADS
        if (dbl)
            skeleton_f64(mode, b[0].buf, has_b ? b[1].buf : NULL, has_t ? b[2].buf : NULL,
                         b[3].buf, b[4].buf, parents, order, steps, starts, sj, sa, b[10].buf,
                         b[11].buf, b[12].buf, b[13].buf, b[14].buf, scratch,
                         (double *)scratch + 12 * nj, n, nj, ns, feature);
        else
            skeleton_f32(mode, b[0].buf, has_b ? b[1].buf : NULL, has_t ? b[2].buf : NULL,
                         b[3].buf, b[4].buf, parents, order, steps, starts, sj, sa, b[10].buf,
                         b[11].buf, b[12].buf, b[13].buf, b[14].buf, scratch,
                         (float *)scratch + 12 * nj, n, nj, ns, feature);
        Py_END_ALLOW_THREADS
    }
    PyMem_Free(scratch);
    release(b, 15);
    if (!ok) return NULL;
    Py_RETURN_NONE;
}

/* Checks shared by lbs, dqs and cor: compressed rows and main joints in range. */
static int influences_ok(const Py_buffer *offs, const Py_buffer *jts, const Py_buffer *ws,
                         const Py_buffer *mains, Py_ssize_t nv, Py_ssize_t nj, Py_ssize_t item)
{
    const int64_t *offsets = offs->buf, *joints = jts->buf;
    Py_ssize_t nnz = jts->len / 8;
    if (!need(offs, nv + 1, 8, "offsets") || !need(ws, nnz, item, "weights")) return 0;
    if (offsets[0] != 0 || offsets[nv] > nnz) {
        PyErr_SetString(PyExc_ValueError, "offsets out of range");
        return 0;
    }
    for (Py_ssize_t v = 0; v < nv; v++)
        if (offsets[v + 1] <= offsets[v]) {
            PyErr_Format(PyExc_ValueError, "vertex %zd has no influence", v);
            return 0;
        }
    for (Py_ssize_t i = 0; i < nnz; i++)
        if (joints[i] < 0 || joints[i] >= nj) {
            PyErr_Format(PyExc_ValueError, "joint %lld out of range", (long long)joints[i]);
            return 0;
        }
    if (mains != NULL) {
        if (!need(mains, nv, 8, "mains")) return 0;
        for (Py_ssize_t v = 0; v < nv; v++) {
            int64_t m = ((const int64_t *)mains->buf)[v];
            if (m < 0 || m >= nj) {
                PyErr_SetString(PyExc_ValueError, "main joint out of range");
                return 0;
            }
        }
    }
    return 1;
}

/* dqs(dq, offsets, joints, weights, mains, posed, transl, out, n, j, v, ldp, v0, v1,
 *     has_transl, double) */
static PyObject *py_dqs(PyObject *self, PyObject *args)
{
    Py_buffer b[8];
    Py_ssize_t n, nj, nv, ldp, v0, v1;
    int has_t, dbl;
    memset(b, 0, sizeof b);
    if (!PyArg_ParseTuple(args, "y*y*y*y*y*y*y*w*nnnnnnpp", &b[0], &b[1], &b[2], &b[3], &b[4],
                          &b[5], &b[6], &b[7], &n, &nj, &nv, &ldp, &v0, &v1, &has_t, &dbl))
        return NULL;
    Py_ssize_t item = dbl ? 8 : 4;
    int ok = n >= 0 && nj > 0 && nv >= 0 && 0 <= v0 && v0 <= v1 && v1 <= nv && ldp >= 3 * nv;
    if (!ok) PyErr_SetString(PyExc_ValueError, "dqs: sizes out of range");
    ok = ok && need(&b[0], n * nj * 8, item, "dual quaternions")
         && influences_ok(&b[1], &b[2], &b[3], &b[4], nv, nj, item)
         && need(&b[5], n * ldp, item, "posed") && (!has_t || need(&b[6], n * 3, item, "transl"))
         && need(&b[7], n * nv * 3, item, "out");
    if (ok) {
        const void *t = has_t ? b[6].buf : NULL;
        Py_BEGIN_ALLOW_THREADS
        if (dbl)
            dqs_f64(b[0].buf, b[1].buf, b[2].buf, b[3].buf, b[4].buf, b[5].buf, t, b[7].buf, n,
                    nj, nv, ldp, v0, v1);
        else
            dqs_f32(b[0].buf, b[1].buf, b[2].buf, b[3].buf, b[4].buf, b[5].buf, t, b[7].buf, n,
                    nj, nv, ldp, v0, v1);
        Py_END_ALLOW_THREADS
    }
    release(b, 8);
    if (!ok) return NULL;
    Py_RETURN_NONE;
}

/* cor(quats, rows, offsets, joints, weights, mains, centres, shift, posed, transl, out, n, j, v,
 *     ldp, v0, v1, has_shift, has_transl, double) */
static PyObject *py_cor(PyObject *self, PyObject *args)
{
    Py_buffer b[11];
    Py_ssize_t n, nj, nv, ldp, v0, v1;
    int has_s, has_t, dbl;
    memset(b, 0, sizeof b);
    if (!PyArg_ParseTuple(args, "y*y*y*y*y*y*y*y*y*y*w*nnnnnnppp", &b[0], &b[1], &b[2], &b[3],
                          &b[4], &b[5], &b[6], &b[7], &b[8], &b[9], &b[10], &n, &nj, &nv, &ldp,
                          &v0, &v1, &has_s, &has_t, &dbl))
        return NULL;
    Py_ssize_t item = dbl ? 8 : 4;
    int ok = n >= 0 && nj > 0 && nv >= 0 && 0 <= v0 && v0 <= v1 && v1 <= nv && ldp >= 3 * nv;
    if (!ok) PyErr_SetString(PyExc_ValueError, "cor: sizes out of range");
    ok = ok && need(&b[0], n * nj * 4, item, "quaternions")
         && need(&b[1], n * nj * 12, item, "transforms")
         && influences_ok(&b[2], &b[3], &b[4], &b[5], nv, nj, item)
         && need(&b[6], nv * 3, item, "centres") && (!has_s || need(&b[7], n * nj * 3, item, "shift"))
         && need(&b[8], n * ldp, item, "posed") && (!has_t || need(&b[9], n * 3, item, "transl"))
         && need(&b[10], n * nv * 3, item, "out");
    if (ok) {
        const void *sh = has_s ? b[7].buf : NULL, *t = has_t ? b[9].buf : NULL;
        Py_BEGIN_ALLOW_THREADS
        if (dbl)
            cor_f64(b[0].buf, b[1].buf, b[2].buf, b[3].buf, b[4].buf, b[5].buf, b[6].buf, sh,
                    b[8].buf, t, b[10].buf, n, nj, nv, ldp, v0, v1);
        else
            cor_f32(b[0].buf, b[1].buf, b[2].buf, b[3].buf, b[4].buf, b[5].buf, b[6].buf, sh,
                    b[8].buf, t, b[10].buf, n, nj, nv, ldp, v0, v1);
        Py_END_ALLOW_THREADS
    }
    release(b, 11);
    if (!ok) return NULL;
    Py_RETURN_NONE;
}

/* ------------------------------------------------------------------------------------------ */
/* The fit's per-frame stages (_fit.h)                                                         */

/* problem = (parents, order, rest, kjoint, moving, prior, frames, lower, upper, sigma, kappa):
 * int64 parents (J,) (-1 the root), order (J,) (each parent before its children), kjoint (K,),
 * moving (M,) ascending; float64 rest (J, 3), prior (J, 3, 3), frames (J, 3, 3), lower and upper
 * (J, 3). Fills P (its slot array allocated, free it with PyMem_Free) or sets an error. */
static int fit_problem(PyObject *tuple, Py_buffer *b, FitProblem *P)
{
    memset(P, 0, sizeof *P);
    if (!PyArg_ParseTuple(tuple, "y*y*y*y*y*y*y*y*y*dd", &b[0], &b[1], &b[2], &b[3], &b[4],
                          &b[5], &b[6], &b[7], &b[8], &P->sigma, &P->kappa))
        return 0;
    Py_ssize_t nj = b[0].len / 8, nk = b[3].len / 8, nm = b[4].len / 8;
    P->nj = nj, P->nk = nk, P->nm = nm, P->m = 3 * nm + 3;
    P->parents = b[0].buf, P->order = b[1].buf, P->rest = b[2].buf, P->kjoint = b[3].buf;
    P->moving = b[4].buf, P->prior = b[5].buf, P->frames = b[6].buf, P->lower = b[7].buf;
    P->upper = b[8].buf;
    if (nj < 1) {
        PyErr_SetString(PyExc_ValueError, "fit: no joints");
        return 0;
    }
    if (!(need(&b[1], nj, 8, "order") && need(&b[2], nj * 3, 8, "rest")
          && need(&b[5], nj * 9, 8, "prior") && need(&b[6], nj * 9, 8, "frames")
          && need(&b[7], nj * 3, 8, "lower") && need(&b[8], nj * 3, 8, "upper")))
        return 0;
    P->slot = PyMem_Malloc((size_t)(2 * nj + 2 * nm + 1) * sizeof(int64_t));
    if (P->slot == NULL) {
        PyErr_NoMemory();
        return 0;
    }
    int64_t *where = P->slot + nj;  /* each joint's position in order */
    P->block = where + nj, P->natural = P->block + nm;
    for (Py_ssize_t j = 0; j < nj; j++) P->slot[j] = -1, where[j] = -1;
    int ok = 1;
    for (Py_ssize_t i = 0; ok && i < nj; i++) {
        int64_t j = P->order[i];
        ok = j >= 0 && j < nj && where[j] < 0;
        if (ok) where[j] = i;
    }
    for (Py_ssize_t j = 0; ok && j < nj; j++) {
        int64_t p = P->parents[j];
        ok = p >= -1 && p < nj && (p < 0 || where[p] < where[j]);
    }
    for (Py_ssize_t k = 0; ok && k < nk; k++) ok = P->kjoint[k] >= 0 && P->kjoint[k] < nj;
    for (Py_ssize_t q = 0; ok && q < nm; q++) {
        ok = P->moving[q] >= 0 && P->moving[q] < nj && (q == 0 || P->moving[q] > P->moving[q - 1]);
        if (ok) P->slot[P->moving[q]] = q;
    }
    /* the blocks descendants first: the moving joints in reverse tree order */
    for (Py_ssize_t i = nj - 1, b = 0; ok && i >= 0; i--) {
        int64_t j = P->order[i];
        if (P->slot[j] < 0) continue;
        P->natural[b] = P->slot[j], P->block[b] = j, P->slot[j] = b;
        b++;
    }
    if (!ok) {
        PyErr_SetString(PyExc_ValueError, "fit: joints, keypoints or moving joints out of range");
        PyMem_Free(P->slot);
        P->slot = NULL;
    }
    return ok;
}

/* A frame's scratch in one block (returned, for PyMem_Free), laid out into wk. */
static double *fit_work(const FitProblem *P, Py_ssize_t ns, FitWork *wk)
{
    const Py_ssize_t nj = P->nj, m = P->m;
    size_t count = (size_t)(42 * nj + 3 * nj + 4 * P->nk + 2 * m * m + 2 * m + 9 * P->nm
                            + 10 * nj + m + 3 * nj * ns + 2 * m * ns + m + 1);
    double *all = PyMem_Malloc(count * sizeof(double)), *p = all;
    if (all == NULL) {
        PyErr_NoMemory();
        return NULL;
    }
    wk->cur.rot = p, p += 9 * nj;
    wk->cur.wrot = p, p += 9 * nj;
    wk->cur.wpos = p, p += 3 * nj;
    wk->trial.rot = p, p += 9 * nj;
    wk->trial.wrot = p, p += 9 * nj;
    wk->trial.wpos = p, p += 3 * nj;
    wk->pose = p, p += 3 * nj;
    wk->d = p, p += 3 * P->nk;
    wk->w = p, p += P->nk;
    wk->h = p, p += m * m;
    wk->hd = p, p += m * m;
    wk->g = p, p += m;
    wk->step = p, p += m;
    wk->axes = p, p += 9 * P->nm;
    wk->blocks = p, p += 9 * nj;
    wk->chain = (int64_t *)p, p += nj + m;  /* a keypoint's chain; the factor's rows */
    wk->dt = p, p += 3 * nj * ns;
    wk->sol = p, p += m * ns;
    wk->both = p;
    return all;
}

/* The frames' arrays: pose (n, J, 3), transl (n, 3), y (n, K, 3), conf (n, K). */
static int fit_frames_ok(const FitProblem *P, Py_buffer *b, Py_ssize_t n)
{
    return n >= 0 && need(&b[0], n * P->nj * 3, 8, "pose") && need(&b[1], n * 3, 8, "transl")
           && need(&b[2], n * P->nk * 3, 8, "keypoints") && need(&b[3], n * P->nk, 8, "confidence");
}

/* fit_lm(problem, pose, transl, y, conf, n, iterations, damping, rtol, atol): pose and transl
 * updated in place, frame after frame */
static PyObject *py_fit_lm(PyObject *self, PyObject *args)
{
    Py_buffer pb[9], b[4];
    PyObject *problem;
    Py_ssize_t n, iterations;
    double damping, rtol, atol;
    FitProblem P;
    FitWork wk;
    memset(pb, 0, sizeof pb);
    memset(b, 0, sizeof b);
    if (!PyArg_ParseTuple(args, "Ow*w*y*y*nnddd", &problem, &b[0], &b[1], &b[2], &b[3], &n,
                          &iterations, &damping, &rtol, &atol))
        return NULL;
    int ok = fit_problem(problem, pb, &P) && fit_frames_ok(&P, b, n);
    double *all = ok ? fit_work(&P, 0, &wk) : NULL;
    if (all != NULL) {
        Py_BEGIN_ALLOW_THREADS
        double *pose = b[0].buf, *transl = b[1].buf;
        const double *y = b[2].buf, *conf = b[3].buf;
        for (Py_ssize_t f = 0; f < n; f++)
            fit_lm_frame(&P, pose + 3 * P.nj * f, transl + 3 * f, y + 3 * P.nk * f,
                         conf + P.nk * f, iterations, damping, rtol, atol, &wk);
        Py_END_ALLOW_THREADS
    }
    PyMem_Free(all);
    PyMem_Free(P.slot);
    release(pb, 9);
    release(b, 4);
    if (all == NULL) return NULL;
    Py_RETURN_NONE;
}

/* fit_cost(problem, pose, transl, y, conf, out, n): out (n,) each frame's cost */
static PyObject *py_fit_cost(PyObject *self, PyObject *args)
{
    Py_buffer pb[9], b[5];
    PyObject *problem;
    Py_ssize_t n;
    FitProblem P;
    FitWork wk;
    memset(pb, 0, sizeof pb);
    memset(b, 0, sizeof b);
    if (!PyArg_ParseTuple(args, "Oy*y*y*y*w*n", &problem, &b[0], &b[1], &b[2], &b[3], &b[4], &n))
        return NULL;
    int ok = fit_problem(problem, pb, &P) && fit_frames_ok(&P, b, n) && need(&b[4], n, 8, "out");
    double *all = ok ? fit_work(&P, 0, &wk) : NULL;
    if (all != NULL) {
        Py_BEGIN_ALLOW_THREADS
        const double *pose = b[0].buf, *transl = b[1].buf, *y = b[2].buf, *conf = b[3].buf;
        double *out = b[4].buf;
        for (Py_ssize_t f = 0; f < n; f++) {
            fit_forward(&P, pose + 3 * P.nj * f, &wk.cur);
            out[f] = fit_data(&P, &wk.cur, transl + 3 * f, y + 3 * P.nk * f, conf + P.nk * f,
                              NULL, NULL) + fit_priors(&P, pose + 3 * P.nj * f);
        }
        Py_END_ALLOW_THREADS
    }
    PyMem_Free(all);
    PyMem_Free(P.slot);
    release(pb, 9);
    release(b, 5);
    if (all == NULL) return NULL;
    Py_RETURN_NONE;
}

/* fit_schur(problem, dirs, pose, transl, y, conf, out, sums, n, s, damping): dirs (J, 3, S);
 * out (n, M + M S) each frame's, sums (2 S S + 2 S) the frames' summed in order, see
 * fit_schur_frame */
static PyObject *py_fit_schur(PyObject *self, PyObject *args)
{
    Py_buffer pb[9], b[7];
    PyObject *problem;
    Py_ssize_t n, ns;
    double damping;
    FitProblem P;
    FitWork wk;
    memset(pb, 0, sizeof pb);
    memset(b, 0, sizeof b);
    if (!PyArg_ParseTuple(args, "Oy*y*y*y*y*w*w*nnd", &problem, &b[5], &b[0], &b[1], &b[2],
                          &b[3], &b[4], &b[6], &n, &ns, &damping))
        return NULL;
    int ok = fit_problem(problem, pb, &P) && fit_frames_ok(&P, b, n) && ns >= 0;
    Py_ssize_t width = P.m + P.m * ns, summed = 2 * ns * ns + 2 * ns;
    ok = ok && need(&b[5], P.nj * 3 * ns, 8, "dirs") && need(&b[4], n * width, 8, "out")
         && need(&b[6], summed, 8, "sums");
    double *all = ok ? fit_work(&P, ns, &wk) : NULL;
    if (all != NULL) {
        Py_BEGIN_ALLOW_THREADS
        const double *pose = b[0].buf, *transl = b[1].buf, *y = b[2].buf, *conf = b[3].buf;
        double *sums = b[6].buf;
        memset(sums, 0, (size_t)summed * sizeof(double));
        for (Py_ssize_t f = 0; f < n; f++)
            fit_schur_frame(&P, pose + 3 * P.nj * f, transl + 3 * f, y + 3 * P.nk * f,
                            conf + P.nk * f, b[5].buf, ns, damping, (double *)b[4].buf + width * f,
                            sums, &wk);
        Py_END_ALLOW_THREADS
    }
    PyMem_Free(all);
    PyMem_Free(P.slot);
    release(pb, 9);
    release(b, 7);
    if (all == NULL) return NULL;
    Py_RETURN_NONE;
}

/* fit_points(problem, dirs, pose, transl, points, jac, n, s, with_jac): points (n, K, 3),
 * jac (n, K, 3, S) with with_jac, dirs (J, 3, S) */
static PyObject *py_fit_points(PyObject *self, PyObject *args)
{
    Py_buffer pb[9], b[5];
    PyObject *problem;
    Py_ssize_t n, ns;
    int with_jac;
    FitProblem P;
    FitWork wk;
    memset(pb, 0, sizeof pb);
    memset(b, 0, sizeof b);
    if (!PyArg_ParseTuple(args, "Oy*y*y*w*w*nnp", &problem, &b[2], &b[0], &b[1], &b[3], &b[4],
                          &n, &ns, &with_jac))
        return NULL;
    int ok = fit_problem(problem, pb, &P) && n >= 0 && ns >= 0
             && need(&b[0], n * P.nj * 3, 8, "pose") && need(&b[1], n * 3, 8, "transl")
             && need(&b[3], n * P.nk * 3, 8, "points")
             && (!with_jac || (need(&b[2], P.nj * 3 * ns, 8, "dirs")
                               && need(&b[4], n * P.nk * 3 * ns, 8, "jac")));
    double *all = ok ? fit_work(&P, with_jac ? ns : 0, &wk) : NULL;
    if (all != NULL) {
        Py_BEGIN_ALLOW_THREADS
        const double *pose = b[0].buf, *transl = b[1].buf;
        double *points = b[3].buf, *jac = b[4].buf;
        for (Py_ssize_t f = 0; f < n; f++)
            fit_points_frame(&P, pose + 3 * P.nj * f, transl + 3 * f, b[2].buf, ns,
                             points + 3 * P.nk * f, with_jac ? jac + 3 * P.nk * ns * f : NULL,
                             &wk);
        Py_END_ALLOW_THREADS
    }
    PyMem_Free(all);
    PyMem_Free(P.slot);
    release(pb, 9);
    release(b, 5);
    if (all == NULL) return NULL;
    Py_RETURN_NONE;
}

static PyObject *py_variant(PyObject *self, PyObject *args)
{
    return PyUnicode_FromString(use_avx2 ? "avx2" : (HAVE_VECTORS ? "vector" : "scalar"));
}

static PyObject *py_set_variant(PyObject *self, PyObject *args)
{
    const char *name;
    if (!PyArg_ParseTuple(args, "s", &name)) return NULL;
#if DISPATCH_AVX2
    if (strcmp(name, "avx2") == 0) {
        __builtin_cpu_init();
        if (!__builtin_cpu_supports("avx2")) {
            PyErr_SetString(PyExc_ValueError, "this CPU has no AVX2");
            return NULL;
        }
        use_avx2 = 1;
        Py_RETURN_NONE;
    }
#endif
    if (strcmp(name, "generic") == 0) {
        use_avx2 = 0;
        Py_RETURN_NONE;
    }
    PyErr_Format(PyExc_ValueError, "unknown variant %s", name);
    return NULL;
}

static PyMethodDef methods[] = {
    {"blend", py_blend, METH_VARARGS,
     "blend(coeffs, cols, packed, base, out, n, q, panels, p0, p1, double): the blend product"},
    {"lbs", py_lbs, METH_VARARGS,
     "lbs(A, offsets, joints, weights, posed, transl, out, n, j, v, ldp, v0, v1, has_transl, "
     "double): linear blend skinning of vertices v0:v1"},
    {"skeleton", py_skeleton, METH_VARARGS,
     "skeleton(...): rotations, coefficients, rest joints, forward kinematics and skinning "
     "transforms of n frames"},
    {"dqs", py_dqs, METH_VARARGS, "dqs(...): dual-quaternion skinning of vertices v0:v1"},
    {"cor", py_cor, METH_VARARGS, "cor(...): centre-of-rotation skinning of vertices v0:v1"},
    {"fit_lm", py_fit_lm, METH_VARARGS,
     "fit_lm(problem, pose, transl, y, conf, n, iterations, damping, rtol, atol): "
     "Levenberg-Marquardt on each of n frames, in place"},
    {"fit_cost", py_fit_cost, METH_VARARGS,
     "fit_cost(problem, pose, transl, y, conf, out, n): each frame's cost"},
    {"fit_schur", py_fit_schur, METH_VARARGS,
     "fit_schur(problem, dirs, pose, transl, y, conf, out, sums, n, s, damping): the frames' "
     "shares of the step on frames and shape"},
    {"fit_points", py_fit_points, METH_VARARGS,
     "fit_points(problem, dirs, pose, transl, points, jac, n, s, with_jac): keypoints and "
     "their shape Jacobian"},
    {"variant", py_variant, METH_NOARGS, "the instruction set in use"},
    {"set_variant", py_set_variant, METH_VARARGS, "use 'avx2' or 'generic' code"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_ordered", NULL, -1, methods};

PyMODINIT_FUNC PyInit__ordered(void)
{
#if DISPATCH_AVX2
    __builtin_cpu_init();
    use_avx2 = __builtin_cpu_supports("avx2") ? 1 : 0;
#endif
    return PyModule_Create(&module);
}
