/* Kernels of _ordered.c, included once per element type (REAL, SFX) and instruction set
 * (TARGET, VARIANT). The order of every element's operations is the same in all variants and in
 * posecli/kernels/ordered.py; only how many independent elements run side by side differs. */

#define CAT_(a, b, c) a##_##b##_##c
#define CAT(a, b, c) CAT_(a, b, c)
#define NAME(base) CAT(base, SFX, VARIANT)

#define W_ ((Py_ssize_t)(PANEL_BYTES / sizeof(REAL)))

#if HAVE_VECTORS
typedef REAL NAME(vec) __attribute__((vector_size(PANEL_BYTES / 2)));
typedef REAL NAME(uvec) __attribute__((vector_size(PANEL_BYTES / 2), aligned(sizeof(REAL))));
#define VEC NAME(vec)
#define LOAD(p) (*(const NAME(uvec) *)(p))
#define STORE(p, v) (*(NAME(uvec) *)(p) = (v))
#define HALF (W_ / 2)

/* Rows r of a block against one panel: acc = base; acc = acc + c[r, q] * panel[q] for each
 * active column q in order; out = acc + 0 (no negative zero leaves a kernel). */
#define ROW_INIT(r) VEC a##r##0 = t0, a##r##1 = t1;
#define ROW_STEP(r)                                                                           \
    {                                                                                         \
        REAL c = crow[(r) * q + col];                                                         \
        VEC x0 = b0 * c, x1 = b1 * c;                                                         \
        a##r##0 = a##r##0 + x0;                                                               \
        a##r##1 = a##r##1 + x1;                                                               \
    }
#define ROW_STORE(r)                                                                          \
    {                                                                                         \
        REAL *o = out + (b + (r)) * ldo + p * W_;                                             \
        STORE(o, a##r##0 + zero);                                                             \
        STORE(o + HALF, a##r##1 + zero);                                                      \
    }

TARGET static void NAME(rows6)(const REAL *crow, const int64_t *cols, Py_ssize_t k,
                               const REAL *panel, Py_ssize_t q, VEC t0, VEC t1, REAL *out,
                               Py_ssize_t ldo, Py_ssize_t b, Py_ssize_t p)
{
    const VEC zero = {0};
    ROW_INIT(0) ROW_INIT(1) ROW_INIT(2) ROW_INIT(3) ROW_INIT(4) ROW_INIT(5)
    for (Py_ssize_t i = 0; i < k; i++) {
        Py_ssize_t col = cols[i];
        VEC b0 = LOAD(panel + col * W_), b1 = LOAD(panel + col * W_ + HALF);
        ROW_STEP(0) ROW_STEP(1) ROW_STEP(2) ROW_STEP(3) ROW_STEP(4) ROW_STEP(5)
    }
    ROW_STORE(0) ROW_STORE(1) ROW_STORE(2) ROW_STORE(3) ROW_STORE(4) ROW_STORE(5)
}

TARGET static void NAME(rows3)(const REAL *crow, const int64_t *cols, Py_ssize_t k,
                               const REAL *panel, Py_ssize_t q, VEC t0, VEC t1, REAL *out,
                               Py_ssize_t ldo, Py_ssize_t b, Py_ssize_t p)
{
    const VEC zero = {0};
    ROW_INIT(0) ROW_INIT(1) ROW_INIT(2)
    for (Py_ssize_t i = 0; i < k; i++) {
        Py_ssize_t col = cols[i];
        VEC b0 = LOAD(panel + col * W_), b1 = LOAD(panel + col * W_ + HALF);
        ROW_STEP(0) ROW_STEP(1) ROW_STEP(2)
    }
    ROW_STORE(0) ROW_STORE(1) ROW_STORE(2)
}

/* One row against four panels side by side (four independent chains per lane). */
TARGET static void NAME(row_panels4)(const REAL *crow, const int64_t *cols, Py_ssize_t k,
                                     const REAL *packed, Py_ssize_t q, const REAL *base,
                                     REAL *out, Py_ssize_t p)
{
    const Py_ssize_t stride = q * W_;
    const REAL *pa = packed + p * stride;
    VEC a0 = LOAD(base + p * W_), a1 = LOAD(base + p * W_ + HALF);
    VEC a2 = LOAD(base + (p + 1) * W_), a3 = LOAD(base + (p + 1) * W_ + HALF);
    VEC a4 = LOAD(base + (p + 2) * W_), a5 = LOAD(base + (p + 2) * W_ + HALF);
    VEC a6 = LOAD(base + (p + 3) * W_), a7 = LOAD(base + (p + 3) * W_ + HALF);
    const VEC zero = {0};
    for (Py_ssize_t i = 0; i < k; i++) {
        Py_ssize_t col = cols[i];
        REAL c = crow[col];
        const REAL *r0 = pa + col * W_;
        VEC x0 = LOAD(r0) * c, x1 = LOAD(r0 + HALF) * c;
        VEC x2 = LOAD(r0 + stride) * c, x3 = LOAD(r0 + stride + HALF) * c;
        VEC x4 = LOAD(r0 + 2 * stride) * c, x5 = LOAD(r0 + 2 * stride + HALF) * c;
        VEC x6 = LOAD(r0 + 3 * stride) * c, x7 = LOAD(r0 + 3 * stride + HALF) * c;
        a0 = a0 + x0; a1 = a1 + x1; a2 = a2 + x2; a3 = a3 + x3;
        a4 = a4 + x4; a5 = a5 + x5; a6 = a6 + x6; a7 = a7 + x7;
    }
    REAL *o = out + p * W_;
    STORE(o, a0 + zero); STORE(o + HALF, a1 + zero);
    STORE(o + W_, a2 + zero); STORE(o + W_ + HALF, a3 + zero);
    STORE(o + 2 * W_, a4 + zero); STORE(o + 2 * W_ + HALF, a5 + zero);
    STORE(o + 3 * W_, a6 + zero); STORE(o + 3 * W_ + HALF, a7 + zero);
}

TARGET static void NAME(row_panel)(const REAL *crow, const int64_t *cols, Py_ssize_t k,
                                   const REAL *packed, Py_ssize_t q, const REAL *base,
                                   REAL *out, Py_ssize_t p)
{
    const REAL *panel = packed + p * q * W_;
    VEC a0 = LOAD(base + p * W_), a1 = LOAD(base + p * W_ + HALF);
    const VEC zero = {0};
    for (Py_ssize_t i = 0; i < k; i++) {
        Py_ssize_t col = cols[i];
        REAL c = crow[col];
        VEC x0 = LOAD(panel + col * W_) * c, x1 = LOAD(panel + col * W_ + HALF) * c;
        a0 = a0 + x0;
        a1 = a1 + x1;
    }
    STORE(out + p * W_, a0 + zero);
    STORE(out + p * W_ + HALF, a1 + zero);
}
#endif /* HAVE_VECTORS */

/* out[b, w] = base[w] + sum_i coeffs[b, cols[i]] packed[w / W, cols[i], w % W] for the panels
 * p0:p1, the terms added in the order of cols; coeffs (n, q), out (n, panels W). */
TARGET static void NAME(blend)(const REAL *coeffs, const int64_t *cols, Py_ssize_t k,
                               const REAL *packed, Py_ssize_t q, const REAL *base, REAL *out,
                               Py_ssize_t n, Py_ssize_t panels, Py_ssize_t p0, Py_ssize_t p1)
{
    const Py_ssize_t ldo = panels * W_;
#if HAVE_VECTORS
    Py_ssize_t b = 0;
    for (; b + 6 <= n; b += 6)
        for (Py_ssize_t p = p0; p < p1; p++)
            NAME(rows6)(coeffs + b * q, cols, k, packed + p * q * W_, q, LOAD(base + p * W_),
                        LOAD(base + p * W_ + HALF), out, ldo, b, p);
    for (; b + 3 <= n; b += 3)
        for (Py_ssize_t p = p0; p < p1; p++)
            NAME(rows3)(coeffs + b * q, cols, k, packed + p * q * W_, q, LOAD(base + p * W_),
                        LOAD(base + p * W_ + HALF), out, ldo, b, p);
    for (; b < n; b++) {
        Py_ssize_t p = p0;
        for (; p + 4 <= p1; p += 4)
            NAME(row_panels4)(coeffs + b * q, cols, k, packed, q, base, out + b * ldo, p);
        for (; p < p1; p++)
            NAME(row_panel)(coeffs + b * q, cols, k, packed, q, base, out + b * ldo, p);
    }
#else
    for (Py_ssize_t b = 0; b < n; b++) {
        const REAL *crow = coeffs + b * q;
        for (Py_ssize_t p = p0; p < p1; p++) {
            const REAL *panel = packed + p * q * W_;
            for (Py_ssize_t e = 0; e < W_; e++) {
                REAL acc = base[p * W_ + e];
                for (Py_ssize_t i = 0; i < k; i++) {
                    REAL x = crow[cols[i]] * panel[cols[i] * W_ + e];
                    acc = acc + x;
                }
                out[b * ldo + p * W_ + e] = acc + (REAL)0;
            }
        }
    }
#endif
}

/* Linear blend skinning of the vertices v0:v1 of n frames.
 * T = w_0 A[j_0]; T = T + w_i A[j_i] for the vertex's further influences in order (offsets,
 * joints, weights: compressed rows); out_c = ((T[4c] x + T[4c+1] y) + T[4c+2] z) + T[4c+3],
 * then + transl_c, then + 0. A (n, J, 12) rows of the 3x4 skinning transforms; posed (n, ldp)
 * holding x, y, z of each vertex; out (n, V, 3). */
TARGET static void NAME(lbs)(const REAL *A, const int64_t *off, const int64_t *jt,
                             const REAL *w, const REAL *posed, const REAL *t, REAL *out,
                             Py_ssize_t n, Py_ssize_t nj, Py_ssize_t nv, Py_ssize_t ldp,
                             Py_ssize_t v0, Py_ssize_t v1)
{
    for (Py_ssize_t b = 0; b < n; b++) {
        const REAL *ab = A + b * nj * 12, *pb = posed + b * ldp;
        REAL *ob = out + b * nv * 3;
        for (Py_ssize_t v = v0; v < v1; v++) {
            Py_ssize_t i = off[v], end = off[v + 1];
            REAL m[12];
            const REAL *a = ab + jt[i] * 12;
            REAL wi = w[i];
            for (int r = 0; r < 12; r++) m[r] = wi * a[r];
            for (i++; i < end; i++) {
                a = ab + jt[i] * 12;
                wi = w[i];
                for (int r = 0; r < 12; r++) {
                    REAL x = wi * a[r];
                    m[r] = m[r] + x;
                }
            }
            REAL px = pb[3 * v], py = pb[3 * v + 1], pz = pb[3 * v + 2];
            for (int c = 0; c < 3; c++) {
                REAL o = m[4 * c] * px, x;
                x = m[4 * c + 1] * py;
                o = o + x;
                x = m[4 * c + 2] * pz;
                o = o + x;
                o = o + m[4 * c + 3];
                if (t != NULL) o = o + t[3 * b + c];
                ob[3 * v + c] = o + (REAL)0;
            }
        }
    }
}

#undef W_
#if HAVE_VECTORS
#undef VEC
#undef LOAD
#undef STORE
#undef HALF
#undef ROW_INIT
#undef ROW_STEP
#undef ROW_STORE
#endif
#undef NAME
#undef CAT
#undef CAT_
