/**
 * @file test_fast_math.c
 * @brief NaN/inf rejection with the library and this test compiled with -ffast-math
 * (CTest magfit_test_fast_math). Under -ffast-math compilers may assume that no value is
 * NaN or infinite and fold tests such as `v - v == 0`; the library's bit-pattern tests
 * must still reject every such input. NaN and inf are made from their bit patterns (not
 * from NAN, INFINITY or 0/0, which the same assumption lets the compiler fold) and passed
 * through volatile storage.
 */
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "magfit.h"
#include "check.h"

#ifndef __FAST_MATH__
#error "test_fast_math.c must be compiled with -ffast-math"
#endif


/* IEEE-754 special values from their bit patterns. */
#ifdef MAGFIT_USE_DOUBLE
typedef uint64_t real_bits;
static const real_bits BITS_NAN = UINT64_C(0x7ff8000000000000);
static const real_bits BITS_INF = UINT64_C(0x7ff0000000000000);
static const real_bits BITS_NEG_INF = UINT64_C(0xfff0000000000000);
static const real_bits BITS_NAN_PAYLOAD = UINT64_C(0xfff0000000000001); /* negative signalling NaN */
static const double HUGE_SAMPLE = 1e100; /* finite, but u⁴ overflows */
#else
typedef uint32_t real_bits;
static const real_bits BITS_NAN = UINT32_C(0x7fc00000);
static const real_bits BITS_INF = UINT32_C(0x7f800000);
static const real_bits BITS_NEG_INF = UINT32_C(0xff800000);
static const real_bits BITS_NAN_PAYLOAD = UINT32_C(0xff800001); /* negative signalling NaN */
static const double HUGE_SAMPLE = 1e12;  /* finite, but u⁴ overflows */
#endif

static magfit_real from_bits(real_bits bits)
{
    volatile magfit_real out;
    magfit_real tmp;
    memcpy(&tmp, &bits, sizeof tmp);
    out = tmp;
    return out;
}

/* A raw sample on a distorted sphere (golden spiral direction k of n), µT. */
static void raw_sample(int k, int n, magfit_real y[3])
{
    const double z = 1.0 - (2.0 * k + 1.0) / n, r = sqrt(1.0 - z * z), ph = 2.399963229728653 * k;
    const double h[3] = {48.0 * r * cos(ph), 48.0 * r * sin(ph), 48.0 * z};
    y[0] = (magfit_real)(1.10 * h[0] + 0.05 * h[1] + 20.0);
    y[1] = (magfit_real)(0.05 * h[0] + 0.90 * h[1] + 0.02 * h[2] - 10.0);
    y[2] = (magfit_real)(0.02 * h[1] + 1.00 * h[2] + 35.0);
}

static void test_accumulator(void)
{
    const real_bits specials[4] = {BITS_NAN, BITS_INF, BITS_NEG_INF, BITS_NAN_PAYLOAD};
    magfit_settings s = magfit_settings_default;
    magfit_accumulator accum, clean, before;
    magfit_calibration cal, cal_clean;
    magfit_real y[3], batch[9];
    int k, j, i;
    s.field_nominal = (magfit_real)50.0;
    CHECK(magfit_accum_init(&accum, &s) == MAGFIT_OK, "init");
    CHECK(magfit_accum_init(&clean, &s) == MAGFIT_OK, "init clean");
    /* The first sample becomes the reference: a NaN there must not be hidden by u = y − y. */
    for (j = 0; j < 4; j++) {
        for (i = 0; i < 3; i++) {
            raw_sample(0, 200, y);
            y[i] = from_bits(specials[j]);
            CHECK(magfit_accum_update(&accum, y) == MAGFIT_ERR_NOT_FINITE,
                  "first sample, special %d in coordinate %d accepted", j, i);
            CHECK(accum.count == 0u, "first sample: count %u", (unsigned)accum.count);
        }
    }
    for (k = 0; k < 200; k++) {
        raw_sample(k, 200, y);
        CHECK(magfit_accum_update(&accum, y) == MAGFIT_OK, "good sample %d", k);
        CHECK(magfit_accum_update(&clean, y) == MAGFIT_OK, "good sample %d (clean)", k);
        if (k % 10 == 3) {
            /* Every special value in every coordinate, and a finite sample whose monomials
             * overflow: rejected, and the state is bit-for-bit unchanged. */
            for (j = 0; j < 5; j++) {
                for (i = 0; i < 3; i++) {
                    magfit_real bad[3];
                    raw_sample(k, 200, bad);
                    bad[i] = j < 4 ? from_bits(specials[j]) : (magfit_real)HUGE_SAMPLE;
                    memcpy(&before, &accum, sizeof before);
                    CHECK(magfit_accum_update(&accum, bad) == MAGFIT_ERR_NOT_FINITE,
                          "sample %d, special %d in coordinate %d accepted", k, j, i);
                    CHECK(memcmp(&before, &accum, sizeof before) == 0,
                          "sample %d, special %d: state changed", k, j);
                }
            }
        }
    }
    CHECK(memcmp(&accum, &clean, sizeof accum) == 0, "rejected samples left no trace");
    CHECK(accum.count == 200u, "count %u", (unsigned)accum.count);
    CHECK(magfit_solve(&accum, MAGFIT_QUADRIC, &cal) == MAGFIT_OK, "solve");
    CHECK(magfit_solve(&clean, MAGFIT_QUADRIC, &cal_clean) == MAGFIT_OK, "solve clean");
    CHECK(memcmp(&cal, &cal_clean, sizeof cal) == 0, "same calibration as without the bad samples");

    /* Batch entry point: stops at the bad sample, keeps the ones before it. */
    for (k = 0; k < 3; k++) {
        raw_sample(k, 7, batch + 3 * k);
    }
    batch[4] = from_bits(BITS_NAN);
    CHECK(magfit_accum_update_n(&accum, batch, 3) == MAGFIT_ERR_NOT_FINITE, "update_n NaN");
    CHECK(accum.count == 201u, "update_n kept the sample before the NaN (count %u)", (unsigned)accum.count);

    /* Re-centring on a non-finite point. */
    y[0] = y[1] = y[2] = (magfit_real)1.0;
    y[2] = from_bits(BITS_INF);
    CHECK(magfit_accum_recentre(&accum, y) == MAGFIT_ERR_NOT_FINITE, "recentre inf");

    /* A corrupted state (or sums that overflowed) is refused by the solver, cal unchanged. */
    memcpy(&before, &clean, sizeof before);
    memcpy(&cal, &cal_clean, sizeof cal);
    clean.moment[magfit_moment_index(2, 1, 1)] = from_bits(BITS_INF);
    CHECK(magfit_solve(&clean, MAGFIT_LI_GRIFFITHS, &cal) == MAGFIT_ERR_NOT_FINITE, "solve inf moment");
    clean.moment[magfit_moment_index(0, 0, 4)] = from_bits(BITS_NAN);
    CHECK(magfit_solve(&clean, MAGFIT_SPHERE, &cal) == MAGFIT_ERR_NOT_FINITE, "solve NaN moment");
    CHECK(memcmp(&cal, &cal_clean, sizeof cal) == 0, "calibration unchanged after a refused solve");
}

static void test_settings(void)
{
    const real_bits specials[3] = {BITS_NAN, BITS_INF, BITS_NEG_INF};
    magfit_accumulator accum;
    magfit_gate gate;
    int j;
    for (j = 0; j < 3; j++) {
        const magfit_real v = from_bits(specials[j]);
        magfit_settings s = magfit_settings_default;
        magfit_gate_settings gs = magfit_gate_settings_default;
        s.field_nominal = v;
        CHECK(magfit_accum_init(&accum, &s) == MAGFIT_ERR_ARGUMENT, "field_nominal special %d", j);
        s = magfit_settings_default;
        s.field_strength = v;
        CHECK(magfit_accum_init(&accum, &s) == MAGFIT_ERR_ARGUMENT, "field_strength special %d", j);
        s = magfit_settings_default;
        s.forgetting = v;
        CHECK(magfit_accum_init(&accum, &s) == MAGFIT_ERR_ARGUMENT, "forgetting special %d", j);
        gs.field_nominal = v;
        CHECK(magfit_gate_init(&gate, &gs) == MAGFIT_ERR_ARGUMENT, "gate field_nominal special %d", j);
        gs = magfit_gate_settings_default;
        gs.min_step = v;
        CHECK(magfit_gate_init(&gate, &gs) == MAGFIT_ERR_ARGUMENT, "gate min_step special %d", j);
    }
}

static void test_gate_apply_heading(void)
{
    const real_bits specials[3] = {BITS_NAN, BITS_INF, BITS_NEG_INF};
    magfit_gate gate;
    magfit_calibration cal;
    magfit_real y[3], m[3], psi = (magfit_real)0.25;
    int j, i, ok;
    memset(&cal, 0, sizeof cal);
    cal.matrix[0] = cal.matrix[4] = cal.matrix[8] = (magfit_real)1.0;
    CHECK(magfit_gate_init(&gate, NULL) == MAGFIT_OK, "gate init");
    for (j = 0; j < 3; j++) {
        const magfit_real v = from_bits(specials[j]);
        for (i = 0; i < 3; i++) {
            magfit_real a[3] = {0, 0, (magfit_real)9.81}, mm[3] = {20, 0, -40}, f[3] = {1, 0, 0};
            y[0] = y[1] = y[2] = (magfit_real)0.5;
            y[i] = v;
            ok = 7;
            CHECK(magfit_gate_check(&gate, y, &ok) == MAGFIT_ERR_NOT_FINITE && ok == 7,
                  "gate check special %d/%d", j, i);
            CHECK(magfit_gate_set_centre(&gate, y) == MAGFIT_ERR_NOT_FINITE, "gate centre %d/%d", j, i);
            CHECK(magfit_gate_bin(y) == -1, "gate bin special %d/%d", j, i);
            CHECK(magfit_apply(&cal, y, m) == MAGFIT_ERR_NOT_FINITE, "apply special %d/%d", j, i);
            a[i] = v;
            CHECK(magfit_heading(a, mm, f, &psi) == MAGFIT_ERR_NOT_FINITE, "heading accel %d/%d", j, i);
            a[i] = i == 2 ? (magfit_real)9.81 : (magfit_real)0.0;
            mm[i] = v;
            CHECK(magfit_heading(a, mm, f, &psi) == MAGFIT_ERR_NOT_FINITE, "heading m %d/%d", j, i);
            mm[i] = i == 0 ? (magfit_real)20.0 : (i == 1 ? (magfit_real)0.0 : (magfit_real)-40.0);
            f[i] = v;
            CHECK(magfit_heading(a, mm, f, &psi) == MAGFIT_ERR_NOT_FINITE, "heading forward %d/%d", j, i);
        }
    }
    CHECK(psi == (magfit_real)0.25, "heading left unchanged");
}

int main(void)
{
    test_accumulator();
    test_settings();
    test_gate_apply_heading();
    return check_report("fast-math, ");
}
