/* Stand-alone driver for memory checks: reads a QP written by
 * ocp_qp_py.write_problem(), solves it cold and then warm-started, and
 * reports the number of heap allocations made inside csqp_qp_solve.
 * Link with -Wl,--wrap=malloc,--wrap=calloc,--wrap=realloc.
 * Usage: qp_selftest problem.bin [repeats] */
#include "ocp_qp.h"

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static long n_alloc;
void *__real_malloc(size_t n);
void *__real_calloc(size_t n, size_t s);
void *__real_realloc(void *p, size_t n);
void *__wrap_malloc(size_t n) { ++n_alloc; return __real_malloc(n); }
void *__wrap_calloc(size_t n, size_t s) { ++n_alloc; return __real_calloc(n, s); }
void *__wrap_realloc(void *p, size_t n) { ++n_alloc; return __real_realloc(p, n); }

static double *read_doubles(FILE *f, size_t n)
{
    double *v = __real_malloc((n ? n : 1) * sizeof(double));
    if (!v || fread(v, sizeof(double), n, f) != n) {
        fprintf(stderr, "short read\n");
        exit(2);
    }
    return v;
}

int main(int argc, char **argv)
{
    FILE *f;
    int head[5], *ng, t, k, repeats, status = 0;
    size_t ngt = 0, N, nx, nu;
    csqp_qp_dims dims;
    csqp_qp_data data;
    csqp_qp_sol sol;
    csqp_qp_stats stats;
    csqp_qp_ws *ws;
    long before;

    if (argc < 2 || !(f = fopen(argv[1], "rb"))) {
        fprintf(stderr, "usage: %s problem.bin [repeats]\n", argv[0]);
        return 2;
    }
    repeats = argc > 2 ? atoi(argv[2]) : 1;
    if (fread(head, sizeof(int), 5, f) != 5 || head[0] != 0x5153 || head[1] < 1) {
        fprintf(stderr, "bad header\n");
        return 2;
    }
    N = (size_t)head[1], nx = (size_t)head[2], nu = (size_t)head[3];
    ng = __real_malloc((N + 1) * sizeof(int));
    if (fread(ng, sizeof(int), N + 1, f) != N + 1)
        return 2;
    for (t = 0; t <= (int)N; ++t)
        ngt += (size_t)ng[t];
    dims.N = (int)N, dims.nx = (int)nx, dims.nu = (int)nu, dims.ng = ng, dims.flags = head[4];

    memset(&data, 0, sizeof(data));
    data.A = read_doubles(f, N * nx * nx);
    data.B = read_doubles(f, N * nx * nu);
    data.b = read_doubles(f, N * nx);
    data.Q = read_doubles(f, (N + 1) * nx * nx);
    data.S = read_doubles(f, N * nu * nx);
    data.R = read_doubles(f, N * nu * nu);
    data.q = read_doubles(f, (N + 1) * nx);
    data.r = read_doubles(f, N * nu);
    data.C = read_doubles(f, ngt * nx);
    data.lg = read_doubles(f, ngt);
    if (dims.flags & CSQP_QP_UG)
        data.ug = read_doubles(f, ngt);
    if (dims.flags & CSQP_QP_ELASTIC)
        data.w = read_doubles(f, ngt);
    if (dims.flags & CSQP_QP_BOXU) {
        data.lbu = read_doubles(f, N * nu);
        data.ubu = read_doubles(f, N * nu);
    }
    if (dims.flags & CSQP_QP_BOXX) {
        data.lbx = read_doubles(f, (N + 1) * nx);
        data.ubx = read_doubles(f, (N + 1) * nx);
    }
    fclose(f);

    before = n_alloc;
    ws = csqp_qp_create(&dims);
    if (!ws) {
        fprintf(stderr, "create failed\n");
        return 2;
    }
    printf("mallocs_in_create=%ld\n", n_alloc - before);
    memset(&sol, 0, sizeof(sol));
    sol.u = __real_calloc(N * nu, sizeof(double));
    sol.x = __real_calloc((N + 1) * nx, sizeof(double));
    sol.pi = __real_calloc(N * nx, sizeof(double));
    sol.s = __real_calloc(ngt + 1, sizeof(double));
    sol.lam_lg = __real_calloc(ngt + 1, sizeof(double));
    sol.lam_ug = __real_calloc(ngt + 1, sizeof(double));
    sol.lam_s = __real_calloc(ngt + 1, sizeof(double));
    sol.lam_lbu = __real_calloc(N * nu, sizeof(double));
    sol.lam_ubu = __real_calloc(N * nu, sizeof(double));
    sol.lam_lbx = __real_calloc((N + 1) * nx, sizeof(double));
    sol.lam_ubx = __real_calloc((N + 1) * nx, sizeof(double));
    memset(&stats, 0, sizeof(stats));

    before = n_alloc;
    for (k = 0; k < repeats; ++k) {
        status = csqp_qp_solve(ws, &data, NULL, NULL, &sol, &stats);
        printf("cold status=%d iter=%d obj=%.12g\n", status, stats.iter, stats.obj);
        /* warm start from the previous solution (sol is read, then overwritten) */
        status = csqp_qp_solve(ws, &data, NULL, &sol, &sol, &stats);
        printf("warm status=%d iter=%d obj=%.12g\n", status, stats.iter, stats.obj);
    }
    printf("mallocs_in_solve=%ld\n", n_alloc - before);
    csqp_qp_free(ws);
    {
        const double *in[] = {data.A, data.B, data.b, data.Q, data.S, data.R, data.q, data.r,
                              data.C, data.lg, data.ug, data.w, data.lbu, data.ubu, data.lbx, data.ubx};
        double *out[] = {sol.u, sol.x, sol.pi, sol.s, sol.lam_lg, sol.lam_ug, sol.lam_s,
                         sol.lam_lbu, sol.lam_ubu, sol.lam_lbx, sol.lam_ubx};
        for (k = 0; k < (int)(sizeof(in) / sizeof(in[0])); ++k)
            free((void *)(size_t)in[k]); /* the driver owns the data arrays */
        for (k = 0; k < (int)(sizeof(out) / sizeof(out[0])); ++k)
            free(out[k]);
        free(ng);
    }
    return status < 0 ? 1 : 0;
}
