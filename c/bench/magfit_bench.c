/**
 * @file magfit_bench.c
 * @brief Workloads for instruction counting under `valgrind --tool=callgrind`
 * (benchmarks/bench_c.py); prints sizes and the result as one JSON line on stdout.
 *
 *     magfit_bench N [method] [batch|single|stream]
 *     magfit_bench file PATH method
 *
 * The first form makes N accumulator updates, then one solve of @p method (sphere |
 * quadric | nxp10 | li-griffiths | none). `batch` (default) feeds blocks of a fixed set of
 * 1024 noise-free samples, generated once before the timed loop, through
 * magfit_accum_update_n(); `single` feeds the same samples with one magfit_accum_update()
 * call per sample; `stream` feeds fresh pseudo-random samples with noise (xorshift64 and
 * Box–Muller, deterministic), blocks of 1024 through magfit_accum_update_n(), for the
 * accuracy of long runs (the result also prints W).
 *
 * The second form reads a case written by bench_c.py from a test vector, a text file:
 * `field_nominal forgetting gated min_step max_per_bin cx cy cz`, then `n`, then n lines
 * `x y z` (raw units); passes the samples through magfit_gate first when `gated` is 1
 * (centre cx cy cz), accumulates them and solves @p method once.
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "magfit.h"

#define N_SAMPLES 1024

static magfit_real samples[N_SAMPLES][3];

static const double distortion[9] = {1.30, 0.15, -0.10, 0.05, 0.80, 0.20, -0.10, 0.25, 1.20};
static const double hard_iron[3] = {450.0, -350.0, 250.0};

static void generate(void)
{
    /* Points on a distorted sphere: y = T h + o, h from a deterministic spiral. */
    int k, i;
    for (k = 0; k < N_SAMPLES; k++) {
        const double z = 1.0 - (2.0 * k + 1.0) / N_SAMPLES;
        const double r = sqrt(1.0 - z * z), ph = 2.399963229728653 * k;
        const double h[3] = {507.7 * r * cos(ph), 507.7 * r * sin(ph), 507.7 * z};
        for (i = 0; i < 3; i++) {
            samples[k][i] = (magfit_real)(distortion[3 * i] * h[0] + distortion[3 * i + 1] * h[1] +
                                          distortion[3 * i + 2] * h[2] + hard_iron[i]);
        }
    }
}

static unsigned long long rng_state = 88172645463325252ull;

static double uniform(void)
{
    rng_state ^= rng_state << 13;
    rng_state ^= rng_state >> 7;
    rng_state ^= rng_state << 17;
    return ((double)(rng_state >> 11) + 0.5) * (1.0 / 9007199254740992.0);
}

static double normal(void)
{
    const double u1 = uniform(), u2 = uniform();
    return sqrt(-2.0 * log(u1)) * cos(6.283185307179586 * u2);
}

/* Next N_SAMPLES samples of the random stream: uniform directions, |h| = 507.7, noise σ = 1. */
static void generate_random(void)
{
    int k, i;
    for (k = 0; k < N_SAMPLES; k++) {
        double h[3], r;
        for (i = 0; i < 3; i++) {
            h[i] = normal();
        }
        r = 507.7 / sqrt(h[0] * h[0] + h[1] * h[1] + h[2] * h[2]);
        for (i = 0; i < 3; i++) {
            h[i] *= r;
        }
        for (i = 0; i < 3; i++) {
            samples[k][i] = (magfit_real)(distortion[3 * i] * h[0] + distortion[3 * i + 1] * h[1] +
                                          distortion[3 * i + 2] * h[2] + hard_iron[i] + normal());
        }
    }
}

static int parse_method(const char *name)
{
    const char *names[4] = {"sphere", "quadric", "nxp10", "li-griffiths"};
    int k;
    for (k = 0; k < 4; k++) {
        if (strcmp(name, names[k]) == 0) {
            return k;
        }
    }
    return -1;
}

/* Accumulate the case in @p path (see the file comment); -1 if it cannot be read. */
static long feed_file(const char *path, magfit_accumulator *accum, long *accepted)
{
    magfit_settings s = magfit_settings_default;
    magfit_gate_settings gs = magfit_gate_settings_default;
    magfit_gate gate;
    double nominal, forgetting, min_step, c[3];
    int gated, max_per_bin;
    long n, k;
    FILE *f = fopen(path, "r");
    if (f == NULL) {
        return -1;
    }
    if (fscanf(f, "%lf %lf %d %lf %d %lf %lf %lf %ld", &nominal, &forgetting, &gated, &min_step,
               &max_per_bin, &c[0], &c[1], &c[2], &n) != 9) {
        fclose(f);
        return -1;
    }
    s.field_nominal = (magfit_real)nominal;
    s.forgetting = (magfit_real)forgetting;
    gs.field_nominal = (magfit_real)nominal;
    gs.min_step = (magfit_real)min_step;
    gs.max_per_bin = (uint8_t)max_per_bin;
    if (magfit_accum_init(accum, &s) != MAGFIT_OK || magfit_gate_init(&gate, &gs) != MAGFIT_OK) {
        fclose(f);
        return -1;
    }
    if (gated) {
        const magfit_real centre[3] = {(magfit_real)c[0], (magfit_real)c[1], (magfit_real)c[2]};
        magfit_gate_set_centre(&gate, centre);
    }
    *accepted = 0;
    for (k = 0; k < n; k++) {
        double v[3];
        magfit_real y[3];
        int ok = 1;
        if (fscanf(f, "%lf %lf %lf", &v[0], &v[1], &v[2]) != 3) {
            fclose(f);
            return -1;
        }
        y[0] = (magfit_real)v[0];
        y[1] = (magfit_real)v[1];
        y[2] = (magfit_real)v[2];
        if (gated) {
            magfit_gate_check(&gate, y, &ok);
        }
        if (ok) {
            magfit_accum_update(accum, y);
            (*accepted)++;
        }
    }
    fclose(f);
    return n;
}

int main(int argc, char **argv)
{
    magfit_accumulator accum;
    magfit_settings s = magfit_settings_default;
    magfit_calibration cal;
    long n, k, accepted = -1;
    int method = -1, single = 0, stream = 0, i;
    magfit_status st = MAGFIT_OK;
    if (argc < 2) {
        fprintf(stderr, "usage: magfit_bench N [sphere|quadric|nxp10|li-griffiths|none] "
                        "[batch|single|stream]\n       magfit_bench file PATH method\n");
        return 2;
    }
    memset(&cal, 0, sizeof cal);
    if (strcmp(argv[1], "file") == 0) {
        if (argc < 4 || (method = parse_method(argv[3])) < 0) {
            fprintf(stderr, "magfit_bench file PATH method\n");
            return 2;
        }
        n = feed_file(argv[2], &accum, &accepted);
        if (n < 0) {
            fprintf(stderr, "cannot read %s\n", argv[2]);
            return 2;
        }
    } else {
        n = strtol(argv[1], NULL, 10);
        if (argc > 2) {
            method = parse_method(argv[2]);
        }
        if (argc > 3) {
            single = strcmp(argv[3], "single") == 0;
            stream = strcmp(argv[3], "stream") == 0;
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
                if (stream) {
                    generate_random();
                }
                magfit_accum_update_n(&accum, &samples[0][0], (size_t)block);
            }
        }
    }
    if (method >= 0) {
        st = magfit_solve(&accum, (magfit_method)method, &cal);
    }
    printf("{\"n\": %ld, \"n_accepted\": %ld, \"status\": %d, \"sizeof_accumulator\": %u, "
           "\"sizeof_gate\": %u, \"sizeof_calibration\": %u, \"sizeof_real\": %u, "
           "\"weight_sum\": %.17g, \"radius\": %.17g, \"offset\": [%.17g, %.17g, %.17g], \"matrix\": [",
           n, accepted, (int)st, (unsigned)sizeof(magfit_accumulator), (unsigned)sizeof(magfit_gate),
           (unsigned)sizeof(magfit_calibration), (unsigned)sizeof(magfit_real), (double)accum.moment[0],
           (double)cal.radius, (double)cal.offset[0], (double)cal.offset[1], (double)cal.offset[2]);
    for (i = 0; i < 9; i++) {
        printf("%.17g%s", (double)cal.matrix[i], i < 8 ? ", " : "]}\n");
    }
    return st == MAGFIT_OK ? 0 : 1;
}
