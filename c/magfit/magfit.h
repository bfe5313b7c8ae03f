/**
 * @file magfit.h
 * @brief magfit C core: on-device magnetometer calibration in O(1) memory.
 *
 * Model: calibrated field `m = W (y − o)` with raw sample y (raw units), hard-iron offset
 * o (magfit_calibration::offset), SPD soft-iron correction W (magfit_calibration::matrix)
 * and |m| ≈ F (magfit_calibration::field_strength). C99, no heap, no globals (only const
 * default settings), no stdio; `float` unless MAGFIT_USE_DOUBLE is defined.
 *
 *     magfit_accumulator accum;
 *     magfit_settings s = magfit_settings_default;
 *     s.field_nominal = 50.0f;                 // µT
 *     magfit_accum_init(&accum, &s);
 *     for (...) magfit_accum_update(&accum, y);    // per sample
 *     if (magfit_solve(&accum, MAGFIT_QUADRIC, &cal) == MAGFIT_OK) { ... }
 *     magfit_apply(&cal, y, m);
 *     magfit_heading(a, m, fwd, &psi);
 */
#ifndef MAGFIT_H
#define MAGFIT_H

#include "magfit_types.h"
#include "magfit_accumulate.h"
#include "magfit_solve.h"
#include "magfit_apply.h"
#include "magfit_heading.h"
#include "magfit_gate.h"

#endif /* MAGFIT_H */
