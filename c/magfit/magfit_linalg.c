/**
 * @file magfit_linalg.c
 * @brief Cholesky and Jacobi eigen-solver (docs/theory.md §4.7 rule 2).
 */
#include "magfit_internal.h"

#include <stddef.h>

/* Order and pointers of the public entry points (see MAGFIT_LINALG_MAX_N). */
#define BAD_ORDER(n) ((n) < 1 || (n) > MAGFIT_LINALG_MAX_N)

magfit_status magfit_cholesky(magfit_real *a, int n)
{
    if (a == NULL || BAD_ORDER(n)) {
        return MAGFIT_ERR_ARGUMENT;
    }
    return magfit_cholesky_kernel(a, n);
}

magfit_status magfit_forward_subst(const magfit_real *l, int n, magfit_real *b)
{
    if (l == NULL || b == NULL || BAD_ORDER(n)) {
        return MAGFIT_ERR_ARGUMENT;
    }
    magfit_forward_kernel(l, n, b);
    return MAGFIT_OK;
}

magfit_status magfit_back_subst(const magfit_real *l, int n, magfit_real *b)
{
    if (l == NULL || b == NULL || BAD_ORDER(n)) {
        return MAGFIT_ERR_ARGUMENT;
    }
    magfit_back_kernel(l, n, b);
    return MAGFIT_OK;
}

magfit_status magfit_jacobi_eigen(magfit_real *a, int n, magfit_real *v, magfit_real *eig)
{
    int i, j, p, q, k, sweep;
    magfit_real norm = MAGFIT_R(0.0), floor_abs;
    if (a == NULL || v == NULL || eig == NULL || BAD_ORDER(n)) {
        return MAGFIT_ERR_ARGUMENT;
    }
    for (i = 0; i < n; i++) {
        for (j = 0; j < n; j++) {
            v[i * n + j] = (i == j) ? MAGFIT_R(1.0) : MAGFIT_R(0.0);
            norm += a[i * n + j] * a[i * n + j];
        }
    }
    floor_abs = MAGFIT_SQRT(norm) * MAGFIT_EPSILON * MAGFIT_EPSILON;
    for (sweep = 0; sweep < 50; sweep++) {
        int rotated = 0;
        for (p = 0; p < n - 1; p++) {
            for (q = p + 1; q < n; q++) {
                const magfit_real apq = a[p * n + q];
                const magfit_real app = a[p * n + p];
                const magfit_real aqq = a[q * n + q];
                magfit_real theta, t, c, s;
                /* Relative threshold (Demmel–Veselić) keeps small eigenvalues accurate. */
                if (MAGFIT_FABS(apq) <= MAGFIT_EPSILON * MAGFIT_SQRT(MAGFIT_FABS(app * aqq)) ||
                    MAGFIT_FABS(apq) <= floor_abs) {
                    a[p * n + q] = a[q * n + p] = MAGFIT_R(0.0);
                    continue;
                }
                rotated = 1;
                theta = (aqq - app) / (MAGFIT_R(2.0) * apq);
                t = MAGFIT_R(1.0) / (MAGFIT_FABS(theta) + MAGFIT_SQRT(theta * theta + MAGFIT_R(1.0)));
                if (theta < MAGFIT_R(0.0)) {
                    t = -t;
                }
                c = MAGFIT_R(1.0) / MAGFIT_SQRT(t * t + MAGFIT_R(1.0));
                s = t * c;
                for (k = 0; k < n; k++) {
                    if (k != p && k != q) {
                        const magfit_real akp = a[k * n + p];
                        const magfit_real akq = a[k * n + q];
                        a[k * n + p] = a[p * n + k] = c * akp - s * akq;
                        a[k * n + q] = a[q * n + k] = s * akp + c * akq;
                    }
                }
                a[p * n + p] = app - t * apq;
                a[q * n + q] = aqq + t * apq;
                a[p * n + q] = a[q * n + p] = MAGFIT_R(0.0);
                for (k = 0; k < n; k++) {
                    const magfit_real vkp = v[k * n + p];
                    const magfit_real vkq = v[k * n + q];
                    v[k * n + p] = c * vkp - s * vkq;
                    v[k * n + q] = s * vkp + c * vkq;
                }
            }
        }
        if (!rotated) {
            /* Sort ascending (selection sort on columns). */
            for (i = 0; i < n; i++) {
                eig[i] = a[i * n + i];
            }
            for (i = 0; i < n - 1; i++) {
                int best = i;
                for (j = i + 1; j < n; j++) {
                    if (eig[j] < eig[best]) {
                        best = j;
                    }
                }
                if (best != i) {
                    const magfit_real te = eig[i];
                    eig[i] = eig[best];
                    eig[best] = te;
                    for (k = 0; k < n; k++) {
                        const magfit_real tv = v[k * n + i];
                        v[k * n + i] = v[k * n + best];
                        v[k * n + best] = tv;
                    }
                }
            }
            return MAGFIT_OK;
        }
    }
    return MAGFIT_ERR_NO_CONVERGENCE;
}

magfit_status magfit_smallest_eigvec(const magfit_real *a, int n, magfit_real *v)
{
    magfit_real l[MAGFIT_LINALG_MAX_N * MAGFIT_LINALG_MAX_N], trace = MAGFIT_R(0.0), sigma;
    int i, k, attempt, it;
    if (a == NULL || v == NULL || BAD_ORDER(n)) {
        return MAGFIT_ERR_ARGUMENT;
    }
    for (i = 0; i < n; i++) {
        trace += a[i * n + i];
    }
    if (!(trace > MAGFIT_R(0.0))) {
        return MAGFIT_ERR_SINGULAR;
    }
    sigma = MAGFIT_R(16.0) * MAGFIT_EPSILON * trace;
    for (attempt = 0; attempt < 4; attempt++, sigma *= MAGFIT_R(16.0)) {
        for (i = 0; i < n * n; i++) {
            l[i] = a[i];
        }
        for (i = 0; i < n; i++) {
            l[i * n + i] += sigma;
        }
        if (magfit_cholesky(l, n) == MAGFIT_OK) {
            break;
        }
    }
    if (attempt == 4) {
        return MAGFIT_ERR_SINGULAR;
    }
    /* Deterministic start with distinct entries (never orthogonal in practice). */
    for (i = 0; i < n; i++) {
        v[i] = MAGFIT_R(1.0) + (magfit_real)i / (magfit_real)n;
    }
    for (it = 0; it < 40; it++) {
        magfit_real w[MAGFIT_LINALG_MAX_N], norm = MAGFIT_R(0.0), dot = MAGFIT_R(0.0), diff = MAGFIT_R(0.0);
        for (i = 0; i < n; i++) {
            w[i] = v[i];
        }
        magfit_forward_subst(l, n, w);
        magfit_back_subst(l, n, w);
        for (i = 0; i < n; i++) {
            norm += w[i] * w[i];
        }
        if (!(norm > MAGFIT_R(0.0) && norm < MAGFIT_REAL_MAX)) {
            return MAGFIT_ERR_NO_CONVERGENCE;
        }
        norm = MAGFIT_R(1.0) / MAGFIT_SQRT(norm);
        for (i = 0; i < n; i++) {
            w[i] *= norm;
            dot += w[i] * v[i];
        }
        for (k = 0; k < n; k++) {
            const magfit_real d = MAGFIT_FABS(w[k] - (dot < MAGFIT_R(0.0) ? -v[k] : v[k]));
            diff = d > diff ? d : diff;
            v[k] = w[k];
        }
        if (it > 0 && diff <= MAGFIT_R(8.0) * MAGFIT_EPSILON) {
            return MAGFIT_OK;
        }
    }
    return MAGFIT_ERR_NO_CONVERGENCE;
}

magfit_real magfit_det3(const magfit_real a[9])
{
    return a[0] * (a[4] * a[8] - a[5] * a[7]) - a[1] * (a[3] * a[8] - a[5] * a[6]) +
           a[2] * (a[3] * a[7] - a[4] * a[6]);
}

magfit_status magfit_inv3(const magfit_real a[9], magfit_real out[9])
{
    magfit_real det, inv;
    if (a == NULL || out == NULL) {
        return MAGFIT_ERR_ARGUMENT;
    }
    det = magfit_det3(a);
    if (!(MAGFIT_FABS(det) > MAGFIT_R(0.0))) {
        return MAGFIT_ERR_SINGULAR;
    }
    inv = MAGFIT_R(1.0) / det;
    out[0] = (a[4] * a[8] - a[5] * a[7]) * inv;
    out[1] = (a[2] * a[7] - a[1] * a[8]) * inv;
    out[2] = (a[1] * a[5] - a[2] * a[4]) * inv;
    out[3] = (a[5] * a[6] - a[3] * a[8]) * inv;
    out[4] = (a[0] * a[8] - a[2] * a[6]) * inv;
    out[5] = (a[2] * a[3] - a[0] * a[5]) * inv;
    out[6] = (a[3] * a[7] - a[4] * a[6]) * inv;
    out[7] = (a[1] * a[6] - a[0] * a[7]) * inv;
    out[8] = (a[0] * a[4] - a[1] * a[3]) * inv;
    return MAGFIT_OK;
}
