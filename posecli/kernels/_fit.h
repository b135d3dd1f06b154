/* The per-frame stages of posecli/fit/solve.py for layouts whose keypoints are single joints, in
 * float64, one frame after another: each frame's result depends on that frame's inputs alone,
 * computed in one fixed order of operations, so a chunk of frames gives the same bytes on any
 * thread. The mathematics is that module's (its docstring and _lm, _frame_cost, _joint_step):
 *
 *   cost = sum_k c_k rho(|x_k - y_k|^2) + sum_j r_j^T P_j r_j + kappa sum_ja e_ja^2
 *
 * x_k the world position of keypoint k's joint plus the translation, rho Geman-McClure of scale
 * sigma (plain squares for sigma <= 0), P_j joint j's 3x3 block of the prior, e_j the excess of
 * B_j^T r_j beyond [lower_j, upper_j] (B_j the limit frame). A joint x moves with the rotation of
 * each proper ancestor a as [t_a - x]x Rw_parent(a) J_l(r_a) (J_l the left Jacobian of SO(3)),
 * with the translation as the identity. The unknowns of a frame are the rotations of the moving
 * joints (three columns each, in the order given) and the translation (the last three).
 *
 * Inside, the moving joints' blocks of unknowns come descendants first (the reverse of tree
 * order), the translation last. H couples two joints only where one is the other's ancestor
 * (both move a keypoint below them), so in that order its Cholesky factor has no fill-in: the
 * factorisation skips the zeros (exact: a product with a zero is a zero) and does about a fifth
 * of a dense one's work on a body's tree. */

typedef struct {
    Py_ssize_t nj, nk, nm, m;  /* joints, keypoints, moving joints, unknowns 3 nm + 3 */
    const int64_t *parents, *order, *kjoint, *moving;
    const double *rest, *prior, *frames, *lower, *upper;  /* (J,3) (J,3,3) (J,3,3) (J,3) (J,3) */
    double sigma, kappa;
    int64_t *slot;     /* (J,) the block of unknowns of a moving joint, -1 for the others */
    int64_t *block;    /* (nm,) the joint of each block */
    int64_t *natural;  /* (nm,) each block's place in the order of `moving` */
} FitProblem;

typedef struct {
    double *rot, *wrot, *wpos;  /* a frame's local and world rotations (J, 9), world joints (J, 3) */
} FitState;

typedef struct {
    FitState cur, trial;
    double *pose, *d, *w, *h, *hd, *g, *step, *axes, *blocks, *dt, *sol, *both;
    int64_t *chain;
} FitWork;

/* out = a b for row-major 3x3 matrices, each entry (a0 b0 + a1 b1) + a2 b2 (out may not alias). */
static void fit_mul3(const double *a, const double *b, double *out)
{
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++)
            out[3 * i + j] = (a[3 * i] * b[j] + a[3 * i + 1] * b[3 + j]) + a[3 * i + 2] * b[6 + j];
}

/* The left Jacobian J_l = I + b K + c K^2, K = [r]x, b = (1 - cos t) / t^2, c = (t - sin t) / t^3,
 * with the series of posecli.ik.core below 1e-4 rad. */
static void fit_left_jacobian(const double *r, double *out)
{
    double x = r[0], y = r[1], z = r[2];
    double t2 = (x * x + y * y) + z * z, t = sqrt(t2), b, c;
    if (t < 1e-4) {
        b = (0.5 - t2 / 24.0) + (t2 * t2) / 720.0;
        c = (1.0 / 6.0 - t2 / 120.0) + (t2 * t2) / 5040.0;
    } else {
        double sh, ch, s, co;
        sincos_fixed(0.5 * t, &sh, &ch);
        double half = sh / t;
        b = 2.0 * (half * half);  /* (1 - cos t) / t^2 without the cancellation */
        sincos_fixed(t, &s, &co);
        c = (t - s) / (t2 * t);
    }
    double k[9] = {0.0, -z, y, z, 0.0, -x, -y, x, 0.0}, kk[9];
    fit_mul3(k, k, kk);
    for (int i = 0; i < 9; i++) out[i] = ((i % 4 == 0 ? 1.0 : 0.0) + b * k[i]) + c * kk[i];
}

/* Local and world rotations and world joints of one frame, in tree order. */
static void fit_forward(const FitProblem *P, const double *pose, FitState *s)
{
    for (Py_ssize_t i = 0; i < P->nj; i++) {
        int64_t j = P->order[i], p = P->parents[j];
        double *r = s->rot + 9 * j, *w = s->wrot + 9 * j, *t = s->wpos + 3 * j;
        rodrigues(pose + 3 * j, r);
        if (p < 0) {
            memcpy(w, r, 9 * sizeof(double));
            memcpy(t, P->rest + 3 * j, 3 * sizeof(double));
            continue;
        }
        const double *wp = s->wrot + 9 * p, *tp = s->wpos + 3 * p;
        double o[3];
        for (int c = 0; c < 3; c++) o[c] = P->rest[3 * j + c] - P->rest[3 * p + c];
        fit_mul3(wp, r, w);
        for (int c = 0; c < 3; c++)
            t[c] = ((wp[3 * c] * o[0] + wp[3 * c + 1] * o[1]) + wp[3 * c + 2] * o[2]) + tp[c];
    }
}

/* The data term: sum_k c_k rho(d_k^2); with d and w, also the residuals d_k = x_k - y_k (K, 3)
 * and the IRLS weights w_k = c_k (sigma^2 / (sigma^2 + d_k^2))^2. */
static double fit_data(const FitProblem *P, const FitState *s, const double *transl,
                       const double *y, const double *conf, double *d, double *w)
{
    double total = 0.0, s2 = P->sigma * P->sigma;
    for (Py_ssize_t k = 0; k < P->nk; k++) {
        const double *x = s->wpos + 3 * P->kjoint[k];
        double r[3];
        for (int c = 0; c < 3; c++) r[c] = (x[c] + transl[c]) - y[3 * k + c];
        double d2 = (r[0] * r[0] + r[1] * r[1]) + r[2] * r[2], rho = d2, weight = 1.0;
        if (P->sigma > 0) {
            double q = s2 / (s2 + d2);
            rho = d2 * s2 / (s2 + d2);
            weight = q * q;
        }
        total = total + conf[k] * rho;
        if (d != NULL) {
            memcpy(d + 3 * k, r, sizeof r);
            w[k] = conf[k] * weight;
        }
    }
    return total;
}

/* Joint j's excess e (3,) of its limited components B_j^T r_j; returns whether any is non-zero. */
static int fit_excess(const FitProblem *P, Py_ssize_t j, const double *r, double *e)
{
    const double *b = P->frames + 9 * j;
    int any = 0;
    for (int a = 0; a < 3; a++) {
        double c = (b[a] * r[0] + b[3 + a] * r[1]) + b[6 + a] * r[2];
        double lo = P->lower[3 * j + a], hi = P->upper[3 * j + a];
        e[a] = c > hi ? c - hi : (c < lo ? c - lo : 0.0);
        any |= e[a] != 0.0;
    }
    return any;
}

/* The priors: sum_j r_j^T P_j r_j + kappa sum_ja e_ja^2 over every joint. */
static double fit_priors(const FitProblem *P, const double *pose)
{
    double total = 0.0, limits = 0.0;
    for (Py_ssize_t j = 0; j < P->nj; j++) {
        const double *r = pose + 3 * j, *pj = P->prior + 9 * j;
        for (int i = 0; i < 3; i++) {
            double rp = (r[0] * pj[i] + r[1] * pj[3 + i]) + r[2] * pj[6 + i];
            total = total + rp * r[i];
        }
        double e[3];
        if (P->kappa != 0.0 && fit_excess(P, j, r, e))
            limits = limits + ((e[0] * e[0] + e[1] * e[1]) + e[2] * e[2]);
    }
    return P->kappa != 0.0 ? total + P->kappa * limits : total;
}

/* The prior's and the limits' share of the normal equations, in the moving joints' blocks. */
static void fit_prior_normal(const FitProblem *P, const double *pose, double *h, double *g)
{
    const Py_ssize_t m = P->m;
    for (Py_ssize_t q = 0; q < P->nm; q++) {
        int64_t j = P->block[q];
        const double *r = pose + 3 * j, *pj = P->prior + 9 * j, *b = P->frames + 9 * j;
        double *hq = h + 3 * q * m + 3 * q, *gq = g + 3 * q;
        for (int i = 0; i < 3; i++) {
            for (int l = 0; l < 3; l++) hq[i * m + l] += pj[3 * i + l];
            gq[i] += (r[0] * pj[i] + r[1] * pj[3 + i]) + r[2] * pj[6 + i];
        }
        double e[3];
        if (P->kappa == 0.0 || !fit_excess(P, j, r, e)) continue;
        /* kappa B diag(e != 0) B^T and kappa B e */
        for (int i = 0; i < 3; i++) {
            for (int l = 0; l < 3; l++) {
                double acc = 0.0;
                for (int a = 0; a < 3; a++)
                    if (e[a] != 0.0) acc = acc + b[3 * i + a] * b[3 * l + a];
                hq[i * m + l] += P->kappa * acc;
            }
            gq[i] += P->kappa * ((b[3 * i] * e[0] + b[3 * i + 1] * e[1]) + b[3 * i + 2] * e[2]);
        }
    }
}

/* axes[q] = Rw_parent(a) J_l(r_a) for the moving joints a = block[q] (the root's parent: I). */
static void fit_axes(const FitProblem *P, const double *pose, const FitState *s, double *axes)
{
    static const double eye[9] = {1, 0, 0, 0, 1, 0, 0, 0, 1};
    for (Py_ssize_t q = 0; q < P->nm; q++) {
        int64_t a = P->block[q], p = P->parents[a];
        double jl[9];
        fit_left_jacobian(pose + 3 * a, jl);
        fit_mul3(p < 0 ? eye : s->wrot + 9 * p, jl, axes + 9 * q);
    }
}

/* Keypoint k's Jacobian blocks d x_k / d r_a (3x3, row-major) for its moving proper ancestors a,
 * into blocks, their column blocks into chain; returns how many. */
static Py_ssize_t fit_blocks(const FitProblem *P, const FitState *s, const double *axes,
                             Py_ssize_t k, double *blocks, int64_t *chain)
{
    int64_t j = P->kjoint[k];
    const double *x = s->wpos + 3 * j;
    Py_ssize_t count = 0;
    for (int64_t a = P->parents[j]; a >= 0; a = P->parents[a]) {
        int64_t q = P->slot[a];
        if (q < 0) continue;
        const double *t = s->wpos + 3 * a, *ax = axes + 9 * q;
        double lx = t[0] - x[0], ly = t[1] - x[1], lz = t[2] - x[2], *bk = blocks + 9 * count;
        for (int c = 0; c < 3; c++) {  /* rows of [t_a - x]x axes */
            bk[c] = ly * ax[6 + c] - lz * ax[3 + c];
            bk[3 + c] = lz * ax[c] - lx * ax[6 + c];
            bk[6 + c] = lx * ax[3 + c] - ly * ax[c];
        }
        chain[count++] = q;
    }
    return count;
}

/* h[block qu, block qv] += w B_u^T B_v for qu <= qv (the upper triangle; mirrored later). */
static void fit_pair(double *h, Py_ssize_t m, const double *bu, int64_t qu, const double *bv,
                     int64_t qv, double w)
{
    if (qu > qv) {
        const double *bt = bu;
        int64_t qt = qu;
        bu = bv, qu = qv, bv = bt, qv = qt;
    }
    double *hb = h + 3 * qu * m + 3 * qv;
    for (int i = 0; i < 3; i++)
        for (int l = 0; l < 3; l++)
            hb[i * m + l] += w * ((bu[i] * bv[l] + bu[3 + i] * bv[3 + l]) + bu[6 + i] * bv[6 + l]);
}

/* One keypoint's share of H (upper triangle), g and, with dt, of the shape's coupling C (M, S),
 * H_bb (S, S) and g_b (S,): its shape Jacobian is dt of its joint (3, S). */
static void fit_keypoint(const FitProblem *P, Py_ssize_t k, const double *blocks,
                         const int64_t *chain, Py_ssize_t count, const double *d, double w,
                         double *h, double *g, const double *dt, Py_ssize_t ns, double *coup,
                         double *hbb, double *gb)
{
    const Py_ssize_t m = P->m, tc = 3 * P->nm;
    const double *dk = d + 3 * k;
    for (Py_ssize_t u = 0; u < count; u++) {
        const double *bu = blocks + 9 * u;
        int64_t qu = chain[u];
        for (Py_ssize_t v = u; v < count; v++) fit_pair(h, m, bu, qu, blocks + 9 * v, chain[v], w);
        for (int i = 0; i < 3; i++) {  /* the translation's columns: w B_u^T, rows of block qu */
            for (int c = 0; c < 3; c++) h[(3 * qu + i) * m + tc + c] += w * bu[3 * c + i];
            g[3 * qu + i] += w * ((bu[i] * dk[0] + bu[3 + i] * dk[1]) + bu[6 + i] * dk[2]);
        }
    }
    for (int c = 0; c < 3; c++) {
        h[(tc + c) * m + tc + c] += w;
        g[tc + c] += w * dk[c];
    }
    if (dt == NULL) return;
    const double *bs = dt + 3 * ns * P->kjoint[k];
    for (Py_ssize_t u = 0; u < count; u++) {
        const double *bu = blocks + 9 * u;
        for (int i = 0; i < 3; i++)
            for (Py_ssize_t s = 0; s < ns; s++)
                coup[(3 * chain[u] + i) * ns + s] +=
                    w * ((bu[i] * bs[s] + bu[3 + i] * bs[ns + s]) + bu[6 + i] * bs[2 * ns + s]);
    }
    for (Py_ssize_t s = 0; s < ns; s++) {
        for (int c = 0; c < 3; c++) coup[(tc + c) * ns + s] += w * bs[c * ns + s];
        for (Py_ssize_t r = 0; r < ns; r++)
            hbb[s * ns + r] += w * ((bs[s] * bs[r] + bs[ns + s] * bs[ns + r])
                                    + bs[2 * ns + s] * bs[2 * ns + r]);
        gb[s] += w * ((bs[s] * dk[0] + bs[ns + s] * dk[1]) + bs[2 * ns + s] * dk[2]);
    }
}

/* The IRLS-weighted Gauss-Newton normal equations of one frame at its state s (residuals d,
 * weights w): H (M, M) and g (M,), the priors and limits included (solve.py's
 * _normal_equations); with dt also the shape's C (M, S), and the keypoints' H_bb and g_b added
 * to hbb and gb. */
static void fit_normal(const FitProblem *P, const double *pose, const FitState *s,
                       const double *d, const double *w, FitWork *wk, const double *dt,
                       Py_ssize_t ns, double *coup, double *hbb, double *gb)
{
    const Py_ssize_t m = P->m;
    memset(wk->h, 0, (size_t)(m * m) * sizeof(double));
    memset(wk->g, 0, (size_t)m * sizeof(double));
    if (dt != NULL) {
        memset(coup, 0, (size_t)(m * ns) * sizeof(double));
    }
    fit_axes(P, pose, s, wk->axes);
    for (Py_ssize_t k = 0; k < P->nk; k++) {
        if (w[k] == 0.0) continue;  /* a missing keypoint adds nothing */
        Py_ssize_t count = fit_blocks(P, s, wk->axes, k, wk->blocks, wk->chain);
        fit_keypoint(P, k, wk->blocks, wk->chain, count, d, w[k], wk->h, wk->g, dt, ns, coup,
                     hbb, gb);
    }
    fit_prior_normal(P, pose, wk->h, wk->g);
    for (Py_ssize_t i = 0; i < m; i++)  /* the lower triangle from the upper */
        for (Py_ssize_t l = 0; l < i; l++) wk->h[i * m + l] = wk->h[l * m + i];
}

/* Cholesky factor L (lower, in place) of the symmetric a (M, M), 0 if it is not positive
 * definite; col (M,) and rows (M,) scratch. Each entry is a_ij - l_i0 l_j0 - l_i1 l_j1 - ... in
 * that order (then divided by l_jj), skipping the terms with a zero factor; the subtractions go
 * a column of L at a time (right-looking) over the column's non-zero rows. */
static int fit_cholesky(double *a, Py_ssize_t m, double *col, int64_t *rows)
{
    for (Py_ssize_t j = 0; j < m; j++) {
        double d = a[j * m + j];
        if (!(d > 0.0)) return 0;
        d = sqrt(d);
        a[j * m + j] = d;
        Py_ssize_t nnz = 0;
        for (Py_ssize_t i = j + 1; i < m; i++) {
            if (a[i * m + j] == 0.0) continue;
            col[nnz] = a[i * m + j] = a[i * m + j] / d;
            rows[nnz++] = i;
        }
        for (Py_ssize_t u = 0; u < nnz; u++) {
            double lij = col[u], *ai = a + rows[u] * m;
            for (Py_ssize_t v = 0; v <= u; v++) ai[rows[v]] = ai[rows[v]] - lij * col[v];
        }
    }
    return 1;
}

/* x = (L L^T)^-1 x for the factor of fit_cholesky and the r columns of x (M, r), row-major;
 * each column's operations in the same order whatever r. */
static void fit_chol_solve(const double *l, Py_ssize_t m, double *x, Py_ssize_t r)
{
    for (Py_ssize_t i = 0; i < m; i++) {
        double *xi = x + i * r;
        for (Py_ssize_t k = 0; k < i; k++) {
            double lik = l[i * m + k];
            if (lik == 0.0) continue;
            const double *xk = x + k * r;
            for (Py_ssize_t c = 0; c < r; c++) xi[c] = xi[c] - lik * xk[c];
        }
        for (Py_ssize_t c = 0; c < r; c++) xi[c] = xi[c] / l[i * m + i];
    }
    for (Py_ssize_t i = m - 1; i >= 0; i--) {
        double *xi = x + i * r;
        for (Py_ssize_t k = i + 1; k < m; k++) {
            double lki = l[k * m + i];
            if (lki == 0.0) continue;
            const double *xk = x + k * r;
            for (Py_ssize_t c = 0; c < r; c++) xi[c] = xi[c] - lki * xk[c];
        }
        for (Py_ssize_t c = 0; c < r; c++) xi[c] = xi[c] / l[i * m + i];
    }
}

/* hd = H + (damping scale + 1e-12) I, with scale the diagonal plus its mean when `mean` (_lm's
 * _damping_scale) or the diagonal alone (_joint_step's); then its factor. */
static int fit_damped(const FitWork *wk, Py_ssize_t m, double damping, int mean)
{
    double sum = 0.0;
    for (Py_ssize_t i = 0; i < m; i++) sum = sum + wk->h[i * m + i];
    double shift = mean ? sum / (double)m : 0.0;
    memcpy(wk->hd, wk->h, (size_t)(m * m) * sizeof(double));
    for (Py_ssize_t i = 0; i < m; i++)
        wk->hd[i * m + i] = wk->h[i * m + i] + (damping * (wk->h[i * m + i] + shift) + 1e-12);
    return fit_cholesky(wk->hd, m, wk->step, wk->chain);
}

/* z + step in the unknowns: the moving joints' rotations and the translation. */
static void fit_stepped(const FitProblem *P, const double *pose, const double *transl,
                        const double *step, double *out_pose, double *out_transl)
{
    memcpy(out_pose, pose, (size_t)(3 * P->nj) * sizeof(double));
    for (Py_ssize_t q = 0; q < P->nm; q++)
        for (int c = 0; c < 3; c++) out_pose[3 * P->block[q] + c] += step[3 * q + c];
    for (int c = 0; c < 3; c++) out_transl[c] = transl[c] + step[3 * P->nm + c];
}

/* Levenberg-Marquardt on one frame, as solve.py's _lm does it for each frame of a batch: IRLS
 * normal equations, damping by the diagonal plus its mean starting at damping0 (a step taken
 * divides it by 3, at least 1e-9; a step refused multiplies it by 4), until a step gains no
 * more than rtol of the cost plus atol, the damping passes 1e8, or `iterations` steps.
 * pose (J, 3) and transl (3,) are updated in place. */
static void fit_lm_frame(const FitProblem *P, double *pose, double *transl, const double *y,
                         const double *conf, Py_ssize_t iterations, double damping,
                         double rtol, double atol, FitWork *wk)
{
    const Py_ssize_t m = P->m;
    double live_sum = 0.0, trial_t[3];
    for (Py_ssize_t k = 0; k < P->nk; k++) live_sum = live_sum + conf[k];
    if (!(live_sum > 0.0)) return;
    fit_forward(P, pose, &wk->cur);
    double cost = fit_data(P, &wk->cur, transl, y, conf, NULL, NULL) + fit_priors(P, pose);
    for (Py_ssize_t it = 0; it < iterations; it++) {
        fit_data(P, &wk->cur, transl, y, conf, wk->d, wk->w);
        fit_normal(P, pose, &wk->cur, wk->d, wk->w, wk, NULL, 0, NULL, NULL, NULL);
        double trial = NAN;
        if (fit_damped(wk, m, damping, 1)) {
            for (Py_ssize_t i = 0; i < m; i++) wk->step[i] = wk->g[i];
            fit_chol_solve(wk->hd, m, wk->step, 1);
            for (Py_ssize_t i = 0; i < m; i++) wk->step[i] = -wk->step[i];
            fit_stepped(P, pose, transl, wk->step, wk->pose, trial_t);
            fit_forward(P, wk->pose, &wk->trial);
            trial = fit_data(P, &wk->trial, trial_t, y, conf, NULL, NULL) + fit_priors(P, wk->pose);
        }
        if (trial < cost) {
            double before = cost;
            FitState keep = wk->cur;
            memcpy(pose, wk->pose, (size_t)(3 * P->nj) * sizeof(double));
            memcpy(transl, trial_t, sizeof trial_t);
            wk->cur = wk->trial;
            wk->trial = keep;
            cost = trial;
            damping = damping / 3.0 > 1e-9 ? damping / 3.0 : 1e-9;
            if (before - cost <= rtol * before + atol) return;
        } else {
            damping = damping * 4.0;
            if (damping > 1e8) return;
        }
    }
}

/* The shape Jacobian of the world joints (J, 3, S) for the frame's rotations:
 * dt_root = D_root, dt_j = dt_parent + Rw_parent (D_j - D_parent), D (J, 3, S). */
static void fit_shape_jacobian(const FitProblem *P, const FitState *s, const double *dirs,
                               Py_ssize_t ns, double *dt)
{
    for (Py_ssize_t i = 0; i < P->nj; i++) {
        int64_t j = P->order[i], p = P->parents[j];
        double *out = dt + 3 * ns * j;
        const double *dj = dirs + 3 * ns * j;
        if (p < 0) {
            memcpy(out, dj, (size_t)(3 * ns) * sizeof(double));
            continue;
        }
        const double *dp = dirs + 3 * ns * p, *wp = s->wrot + 9 * p, *tp = dt + 3 * ns * p;
        for (Py_ssize_t q = 0; q < ns; q++) {
            double o[3];
            for (int c = 0; c < 3; c++) o[c] = dj[c * ns + q] - dp[c * ns + q];
            for (int c = 0; c < 3; c++)
                out[c * ns + q] = tp[c * ns + q]
                                  + ((wp[3 * c] * o[0] + wp[3 * c + 1] * o[1]) + wp[3 * c + 2] * o[2]);
        }
    }
}

/* One frame's share of the joint step on frames and shape (solve.py's _joint_step): with
 * H damped by its diagonal (damping), out = [H^-1 g (M), H^-1 C (M, S)], and
 * [C^T H^-1 C (S, S), C^T H^-1 g (S), H_bb (S, S), g_b (S)] added to sums. */
static void fit_schur_frame(const FitProblem *P, const double *pose, const double *transl,
                            const double *y, const double *conf, const double *dirs,
                            Py_ssize_t ns, double damping, double *out, double *sums,
                            FitWork *wk)
{
    const Py_ssize_t m = P->m;
    double *hg = out, *hc = hg + m, *cc = sums, *cg = cc + ns * ns, *hbb = cg + ns;
    double *gb = hbb + ns * ns, *coup = wk->sol;
    fit_forward(P, pose, &wk->cur);
    fit_data(P, &wk->cur, transl, y, conf, wk->d, wk->w);
    fit_shape_jacobian(P, &wk->cur, dirs, ns, wk->dt);
    fit_normal(P, pose, &wk->cur, wk->d, wk->w, wk, wk->dt, ns, coup, hbb, gb);
    double *both = wk->both;  /* [g | C] (M, 1 + S), solved at once */
    for (Py_ssize_t i = 0; i < m; i++) {
        both[i * (ns + 1)] = wk->g[i];
        memcpy(both + i * (ns + 1) + 1, coup + i * ns, (size_t)ns * sizeof(double));
    }
    int ok = fit_damped(wk, m, damping, 0);
    if (ok) fit_chol_solve(wk->hd, m, both, ns + 1);
    else
        for (Py_ssize_t i = 0; i < m * (ns + 1); i++) both[i] = NAN;
    for (Py_ssize_t s = 0; s < ns; s++) {
        double acc = 0.0;
        for (Py_ssize_t i = 0; i < m; i++) acc = acc + coup[i * ns + s] * both[i * (ns + 1)];
        cg[s] += acc;
        for (Py_ssize_t r = 0; r < ns; r++) {
            double c2 = 0.0;
            for (Py_ssize_t i = 0; i < m; i++)
                c2 = c2 + coup[i * ns + s] * both[i * (ns + 1) + 1 + r];
            cc[s * ns + r] += c2;
        }
    }
    for (Py_ssize_t i = 0; i < m; i++) {  /* rows in the order of `moving`, as the caller's */
        Py_ssize_t to = i < 3 * P->nm ? 3 * P->natural[i / 3] + i % 3 : i;
        hg[to] = both[i * (ns + 1)];
        memcpy(hc + to * ns, both + i * (ns + 1) + 1, (size_t)ns * sizeof(double));
    }
}

/* One frame's keypoints x_k (K, 3) and, with jac, their shape Jacobian (K, 3, S) for the
 * frame's rotations (problem.py's Body.keypoints and Body.shape_jacobian). */
static void fit_points_frame(const FitProblem *P, const double *pose, const double *transl,
                             const double *dirs, Py_ssize_t ns, double *points, double *jac,
                             FitWork *wk)
{
    fit_forward(P, pose, &wk->cur);
    if (jac != NULL) fit_shape_jacobian(P, &wk->cur, dirs, ns, wk->dt);
    for (Py_ssize_t k = 0; k < P->nk; k++) {
        int64_t j = P->kjoint[k];
        for (int c = 0; c < 3; c++) points[3 * k + c] = wk->cur.wpos[3 * j + c] + transl[c];
        if (jac != NULL)
            memcpy(jac + 3 * ns * k, wk->dt + 3 * ns * j, (size_t)(3 * ns) * sizeof(double));
    }
}
