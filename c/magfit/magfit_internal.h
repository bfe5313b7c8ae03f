/**
 * @file magfit_internal.h
 * @brief Library-internal declarations: the moment storage order (MAGFIT_MOMENT_INDEX),
 * the bit-pattern finiteness test, and small dense linear algebra on caller buffers
 * (row-major, n ≤ 10): Cholesky, triangular solves, cyclic Jacobi eigen-solver, inverse
 * iteration, 3×3 helpers, and inline fixed-size kernels. No heap.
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

/*
 * Unroll short fixed loops (vectorised, no loop overhead) and force the inlining of hot
 * helpers — the per-sample body into both update entry points, the Taylor shift of one
 * chain, the fixed-size linear-algebra kernels into the solvers; both skipped under -Os
 * (code size first) and with compilers other than GCC/Clang.
 */
#if defined(__GNUC__) && !defined(__OPTIMIZE_SIZE__)
#define MAGFIT_UNROLL _Pragma("GCC unroll 9")    /* the 36-moment loops: 9 vectors of 4 */
#define MAGFIT_UNROLL_N _Pragma("GCC unroll 10") /* loops over n ≤ 10 rows or a chain */
#define MAGFIT_HOT_INLINE static inline __attribute__((always_inline))
#else
#define MAGFIT_UNROLL
#define MAGFIT_UNROLL_N
#define MAGFIT_HOT_INLINE static inline
#endif

/**
 * Index of the moment Σ x^a y^b z^c in magfit_accumulator::moment as a constant expression
 * (for tables; no range check, see magfit_moment_index()). Storage order, chosen so that
 * the per-sample monomials are scalar × contiguous block (vectorisable): with q = y^b z^c
 * and j = (b+c)(b+c+1)/2 + c its index among the yz-monomials in graded order,
 * q (b + c ≤ 3) at j (0..9), x·q at 10 + j, x²·q at 20 + j, x³·q at 26 + j, x⁴ at 29, and
 * the yz-monomials of degree 4 at 30 + c (30..34). moment[35] is padding (0).
 */
#define MAGFIT_YZ_INDEX(b, c) (((b) + (c)) * ((b) + (c) + 1) / 2 + (c))
#define MAGFIT_MOMENT_INDEX(a, b, c)                                                          \
    ((a) == 0   ? ((b) + (c) < 4 ? MAGFIT_YZ_INDEX(b, c) : 30 + (c))                          \
     : (a) == 1 ? 10 + MAGFIT_YZ_INDEX(b, c)                                                  \
     : (a) == 2 ? 20 + MAGFIT_YZ_INDEX(b, c)                                                  \
     : (a) == 3 ? 26 + MAGFIT_YZ_INDEX(b, c)                                                  \
                : 29)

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

/*
 * Unchecked kernels of magfit_cholesky(), magfit_forward_subst() and magfit_back_subst()
 * (the same operations in the same order), for the solvers: called with a constant n they
 * inline and unroll.
 */
MAGFIT_HOT_INLINE magfit_status magfit_cholesky_kernel(magfit_real *a, int n)
{
    int i, j, k;
    for (j = 0; j < n; j++) {
        magfit_real d = a[j * n + j];
        MAGFIT_UNROLL_N
        for (k = 0; k < j; k++) {
            d -= a[j * n + k] * a[j * n + k];
        }
        if (!(d > MAGFIT_R(0.0))) {
            return MAGFIT_ERR_SINGULAR;
        }
        d = MAGFIT_SQRT(d);
        a[j * n + j] = d;
        for (i = j + 1; i < n; i++) {
            magfit_real s = a[i * n + j];
            MAGFIT_UNROLL_N
            for (k = 0; k < j; k++) {
                s -= a[i * n + k] * a[j * n + k];
            }
            a[i * n + j] = s / d;
            a[j * n + i] = MAGFIT_R(0.0);
        }
    }
    return MAGFIT_OK;
}

MAGFIT_HOT_INLINE void magfit_forward_kernel(const magfit_real *l, int n, magfit_real *b)
{
    int i, k;
    MAGFIT_UNROLL_N
    for (i = 0; i < n; i++) {
        magfit_real s = b[i];
        MAGFIT_UNROLL_N
        for (k = 0; k < i; k++) {
            s -= l[i * n + k] * b[k];
        }
        b[i] = s / l[i * n + i];
    }
}

MAGFIT_HOT_INLINE void magfit_back_kernel(const magfit_real *l, int n, magfit_real *b)
{
    int i, k;
    MAGFIT_UNROLL_N
    for (i = n - 1; i >= 0; i--) {
        magfit_real s = b[i];
        MAGFIT_UNROLL_N
        for (k = i + 1; k < n; k++) {
            s -= l[k * n + i] * b[k];
        }
        b[i] = s / l[i * n + i];
    }
}

/** Determinant of a 3×3 row-major matrix. */
magfit_real magfit_det3(const magfit_real a[9]);

/** Inverse of a 3×3 matrix; MAGFIT_ERR_SINGULAR if |det| is not positive, MAGFIT_ERR_ARGUMENT for NULL. */
magfit_status magfit_inv3(const magfit_real a[9], magfit_real out[9]);

#ifdef __cplusplus
}
#endif

#endif /* MAGFIT_INTERNAL_H */
