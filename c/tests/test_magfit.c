/**
 * @file test_magfit.c
 * @brief C tests (CTest): shared vectors from the Python reference (vectors.h) and every
 * error branch. Uses stdio (tests only; the library does not).
 */
#include <limits.h>
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <string.h>

#include "magfit.h"
#include "check.h"
#ifdef MAGFIT_INTERNAL_H
#error "magfit.h must not include the internal header magfit_internal.h"
#endif
#include "magfit_internal.h" /* the linear-algebra tests */
#include "vectors.h"

#ifdef MAGFIT_USE_DOUBLE
#define TOL 1e-8
#define HEADING_TOL 1e-9
#else
#define TOL 1e-4
#define HEADING_TOL 2e-6
#endif


static magfit_real R(double x) { return (magfit_real)x; }

static void feed(magfit_accumulator *accum, const double *mag, int n)
{
    int k;
    for (k = 0; k < n; k++) {
        magfit_real y[3];
        y[0] = R(mag[3 * k]);
        y[1] = R(mag[3 * k + 1]);
        y[2] = R(mag[3 * k + 2]);
        CHECK(magfit_accum_update(accum, y) == MAGFIT_OK, "update %d", k);
    }
}

static double max_abs_diff(const magfit_real *a, const double *b, int n, double *bmax)
{
    double d = 0.0, m = 0.0;
    int i;
    for (i = 0; i < n; i++) {
        const double e = fabs((double)a[i] - b[i]);
        d = e > d ? e : d;
        m = fabs(b[i]) > m ? fabs(b[i]) : m;
    }
    *bmax = m;
    return d;
}

static void test_vectors(void)
{
    int c, e, k;
    for (c = 0; c < VEC_N_CASES; c++) {
        const vec_case *vc = &vec_cases[c];
        magfit_settings s = magfit_settings_default;
        magfit_accumulator accum;
        s.field_nominal = R(vc->field_nominal);
        s.forgetting = R(vc->forgetting);
        CHECK(magfit_accum_init(&accum, &s) == MAGFIT_OK, "%s init", vc->name);
        if (vc->gated) {
            magfit_gate_settings gs = magfit_gate_settings_default;
            magfit_gate gate;
            magfit_real centre[3];
            int accepted = 0;
            gs.field_nominal = R(vc->field_nominal);
            gs.min_step = R(vc->gate_min_step);
            gs.max_per_bin = (uint8_t)vc->gate_max_per_bin;
            CHECK(magfit_gate_init(&gate, &gs) == MAGFIT_OK, "gate init");
            for (k = 0; k < 3; k++) {
                centre[k] = R(vc->gate_centre[k]);
            }
            CHECK(magfit_gate_set_centre(&gate, centre) == MAGFIT_OK, "gate centre");
            for (k = 0; k < vc->n; k++) {
                magfit_real y[3];
                int ok = 0;
                y[0] = R(vc->mag[3 * k]);
                y[1] = R(vc->mag[3 * k + 1]);
                y[2] = R(vc->mag[3 * k + 2]);
                CHECK(magfit_gate_check(&gate, y, &ok) == MAGFIT_OK, "gate check");
                if (ok) {
                    accepted++;
                    CHECK(magfit_accum_update(&accum, y) == MAGFIT_OK, "update");
                }
            }
            CHECK(accepted == vc->n_accepted, "%s: gate accepted %d, expected %d", vc->name,
                  accepted, vc->n_accepted);
        } else {
            feed(&accum, vc->mag, vc->n);
        }
        for (e = 0; e < vc->n_expect; e++) {
            const vec_expect *ve = &vc->expect[e];
            magfit_calibration cal;
            magfit_status st;
            memset(&cal, 0, sizeof cal);
            st = magfit_solve(&accum, (magfit_method)ve->method_id, &cal);
            CHECK((int)st == ve->status, "%s/%s: status %d, expected %d", vc->name, ve->method,
                  (int)st, ve->status);
            if (st == MAGFIT_OK && ve->status == 0) {
                double bmax, d;
                d = max_abs_diff(cal.offset, ve->offset, 3, &bmax);
                CHECK(d <= TOL * ve->radius, "%s/%s: offset error %g (radius %g)", vc->name,
                      ve->method, d, ve->radius);
                d = max_abs_diff(cal.matrix, ve->matrix, 9, &bmax);
                CHECK(d <= TOL * bmax, "%s/%s: matrix error %g (max %g)", vc->name, ve->method, d,
                      bmax);
                CHECK(fabs((double)cal.radius - ve->radius) <= TOL * ve->radius,
                      "%s/%s: radius %g, expected %g", vc->name, ve->method, (double)cal.radius,
                      ve->radius);
                CHECK(cal.lambda_over_q[0] > 0 && cal.lambda_over_q[0] <= cal.lambda_over_q[1] &&
                          cal.lambda_over_q[1] <= cal.lambda_over_q[2],
                      "%s/%s: lambda_over_q not positive ascending", vc->name, ve->method);
                CHECK(cal.method == (magfit_method)ve->method_id, "method recorded");
            }
        }
    }
}

static void test_heading_vectors(void)
{
    int k;
    magfit_real fwd[3];
    for (k = 0; k < 3; k++) {
        fwd[k] = R(vec_heading_forward[k]);
    }
    for (k = 0; k < VEC_N_HEADING; k++) {
        magfit_real a[3], m[3], psi = 0;
        double d;
        int i;
        for (i = 0; i < 3; i++) {
            a[i] = R(vec_heading_accel[3 * k + i]);
            m[i] = R(vec_heading_m[3 * k + i]);
        }
        CHECK(magfit_heading(a, m, fwd, &psi) == MAGFIT_OK, "heading %d status", k);
        d = fabs((double)psi - vec_heading_expected[k]);
        d = d > 3.14159265358979 ? 6.28318530717959 - d : d;
        CHECK(d <= HEADING_TOL, "heading %d: %.9g vs %.9g", k, (double)psi, vec_heading_expected[k]);
    }
}

static void test_errors(void)
{
    magfit_accumulator accum;
    magfit_calibration cal;
    magfit_settings s;
    magfit_real y[3] = {1, 2, 3}, m[3], psi = 0;
    const magfit_real nan = R(NAN);
    int i;

    CHECK(magfit_accum_init(NULL, NULL) == MAGFIT_ERR_ARGUMENT, "init NULL");
    s = magfit_settings_default;
    s.field_nominal = 0;
    CHECK(magfit_accum_init(&accum, &s) == MAGFIT_ERR_ARGUMENT, "field_nominal 0");
    s.field_nominal = nan;
    CHECK(magfit_accum_init(&accum, &s) == MAGFIT_ERR_ARGUMENT, "field_nominal NaN");
    s = magfit_settings_default;
    s.field_strength = -1;
    CHECK(magfit_accum_init(&accum, &s) == MAGFIT_ERR_ARGUMENT, "field_strength < 0");
    s = magfit_settings_default;
    s.forgetting = 0;
    CHECK(magfit_accum_init(&accum, &s) == MAGFIT_ERR_ARGUMENT, "forgetting 0");
    s.forgetting = R(1.5);
    CHECK(magfit_accum_init(&accum, &s) == MAGFIT_ERR_ARGUMENT, "forgetting > 1");
    CHECK(magfit_accum_init(&accum, NULL) == MAGFIT_OK, "init defaults");
    CHECK(magfit_accum_reset(NULL) == MAGFIT_ERR_ARGUMENT, "reset NULL");
    CHECK(magfit_accum_update(NULL, y) == MAGFIT_ERR_ARGUMENT, "update NULL accum");
    CHECK(magfit_accum_update(&accum, NULL) == MAGFIT_ERR_ARGUMENT, "update NULL y");
    CHECK(magfit_accum_update_n(&accum, NULL, 3) == MAGFIT_ERR_ARGUMENT, "update_n NULL");
    CHECK(magfit_accum_update_n(&accum, NULL, 0) == MAGFIT_OK, "update_n empty");
    CHECK(magfit_accum_update_n(&accum, y, SIZE_MAX) == MAGFIT_ERR_ARGUMENT, "update_n 3n overflows");
    CHECK(magfit_accum_update_n(&accum, y, SIZE_MAX / 3u + 1u) == MAGFIT_ERR_ARGUMENT,
          "update_n 3n overflows (edge)");
    CHECK(accum.count == 0u, "rejected update_n added nothing");
    y[1] = nan;
    CHECK(magfit_accum_update(&accum, y) == MAGFIT_ERR_NOT_FINITE, "update NaN");
    y[1] = R(INFINITY);
    CHECK(magfit_accum_update(&accum, y) == MAGFIT_ERR_NOT_FINITE, "update inf");
    CHECK(accum.count == 0u && accum.moment[0] == 0, "NaN sample left the state untouched");
    y[1] = 2;
    CHECK(magfit_accum_update_n(&accum, y, 1) == MAGFIT_OK, "update_n one");
    CHECK(magfit_solve(&accum, MAGFIT_SPHERE, &cal) == MAGFIT_ERR_TOO_FEW, "too few");
    CHECK(magfit_solve(NULL, MAGFIT_SPHERE, &cal) == MAGFIT_ERR_ARGUMENT, "solve NULL accum");
    CHECK(magfit_solve(&accum, MAGFIT_SPHERE, NULL) == MAGFIT_ERR_ARGUMENT, "solve NULL out");
    CHECK(magfit_solve(&accum, (magfit_method)9, &cal) == MAGFIT_ERR_ARGUMENT, "bad method");
    for (i = 0; i < 20; i++) {
        CHECK(magfit_accum_update(&accum, y) == MAGFIT_OK, "identical samples");
    }
    CHECK(magfit_solve(&accum, MAGFIT_QUADRIC, &cal) == MAGFIT_ERR_SINGULAR, "identical → singular");
    {
        magfit_accumulator bad = accum;
        bad.moment[7] = R(INFINITY);
        CHECK(magfit_solve(&bad, MAGFIT_SPHERE, &cal) == MAGFIT_ERR_NOT_FINITE, "inf moment");
    }
    CHECK(magfit_accum_recentre(NULL, y) == MAGFIT_ERR_ARGUMENT, "recentre NULL");
    y[0] = nan;
    CHECK(magfit_accum_recentre(&accum, y) == MAGFIT_ERR_NOT_FINITE, "recentre NaN");

    CHECK(magfit_apply(NULL, y, m) == MAGFIT_ERR_ARGUMENT, "apply NULL");
    memset(&cal, 0, sizeof cal);
    CHECK(magfit_apply(&cal, y, m) == MAGFIT_ERR_NOT_FINITE, "apply NaN");

    {
        const magfit_real a[3] = {0, 0, R(9.81)}, mm[3] = {20, 0, -40}, f[3] = {1, 0, 0};
        const magfit_real zero[3] = {0, 0, 0}, up[3] = {0, 0, 1}, mpar[3] = {0, 0, 5};
        const magfit_real bad[3] = {0, nan, 0};
        CHECK(magfit_heading(NULL, mm, f, &psi) == MAGFIT_ERR_ARGUMENT, "heading NULL");
        CHECK(magfit_heading(a, mm, f, NULL) == MAGFIT_ERR_ARGUMENT, "heading NULL out");
        CHECK(magfit_heading(zero, mm, f, &psi) == MAGFIT_ERR_DEGENERATE, "zero gravity");
        CHECK(magfit_heading(a, mpar, f, &psi) == MAGFIT_ERR_DEGENERATE, "m parallel to down");
        CHECK(magfit_heading(a, mm, up, &psi) == MAGFIT_ERR_DEGENERATE, "forward vertical");
        CHECK(magfit_heading(a, bad, f, &psi) == MAGFIT_ERR_NOT_FINITE, "heading NaN");
        /* Level, a = +z up (z is up: body frame x fwd, y left, z up), m north-down → 0. */
        CHECK(magfit_heading(a, mm, f, &psi) == MAGFIT_OK && fabs((double)psi) < 1e-6,
              "heading north %g", (double)psi);
    }
}

static void test_linalg(void)
{
    /* Hand-checked: [[4, 2], [2, 3]] = L Lᵀ with L = [[2, 0], [1, √2]]. */
    magfit_real a[4] = {4, 2, 2, 3}, b[2] = {2, 1};
    magfit_real s[9] = {2, 1, 0, 1, 2, 1, 0, 1, 2}, v[9], e[3], inv[9];
    const magfit_real sing[9] = {1, 2, 3, 2, 4, 6, 1, 1, 1};
    magfit_real bad[4] = {1, 2, 2, 1};
    CHECK(magfit_cholesky(a, 2) == MAGFIT_OK, "chol");
    CHECK(fabs((double)a[0] - 2) < 1e-6 && fabs((double)a[2] - 1) < 1e-6 &&
              fabs((double)a[3] - sqrt(2.0)) < 1e-6 && a[1] == 0,
          "chol values");
    magfit_forward_subst(a, 2, b);
    magfit_back_subst(a, 2, b); /* x = A⁻¹ [2, 1] = [0.5, 0] */
    CHECK(fabs((double)b[0] - 0.5) < 1e-6 && fabs((double)b[1]) < 1e-6, "chol solve");
    CHECK(magfit_cholesky(bad, 2) == MAGFIT_ERR_SINGULAR, "chol indefinite");
    /* Eigenvalues of tridiag(1, 2, 1): 2 − √2, 2, 2 + √2. */
    CHECK(magfit_jacobi_eigen(s, 3, v, e) == MAGFIT_OK, "jacobi");
    CHECK(fabs((double)e[0] - (2 - sqrt(2.0))) < 1e-6 && fabs((double)e[1] - 2) < 1e-6 &&
              fabs((double)e[2] - (2 + sqrt(2.0))) < 1e-6,
          "jacobi eigenvalues %g %g %g", (double)e[0], (double)e[1], (double)e[2]);
    CHECK(fabs(fabs((double)v[3]) - sqrt(0.5)) < 1e-6, "jacobi eigenvector");
    CHECK(magfit_inv3(sing, inv) == MAGFIT_ERR_SINGULAR, "inv3 singular");
    CHECK(magfit_inv3(NULL, inv) == MAGFIT_ERR_ARGUMENT && magfit_inv3(sing, NULL) == MAGFIT_ERR_ARGUMENT,
          "inv3 NULL");
    {
        /* Orders outside 1..MAGFIT_LINALG_MAX_N and NULL buffers: MAGFIT_ERR_ARGUMENT, and
         * nothing is written. */
        static const int bad_n[4] = {0, -1, MAGFIT_LINALG_MAX_N + 1, 1 << 30};
        magfit_real buf[4] = {4, 2, 2, 3}, vv[4] = {7, 7, 7, 7}, ee[2] = {7, 7};
        int k, untouched = 1;
        for (k = 0; k < 4; k++) {
            const int n = bad_n[k];
            CHECK(magfit_cholesky(buf, n) == MAGFIT_ERR_ARGUMENT, "cholesky n = %d", n);
            CHECK(magfit_forward_subst(buf, n, vv) == MAGFIT_ERR_ARGUMENT, "forward n = %d", n);
            CHECK(magfit_back_subst(buf, n, vv) == MAGFIT_ERR_ARGUMENT, "back n = %d", n);
            CHECK(magfit_jacobi_eigen(buf, n, vv, ee) == MAGFIT_ERR_ARGUMENT, "jacobi n = %d", n);
            CHECK(magfit_smallest_eigvec(buf, n, vv) == MAGFIT_ERR_ARGUMENT, "eigvec n = %d", n);
        }
        CHECK(magfit_cholesky(NULL, 2) == MAGFIT_ERR_ARGUMENT, "cholesky NULL");
        CHECK(magfit_forward_subst(NULL, 2, vv) == MAGFIT_ERR_ARGUMENT, "forward NULL l");
        CHECK(magfit_back_subst(buf, 2, NULL) == MAGFIT_ERR_ARGUMENT, "back NULL b");
        CHECK(magfit_jacobi_eigen(buf, 2, NULL, ee) == MAGFIT_ERR_ARGUMENT, "jacobi NULL v");
        CHECK(magfit_jacobi_eigen(buf, 2, vv, NULL) == MAGFIT_ERR_ARGUMENT, "jacobi NULL eig");
        CHECK(magfit_smallest_eigvec(NULL, 2, vv) == MAGFIT_ERR_ARGUMENT, "eigvec NULL");
        for (k = 0; k < 4; k++) {
            untouched = untouched && vv[k] == 7;
        }
        CHECK(untouched && buf[0] == 4 && buf[3] == 3 && ee[0] == 7, "rejected calls wrote nothing");
    }
    {
        /* Smallest eigenvector of tridiag(1, 2, 1): ±[1/2, −1/√2, 1/2]. */
        const magfit_real t[9] = {2, 1, 0, 1, 2, 1, 0, 1, 2};
        const magfit_real close[9] = {1, 0, 0, 0, R(1.00001), 0, 0, 0, 5};
        const magfit_real zero9[9] = {0, 0, 0, 0, 0, 0, 0, 0, 0};
        magfit_real w[3];
        double sg;
        CHECK(magfit_smallest_eigvec(t, 3, w) == MAGFIT_OK, "inverse iteration");
        sg = w[0] < 0 ? -1.0 : 1.0;
        CHECK(fabs(sg * (double)w[0] - 0.5) < 1e-5 && fabs(sg * (double)w[1] + sqrt(0.5)) < 1e-5 &&
                  fabs(sg * (double)w[2] - 0.5) < 1e-5,
              "inverse iteration vector %g %g %g", (double)w[0], (double)w[1], (double)w[2]);
        CHECK(magfit_smallest_eigvec(close, 3, w) == MAGFIT_ERR_NO_CONVERGENCE,
              "nearly equal smallest eigenvalues → no convergence (callers fall back to Jacobi)");
        CHECK(magfit_smallest_eigvec(zero9, 3, w) == MAGFIT_ERR_SINGULAR, "zero matrix");
        CHECK(magfit_smallest_eigvec(t, 0, w) == MAGFIT_ERR_ARGUMENT, "n = 0");
        CHECK(magfit_smallest_eigvec(t, 11, w) == MAGFIT_ERR_ARGUMENT, "n too large");
    }
}

static void test_moments_and_recentre(void)
{
    /* Recentring is exact algebra: solving before and after gives the same fit. */
    magfit_accumulator accum;
    magfit_settings s = magfit_settings_default;
    magfit_calibration c1, c2;
    const magfit_real ref[3] = {R(430.0), R(-330.0), R(260.0)};
    const vec_case *vc = &vec_cases[1];
    double bmax;
    int a, b, c, seen[MAGFIT_N_MOMENTS] = {0}, ok = 1;
    s.field_nominal = R(vc->field_nominal);
    s.recentre_after = 0u;
    magfit_accum_init(&accum, &s);
    feed(&accum, vc->mag, vc->n);
    CHECK(magfit_solve(&accum, MAGFIT_QUADRIC, &c1) == MAGFIT_OK, "solve before recentre");
    CHECK(magfit_accum_recentre(&accum, ref) == MAGFIT_OK, "recentre");
    CHECK(magfit_solve(&accum, MAGFIT_QUADRIC, &c2) == MAGFIT_OK, "solve after recentre");
    {
        double off[3], mat[9];
        int i;
        for (i = 0; i < 3; i++) {
            off[i] = (double)c1.offset[i];
        }
        for (i = 0; i < 9; i++) {
            mat[i] = (double)c1.matrix[i];
        }
        CHECK(max_abs_diff(c2.offset, off, 3, &bmax) <= TOL * (double)c1.radius, "recentre offset");
        CHECK(max_abs_diff(c2.matrix, mat, 9, &bmax) <= TOL * bmax, "recentre matrix");
    }
    /* magfit_moment_index is a bijection onto 0..34. */
    for (a = 0; a <= 4; a++) {
        for (b = 0; a + b <= 4; b++) {
            for (c = 0; a + b + c <= 4; c++) {
                const int i = magfit_moment_index(a, b, c);
                if (i < 0 || i >= MAGFIT_N_MOMENTS || seen[i]) {
                    ok = 0;
                } else {
                    seen[i] = 1;
                }
            }
        }
    }
    CHECK(ok, "moment index bijective");
    {
        /* Storage order: after the samples (0, 0, 0) (the reference) and (2, 3, 5), moment
         * magfit_moment_index(a, b, c) is 2^a 3^b 5^c (plus 1 for the constant), exactly. */
        const magfit_real origin[3] = {0, 0, 0}, sample[3] = {2, 3, 5};
        int layout_ok = 1;
        s = magfit_settings_default;
        s.recentre_after = 0u;
        magfit_accum_init(&accum, &s);
        magfit_accum_update(&accum, origin);
        magfit_accum_update(&accum, sample);
        for (a = 0; a <= 4; a++) {
            for (b = 0; a + b <= 4; b++) {
                for (c = 0; a + b + c <= 4; c++) {
                    long want = 1;
                    int e;
                    for (e = 0; e < a; e++) {
                        want *= 2;
                    }
                    for (e = 0; e < b; e++) {
                        want *= 3;
                    }
                    for (e = 0; e < c; e++) {
                        want *= 5;
                    }
                    want += (a + b + c == 0); /* the reference sample adds only to Σw */
                    layout_ok = layout_ok && (double)accum.moment[magfit_moment_index(a, b, c)] == (double)want;
                }
            }
        }
        CHECK(layout_ok && accum.moment[MAGFIT_N_MOMENTS] == 0, "moments stored at magfit_moment_index");
    }
    /* Out of range: the sentinel −1, also where a + b + c would overflow int. */
    CHECK(magfit_moment_index(-1, 0, 0) == -1 && magfit_moment_index(0, -1, 2) == -1 &&
              magfit_moment_index(0, 0, -1) == -1, "negative exponent");
    CHECK(magfit_moment_index(5, 0, 0) == -1 && magfit_moment_index(0, 5, 0) == -1 &&
              magfit_moment_index(0, 0, 5) == -1 && magfit_moment_index(2, 2, 1) == -1 &&
              magfit_moment_index(1, 1, 3) == -1, "degree > 4");
    CHECK(magfit_moment_index(INT_MAX, INT_MAX, 2) == -1 && magfit_moment_index(INT_MIN, 4, 0) == -1,
          "extreme exponents");
    CHECK(magfit_moment_index(0, 0, 0) == 0 && magfit_moment_index(0, 0, 4) == MAGFIT_N_MOMENTS - 1,
          "first and last index");
}

/* Past 2^24 samples (the float sum of unit weights would stop growing at 2^24): Σw stays
 * below MAGFIT_ACCUM_WEIGHT_LIMIT by exact halving, and the fit stays the fit of the data.
 * The samples are 256 of a vector case fed over and over, so every halving (when Σw reaches
 * the limit, a multiple of 256) falls between two passes: each pass weighs the same inside,
 * and the weighted fit is exactly the fit of one pass. ≈ 2.3e9 instructions. */
static void test_weight_limit(void)
{
    enum { CYCLE = 256 };
    const vec_case *vc = &vec_cases[1];
    const unsigned long n_total = (1ul << 24) + (1ul << 20);
    const double limit = (double)MAGFIT_ACCUM_WEIGHT_LIMIT;
#ifdef MAGFIT_USE_DOUBLE
    const double tol_offset = 1e-9, tol_matrix = 1e-9;
#else
    const double tol_offset = 2e-4, tol_matrix = 1e-3; /* about 4× the measured error */
#endif
    magfit_settings s = magfit_settings_default;
    magfit_accumulator once, accum;
    magfit_calibration c1, c2;
    magfit_real cycle[3 * CYCLE];
    unsigned long k;
    int i, ok = 1, exact = 1, halvings = 0;
    double bmax, off[3], mat[9], err_o, err_w;
    for (i = 0; i < 3 * CYCLE; i++) {
        cycle[i] = R(vc->mag[i]);
    }
    s.field_nominal = R(vc->field_nominal);
    magfit_accum_init(&once, &s);
    magfit_accum_init(&accum, &s);
    CHECK(magfit_accum_update_n(&once, cycle, CYCLE) == MAGFIT_OK, "one pass");
    CHECK(magfit_solve(&once, MAGFIT_QUADRIC, &c1) == MAGFIT_OK, "solve one pass");
    for (k = 0; k < n_total; k += CYCLE) {
        const double before = (double)accum.moment[0];
        ok = ok && magfit_accum_update_n(&accum, cycle, CYCLE) == MAGFIT_OK;
        if (before + CYCLE >= limit) {
            /* Halved once, at the sample that brought Σw to the limit. */
            exact = exact && (double)accum.moment[0] == 0.5 * limit + (before + CYCLE - limit);
            halvings++;
        } else {
            exact = exact && (double)accum.moment[0] == before + CYCLE;
        }
    }
    CHECK(ok, "every update past 2^24 samples returns MAGFIT_OK");
    CHECK(exact, "Σw grows by one per sample and halves exactly at the limit");
    CHECK(sizeof(magfit_real) == 8 ? halvings == 0 : halvings > 500, "%d halvings", halvings);
    CHECK(accum.count == (uint32_t)n_total, "count %lu, expected %lu", (unsigned long)accum.count, n_total);
    CHECK((double)accum.moment[0] < limit && (halvings == 0 || (double)accum.moment[0] >= 0.5 * limit),
          "Σw = %.9g not in [limit/2, limit)", (double)accum.moment[0]);
    CHECK(magfit_solve(&accum, MAGFIT_QUADRIC, &c2) == MAGFIT_OK, "solve past 2^24 samples");
    CHECK(c2.n_samples == (uint32_t)n_total, "n_samples counts every sample");
    for (i = 0; i < 3; i++) {
        off[i] = (double)c1.offset[i];
    }
    for (i = 0; i < 9; i++) {
        mat[i] = (double)c1.matrix[i];
    }
    err_o = max_abs_diff(c2.offset, off, 3, &bmax) / (double)c1.radius;
    err_w = max_abs_diff(c2.matrix, mat, 9, &bmax) / bmax;
    CHECK(err_o <= tol_offset && err_w <= tol_matrix,
          "%lu samples: offset error %.3g, matrix error %.3g vs one pass", n_total, err_o, err_w);
}

/* NXP-10 on planar samples: singular (the other methods fail their Cholesky), without
 * running the eigen-solvers: axis-aligned (the planar vector) and a tilted plane. */
static void test_planar_nxp10(void)
{
    const vec_case *vc = &vec_cases[4];
    magfit_settings s = magfit_settings_default;
    magfit_accumulator accum;
    magfit_calibration cal;
    int k;
    CHECK(strcmp(vc->name, "planar") == 0, "vector 4 is %s", vc->name);
    s.field_nominal = R(vc->field_nominal);
    magfit_accum_init(&accum, &s);
    feed(&accum, vc->mag, vc->n);
    CHECK(magfit_solve(&accum, MAGFIT_NXP10, &cal) == MAGFIT_ERR_SINGULAR, "nxp10 planar vector");
    magfit_accum_init(&accum, &s);
    for (k = 0; k < 200; k++) {
        /* circle of radius 40 in the plane through (5, -3, 12) spanned by (1, 2, 2)/3 and (2, 1, −2)/3 */
        const double c = 40.0 * cos(0.0314159 * k), d = 40.0 * sin(0.0314159 * k);
        magfit_real y[3];
        y[0] = R(5.0 + (c + 2.0 * d) / 3.0);
        y[1] = R(-3.0 + (2.0 * c + d) / 3.0);
        y[2] = R(12.0 + (2.0 * c - 2.0 * d) / 3.0);
        CHECK(magfit_accum_update(&accum, y) == MAGFIT_OK, "tilted plane %d", k);
    }
    CHECK(magfit_solve(&accum, MAGFIT_NXP10, &cal) == MAGFIT_ERR_SINGULAR, "nxp10 tilted plane");
}

static void test_gate(void)
{
    magfit_gate gate;
    magfit_gate_settings gs = magfit_gate_settings_default;
    magfit_real y[3] = {1, 0, 0};
    int ok = 0, seen[MAGFIT_GATE_BINS] = {0}, i, j, all = 1;
    const magfit_real zero[3] = {0, 0, 0};
    CHECK(magfit_gate_init(NULL, NULL) == MAGFIT_ERR_ARGUMENT, "gate NULL");
    gs.max_per_bin = 0;
    CHECK(magfit_gate_init(&gate, &gs) == MAGFIT_ERR_ARGUMENT, "max_per_bin 0");
    gs = magfit_gate_settings_default;
    gs.min_step = -1;
    CHECK(magfit_gate_init(&gate, &gs) == MAGFIT_ERR_ARGUMENT, "min_step < 0");
    gs = magfit_gate_settings_default;
    gs.field_nominal = 0;
    CHECK(magfit_gate_init(&gate, &gs) == MAGFIT_ERR_ARGUMENT, "gate field_nominal 0");
    CHECK(magfit_gate_init(&gate, NULL) == MAGFIT_OK, "gate defaults");
    CHECK(magfit_gate_check(&gate, NULL, &ok) == MAGFIT_ERR_ARGUMENT, "gate check NULL");
    CHECK(magfit_gate_set_centre(&gate, NULL) == MAGFIT_ERR_ARGUMENT, "centre NULL");
    CHECK(magfit_gate_check(&gate, y, &ok) == MAGFIT_OK && ok == 1, "first sample accepted");
    CHECK(magfit_gate_check(&gate, y, &ok) == MAGFIT_OK && ok == 0, "repeat rejected");
    y[0] = R(NAN);
    CHECK(magfit_gate_check(&gate, y, &ok) == MAGFIT_ERR_NOT_FINITE, "gate NaN");
    CHECK(magfit_gate_set_centre(&gate, y) == MAGFIT_ERR_NOT_FINITE, "centre NaN");
    CHECK(magfit_gate_bin(zero) == -1, "zero direction");
    CHECK(magfit_gate_bin(y) == -1, "NaN direction");
    CHECK(magfit_gate_bin(NULL) == -1, "NULL direction");
    CHECK(magfit_gate_set_centre(&gate, zero) == MAGFIT_OK, "centre");
    y[0] = 1;
    CHECK(magfit_gate_check(&gate, zero, &ok) == MAGFIT_OK && ok == 0, "sample at centre");
    /* Every bin is reachable: scan a fine latitude/longitude grid. */
    for (i = 0; i < 90; i++) {
        for (j = 0; j < 180; j++) {
            const double th = (i + 0.5) * 3.14159265358979 / 90, ph = j * 6.28318530717959 / 180;
            magfit_real d[3];
            int bin;
            d[0] = R(sin(th) * cos(ph));
            d[1] = R(sin(th) * sin(ph));
            d[2] = R(cos(th));
            bin = magfit_gate_bin(d);
            if (bin >= 0 && bin < MAGFIT_GATE_BINS) {
                seen[bin] = 1;
            } else {
                all = 0;
            }
        }
    }
    for (i = 0; i < MAGFIT_GATE_BINS; i++) {
        all = all && seen[i];
    }
    CHECK(all, "all bins reachable");
}

int main(void)
{
    test_vectors();
    test_heading_vectors();
    test_errors();
    test_linalg();
    test_moments_and_recentre();
    test_weight_limit();
    test_planar_nxp10();
    test_gate();
    return check_report("");
}
