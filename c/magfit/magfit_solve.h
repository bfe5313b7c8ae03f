/**
 * @file magfit_solve.h
 * @brief Solve a fit on demand from the accumulated moments (docs/theory.md §4.7 rule 2).
 *
 * Every solver first moves the moments to the (weighted) sample mean μ and scales them to
 * unit RMS radius s (the pre-conditioning of §2.2 used by the Python reference), solves in
 * those units and maps back: `o = μ + s·o_v`, `W = F·W_v/s`.
 *
 * | method              | solver                                  | validity check           |
 * |---------------------|-----------------------------------------|--------------------------|
 * | MAGFIT_SPHERE       | Cholesky of the 4×4 normal matrix (S1)  | SPD, B² > 0              |
 * | MAGFIT_QUADRIC      | Cholesky of the 9×9 ΦᵀΦ (A2), closed form of §3.1.3 | SPD, all λ/q > 0 |
 * | MAGFIT_NXP10        | smallest eigenvector of S10 (N10): inverse iteration on the Cholesky factor of S10 + σI, Jacobi fallback | samples not planar (else ERR_SINGULAR), det(A) > 0 after the sign fix, all λ/q > 0 |
 * | MAGFIT_LI_GRIFFITHS | Cholesky of S22 and of the Schur complement X; inverse iteration on X⁻¹C1, then Newton on the secular equation of the one positive eigenvalue, Jacobi eigen of L⁻¹C1L⁻ᵀ as the last resort (LG) | SPD, all λ/q > 0 |
 */
#ifndef MAGFIT_SOLVE_H
#define MAGFIT_SOLVE_H

#include "magfit_accumulate.h"
#include "magfit_types.h"

#ifdef __cplusplus
extern "C" {
#endif

/**
 * Fit @p method to the samples in @p accum and write the result to @p out.
 * On any status other than MAGFIT_OK, @p out is left unchanged (keep using the last
 * valid calibration). The accumulator is not modified.
 */
magfit_status magfit_solve(const magfit_accumulator *accum, magfit_method method,
                           magfit_calibration *out);

#ifdef __cplusplus
}
#endif

#endif /* MAGFIT_SOLVE_H */
