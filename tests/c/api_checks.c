/* C-API checks of the generated panda_sphere_k5 solver, built by tests/test_generated.py:
 * error codes on bad input, and no heap allocation inside solve (malloc, calloc and realloc
 * are wrapped with -Wl,--wrap and counted). Prints one "ok"/"FAIL" line per check and exits 1
 * on any failure. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>

#include "panda_sphere_k5.h"

#include "malloc_count.h"

static int failures;

static void check(int ok, const char *what)
{
    printf("%s %s\n", ok ? "ok" : "FAIL", what);
    failures += !ok;
}

/* create_in on the caller's memory: bad buffers refused, then no allocation from create_in to
 * free, and the same solution as create's solver (same arithmetic, same memory layout). */
static void caller_owned_memory(void)
{
    const size_t size = panda_sphere_k5_memsize();
    char *raw = malloc(size + 128), *memory = raw + (64 - ((size_t)raw & 63));
    double x0[PANDA_SPHERE_K5_NX] = {0}, u_own[PANDA_SPHERE_K5_NU], u_heap[PANDA_SPHERE_K5_NU];
    panda_sphere_k5_solver *own, *heap = panda_sphere_k5_create();
    long before;
    int i, same = 1;
    check(size > 0, "memsize");
    check(panda_sphere_k5_create_in(memory + 8, size) == NULL, "create_in refuses misaligned memory");
    check(panda_sphere_k5_create_in(memory, size - 1) == NULL, "create_in refuses too little memory");
    check(panda_sphere_k5_create_in(NULL, size) == NULL, "create_in refuses NULL");
    x0[1] = -0.6, x0[3] = -2.2, x0[5] = 1.6, x0[6] = 0.785;
    before = allocations;
    own = panda_sphere_k5_create_in(memory, size);
    check(own != NULL, "create_in");
    panda_sphere_k5_set_x0(own, x0);
    check(panda_sphere_k5_solve(own, 50, INFINITY) == PANDA_SPHERE_K5_CONVERGED, "create_in's solver converges");
    panda_sphere_k5_get_u0(own, u_own);
    panda_sphere_k5_free(own);
    check(allocations == before, "no heap allocation from create_in to free");
    panda_sphere_k5_set_x0(heap, x0);
    panda_sphere_k5_solve(heap, 50, INFINITY);
    panda_sphere_k5_get_u0(heap, u_heap);
    for (i = 0; i < PANDA_SPHERE_K5_NU; ++i)
        same &= u_own[i] == u_heap[i];
    check(same, "create_in's solution equals create's");
    panda_sphere_k5_free(heap);
    free(raw);
}

int main(void)
{
    panda_sphere_k5_solver *s = panda_sphere_k5_create();
    double x0[PANDA_SPHERE_K5_NX] = {0}, bad[PANDA_SPHERE_K5_NX] = {0}, p[PANDA_SPHERE_K5_NP];
    double xs[(PANDA_SPHERE_K5_N + 1) * PANDA_SPHERE_K5_NX], us[PANDA_SPHERE_K5_N * PANDA_SPHERE_K5_NU];
    panda_sphere_k5_stats stats;
    long before;
    int status, i;
    if (!s)
        return 1;
    check(panda_sphere_k5_solve(s, 10, INFINITY) == PANDA_SPHERE_K5_ERR_NO_X0, "solve before set_x0");
    check(panda_sphere_k5_set_x0(NULL, x0) == PANDA_SPHERE_K5_ERR_NULL, "NULL solver");
    check(panda_sphere_k5_set_x0(s, NULL) == PANDA_SPHERE_K5_ERR_NULL, "NULL x0");
    bad[3] = NAN;
    check(panda_sphere_k5_set_x0(s, bad) == PANDA_SPHERE_K5_ERR_NONFINITE, "NaN x0");
    bad[3] = INFINITY;
    check(panda_sphere_k5_set_x0(s, bad) == PANDA_SPHERE_K5_ERR_NONFINITE, "inf x0");
    check(panda_sphere_k5_set_eps(s, NAN) == PANDA_SPHERE_K5_ERR_NONFINITE, "NaN eps");
    check(panda_sphere_k5_set_obstacle_pose(s, PANDA_SPHERE_K5_N_OBSTACLES, p) == PANDA_SPHERE_K5_ERR_ARGUMENT,
          "obstacle index out of range");
    check(panda_sphere_k5_get_stats(s, NULL) == PANDA_SPHERE_K5_ERR_NULL, "NULL stats");
    check(panda_sphere_k5_solve(NULL, 10, 1.0) == PANDA_SPHERE_K5_ERR_NULL, "solve NULL");
    check(panda_sphere_k5_prepare(NULL) == PANDA_SPHERE_K5_ERR_NULL, "prepare NULL");
    check(panda_sphere_k5_prepare(s) == PANDA_SPHERE_K5_ERR_NO_X0, "prepare without x0 or warm start");

    panda_sphere_k5_get_params(s, p);
    for (i = 0; i < 7; ++i) /* a bent, reachable configuration at rest */
        x0[i] = (double[]){0.0, -0.4, 0.0, -2.0, 0.0, 1.6, 0.8}[i];
    check(panda_sphere_k5_set_x0(s, x0) == 0, "set_x0");
    check(panda_sphere_k5_solve(s, 10, 0.0) == PANDA_SPHERE_K5_ERR_ARGUMENT, "zero time budget");
    check(panda_sphere_k5_solve(s, 10, -1.0) == PANDA_SPHERE_K5_ERR_ARGUMENT, "negative time budget");
    check(panda_sphere_k5_solve(s, 10, NAN) == PANDA_SPHERE_K5_ERR_NONFINITE, "NaN time budget");
    check(panda_sphere_k5_solve(s, -1, 1.0) == PANDA_SPHERE_K5_ERR_ARGUMENT, "negative max_iter");
    check(panda_sphere_k5_solve(s, PANDA_SPHERE_K5_MAX_ITER_CAP + 1, 1.0) == PANDA_SPHERE_K5_ERR_ARGUMENT,
          "max_iter above the cap");

    status = panda_sphere_k5_solve(s, 50, INFINITY); /* first solve: may touch lazily set-up state */
    check(status >= 0, "first solve");
    before = allocations;
    x0[0] += 0.05;
    panda_sphere_k5_set_x0(s, x0);
    panda_sphere_k5_shift_warm_start(s);
    status = panda_sphere_k5_solve(s, 50, INFINITY);
    panda_sphere_k5_reset_warm_start(s);
    status = status < 0 ? status : panda_sphere_k5_solve(s, 50, INFINITY);
    panda_sphere_k5_get_xs(s, xs);
    panda_sphere_k5_get_us(s, us);
    panda_sphere_k5_get_stats(s, &stats);
    check(allocations == before, "no heap allocation in shift/solve/reset/get");
    check(status == PANDA_SPHERE_K5_CONVERGED, "converged");
    printf("allocations during solves: %ld; last solve %d iterations, kkt %.2e\n", allocations - before,
           stats.iterations, stats.kkt);
    check(panda_sphere_k5_set_warm_start(s, xs, us, NULL) == 0, "set_warm_start");
    check(panda_sphere_k5_solve(s, 50, INFINITY) == PANDA_SPHERE_K5_CONVERGED, "warm solve converges");

    /* the quasi-Newton Hessian: its codes, and no allocation in its solves either */
    check(panda_sphere_k5_get_hessian(s) == PANDA_SPHERE_K5_HESSIAN_GAUSS_NEWTON, "Gauss-Newton by default");
    check(panda_sphere_k5_set_hessian(NULL, PANDA_SPHERE_K5_HESSIAN_QUASI_NEWTON) == PANDA_SPHERE_K5_ERR_NULL, "set_hessian NULL");
    check(panda_sphere_k5_get_hessian(NULL) == PANDA_SPHERE_K5_ERR_NULL, "get_hessian NULL");
    check(panda_sphere_k5_set_hessian(s, 2) == PANDA_SPHERE_K5_ERR_ARGUMENT, "unknown Hessian");
    check(panda_sphere_k5_set_hessian(s, -1) == PANDA_SPHERE_K5_ERR_ARGUMENT, "negative Hessian");
    check(panda_sphere_k5_get_hessian(s) == PANDA_SPHERE_K5_HESSIAN_GAUSS_NEWTON, "a refused mode changes nothing");
    check(panda_sphere_k5_set_hessian(s, PANDA_SPHERE_K5_HESSIAN_QUASI_NEWTON) == 0, "set_hessian");
    before = allocations;
    x0[0] -= 0.05;
    panda_sphere_k5_set_x0(s, x0);
    panda_sphere_k5_reset_warm_start(s); /* cold: 63 iterations (15 without the Jacobian gate) */
    status = panda_sphere_k5_solve(s, 100, INFINITY);
    panda_sphere_k5_get_stats(s, &stats);
    check(allocations == before, "no heap allocation in a quasi-Newton solve");
    check(status == PANDA_SPHERE_K5_CONVERGED && stats.iterations >= 3, "a quasi-Newton solve converges (using its estimate)");
    panda_sphere_k5_set_hessian(s, PANDA_SPHERE_K5_HESSIAN_GAUSS_NEWTON);

    /* preparation phase: used by the next solve only while warm start and parameters hold */
    before = allocations;
    panda_sphere_k5_shift_warm_start(s);
    check(panda_sphere_k5_prepare(s) == 0, "prepare");
    x0[1] += 0.01; /* a new measurement does not discard it */
    panda_sphere_k5_set_x0(s, x0);
    status = panda_sphere_k5_solve_rti(s, INFINITY);
    panda_sphere_k5_get_stats(s, &stats);
    check(status >= 0 && stats.t_prepare > 0, "the next solve uses the preparation");
    check(allocations == before, "no heap allocation in prepare/solve");
    panda_sphere_k5_shift_warm_start(s);
    panda_sphere_k5_prepare(s);
    panda_sphere_k5_set_eps(s, p[PANDA_SPHERE_K5_P_EPS]);
    status = panda_sphere_k5_solve_rti(s, INFINITY);
    panda_sphere_k5_get_stats(s, &stats);
    check(status >= 0 && stats.t_prepare == 0, "a parameter change discards the preparation");
    status = panda_sphere_k5_solve_rti(s, INFINITY);
    panda_sphere_k5_get_stats(s, &stats);
    check(status >= 0 && stats.t_prepare == 0, "a preparation serves one solve");
    us[4] = NAN;
    check(panda_sphere_k5_set_warm_start(s, xs, us, NULL) == PANDA_SPHERE_K5_ERR_NONFINITE, "NaN warm start");
    panda_sphere_k5_free(s);
    panda_sphere_k5_free(NULL);
    caller_owned_memory();
    return failures ? 1 : 0;
}
