/* The per-frame skeleton of the forward pass (steps 1, 3, 4, 5 and the outputs), once per element
 * type (REAL, SFX). Every operation is the one posecli/kernels/forward.py, rotations.py and
 * ordered.py perform with NumPy, in the same order, so both give the same bits. */

#define SCAT_(a, b) a##_##b
#define SCAT(a, b) SCAT_(a, b)
#define SNAME(base) SCAT(base, SFX)

/* 3x4 rigid transforms, row-major: out = a b as ordered.compose (out may not alias a). */
static void SNAME(compose)(const REAL *a, const REAL *b, REAL *out)
{
    REAL r[12];
    for (int i = 0; i < 3; i++) {
        for (int j = 0; j < 4; j++) {
            REAL x = a[4 * i] * b[j], y;
            y = a[4 * i + 1] * b[4 + j];
            x = x + y;
            y = a[4 * i + 2] * b[8 + j];
            x = x + y;
            r[4 * i + j] = x;
        }
        r[4 * i + 3] = r[4 * i + 3] + a[4 * i + 3];
    }
    memcpy(out, r, sizeof r);
}

/* skeleton: per frame b,
 *   R_j from rotvecs (mode 1, float64, Rodrigues as rotations.rotvec_to_matrix) or matrices
 *   (mode 2) or the identity (mode 0), model joint order;
 *   coeffs[b] = [betas (or 0), vec(R_j - I) for model joints 1..J-1];
 *   rest[b, i] = (sum_q beta_q dirs[q, i]) + template[i] over the non-zero betas, plan order;
 *   world: [R_order(i) | rest_i - rest_parent(i)], composed by the pointer-jumping schedule;
 *   skin[b, i] = world with t - ((R_0 J_x + R_1 J_y) + R_2 J_z), then + 0, by columns
 *   (skin[b, i, 4 d + c] = entry (c, d), skin[b, i, 4 d + 3] = 0);
 *   transforms[b, order(i)] = world (t + transl), + 0, last row 0 0 0 1; joints its t. */
static void SNAME(skeleton)(int mode, const void *rot_in, const REAL *betas, const REAL *transl,
                            const REAL *templ, const REAL *dirs, const int64_t *parents,
                            const int64_t *order, Py_ssize_t steps, const int64_t *step_starts,
                            const int64_t *step_joints, const int64_t *step_anc, REAL *coeffs,
                            REAL *skin, REAL *rest, REAL *transforms, REAL *joints,
                            REAL *world, REAL *rot, Py_ssize_t n, Py_ssize_t nj, Py_ssize_t ns,
                            int feature)
{
    const Py_ssize_t q = ns + (feature ? 9 * (nj - 1) : 0);
    for (Py_ssize_t b = 0; b < n; b++) {
        /* Rotations, model order. */
        for (Py_ssize_t j = 0; j < nj; j++) {
            REAL *m = rot + 9 * j;
            if (mode == 1) {
                double e[9];
                rodrigues((const double *)rot_in + 3 * (b * nj + j), e);
                for (int k = 0; k < 9; k++) m[k] = (REAL)e[k];
            } else if (mode == 2) {
                memcpy(m, (const REAL *)rot_in + 9 * (b * nj + j), 9 * sizeof(REAL));
            } else {
                for (int k = 0; k < 9; k++) m[k] = (k % 4 == 0) ? (REAL)1 : (REAL)0;
            }
        }
        REAL *c = coeffs + b * q;
        for (Py_ssize_t s = 0; s < ns; s++) c[s] = betas ? betas[b * ns + s] : (REAL)0;
        if (feature)
            for (Py_ssize_t j = 1; j < nj; j++)
                for (int k = 0; k < 9; k++)
                    c[ns + 9 * (j - 1) + k] = rot[9 * j + k] - ((k % 4 == 0) ? (REAL)1 : (REAL)0);
        /* Rest joints, plan order. */
        REAL *rb = rest + b * nj * 3;
        for (Py_ssize_t i = 0; i < 3 * nj; i++) {
            REAL acc = 0;
            if (betas)
                for (Py_ssize_t s = 0; s < ns; s++) {
                    REAL beta = betas[b * ns + s];
                    if (beta != 0) {
                        REAL x = beta * dirs[s * nj * 3 + i];
                        acc = acc + x;
                    }
                }
            rb[i] = acc + templ[i];
        }
        /* Local transforms, then the pointer-jumping composition (descending joints within a
         * step, so each reads its ancestor's value from before the step, as NumPy's take). */
        for (Py_ssize_t i = 0; i < nj; i++) {
            const REAL *m = rot + 9 * order[i];
            REAL *g = world + 12 * i;
            for (int r = 0; r < 3; r++) {
                g[4 * r] = m[3 * r];
                g[4 * r + 1] = m[3 * r + 1];
                g[4 * r + 2] = m[3 * r + 2];
                g[4 * r + 3] = parents[i] >= 0 ? rb[3 * i + r] - rb[3 * parents[i] + r]
                                               : rb[3 * i + r];
            }
        }
        for (Py_ssize_t s = 0; s < steps; s++)
            for (int64_t k = step_starts[s + 1] - 1; k >= step_starts[s]; k--)
                SNAME(compose)(world + 12 * step_anc[k], world + 12 * step_joints[k],
                               world + 12 * step_joints[k]);
        REAL *sb = skin + b * nj * 16;
        for (Py_ssize_t i = 0; i < nj; i++) {
            const REAL *g = world + 12 * i, *jr = rb + 3 * i;
            REAL *a = sb + 16 * i; /* by columns: a[4 d + c] = A[c][d], a[4 d + 3] = 0 */
            for (int r = 0; r < 3; r++) {
                REAL moved = g[4 * r] * jr[0], x;
                x = g[4 * r + 1] * jr[1];
                moved = moved + x;
                x = g[4 * r + 2] * jr[2];
                moved = moved + x;
                a[r] = g[4 * r] + (REAL)0;
                a[4 + r] = g[4 * r + 1] + (REAL)0;
                a[8 + r] = g[4 * r + 2] + (REAL)0;
                a[12 + r] = (g[4 * r + 3] - moved) + (REAL)0;
            }
            a[3] = a[7] = a[11] = a[15] = 0;
            REAL *t = transforms + (b * nj + order[i]) * 16, *p = joints + (b * nj + order[i]) * 3;
            for (int r = 0; r < 3; r++) {
                for (int e = 0; e < 3; e++) t[4 * r + e] = g[4 * r + e] + (REAL)0;
                REAL v = g[4 * r + 3];
                if (transl) v = v + transl[3 * b + r];
                t[4 * r + 3] = v + (REAL)0;
                p[r] = t[4 * r + 3];
            }
            t[12] = t[13] = t[14] = 0;
            t[15] = 1;
        }
    }
}

#undef SNAME
#undef SCAT
#undef SCAT_
