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
