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
#undef REAL

#define REAL double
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
    if (ok) {
        Py_BEGIN_ALLOW_THREADS
        if (dbl) {
#if DISPATCH_AVX2
            if (use_avx2) blend_f64_avx2(b[0].buf, cols, k, b[2].buf, q, b[3].buf, b[4].buf, n, panels, p0, p1);
            else
#endif
            blend_f64_generic(b[0].buf, cols, k, b[2].buf, q, b[3].buf, b[4].buf, n, panels, p0, p1);
        } else {
#if DISPATCH_AVX2
            if (use_avx2) blend_f32_avx2(b[0].buf, cols, k, b[2].buf, q, b[3].buf, b[4].buf, n, panels, p0, p1);
            else
#endif
            blend_f32_generic(b[0].buf, cols, k, b[2].buf, q, b[3].buf, b[4].buf, n, panels, p0, p1);
        }
        Py_END_ALLOW_THREADS
    }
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
    ok = ok && need(&b[0], n * nj * 12, item, "transforms") && need(&b[1], nv + 1, 8, "offsets")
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
