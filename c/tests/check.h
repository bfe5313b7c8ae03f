/* The tiny test harness shared by the C tests: CHECK(cond, fmt, ...) counts checks and
 * failures and prints each failure with its place; check_report() prints the summary line
 * and gives the process exit code. Include it in one translation unit per test program. */
#ifndef MAGFIT_TEST_CHECK_H
#define MAGFIT_TEST_CHECK_H

#include <stdio.h>

#include "magfit.h"

static int failures = 0;
static int checks = 0;

#define CHECK(cond, ...)                                                                   \
    do {                                                                                   \
        checks++;                                                                          \
        if (!(cond)) {                                                                     \
            failures++;                                                                    \
            printf("FAIL %s:%d: ", __FILE__, __LINE__);                                    \
            printf(__VA_ARGS__);                                                           \
            printf("\n");                                                                  \
        }                                                                                  \
    } while (0)

/* Print "OK|FAILED: N checks, M failures (<what>, magfit_real = float|double)"; return 0
 * when every check passed, else 1. */
static int check_report(const char *what)
{
    printf("%s: %d checks, %d failures (%smagfit_real = %s)\n", failures ? "FAILED" : "OK",
           checks, failures, what, sizeof(magfit_real) == 4 ? "float" : "double");
    return failures ? 1 : 0;
}

#endif
