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

#include "magfit_types.h"

#ifdef __cplusplus
extern "C" {
#endif

/** Largest matrix order the solvers accept. */
#define MAGFIT_LINALG_MAX_N 10

/**
 * In-place Cholesky `A = L Lᵀ` of the symmetric n×n @p a (lower triangle read, L written
 * to the lower triangle, upper triangle zeroed). MAGFIT_ERR_SINGULAR if not positive definite.
 */
magfit_status magfit_cholesky(magfit_real *a, int n);

/** Solve `L x = b` in place (L lower triangular n×n). */
void magfit_forward_subst(const magfit_real *l, int n, magfit_real *b);

/** Solve `Lᵀ x = b` in place (L lower triangular n×n). */
void magfit_back_subst(const magfit_real *l, int n, magfit_real *b);

/**
 * Eigen-decomposition of the symmetric n×n @p a by cyclic Jacobi rotations.
 * On return @p eig holds the eigenvalues (ascending) and the columns of @p v the
 * eigenvectors (row-major, v[i*n + k] = component i of eigenvector k); @p a is destroyed.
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

/** Inverse of a 3×3 matrix; MAGFIT_ERR_SINGULAR if |det| is not positive. */
magfit_status magfit_inv3(const magfit_real a[9], magfit_real out[9]);

#ifdef __cplusplus
}
#endif

#endif /* MAGFIT_INTERNAL_H */
