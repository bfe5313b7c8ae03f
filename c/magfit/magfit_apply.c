/**
 * @file magfit_apply.c
 * @brief m = W (y − o).
 */
#include "magfit_apply.h"

#include <stddef.h>

#include "magfit_internal.h"

magfit_status magfit_apply(const magfit_calibration *cal, const magfit_real y[3], magfit_real m[3])
{
    magfit_real d[3];
    int i;
    if (cal == NULL || y == NULL || m == NULL) {
        return MAGFIT_ERR_ARGUMENT;
    }
    if (!magfit_all_finite(y, 3)) {
        return MAGFIT_ERR_NOT_FINITE;
    }
    for (i = 0; i < 3; i++) {
        d[i] = y[i] - cal->offset[i];
    }
    for (i = 0; i < 3; i++) {
        m[i] = cal->matrix[3 * i] * d[0] + cal->matrix[3 * i + 1] * d[1] + cal->matrix[3 * i + 2] * d[2];
    }
    return MAGFIT_OK;
}
