/* Timing loop for scripts/bench_qp.py: solves the same QP nrep times from C
 * and records the wall time of every solve, so Python call overhead is not
 * measured. */
#define _POSIX_C_SOURCE 199309L
#include "ocp_qp.h"

#include <time.h>

int csqp_qp_bench(csqp_qp_ws *ws, const csqp_qp_data *data, csqp_qp_sol *sol, int nrep,
                  double *seconds, int *iters)
{
    csqp_qp_stats stats = {0, 0, 0.0, 0.0, 0.0, 0.0, NULL, 0};
    int k, status = 0;
    for (k = 0; k < nrep; ++k) {
        struct timespec a, b;
        clock_gettime(CLOCK_MONOTONIC, &a);
        status = csqp_qp_solve(ws, data, NULL, NULL, sol, &stats);
        clock_gettime(CLOCK_MONOTONIC, &b);
        seconds[k] = (double)(b.tv_sec - a.tv_sec) + 1e-9 * (double)(b.tv_nsec - a.tv_nsec);
        iters[k] = stats.iter;
        if (status < 0)
            return status;
    }
    return status;
}
