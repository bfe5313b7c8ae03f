/**
 * @file magfit_internal.h
 * @brief Library-internal declarations: small dense linear algebra on caller buffers
 * (row-major, n ≤ 10): Cholesky, triangular solves, cyclic Jacobi eigen-solver, inverse
 * iteration, 3×3 helpers. No heap.
 *
 * Not part of the public API: magfit.h does not include this header, and its functions
 * may change between versions. Only the library sources and the C tests include it.
 */
#ifndef MAGFIT_INTERNAL_H
#define MAGFIT_INTERNAL_H

#include <stdint.h>
#include <string.h>

#include "magfit_types.h"

#ifdef __cplusplus
extern "C" {
#endif

/**
 * Index of the moment Σ x^a y^b z^c in magfit_accumulator::moment as a constant expression
 * (for tables; no range check, see magfit_moment_index()). Graded order: degree d starts at
 * d(d+1)(d+2)/6; inside a degree, a descending, then b descending.
 */
#define MAGFIT_MOMENT_INDEX(a, b, c)                                                          \
    (((a) + (b) + (c)) * ((a) + (b) + (c) + 1) * ((a) + (b) + (c) + 2) / 6 +                 \
     ((b) + (c)) * ((b) + (c) + 1) / 2 + (c))

/* The finiteness tests below read the IEEE-754 bit pattern of magfit_real. */
#ifdef MAGFIT_USE_DOUBLE
#if DBL_MANT_DIG != 53 || DBL_MAX_EXP != 1024
#error "magfit needs IEEE-754 binary64 double"
#endif
#else
#if FLT_MANT_DIG != 24 || FLT_MAX_EXP != 128
#error "magfit needs IEEE-754 binary32 float"
#endif
#endif

/**
 * 1 if @p v is finite, 0 for NaN and ±inf: the exponent bits are not all ones. A test on
 * the bit pattern (memcpy into an integer) survives -ffast-math / -ffinite-math-only,
 * under which compilers may fold `v - v == 0`, `v == v` or isfinite() to true.
 */
static inline int magfit_is_finite(magfit_real v)
{
#ifdef MAGFIT_USE_DOUBLE
    uint64_t bits;
    memcpy(&bits, &v, sizeof bits);
    return (bits & UINT64_C(0x7ff0000000000000)) != UINT64_C(0x7ff0000000000000);
#else
    uint32_t bits;
    memcpy(&bits, &v, sizeof bits);
    return (bits & UINT32_C(0x7f800000)) != UINT32_C(0x7f800000);
#endif
}

/** 1 if all @p n values of @p v are finite (bit-pattern test, see magfit_is_finite()). */
static inline int magfit_all_finite(const magfit_real *v, int n)
{
    int i, ok = 1;
    for (i = 0; i < n; i++) {
        ok &= magfit_is_finite(v[i]);
    }
    return ok;
}

/**
 * Largest matrix order the functions below accept. Every function taking an order @p n
 * returns MAGFIT_ERR_ARGUMENT, touching nothing, unless 1 ≤ n ≤ MAGFIT_LINALG_MAX_N and
 * its pointers are not NULL.
 */
#define MAGFIT_LINALG_MAX_N 10

/**
 * In-place Cholesky `A = L Lᵀ` of the symmetric n×n @p a (lower triangle read, L written
 * to the lower triangle, upper triangle zeroed). MAGFIT_ERR_SINGULAR if not positive definite.
 */
magfit_status magfit_cholesky(magfit_real *a, int n);

/** Solve `L x = b` in place (L lower triangular n×n, e.g. from magfit_cholesky()). */
magfit_status magfit_forward_subst(const magfit_real *l, int n, magfit_real *b);

/** Solve `Lᵀ x = b` in place (L lower triangular n×n). */
magfit_status magfit_back_subst(const magfit_real *l, int n, magfit_real *b);

/**
 * Eigen-decomposition of the symmetric n×n @p a by cyclic Jacobi rotations.
 * On return @p eig holds the eigenvalues (ascending) and the columns of @p v the
 * eigenvectors (row-major, v[i*n + k] = component i of eigenvector k); @p a is destroyed.
 * MAGFIT_ERR_NO_CONVERGENCE after 50 sweeps.
 */
magfit_status magfit_jacobi_eigen(magfit_real *a, int n, magfit_real *v, magfit_real *eig);

/**
 * Unit eigenvector @p v of the smallest eigenvalue of the symmetric positive
 * semi-definite n×n @p a (not modified), by inverse iteration on the Cholesky factor of
 * `a + σ I` (σ = 16 ε trace(a), raised if the factorisation fails). Fast when the smallest
 * eigenvalue is well separated (the normal case for a fit); MAGFIT_ERR_NO_CONVERGENCE
 * after 40 iterations (callers then fall back to magfit_jacobi_eigen()).
 */
magfit_status magfit_smallest_eigvec(const magfit_real *a, int n, magfit_real *v);

/** Determinant of a 3×3 row-major matrix. */
magfit_real magfit_det3(const magfit_real a[9]);

/** Inverse of a 3×3 matrix; MAGFIT_ERR_SINGULAR if |det| is not positive, MAGFIT_ERR_ARGUMENT for NULL. */
magfit_status magfit_inv3(const magfit_real a[9], magfit_real out[9]);

#ifdef __cplusplus
}
#endif

#endif /* MAGFIT_INTERNAL_H */
