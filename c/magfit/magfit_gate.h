/**
 * @file magfit_gate.h
 * @brief Direction-binned sample gating against dwell bias (docs/theory.md §4.7 rule 4).
 *
 * A sample is accepted when (1) it is at least `min_step · field_nominal` away from the
 * last accepted sample (a static hold adds one sample, not thousands) and (2) once a
 * centre is known (magfit_gate_set_centre(), e.g. the last valid offset), its direction
 * from the centre falls in a bin that holds fewer than `max_per_bin` accepted samples.
 * Bins: a cube map, 6 faces × 4 × 4 cells (96), indexed without trigonometry. State is
 * O(1) (no sample buffer): bins cap how much one orientation can weigh in the sums.
 *
 * Typical loop: `if (magfit_gate_check(&gate, y, &ok) == MAGFIT_OK && ok)
 * magfit_accum_update(&accum, y);` and after a successful solve
 * `magfit_gate_set_centre(&gate, cal.offset);` (which also empties the bins — call it
 * again from time to time when the accumulator forgets).
 */
#ifndef MAGFIT_GATE_H
#define MAGFIT_GATE_H

#include <stdint.h>

#include "magfit_types.h"

#ifdef __cplusplus
extern "C" {
#endif

#define MAGFIT_GATE_CELLS 4                                     /**< cells per face edge */
#define MAGFIT_GATE_BINS (6 * MAGFIT_GATE_CELLS * MAGFIT_GATE_CELLS) /**< 96 direction bins */

/** Gate settings; start from magfit_gate_settings_default. */
typedef struct {
    magfit_real field_nominal; /**< expected radius of the raw data, raw units (> 0) */
    magfit_real min_step;      /**< minimum distance to the last accepted sample, fraction of field_nominal (≥ 0; 0.02 ≈ 1.1°) */
    uint8_t max_per_bin;       /**< accepted samples per direction bin, count (1..255) */
} magfit_gate_settings;

/** Defaults: F_nominal = 1, min_step = 0.02, 16 samples per bin. */
extern const magfit_gate_settings magfit_gate_settings_default;

/** Caller-owned gate state (treat members as private). */
typedef struct {
    magfit_real centre[3];     /**< direction origin, raw units (valid when has_centre) */
    magfit_real last[3];       /**< last accepted sample, raw units (valid when has_last) */
    magfit_real min_step_sq;   /**< (min_step · field_nominal)², raw units² */
    uint8_t count[MAGFIT_GATE_BINS]; /**< accepted samples per bin since the centre was set, count */
    uint8_t max_per_bin;       /**< count */
    uint8_t has_centre;        /**< 0/1 */
    uint8_t has_last;          /**< 0/1 */
} magfit_gate;

/** Validate @p settings (NULL = defaults) and clear @p gate (no centre, empty bins). */
magfit_status magfit_gate_init(magfit_gate *gate, const magfit_gate_settings *settings);

/** Set the direction origin (raw units) and empty the bins. */
magfit_status magfit_gate_set_centre(magfit_gate *gate, const magfit_real centre[3]);

/** Bin index (0..MAGFIT_GATE_BINS−1) of direction @p d; −1 (sentinel) for the zero vector, a
 *  NaN/inf component or NULL. */
int magfit_gate_bin(const magfit_real d[3]);

/** Decide whether to accumulate raw sample @p y; sets *accept to 0/1 and, if 1, records it. */
magfit_status magfit_gate_check(magfit_gate *gate, const magfit_real y[3], int *accept);

#ifdef __cplusplus
}
#endif

#endif /* MAGFIT_GATE_H */
