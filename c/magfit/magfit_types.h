/**
 * @file magfit_types.h
 * @brief Scalar type, status codes, methods and the calibration result.
 *
 * `magfit_real` is `float` unless the library is compiled with `MAGFIT_USE_DOUBLE`
 * defined (the same definition must be used for the library and its callers).
 */
#ifndef MAGFIT_TYPES_H
#define MAGFIT_TYPES_H

#include <float.h>
#include <math.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#ifdef MAGFIT_USE_DOUBLE
typedef double magfit_real;
#define MAGFIT_R(x) (x)
#define MAGFIT_SQRT sqrt
#define MAGFIT_FABS fabs
#define MAGFIT_ATAN2 atan2
#define MAGFIT_CBRT cbrt
#define MAGFIT_EPSILON DBL_EPSILON
#define MAGFIT_REAL_MAX DBL_MAX
#else
typedef float magfit_real;
#define MAGFIT_R(x) (x##f)
#define MAGFIT_SQRT sqrtf
#define MAGFIT_FABS fabsf
#define MAGFIT_ATAN2 atan2f
#define MAGFIT_CBRT cbrtf
#define MAGFIT_EPSILON FLT_EPSILON
#define MAGFIT_REAL_MAX FLT_MAX
#endif

/** Result of every function that can fail. */
typedef enum {
    MAGFIT_OK = 0,               /**< success */
    MAGFIT_ERR_ARGUMENT = 1,     /**< NULL pointer or a setting out of range */
    MAGFIT_ERR_NOT_FINITE = 2,   /**< a NaN or infinite input value (bit-pattern test, also under -ffast-math); magfit_solve(): moments or result not finite */
    MAGFIT_ERR_TOO_FEW = 3,      /**< fewer accumulated samples than the model needs */
    MAGFIT_ERR_SINGULAR = 4,     /**< normal matrix not positive definite (degenerate data) */
    MAGFIT_ERR_NOT_ELLIPSOID = 5,/**< fitted quadric is a hyperboloid or imaginary (some λ/q ≤ 0) */
    MAGFIT_ERR_NO_CONVERGENCE = 6,/**< Jacobi eigen-solver did not converge */
    MAGFIT_ERR_DEGENERATE = 7    /**< heading undefined (zero gravity, field parallel to down, forward vertical) */
} magfit_status;

/** Calibration model fitted by magfit_solve(). */
typedef enum {
    MAGFIT_SPHERE = 0,       /**< hard iron + one radius, docs/theory.md §4.1 (S1); min 4 samples */
    MAGFIT_QUADRIC = 1,      /**< paper Method A, constant term 1, §3.1 (A2–A4); min 9 samples */
    MAGFIT_NXP10 = 2,        /**< NXP 10-element eigenvector form, §4.2 (N10); min 10 samples */
    MAGFIT_LI_GRIFFITHS = 3  /**< Li & Griffiths ellipsoid-specific LS, k = 4, §4.3 (LG); min 10 samples */
} magfit_method;

/** Result of a fit: calibrated field `m = W (y − o)`. */
typedef struct {
    magfit_real offset[3];       /**< o: hard-iron offset, raw sensor units */
    magfit_real matrix[9];       /**< W: SPD soft-iron correction, row-major, output units per raw unit (|m| ≈ field_strength) */
    magfit_real field_strength;  /**< F: target magnitude of m, output units (copied from the settings) */
    magfit_real radius;          /**< geometric mean semi-axis det(M)^(-1/6) of the fitted ellipsoid, raw units (NXP's field estimate B) */
    magfit_real lambda_over_q[3];/**< eigenvalues of the unit-sphere shape matrix in pre-conditioned units, ascending (all > 0 for an ellipsoid) */
    uint32_t n_samples;          /**< samples accumulated (before forgetting), count */
    magfit_method method;        /**< model that produced this result */
} magfit_calibration;

#ifdef __cplusplus
}
#endif

#endif /* MAGFIT_TYPES_H */
