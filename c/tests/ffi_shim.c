/**
 * @file ffi_shim.c
 * @brief Layout and configuration queries for the Python ctypes binding (test-only, not part
 * of the library).
 */
#include <stddef.h>

#include "magfit.h"

/** sizeof of a public struct: 0 settings, 1 accumulator, 2 calibration, 3 gate settings,
 *  4 gate, 5 magfit_real; 0 for an unknown code. */
size_t magfit_ffi_sizeof(int which)
{
    switch (which) {
    case 0:
        return sizeof(magfit_settings);
    case 1:
        return sizeof(magfit_accumulator);
    case 2:
        return sizeof(magfit_calibration);
    case 3:
        return sizeof(magfit_gate_settings);
    case 4:
        return sizeof(magfit_gate);
    case 5:
        return sizeof(magfit_real);
    default:
        return 0u;
    }
}

/** MAGFIT_ACCUM_WEIGHT_LIMIT as compiled into the library. */
double magfit_ffi_weight_limit(void)
{
    return (double)MAGFIT_ACCUM_WEIGHT_LIMIT;
}
