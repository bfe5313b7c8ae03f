/**
 * @file magfit_bench.c
 * @brief `magfit_bench N [method] [batch|single]`: N accumulator updates on generated
 * samples, then one solve of @p method (sphere | quadric | nxp10 | li-griffiths | none).
 * `batch` (default) feeds blocks of 1024 samples through magfit_accum_update_n(), `single`
 * calls magfit_accum_update() once per sample. For instruction
 * counting under `valgrind --tool=callgrind` (benchmarks/bench_c.py); prints sizes and the
 * result on stdout. The 1024 samples are generated once, before the timed loop.
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "magfit.h"

#define N_SAMPLES 1024

static magfit_real samples[N_SAMPLES][3];

static void generate(void)
{
    /* Points on a distorted sphere: y = T h + o, h from a deterministic spiral. */
    const double t[9] = {1.30, 0.15, -0.10, 0.05, 0.80, 0.20, -0.10, 0.25, 1.20};
    const double o[3] = {450.0, -350.0, 250.0};
    int k, i;
    for (k = 0; k < N_SAMPLES; k++) {
        const double z = 1.0 - (2.0 * k + 1.0) / N_SAMPLES;
        const double r = sqrt(1.0 - z * z), ph = 2.399963229728653 * k;
        const double h[3] = {507.7 * r * cos(ph), 507.7 * r * sin(ph), 507.7 * z};
        for (i = 0; i < 3; i++) {
            samples[k][i] = (magfit_real)(t[3 * i] * h[0] + t[3 * i + 1] * h[1] + t[3 * i + 2] * h[2] + o[i]);
        }
    }
}

int main(int argc, char **argv)
{
    magfit_accumulator accum;
    magfit_settings s = magfit_settings_default;
    magfit_calibration cal;
    long n, k;
    int method = -1, single = 0;
    magfit_status st = MAGFIT_OK;
    if (argc < 2) {
        fprintf(stderr, "usage: magfit_bench N [sphere|quadric|nxp10|li-griffiths|none]\n");
        return 2;
    }
    n = strtol(argv[1], NULL, 10);
    if (argc > 2) {
        const char *names[4] = {"sphere", "quadric", "nxp10", "li-griffiths"};
        for (k = 0; k < 4; k++) {
            if (strcmp(argv[2], names[k]) == 0) {
                method = (int)k;
            }
        }
    }
    if (argc > 3 && strcmp(argv[3], "single") == 0) {
        single = 1;
    }
    generate();
    s.field_nominal = (magfit_real)500.0;
    magfit_accum_init(&accum, &s);
    if (single) {
        for (k = 0; k < n; k++) {
            magfit_accum_update(&accum, samples[k & (N_SAMPLES - 1)]);
        }
    } else {
        for (k = 0; k < n; k += N_SAMPLES) {
            const long block = n - k < N_SAMPLES ? n - k : N_SAMPLES;
            magfit_accum_update_n(&accum, &samples[0][0], (size_t)block);
        }
    }
    if (method >= 0) {
        st = magfit_solve(&accum, (magfit_method)method, &cal);
    }
    printf("{\"n\": %ld, \"status\": %d, \"sizeof_accumulator\": %u, \"sizeof_gate\": %u, "
           "\"sizeof_calibration\": %u, \"sizeof_real\": %u, \"offset\": [%.6g, %.6g, %.6g]}\n",
           n, (int)st, (unsigned)sizeof(magfit_accumulator), (unsigned)sizeof(magfit_gate),
           (unsigned)sizeof(magfit_calibration), (unsigned)sizeof(magfit_real),
           method >= 0 ? (double)cal.offset[0] : 0.0, method >= 0 ? (double)cal.offset[1] : 0.0,
           method >= 0 ? (double)cal.offset[2] : 0.0);
    return st == MAGFIT_OK ? 0 : 1;
}
