/* The invariants every C-API fuzzer of the generated panda_sphere_k5 solver checks, shared by
 * tests/c/api_fuzz.c (xorshift call sequences) and tests/c/api_libfuzzer.c (libFuzzer byte
 * streams): return codes the header documents, every output finite after a usable solve status
 * (converged, max_iter, time_budget; constraint values may be +inf for an obstacle placed at
 * 1e300, never NaN). A violation prints the call number and aborts, so that libFuzzer saves the
 * input and ASan prints the stack. Include in exactly one file. */
#ifndef CSQP_TEST_API_INVARIANTS_H
#define CSQP_TEST_API_INVARIANTS_H
#include <math.h>
#include <stdio.h>
#include <stdlib.h>

#include "panda_sphere_k5.h"

#define P(name) panda_sphere_k5_##name
#define N PANDA_SPHERE_K5_N
#define NX PANDA_SPHERE_K5_NX
#define NU PANDA_SPHERE_K5_NU
#define NP PANDA_SPHERE_K5_NP
#define NG PANDA_SPHERE_K5_NG
#define ND PANDA_SPHERE_K5_N_DUALS
#define NO PANDA_SPHERE_K5_N_OBSTACLES

static long call; /* calls so far (of the process for api_fuzz, of the input for libFuzzer) */
static int last_status = -100; /* of the last solve, -100 before any */

static void fail(const char *what, int code)
{
    printf("FAIL at call %ld: %s (code %d)\n", call, what, code);
    fflush(stdout);
    abort();
}

/* 0 or a documented error */
static void check_code(int code, const char *what)
{
    if (code > 0 || code < PANDA_SPHERE_K5_ERR_NUMERICAL)
        fail(what, code);
}

static void check_finite(const double *x, int n, const char *what)
{
    int i;
    for (i = 0; i < n; ++i)
        if (!isfinite(x[i]))
            fail(what, i);
}

static void check_not_nan(const double *x, int n, const char *what)
{
    int i;
    for (i = 0; i < n; ++i)
        if (isnan(x[i]))
            fail(what, i);
}

static int usable(int status) { return status >= 0 && status <= PANDA_SPHERE_K5_TIME_BUDGET; }

/* a solve's return: a status or a documented error; after a usable status every output finite */
static void after_solve(P(solver) * s, int status, const char *what)
{
    static double xs[(N + 1) * NX], us[N * NU], duals[ND], g[N * NG], u0[NU];
    P(stats) stats;
    if (status < PANDA_SPHERE_K5_ERR_NUMERICAL || status > PANDA_SPHERE_K5_EVAL_FAILED)
        fail(what, status);
    last_status = status;
    if (status < 0)
        return;
    if (P(get_status)(s) != status)
        fail("get_status differs from the solve's return", P(get_status)(s));
    if (P(get_stats)(s, &stats) != 0)
        fail("get_stats after a solve", -1);
    if (usable(status)) {
        if (P(get_xs)(s, xs) || P(get_us)(s, us) || P(get_duals)(s, duals) || P(get_constraints)(s, g) || P(get_u0)(s, u0))
            fail("getters after a usable solve", status);
        check_finite(xs, (N + 1) * NX, "xs after a usable solve");
        check_finite(us, N * NU, "us after a usable solve");
        check_finite(u0, NU, "u0 after a usable solve");
        check_finite(duals, ND, "duals after a usable solve");
        /* documented: a budget spent before the first step (inside the linearisation) leaves the
         * warm start with its rows, cost and violation unknown (NaN) */
        if (status == PANDA_SPHERE_K5_TIME_BUDGET && stats.iterations == 0)
            return;
        check_not_nan(g, N * NG, "constraints after a usable solve");
        if (!isfinite(stats.cost) || !isfinite(stats.max_violation))
            fail("stats after a usable solve", status);
    }
}

/* the feedback gain: a documented code, finite after a usable solve */
static void check_gain(P(solver) * s)
{
    static double gain[NU * NX];
    int code = P(get_feedback_gain)(s, gain);
    check_code(code, "get_feedback_gain");
    if (code == 0 && usable(last_status))
        check_finite(gain, NU * NX, "feedback gain after a usable solve");
}

#endif
