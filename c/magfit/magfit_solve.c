/**
 * @file magfit_solve.c
 * @brief Sphere (§4.1), Method A (§3.1), NXP-10 (§4.2) and Li–Griffiths (§4.3) solvers on
 * moments, plus the closed-form quadric → ellipsoid conversion of §3.1.3.
 */
#include "magfit_solve.h"

#include "magfit_internal.h"

/* Fixed-size linear algebra: the inline kernels (unrolled for the constant n) when
 * optimising for speed, the library functions under -Os (one copy of the code). */
#if defined(__GNUC__) && !defined(__OPTIMIZE_SIZE__)
#define CHOLESKY magfit_cholesky_kernel
#define FORWARD magfit_forward_kernel
#define BACK magfit_back_kernel
#else
#define CHOLESKY magfit_cholesky
#define FORWARD(l, n, b) ((void)magfit_forward_subst(l, n, b))
#define BACK(l, n, b) ((void)magfit_back_subst(l, n, b))
#endif

/* Basis of the 10×10 Gram matrix: xx, xy, xz, yy, yz, zz, x, y, z, 1. */
enum { Q_XX, Q_XY, Q_XZ, Q_YY, Q_YZ, Q_ZZ, Q_X, Q_Y, Q_Z, Q_1 };

/* Exponents (a, b, c) of basis element i. */
#define EX_A(i) ((i) == Q_XX ? 2 : ((i) == Q_XY || (i) == Q_XZ || (i) == Q_X) ? 1 : 0)
#define EX_B(i) ((i) == Q_YY ? 2 : ((i) == Q_XY || (i) == Q_YZ || (i) == Q_Y) ? 1 : 0)
#define EX_C(i) ((i) == Q_ZZ ? 2 : ((i) == Q_XZ || (i) == Q_YZ || (i) == Q_Z) ? 1 : 0)
/* Index of the moment Σ q_i q_j. */
#define GRAM(i, j) MAGFIT_MOMENT_INDEX(EX_A(i) + EX_A(j), EX_B(i) + EX_B(j), EX_C(i) + EX_C(j))
#define GRAM_ROW(i)                                                                          \
    GRAM(i, 0), GRAM(i, 1), GRAM(i, 2), GRAM(i, 3), GRAM(i, 4), GRAM(i, 5), GRAM(i, 6),       \
        GRAM(i, 7), GRAM(i, 8), GRAM(i, 9)
static const unsigned char gram_index[100] = {GRAM_ROW(0), GRAM_ROW(1), GRAM_ROW(2), GRAM_ROW(3),
                                              GRAM_ROW(4), GRAM_ROW(5), GRAM_ROW(6), GRAM_ROW(7),
                                              GRAM_ROW(8), GRAM_ROW(9)};

/* g[i][j] = Σ q_i q_j for the basis above, from pre-conditioned moments. */
static void gram10(const magfit_real m[MAGFIT_N_MOMENTS], magfit_real g[100])
{
    int i;
    for (i = 0; i < 100; i++) {
        g[i] = m[gram_index[i]];
    }
}

/*
 * Quadric `vᵀ A v + s·v + j = 0` (pre-conditioned units) → ellipsoid, closed form of
 * §3.1.3: o = −½ A⁻¹ s, r = oᵀ A o − j, M = A / r must be SPD, W = sqrtm(M).
 */
static magfit_status quadric_to_ellipsoid(const magfit_real a[9], const magfit_real s[3],
                                          magfit_real j, magfit_real o[3], magfit_real w[9],
                                          magfit_real lam[3])
{
    magfit_real ainv[9], mm[9], p[9], r;
    int i, k, l;
    magfit_status st = magfit_inv3(a, ainv);
    if (st != MAGFIT_OK) {
        return MAGFIT_ERR_NOT_ELLIPSOID;
    }
    for (i = 0; i < 3; i++) {
        o[i] = MAGFIT_R(-0.5) * (ainv[i * 3] * s[0] + ainv[i * 3 + 1] * s[1] + ainv[i * 3 + 2] * s[2]);
    }
    r = -j;
    for (i = 0; i < 3; i++) {
        for (k = 0; k < 3; k++) {
            r += o[i] * a[i * 3 + k] * o[k];
        }
    }
    if (!(MAGFIT_FABS(r) > MAGFIT_R(0.0))) {
        return MAGFIT_ERR_NOT_ELLIPSOID;
    }
    for (i = 0; i < 9; i++) {
        mm[i] = a[i] / r;
    }
    st = magfit_jacobi_eigen(mm, 3, p, lam);
    if (st != MAGFIT_OK) {
        return st;
    }
    if (!(lam[0] > MAGFIT_R(0.0))) {
        return MAGFIT_ERR_NOT_ELLIPSOID;
    }
    for (i = 0; i < 3; i++) {
        for (k = 0; k < 3; k++) {
            magfit_real sum = MAGFIT_R(0.0);
            for (l = 0; l < 3; l++) {
                sum += p[i * 3 + l] * MAGFIT_SQRT(lam[l]) * p[k * 3 + l];
            }
            w[i * 3 + k] = sum;
        }
    }
    return MAGFIT_OK;
}

static magfit_status solve_sphere(const magfit_real *g, magfit_real o[3], magfit_real w[9],
                                  magfit_real lam[3])
{
    /* Rows [x, y, z, 1], target |v|² (S1): XᵀX is the Gram block of x, y, z, 1. */
    magfit_real n[16], beta[4], r2;
    int i, k;
    for (i = 0; i < 4; i++) {
        for (k = 0; k < 4; k++) {
            n[i * 4 + k] = g[(Q_X + i) * 10 + Q_X + k];
        }
        beta[i] = g[(Q_X + i) * 10 + Q_XX] + g[(Q_X + i) * 10 + Q_YY] + g[(Q_X + i) * 10 + Q_ZZ];
    }
    if (CHOLESKY(n, 4) != MAGFIT_OK) {
        return MAGFIT_ERR_SINGULAR;
    }
    FORWARD(n, 4, beta);
    BACK(n, 4, beta);
    for (i = 0; i < 3; i++) {
        o[i] = MAGFIT_R(0.5) * beta[i];
    }
    r2 = beta[3] + o[0] * o[0] + o[1] * o[1] + o[2] * o[2];
    if (!(r2 > MAGFIT_R(0.0))) {
        return MAGFIT_ERR_NOT_ELLIPSOID;
    }
    for (i = 0; i < 9; i++) {
        w[i] = MAGFIT_R(0.0);
    }
    w[0] = w[4] = w[8] = MAGFIT_R(1.0) / MAGFIT_SQRT(r2);
    lam[0] = lam[1] = lam[2] = MAGFIT_R(1.0) / r2;
    return MAGFIT_OK;
}

static magfit_status solve_quadric(const magfit_real *g, magfit_real o[3], magfit_real w[9],
                                   magfit_real lam[3])
{
    /* θ = [a, b, c, d, e, f, g, h, k] for rows [x², y², z², xy, xz, yz, x, y, z], j = 1 (A2). */
    static const signed char idx[9] = {Q_XX, Q_YY, Q_ZZ, Q_XY, Q_XZ, Q_YZ, Q_X, Q_Y, Q_Z};
    magfit_real n[81], th[9], a[9], s[3];
    int i, k;
    for (i = 0; i < 9; i++) {
        for (k = 0; k < 9; k++) {
            n[i * 9 + k] = g[idx[i] * 10 + idx[k]];
        }
        th[i] = -g[idx[i] * 10 + Q_1];
    }
    if (CHOLESKY(n, 9) != MAGFIT_OK) {
        return MAGFIT_ERR_SINGULAR;
    }
    FORWARD(n, 9, th);
    BACK(n, 9, th);
    a[0] = th[0];
    a[4] = th[1];
    a[8] = th[2];
    a[1] = a[3] = MAGFIT_R(0.5) * th[3];
    a[2] = a[6] = MAGFIT_R(0.5) * th[4];
    a[5] = a[7] = MAGFIT_R(0.5) * th[5];
    s[0] = th[6];
    s[1] = th[7];
    s[2] = th[8];
    return quadric_to_ellipsoid(a, s, MAGFIT_R(1.0), o, w, lam);
}

static magfit_status solve_nxp10(const magfit_real *g, magfit_real o[3], magfit_real w[9],
                                 magfit_real lam[3])
{
    /* Rows [x², 2xy, 2xz, y², 2yz, z², x, y, z, 1]: S10 = D G D (N10). */
    static const magfit_real d[10] = {1, 2, 2, 1, 2, 1, 1, 1, 1, 1};
    magfit_real s10[100], v[100], e[10], vec[10], a[9], s[3];
    magfit_status st;
    int i, k;
    /* Planar samples (to rounding: covariance determinant ≤ 64 ε (trace/3)³) leave S10 a
     * null space of dimension ≥ 4 (every quadric through the plane): no eigenvector to
     * find, and inverse iteration and Jacobi would only grind. Singular, as for the
     * Cholesky-based methods. */
    for (i = 0; i < 3; i++) {
        for (k = 0; k < 3; k++) {
            a[i * 3 + k] = g[(Q_X + i) * 10 + Q_X + k];
        }
    }
    {
        const magfit_real third = (a[0] + a[4] + a[8]) / MAGFIT_R(3.0);
        if (!(magfit_det3(a) > MAGFIT_R(64.0) * MAGFIT_EPSILON * third * third * third)) {
            return MAGFIT_ERR_SINGULAR;
        }
    }
    for (i = 0; i < 10; i++) {
        for (k = 0; k < 10; k++) {
            s10[i * 10 + k] = d[i] * g[i * 10 + k] * d[k];
        }
    }
    /* Eigenvector of the smallest eigenvalue: inverse iteration, Jacobi as the fallback. */
    if (magfit_smallest_eigvec(s10, 10, vec) != MAGFIT_OK) {
        st = magfit_jacobi_eigen(s10, 10, v, e);
        if (st != MAGFIT_OK) {
            return st;
        }
        for (i = 0; i < 10; i++) {
            vec[i] = v[i * 10];
        }
    }
    a[0] = vec[0];
    a[1] = a[3] = vec[1];
    a[2] = a[6] = vec[2];
    a[4] = vec[3];
    a[5] = a[7] = vec[4];
    a[8] = vec[5];
    if (magfit_det3(a) < MAGFIT_R(0.0)) {
        for (i = 0; i < 9; i++) {
            a[i] = -a[i];
        }
        for (i = 6; i < 10; i++) {
            vec[i] = -vec[i];
        }
    }
    if (!(magfit_det3(a) > MAGFIT_R(0.0))) {
        return MAGFIT_ERR_NOT_ELLIPSOID;
    }
    s[0] = vec[6];
    s[1] = vec[7];
    s[2] = vec[8];
    return quadric_to_ellipsoid(a, s, vec[9], o, w, lam);
}

/*
 * Li–Griffiths (k = 4) without an eigen-solver: v of `X v = λ C1 v` for the one positive λ
 * (X SPD; C1 has exactly one positive eigenvalue). With e = [1, 1, 1, 0, 0, 0] and
 * C1 = e eᵀ/3 − N, N = (2 I3 − ⅔ 1 1ᵀ) ⊕ 4 I3 positive semi-definite:
 * (X + λN) v = (λ/3)(eᵀv) e, so v ∝ z(λ) = (X + λN)⁻¹ e, where λ solves the secular
 * equation h(λ) = λ eᵀz(λ)/3 − 1 = 0. h is increasing and concave, h(0) = −1, with
 * h'(λ) = (eᵀz − λ zᵀNz)/3 = zᵀXz/3 > 0: Newton from λ = 0 (where X + 0·N = L Lᵀ is
 * already factored) rises monotonically to the root. One 6×6 Cholesky per step.
 */
static magfit_status lg_secular(const magfit_real x[36], const magfit_real *l, magfit_real v[6])
{
    magfit_real k[36], lam = MAGFIT_R(0.0);
    const magfit_real *factor = l;
    int it, i, j;
    for (it = 0; it < 40; it++) {
        magfit_real g, znz, next;
        v[0] = v[1] = v[2] = MAGFIT_R(1.0);
        v[3] = v[4] = v[5] = MAGFIT_R(0.0);
        FORWARD(factor, 6, v);
        BACK(factor, 6, v);
        g = v[0] + v[1] + v[2];
        znz = MAGFIT_R(2.0) * (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]) -
              g * g * MAGFIT_R(2.0) / MAGFIT_R(3.0) +
              MAGFIT_R(4.0) * (v[3] * v[3] + v[4] * v[4] + v[5] * v[5]); /* zᵀNz */
        next = lam - (lam * g - MAGFIT_R(3.0)) / (g - lam * znz);
        if (!magfit_is_finite(next) || !(next > lam)) {
            /* converged to rounding (Newton rises monotonically), or broke down */
            return it > 0 && magfit_is_finite(next) ? MAGFIT_OK : MAGFIT_ERR_NO_CONVERGENCE;
        }
        if (next - lam <= MAGFIT_R(8.0) * MAGFIT_EPSILON * next) {
            return MAGFIT_OK;
        }
        lam = next;
        for (i = 0; i < 36; i++) {
            k[i] = x[i];
        }
        for (i = 0; i < 3; i++) {
            for (j = 0; j < 3; j++) {
                k[i * 6 + j] += lam * ((i == j) ? MAGFIT_R(4.0) / MAGFIT_R(3.0)
                                                : MAGFIT_R(-2.0) / MAGFIT_R(3.0)); /* + λN */
            }
            k[(i + 3) * 6 + i + 3] += MAGFIT_R(4.0) * lam;
        }
        if (CHOLESKY(k, 6) != MAGFIT_OK) {
            return MAGFIT_ERR_SINGULAR;
        }
        factor = k;
    }
    return MAGFIT_ERR_NO_CONVERGENCE;
}

static magfit_status solve_li_griffiths(const magfit_real *g, magfit_real o[3], magfit_real w[9],
                                        magfit_real lam[3])
{
    /* Rows D = [x², y², z², 2yz, 2xz, 2xy, 2x, 2y, 2z, 1], v = [a b c f g h p q r d] (LG). */
    static const signed char idx[10] = {Q_XX, Q_YY, Q_ZZ, Q_YZ, Q_XZ, Q_XY, Q_X, Q_Y, Q_Z, Q_1};
    static const magfit_real d[10] = {1, 1, 1, 2, 2, 2, 2, 2, 2, 1};
    magfit_real s11[36], s12[24], s22[16], x[36], c1[36], b[36], v6[36], e6[6], v1[6], v2[4];
    magfit_real a[9], s[3], col[6];
    magfit_status st;
    int i, k, l;
    for (i = 0; i < 10; i++) {
        for (k = 0; k < 10; k++) {
            const magfit_real val = d[i] * g[idx[i] * 10 + idx[k]] * d[k];
            if (i < 6 && k < 6) {
                s11[i * 6 + k] = val;
            } else if (i < 6) {
                s12[i * 4 + (k - 6)] = val;
            } else if (k >= 6) {
                s22[(i - 6) * 4 + (k - 6)] = val;
            }
        }
    }
    if (CHOLESKY(s22, 4) != MAGFIT_OK) {
        return MAGFIT_ERR_SINGULAR;
    }
    /* Y = L22⁻¹ S12ᵀ (stored transposed in s12 rows): X = S11 − YᵀY. */
    for (i = 0; i < 6; i++) {
        FORWARD(s22, 4, s12 + i * 4);
    }
    for (i = 0; i < 6; i++) {
        for (k = 0; k < 6; k++) {
            magfit_real sum = s11[i * 6 + k];
            for (l = 0; l < 4; l++) {
                sum -= s12[i * 4 + l] * s12[k * 4 + l];
            }
            s11[i * 6 + k] = sum;
        }
    }
    /* X = L Lᵀ (L in s11). X is singular for noise-free data (zero residual): then factor
     * X + σI with σ at the rounding level of X (16 ε trace, ×16 per retry); x keeps the
     * matrix that was factored. */
    {
        magfit_real trace = MAGFIT_R(0.0), sigma = MAGFIT_R(0.0);
        int attempt;
        for (i = 0; i < 6; i++) {
            trace += s11[i * 6 + i];
        }
        for (i = 0; i < 36; i++) {
            x[i] = s11[i];
        }
        for (attempt = 0; attempt < 5; attempt++) {
            for (i = 0; i < 36; i++) {
                s11[i] = x[i];
            }
            for (i = 0; i < 6; i++) {
                s11[i * 6 + i] += sigma;
            }
            if (CHOLESKY(s11, 6) == MAGFIT_OK) {
                break;
            }
            sigma = (attempt == 0) ? MAGFIT_R(16.0) * MAGFIT_EPSILON * trace : MAGFIT_R(16.0) * sigma;
        }
        if (attempt == 5 || !(trace > MAGFIT_R(0.0))) {
            return MAGFIT_ERR_SINGULAR;
        }
        for (i = 0; i < 6; i++) {
            x[i * 6 + i] += sigma;
        }
    }
    /* Fast path: v1 is the eigenvector of X⁻¹C1 whose eigenvalue 1/λ has the largest
     * magnitude when the positive λ (the fit residual) is the smallest |λ| — the normal
     * case. Inverse iteration from the sphere [1, 1, 1, 0, 0, 0]; accepted only if it
     * converges to v1ᵀC1v1 > 0, else the secular equation (lg_secular), else the Jacobi
     * route below. */
    {
        magfit_real v[6] = {1, 1, 1, 0, 0, 0}, form;
        int it, converged = 0;
        for (it = 0; it < 40 && !converged; it++) {
            magfit_real z[6], norm = MAGFIT_R(0.0), dot = MAGFIT_R(0.0), diff = MAGFIT_R(0.0);
            z[0] = -v[0] + v[1] + v[2];
            z[1] = v[0] - v[1] + v[2];
            z[2] = v[0] + v[1] - v[2];
            z[3] = MAGFIT_R(-4.0) * v[3];
            z[4] = MAGFIT_R(-4.0) * v[4];
            z[5] = MAGFIT_R(-4.0) * v[5];
            FORWARD(s11, 6, z);
            BACK(s11, 6, z);
            for (i = 0; i < 6; i++) {
                norm += z[i] * z[i];
            }
            if (!(norm > MAGFIT_R(0.0) && norm < MAGFIT_REAL_MAX)) {
                break;
            }
            norm = MAGFIT_R(1.0) / MAGFIT_SQRT(norm);
            for (i = 0; i < 6; i++) {
                z[i] *= norm;
                dot += z[i] * v[i];
            }
            for (i = 0; i < 6; i++) {
                const magfit_real dz = MAGFIT_FABS(z[i] - (dot < MAGFIT_R(0.0) ? -v[i] : v[i]));
                diff = dz > diff ? dz : diff;
                v[i] = z[i];
            }
            converged = it > 0 && diff <= MAGFIT_R(8.0) * MAGFIT_EPSILON;
        }
        form = -v[0] * v[0] - v[1] * v[1] - v[2] * v[2] +
               MAGFIT_R(2.0) * (v[0] * v[1] + v[0] * v[2] + v[1] * v[2]) -
               MAGFIT_R(4.0) * (v[3] * v[3] + v[4] * v[4] + v[5] * v[5]);
        if (converged && form > MAGFIT_R(0.0)) {
            for (i = 0; i < 6; i++) {
                v1[i] = v[i];
            }
            goto have_v1;
        }
    }
    if (lg_secular(x, s11, v1) == MAGFIT_OK) {
        goto have_v1;
    }
    /* C1 for k = 4: [[−1, 1, 1], [1, −1, 1], [1, 1, −1]] ⊕ (−4) I3. */
    for (i = 0; i < 36; i++) {
        c1[i] = MAGFIT_R(0.0);
    }
    for (i = 0; i < 3; i++) {
        for (k = 0; k < 3; k++) {
            c1[i * 6 + k] = (i == k) ? MAGFIT_R(-1.0) : MAGFIT_R(1.0);
        }
        c1[(i + 3) * 6 + i + 3] = MAGFIT_R(-4.0);
    }
    /* B = L⁻¹ C1 L⁻ᵀ: columns of Z = L⁻¹ C1, then rows of B = L⁻¹ Zᵀ (B symmetric). */
    for (k = 0; k < 6; k++) {
        for (i = 0; i < 6; i++) {
            col[i] = c1[i * 6 + k];
        }
        FORWARD(s11, 6, col);
        for (i = 0; i < 6; i++) {
            b[i * 6 + k] = col[i]; /* b = Z, so row i of b is column i of Zᵀ */
        }
    }
    for (k = 0; k < 6; k++) {
        FORWARD(s11, 6, b + k * 6); /* L⁻¹ (column k of Zᵀ) = row k of B */
    }
    for (i = 0; i < 6; i++) {
        for (k = i + 1; k < 6; k++) {
            const magfit_real avg = MAGFIT_R(0.5) * (b[i * 6 + k] + b[k * 6 + i]);
            b[i * 6 + k] = b[k * 6 + i] = avg;
        }
    }
    st = magfit_jacobi_eigen(b, 6, v6, e6);
    if (st != MAGFIT_OK) {
        return st;
    }
    if (!(e6[5] > MAGFIT_R(0.0))) {
        return MAGFIT_ERR_NOT_ELLIPSOID;
    }
    for (i = 0; i < 6; i++) {
        v1[i] = v6[i * 6 + 5];
    }
    BACK(s11, 6, v1);
have_v1:
    /* v2 = −S22⁻¹ S12ᵀ v1 = −L22⁻ᵀ (Y v1). */
    for (l = 0; l < 4; l++) {
        magfit_real sum = MAGFIT_R(0.0);
        for (i = 0; i < 6; i++) {
            sum += s12[i * 4 + l] * v1[i];
        }
        v2[l] = -sum;
    }
    BACK(s22, 4, v2);
    /* A_q = [[a, h, g], [h, b, f], [g, f, c]], s = 2 [p, q, r], j = d. */
    a[0] = v1[0];
    a[4] = v1[1];
    a[8] = v1[2];
    a[5] = a[7] = v1[3];
    a[2] = a[6] = v1[4];
    a[1] = a[3] = v1[5];
    s[0] = MAGFIT_R(2.0) * v2[0];
    s[1] = MAGFIT_R(2.0) * v2[1];
    s[2] = MAGFIT_R(2.0) * v2[2];
    return quadric_to_ellipsoid(a, s, v2[3], o, w, lam);
}

magfit_status magfit_solve(const magfit_accumulator *accum, magfit_method method,
                           magfit_calibration *out)
{
    magfit_real mean[3], m[MAGFIT_N_MOMENTS], g[100], o[3], w[9], lam[3], var, scale, inv_w, f;
    magfit_calibration res;
    magfit_status st;
    uint32_t min_n;
    int i;
    if (accum == NULL || out == NULL) {
        return MAGFIT_ERR_ARGUMENT;
    }
    switch (method) {
    case MAGFIT_SPHERE:
        min_n = 4u;
        break;
    case MAGFIT_QUADRIC:
        min_n = 9u;
        break;
    case MAGFIT_NXP10:
    case MAGFIT_LI_GRIFFITHS:
        min_n = 10u;
        break;
    default:
        return MAGFIT_ERR_ARGUMENT;
    }
    if (!magfit_all_finite(accum->moment, MAGFIT_N_MOMENTS)) {
        return MAGFIT_ERR_NOT_FINITE; /* overflowed sums or a corrupted state */
    }
    if (accum->count < min_n || !(accum->moment[0] > MAGFIT_R(0.0))) {
        return MAGFIT_ERR_TOO_FEW;
    }
    /* Pre-conditioning (§2.2): mean μ and RMS radius s, exactly as the batch reference. */
    inv_w = MAGFIT_R(1.0) / accum->moment[0];
    mean[0] = accum->moment[MAGFIT_MOMENT_INDEX(1, 0, 0)] * inv_w;
    mean[1] = accum->moment[MAGFIT_MOMENT_INDEX(0, 1, 0)] * inv_w;
    mean[2] = accum->moment[MAGFIT_MOMENT_INDEX(0, 0, 1)] * inv_w;
    magfit_moments_transform(accum->moment, mean, MAGFIT_R(1.0), m);
    var = (m[MAGFIT_MOMENT_INDEX(2, 0, 0)] + m[MAGFIT_MOMENT_INDEX(0, 2, 0)] +
           m[MAGFIT_MOMENT_INDEX(0, 0, 2)]) * inv_w;
    if (!(var > MAGFIT_R(0.0))) {
        return MAGFIT_ERR_SINGULAR;
    }
    scale = MAGFIT_SQRT(var);
    /* Unit RMS radius; also divide by Σw so that the normal matrices are averages. */
    magfit_moments_scale(m, MAGFIT_R(1.0) / scale, inv_w);
    gram10(m, g);
    switch (method) {
    case MAGFIT_SPHERE:
        st = solve_sphere(g, o, w, lam);
        break;
    case MAGFIT_QUADRIC:
        st = solve_quadric(g, o, w, lam);
        break;
    case MAGFIT_NXP10:
        st = solve_nxp10(g, o, w, lam);
        break;
    default:
        st = solve_li_griffiths(g, o, w, lam);
        break;
    }
    if (st != MAGFIT_OK) {
        return st;
    }
    /* Map back: y = y_ref + F_nom·(μ + s·v)  ⇒  o = y_ref + F_nom (μ + s o_v), W = F W_v/(s F_nom). */
    {
        const magfit_real nominal = MAGFIT_R(1.0) / accum->inv_nominal;
        const magfit_real unit = scale * nominal;
        f = accum->field_strength / unit;
        for (i = 0; i < 3; i++) {
            res.offset[i] = accum->reference[i] + nominal * mean[i] + unit * o[i];
            res.lambda_over_q[i] = lam[i];
        }
        for (i = 0; i < 9; i++) {
            res.matrix[i] = w[i] * f;
        }
        res.radius = unit / MAGFIT_CBRT(MAGFIT_SQRT(lam[0] * lam[1] * lam[2]));
    }
    /* Overflow anywhere above (and the last guard under -ffast-math): bit test. */
    if (!magfit_all_finite(res.offset, 3) || !magfit_all_finite(res.matrix, 9) ||
        !magfit_is_finite(res.radius) || !magfit_all_finite(res.lambda_over_q, 3)) {
        return MAGFIT_ERR_NOT_FINITE;
    }
    res.field_strength = accum->field_strength;
    res.n_samples = accum->count;
    res.method = method;
    *out = res;
    return MAGFIT_OK;
}
