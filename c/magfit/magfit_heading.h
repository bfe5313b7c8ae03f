/**
 * @file magfit_heading.h
 * @brief Tilt-compensated magnetic heading, vector form (docs/theory.md §5.1, eq. H1).
 *
 *     d = −a/|a|,  e = (d × m)/|d × m|,  n = e × d,  ψ = atan2(fwdᵀe, fwdᵀn)
 *
 * ψ is clockwise from magnetic north seen from above (compass convention) and works in
 * any right-handed body frame. @p m must be calibrated and expressed in the
 * accelerometer frame (§5.4). For a driver that reports gravity instead of specific
 * force (+1 g on the axis pointing down), pass −a.
 */
#ifndef MAGFIT_HEADING_H
#define MAGFIT_HEADING_H

#include "magfit_types.h"

#ifdef __cplusplus
extern "C" {
#endif

/**
 * @param accel    specific force a (any unit; +up at rest), body frame
 * @param m        calibrated magnetic field (any unit), same frame
 * @param forward  body forward axis (any length, e.g. {1, 0, 0})
 * @param heading  out: ψ_mag in radians, (−π, π]
 * @return MAGFIT_ERR_DEGENERATE when |a| = 0, m ∥ down, or forward is vertical
 *         (|horizontal part| < 1e-3 of |forward|), leaving @p heading unchanged.
 */
magfit_status magfit_heading(const magfit_real accel[3], const magfit_real m[3],
                             const magfit_real forward[3], magfit_real *heading);

#ifdef __cplusplus
}
#endif

#endif /* MAGFIT_HEADING_H */
