/* Dual-quaternion and centre-of-rotation skinning, once per element type (REAL, SFX): the
 * operations of posecli/kernels/dqs.py and cor.py, in the same order, vertex by vertex. */

#define KCAT_(a, b) a##_##b
#define KCAT(a, b) KCAT_(a, b)
#define KNAME(base) KCAT(base, SFX)

/* acc = s_1 w_1 d_{j_1} + s_2 w_2 d_{j_2} + ... over C channels, s_k the sign of
 * real(d_{j_k}) . real(d_main) (the weight negated when the dot product is negative). */
static void KNAME(blend_signed)(const REAL *rows, Py_ssize_t channels, const int64_t *jt,
                                const REAL *w, Py_ssize_t i, Py_ssize_t end, int64_t main,
                                REAL *acc)
{
    const REAL *ref = rows + main * channels;
    for (Py_ssize_t k = i; k < end; k++) {
        const REAL *d = rows + jt[k] * channels;
        REAL dot = d[0] * ref[0], x;
        x = d[1] * ref[1];
        dot = dot + x;
        x = d[2] * ref[2];
        dot = dot + x;
        x = d[3] * ref[3];
        dot = dot + x;
        REAL weight = dot < 0 ? -w[k] : w[k];
        for (Py_ssize_t c = 0; c < channels; c++) {
            REAL term = weight * d[c];
            acc[c] = k == i ? term : acc[c] + term;
        }
    }
}

/* (a x b) as dqs._cross: (ay bz - az by, az bx - ax bz, ax by - ay bx). */
static void KNAME(cross)(const REAL *a, const REAL *b, REAL *out)
{
    REAL x = a[1] * b[2], y = a[2] * b[1];
    out[0] = x - y;
    x = a[2] * b[0];
    y = a[0] * b[2];
    out[1] = x - y;
    x = a[0] * b[1];
    y = a[1] * b[0];
    out[2] = x - y;
}

/* dqs.rotate: R(q / |q|) p - p = 2 v x (v x p + w p) / |q|^2 into turned; returns 2 / |q|^2. */
static REAL KNAME(rotate)(const REAL *q, const REAL *p, REAL *turned)
{
    REAL w = q[0], x;
    REAL norm2 = w * w;
    x = q[1] * q[1];
    norm2 = norm2 + x;
    x = q[2] * q[2];
    norm2 = norm2 + x;
    x = q[3] * q[3];
    norm2 = norm2 + x;
    REAL scale = (REAL)2 / norm2;
    REAL c[3], e[3];
    KNAME(cross)(q + 1, p, c);
    for (int k = 0; k < 3; k++) {
        x = w * p[k];
        c[k] = c[k] + x;
    }
    KNAME(cross)(q + 1, c, e);
    for (int k = 0; k < 3; k++) turned[k] = e[k] * scale;
    return scale;
}

static void KNAME(finish)(const REAL *o, const REAL *t, REAL *out)
{
    for (int c = 0; c < 3; c++) {
        REAL y = o[c];
        if (t != NULL) y = y + t[c];
        out[c] = y + (REAL)0;
    }
}

/* dq (n, J, 8) unit dual quaternions; out (n, V, 3) for the vertices v0:v1. */
static void KNAME(dqs)(const REAL *dq, const int64_t *off, const int64_t *jt, const REAL *w,
                       const int64_t *mains, const REAL *posed, const REAL *t, REAL *out,
                       Py_ssize_t n, Py_ssize_t nj, Py_ssize_t nv, Py_ssize_t ldp,
                       Py_ssize_t v0, Py_ssize_t v1)
{
    for (Py_ssize_t b = 0; b < n; b++) {
        const REAL *rows = dq + b * nj * 8, *pb = posed + b * ldp;
        for (Py_ssize_t v = v0; v < v1; v++) {
            REAL acc[8], turned[3], cr[3], o[3];
            KNAME(blend_signed)(rows, 8, jt, w, off[v], off[v + 1], mains[v], acc);
            const REAL *p = pb + 3 * v;
            REAL scale = KNAME(rotate)(acc, p, turned);
            KNAME(cross)(acc + 1, acc + 5, cr);
            for (int c = 0; c < 3; c++) {
                REAL y = p[c] + turned[c];
                REAL a = acc[0] * acc[5 + c], d = acc[4] * acc[1 + c];
                REAL u = a - d;
                u = u + cr[c];
                u = u * scale;
                o[c] = y + u;
            }
            KNAME(finish)(o, t ? t + 3 * b : NULL, out + (b * nv + v) * 3);
        }
    }
}

/* quats (n, J, 4), rows (n, J, 12) the 3x4 transforms row by row, centres (V, 3), shift
 * (n, J, 3) or NULL (moved rest joints); out (n, V, 3) for the vertices v0:v1. */
static void KNAME(cor)(const REAL *quats, const REAL *rows, const int64_t *off,
                       const int64_t *jt, const REAL *w, const int64_t *mains,
                       const REAL *centres, const REAL *shift, const REAL *posed, const REAL *t,
                       REAL *out, Py_ssize_t n, Py_ssize_t nj, Py_ssize_t nv, Py_ssize_t ldp,
                       Py_ssize_t v0, Py_ssize_t v1)
{
    for (Py_ssize_t b = 0; b < n; b++) {
        const REAL *qb = quats + b * nj * 4, *rb = rows + b * nj * 12, *pb = posed + b * ldp;
        const REAL *sb = shift ? shift + b * nj * 3 : NULL;
        for (Py_ssize_t v = v0; v < v1; v++) {
            Py_ssize_t i = off[v], end = off[v + 1];
            REAL m[12], centre[3], lbs[3], local[3], q[4], turned[3], o[3], x;
            for (Py_ssize_t k = i; k < end; k++) {
                const REAL *a = rb + jt[k] * 12;
                for (int r = 0; r < 12; r++) {
                    x = w[k] * a[r];
                    m[r] = k == i ? x : m[r] + x;
                }
            }
            for (int c = 0; c < 3; c++) centre[c] = centres[3 * v + c];
            if (sb != NULL) {
                REAL move[3];
                for (Py_ssize_t k = i; k < end; k++)
                    for (int c = 0; c < 3; c++) {
                        x = w[k] * sb[jt[k] * 3 + c];
                        move[c] = k == i ? x : move[c] + x;
                    }
                for (int c = 0; c < 3; c++) centre[c] = centre[c] + move[c];
            }
            for (int c = 0; c < 3; c++) {
                REAL y = m[4 * c] * centre[0];
                x = m[4 * c + 1] * centre[1];
                y = y + x;
                x = m[4 * c + 2] * centre[2];
                y = y + x;
                lbs[c] = y + m[4 * c + 3];
                local[c] = pb[3 * v + c] - centre[c];
            }
            KNAME(blend_signed)(qb, 4, jt, w, i, end, mains[v], q);
            KNAME(rotate)(q, local, turned);
            for (int c = 0; c < 3; c++) {
                REAL y = local[c] + turned[c];
                o[c] = y + lbs[c];
            }
            KNAME(finish)(o, t ? t + 3 * b : NULL, out + (b * nv + v) * 3);
        }
    }
}

#undef KNAME
#undef KCAT
#undef KCAT_
