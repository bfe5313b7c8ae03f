/**
 * @file magfit_heading.c
 * @brief Eq. (H1) of docs/theory.md §5.1.
 */
#include "magfit_heading.h"

#include <stddef.h>

#include "magfit_internal.h"

static void cross(const magfit_real a[3], const magfit_real b[3], magfit_real out[3])
{
    out[0] = a[1] * b[2] - a[2] * b[1];
    out[1] = a[2] * b[0] - a[0] * b[2];
    out[2] = a[0] * b[1] - a[1] * b[0];
}

static magfit_real dot(const magfit_real a[3], const magfit_real b[3])
{
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
}

magfit_status magfit_heading(const magfit_real accel[3], const magfit_real m[3],
                             const magfit_real forward[3], magfit_real *heading)
{
    magfit_real d[3], e[3], n[3], na, ne, fe, fn, ff;
    int i;
    if (accel == NULL || m == NULL || forward == NULL || heading == NULL) {
        return MAGFIT_ERR_ARGUMENT;
    }
    if (!magfit_all_finite(accel, 3) || !magfit_all_finite(m, 3) || !magfit_all_finite(forward, 3)) {
        return MAGFIT_ERR_NOT_FINITE;
    }
    na = MAGFIT_SQRT(dot(accel, accel));
    if (!(na > MAGFIT_R(0.0))) {
        return MAGFIT_ERR_DEGENERATE;
    }
    for (i = 0; i < 3; i++) {
        d[i] = -accel[i] / na;
    }
    cross(d, m, e);
    ne = MAGFIT_SQRT(dot(e, e));
    if (!(ne > MAGFIT_R(1e-6) * MAGFIT_SQRT(dot(m, m)))) {
        return MAGFIT_ERR_DEGENERATE;
    }
    for (i = 0; i < 3; i++) {
        e[i] /= ne;
    }
    cross(e, d, n);
    fe = dot(forward, e);
    fn = dot(forward, n);
    ff = dot(forward, forward);
    if (!(fe * fe + fn * fn > MAGFIT_R(1e-6) * ff)) {
        return MAGFIT_ERR_DEGENERATE;
    }
    *heading = MAGFIT_ATAN2(fe, fn);
    return MAGFIT_OK;
}
