/**
 * @file quickstart.c
 * @brief Firmware-style use of the magfit C core on samples it makes itself: gate →
 * accumulate → solve → apply → heading. Built and run by CTest (exit code 0 = pass).
 */
#include <math.h>
#include <stdio.h>

#include "magfit.h"

/* A raw sample y = T h + o for the unit direction number k of n (golden spiral), µT. */
static void raw_sample(int k, int n, magfit_real y[3])
{
    const double z = 1.0 - (2.0 * k + 1.0) / n, r = sqrt(1.0 - z * z), ph = 2.399963229728653 * k;
    const double h[3] = {48.0 * r * cos(ph), 48.0 * r * sin(ph), 48.0 * z};
    y[0] = (magfit_real)(1.10 * h[0] + 0.05 * h[1] + 20.0);
    y[1] = (magfit_real)(0.05 * h[0] + 0.90 * h[1] + 0.02 * h[2] - 10.0);
    y[2] = (magfit_real)(0.02 * h[1] + 1.00 * h[2] + 35.0);
}

int main(void)
{
    magfit_settings settings = magfit_settings_default;
    magfit_gate_settings gate_settings = magfit_gate_settings_default;
    magfit_accumulator accum;
    magfit_gate gate;
    magfit_calibration cal;
    magfit_real y[3], m[3], heading;
    const magfit_real accel_up[3] = {0.0f, 0.0f, 9.81f}, forward[3] = {1.0f, 0.0f, 0.0f};
    int k, ok;

    settings.field_nominal = 50.0f;  /* µT: scale of the raw data */
    settings.field_strength = 48.0f; /* µT: |m| after calibration */
    gate_settings.field_nominal = 50.0f;
    if (magfit_accum_init(&accum, &settings) != MAGFIT_OK || magfit_gate_init(&gate, &gate_settings) != MAGFIT_OK) {
        return 1;
    }
    for (k = 0; k < 500; k++) {
        raw_sample(k, 500, y);
        if (magfit_gate_check(&gate, y, &ok) == MAGFIT_OK && ok) {
            magfit_accum_update(&accum, y);
        }
    }
    if (magfit_solve(&accum, MAGFIT_QUADRIC, &cal) != MAGFIT_OK) {
        return 1;
    }
    magfit_gate_set_centre(&gate, cal.offset); /* direction bins from now on */

    raw_sample(123, 500, y);
    magfit_apply(&cal, y, m);
    if (magfit_heading(accel_up, m, forward, &heading) != MAGFIT_OK) {
        return 1;
    }
    printf("offset = (%.3f, %.3f, %.3f) uT, |m| = %.4f uT, heading = %.2f deg\n",
           (double)cal.offset[0], (double)cal.offset[1], (double)cal.offset[2],
           sqrt((double)(m[0] * m[0] + m[1] * m[1] + m[2] * m[2])), (double)heading * 57.29577951308232);
    return fabs(sqrt((double)(m[0] * m[0] + m[1] * m[1] + m[2] * m[2])) - 48.0) < 1e-2 ? 0 : 1;
}
