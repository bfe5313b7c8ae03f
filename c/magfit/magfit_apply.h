/**
 * @file magfit_apply.h
 * @brief Apply a calibration: `m = W (y − o)` (docs/theory.md eq. 0.1 inverted).
 */
#ifndef MAGFIT_APPLY_H
#define MAGFIT_APPLY_H

#include "magfit_types.h"

#ifdef __cplusplus
extern "C" {
#endif

/**
 * Calibrated field @p m (output units, |m| ≈ cal->field_strength) from the raw sample
 * @p y (raw units). @p y and @p m may alias.
 */
magfit_status magfit_apply(const magfit_calibration *cal, const magfit_real y[3], magfit_real m[3]);

#ifdef __cplusplus
}
#endif

#endif /* MAGFIT_APPLY_H */
