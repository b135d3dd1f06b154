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

/* Rows r of a block against one panel: acc = 0; acc = acc + c[r, q] * panel[q] for each
 * active column q in order; out = acc + base (the small terms first, the large constant last,
 * so that only its one sum rounds at its magnitude). */
#define ROW_INIT(r) VEC a##r##0 = zero, a##r##1 = zero;
#define ROW_STEP(r)                                                                           \
    {                                                                                         \
        REAL c = pc[(r)];                                                                     \
        VEC x0 = b0 * c, x1 = b1 * c;                                                         \
        a##r##0 = a##r##0 + x0;                                                               \
        a##r##1 = a##r##1 + x1;                                                               \
    }
#define ROW_STORE(r)                                                                          \
    {                                                                                         \
        REAL *o = outs[(r)] + p * W_;                                                         \
        STORE(o, a##r##0 + t0);                                                               \
        STORE(o + HALF, a##r##1 + t1);                                                        \
    }

/* pc: the block's coefficients packed by active column, pc[i R + r] = c[r, cols[i]];
 * outs: each row's output (a row of zero coefficients that pads a block writes to scratch). */
TARGET static void NAME(rows6)(const REAL *pc, const int64_t *cols, Py_ssize_t k,
                               const REAL *panel, VEC t0, VEC t1, REAL *const *outs,
                               Py_ssize_t p)
{
    const VEC zero = {0};
    ROW_INIT(0) ROW_INIT(1) ROW_INIT(2) ROW_INIT(3) ROW_INIT(4) ROW_INIT(5)
    for (Py_ssize_t i = 0; i < k; i++, pc += 6) {
        Py_ssize_t col = cols[i];
        VEC b0 = LOAD(panel + col * W_), b1 = LOAD(panel + col * W_ + HALF);
        ROW_STEP(0) ROW_STEP(1) ROW_STEP(2) ROW_STEP(3) ROW_STEP(4) ROW_STEP(5)
    }
    ROW_STORE(0) ROW_STORE(1) ROW_STORE(2) ROW_STORE(3) ROW_STORE(4) ROW_STORE(5)
}

TARGET static void NAME(rows3)(const REAL *pc, const int64_t *cols, Py_ssize_t k,
                               const REAL *panel, VEC t0, VEC t1, REAL *const *outs,
                               Py_ssize_t p)
{
    const VEC zero = {0};
    ROW_INIT(0) ROW_INIT(1) ROW_INIT(2)
    for (Py_ssize_t i = 0; i < k; i++, pc += 3) {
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
    const VEC zero = {0};
    VEC a0 = zero, a1 = zero, a2 = zero, a3 = zero, a4 = zero, a5 = zero, a6 = zero, a7 = zero;
    const REAL *t = base + p * W_;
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
    STORE(o, a0 + LOAD(t)); STORE(o + HALF, a1 + LOAD(t + HALF));
    STORE(o + W_, a2 + LOAD(t + W_)); STORE(o + W_ + HALF, a3 + LOAD(t + W_ + HALF));
    STORE(o + 2 * W_, a4 + LOAD(t + 2 * W_));
    STORE(o + 2 * W_ + HALF, a5 + LOAD(t + 2 * W_ + HALF));
    STORE(o + 3 * W_, a6 + LOAD(t + 3 * W_));
    STORE(o + 3 * W_ + HALF, a7 + LOAD(t + 3 * W_ + HALF));
}

TARGET static void NAME(row_panel)(const REAL *crow, const int64_t *cols, Py_ssize_t k,
                                   const REAL *packed, Py_ssize_t q, const REAL *base,
                                   REAL *out, Py_ssize_t p)
{
    const REAL *panel = packed + p * q * W_;
    const VEC zero = {0};
    VEC a0 = zero, a1 = zero;
    for (Py_ssize_t i = 0; i < k; i++) {
        Py_ssize_t col = cols[i];
        REAL c = crow[col];
        VEC x0 = LOAD(panel + col * W_) * c, x1 = LOAD(panel + col * W_ + HALF) * c;
        a0 = a0 + x0;
        a1 = a1 + x1;
    }
    STORE(out + p * W_, a0 + LOAD(base + p * W_));
    STORE(out + p * W_ + HALF, a1 + LOAD(base + p * W_ + HALF));
}
#endif /* HAVE_VECTORS */

/* out[b, w] = (sum_i coeffs[b, cols[i]] packed[w / W, cols[i], w % W]) + base[w] for the
 * panels p0:p1, the terms added in the order of cols to zero; coeffs (n, q), out (n, panels W). */
TARGET static void NAME(blend)(const REAL *coeffs, const int64_t *cols, Py_ssize_t k,
                               const REAL *packed, Py_ssize_t q, const REAL *base, REAL *out,
                               Py_ssize_t n, Py_ssize_t panels, Py_ssize_t p0, Py_ssize_t p1,
                               REAL *pc, REAL *scratch)
{
    const Py_ssize_t ldo = panels * W_;
#if HAVE_VECTORS
    /* Blocks of 6 rows, the last one of 3 or 6 padded with rows of zero coefficients (unless
     * there is one row alone): their coefficients packed by active column (pc holds
     * blocks * 6 * k), then each panel (one pass over the basis) against every block while it
     * is in L1. A row's chain of operations is the same in any block. */
    const Py_ssize_t single = n == 1 ? 1 : 0, n6 = n - n % 6, rest = n - n6;
    const Py_ssize_t last = single ? 0 : (rest == 0 ? 0 : (rest <= 3 ? 3 : 6));
    const Py_ssize_t blocked = n6 + last;
    REAL *rows_out[6];
    memset(pc, 0, (size_t)(blocked * k) * sizeof(REAL));
    for (Py_ssize_t b = 0; b < (single ? 0 : n); b++) {
        const Py_ssize_t width = b < n6 ? 6 : last, first = b < n6 ? b - b % 6 : n6;
        for (Py_ssize_t i = 0; i < k; i++)
            pc[first * k + i * width + (b - first)] = coeffs[b * q + cols[i]];
    }
    for (Py_ssize_t p = p0; p < p1; p++) {
        const REAL *panel = packed + p * q * W_;
        const VEC t0 = LOAD(base + p * W_), t1 = LOAD(base + p * W_ + HALF);
        for (Py_ssize_t b = 0; b < blocked; b += 6) {
            const Py_ssize_t width = b < n6 ? 6 : last;
            for (Py_ssize_t r = 0; r < width; r++) rows_out[r] = b + r < n ? out + (b + r) * ldo : scratch;
            if (width == 6)
                NAME(rows6)(pc + b * k, cols, k, panel, t0, t1, rows_out, p);
            else
                NAME(rows3)(pc + b * k, cols, k, panel, t0, t1, rows_out, p);
        }
    }
    const Py_ssize_t n3 = single ? 0 : n;
    for (Py_ssize_t b = n3; b < n; b++) {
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
                REAL acc = 0;
                for (Py_ssize_t i = 0; i < k; i++) {
                    REAL x = crow[cols[i]] * panel[cols[i] * W_ + e];
                    acc = acc + x;
                }
                out[b * ldo + p * W_ + e] = acc + base[p * W_ + e];
            }
        }
    }
#endif
}

/* Linear blend skinning of the vertices v0:v1 of n frames.
 * T = w_0 A[j_0]; T = T + w_i A[j_i] for the vertex's further influences in order (offsets,
 * joints, weights: compressed rows); out_c = ((T_c0 x + T_c1 y) + T_c2 z) + T_c3, then
 * + transl_c, then + 0. A (n, J, 16): each joint's 3x4 transform by columns, A[4 d + c] = entry
 * (c, d), A[4 d + 3] = 0; posed (n, ldp) holding x, y, z of each vertex; out (n, V, 3). */
#if HAVE_VECTORS
typedef REAL NAME(vec4) __attribute__((vector_size(4 * sizeof(REAL))));
typedef REAL NAME(uvec4) __attribute__((vector_size(4 * sizeof(REAL)), aligned(sizeof(REAL))));
#define L4(p) (*(const NAME(uvec4) *)(p))
#endif

TARGET static void NAME(lbs)(const REAL *A, const int64_t *off, const int64_t *jt,
                             const REAL *w, const REAL *posed, const REAL *t, REAL *out,
                             Py_ssize_t n, Py_ssize_t nj, Py_ssize_t nv, Py_ssize_t ldp,
                             Py_ssize_t v0, Py_ssize_t v1)
{
    for (Py_ssize_t b = 0; b < n; b++) {
        const REAL *ab = A + b * nj * 16, *pb = posed + b * ldp;
        REAL *ob = out + b * nv * 3;
        const REAL tx = t ? t[3 * b] : 0, ty = t ? t[3 * b + 1] : 0, tz = t ? t[3 * b + 2] : 0;
        for (Py_ssize_t v = v0; v < v1; v++) {
            Py_ssize_t i = off[v], end = off[v + 1];
            const REAL *a = ab + jt[i] * 16;
            REAL wi = w[i];
            REAL px = pb[3 * v], py = pb[3 * v + 1], pz = pb[3 * v + 2];
            REAL o[4];
#if HAVE_VECTORS && REAL_IS_FLOAT
            /* Two columns a vector: (col 0 | col 1), (col 2 | col 3). */
            VEC m01 = LOAD(a) * wi, m23 = LOAD(a + 8) * wi;
            for (i++; i < end; i++) {
                a = ab + jt[i] * 16;
                wi = w[i];
                VEC x01 = LOAD(a) * wi, x23 = LOAD(a + 8) * wi;
                m01 = m01 + x01;
                m23 = m23 + x23;
            }
            const VEC pxy = {px, px, px, px, py, py, py, py}, pz1 = {pz, pz, pz, pz, 1, 1, 1, 1};
            VEC s01 = m01 * pxy, s23 = m23 * pz1; /* m3 * 1 is m3 exactly */
            NAME(vec4) h[4];
            memcpy(&h[0], &s01, sizeof s01);
            memcpy(&h[2], &s23, sizeof s23);
            NAME(vec4) y = h[0] + h[1];
            y = y + h[2];
            y = y + h[3];
            memcpy(o, &y, sizeof o);
#elif HAVE_VECTORS
            NAME(vec4) m0 = L4(a) * wi, m1 = L4(a + 4) * wi, m2 = L4(a + 8) * wi;
            NAME(vec4) m3 = L4(a + 12) * wi;
            for (i++; i < end; i++) {
                a = ab + jt[i] * 16;
                wi = w[i];
                NAME(vec4) x0 = L4(a) * wi, x1 = L4(a + 4) * wi, x2 = L4(a + 8) * wi;
                NAME(vec4) x3 = L4(a + 12) * wi;
                m0 = m0 + x0;
                m1 = m1 + x1;
                m2 = m2 + x2;
                m3 = m3 + x3;
            }
            NAME(vec4) y = m0 * px, x;
            x = m1 * py;
            y = y + x;
            x = m2 * pz;
            y = y + x;
            y = y + m3;
            memcpy(o, &y, sizeof o);
#else
            REAL m[16];
            for (int r = 0; r < 16; r++) m[r] = wi * a[r];
            for (i++; i < end; i++) {
                a = ab + jt[i] * 16;
                wi = w[i];
                for (int r = 0; r < 16; r++) {
                    REAL x = wi * a[r];
                    m[r] = m[r] + x;
                }
            }
            for (int c = 0; c < 3; c++) {
                REAL y = m[c] * px, x;
                x = m[4 + c] * py;
                y = y + x;
                x = m[8 + c] * pz;
                y = y + x;
                o[c] = y + m[12 + c];
            }
#endif
            if (t != NULL) {
                o[0] = o[0] + tx;
                o[1] = o[1] + ty;
                o[2] = o[2] + tz;
            }
            ob[3 * v] = o[0] + (REAL)0;
            ob[3 * v + 1] = o[1] + (REAL)0;
            ob[3 * v + 2] = o[2] + (REAL)0;
        }
    }
}
#if HAVE_VECTORS
#undef L4
#endif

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
