/* The SQP loop of csqp/solver/sqp.py in C99; see sqp.h. Same iteration, same
 * KKT test and filter; the QP is solved by the stage-wise interior point of
 * ocp_qp.h instead of OSQP, so iterates agree to the QP accuracy. */
/* The clock of budgets and timings (monotonic, seconds): a function of the embedding program
 * named by CSQP_CLOCK_HOOK (`double hook(void)`: an RTOS tick, a simulator's time), else
 * QueryPerformanceCounter on Windows, else POSIX clock_gettime(CLOCK_MONOTONIC). */
#if !defined(CSQP_CLOCK_HOOK) && !defined(_WIN32)
#define _POSIX_C_SOURCE 199309L /* clock_gettime under -std=c99 */
#endif

#include "sqp.h"

#include "dense.h"
#include "ocp_qp.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>
#if defined(CSQP_CLOCK_HOOK)
double CSQP_CLOCK_HOOK(void);
#elif defined(_WIN32)
#include <windows.h>
#else
#include <time.h>
#endif

#define LANE_IN 3        /* run_qp and run_merit: (x, u, p) */
#define LANE_OUT 11       /* run_qp: f, A, B, Q, S, R, q, r, g, C, cost */
#define LANE_OUT_MERIT 3  /* run_merit: f, cost, g */
#define TERM_IN 2         /* term_qp (one lane): (x, p) */
#define TERM_OUT 5        /* term_qp: Q, q, g, C, cost */
#ifndef CSQP_WARM_STALL
#define CSQP_WARM_STALL 6 /* a warm-started QP's stall exit (csqp_qp_settings.stall_iter): then cold */
#endif
#ifndef CSQP_QN_FROM
/* the first QP of a solve with the quasi-Newton estimate: the first steps of a solve are often
 * long (a new goal), where the curvature a secant sees misleads (measured: from the 3rd QP as
 * good as Gauss-Newton where it converges in a few iterations, 2-3x fewer where it is slow) */
#define CSQP_QN_FROM 3
#endif
#ifndef CSQP_QN_ANGLE
/* a quasi-Newton pair is used when s'y > this |s| |y|: negative curvature (a convex obstacle's
 * side) and pairs nearly orthogonal to their step are skipped, which keeps the estimate positive
 * semidefinite and bounded (Powell's damping instead grew it 5x per iteration on long solves) */
#define CSQP_QN_ANGLE 1e-8
#endif
#ifndef CSQP_SCREEN
#define CSQP_SCREEN 0.05 /* QP row screening (csqp_qp_settings.screen): rows with g > this, in m */
#endif

struct csqp_sqp {
    const csqp_model *m;
    void *owned; /* the block csqp_sqp_create allocated (this struct lives in it), NULL with create_in */
    csqp_sqp_options opt;
    int have_x0, have_guess, status, n_duals;
    csqp_sqp_stats stats;
    /* csqp_sqp_prepare has evaluated nodes 1..N at the current warm start and parameters (their
     * cost sum, and how long that took); any change of either clears the flag */
    int prepared;
    double prepared_cost, t_prepare;
    /* the running solve's deadline on the monotonic clock (INFINITY: none, as in prepare), and
     * whether the linearisation stopped at it between lane batches (its NaN is not a failure) */
    double deadline;
    int out_of_time;

    double *p; /* (N+1) x np: node t's parameters at p + t * np */
    double *x0;
    double *X, *U, *duals; /* iterate ((N+1) x nx, N x nu) and its multipliers */
    double *Xt, *Ut, *duals_qp; /* line-search trial, multipliers of the last QP */

    /* QP data at the current iterate (layout of ocp_qp.h) */
    double *A, *B, *b, *Q, *S, *R, *q, *r, *C, *lg, *w;
    double *lbu, *ubu, *lbx, *ubx;
    double *g;               /* N x ng: g at nodes 1..N */
    double *gt;              /* N x ng: g at the line-search trial point */
    /* the rows of C that can bind at the current linearisation (all but the Jacobian gate's far
     * pairs), ascending flat indices, node t's at live[live_off[t]] .. (live_off: N + 2); far,
     * near: per pair scratch (model gate_pairs each: a flag per pair, the near pairs' list) */
    int *live, *live_off, *far, *near, n_live;
    double *scratch;         /* node 0's g / C (not constraints), the KKT gradients, or K */
    csqp_qp_dims dims, dims_elastic;
    csqp_qp_ws *qp, *qp_elastic;
    int last_qp; /* -1 before any QP, else whether the last QP was the elastic one */
    int qp_guess; /* s->sol holds hard-QP multipliers to warm-start the next hard QP */
    csqp_qp_sol sol;

    /* CasADi work memory of the scalar calls (terminal node, gravity), sized for the largest */
    const double **arg;
    double **res;
    int *iw;
    double *wk;

    /* lane batches (csqp_lanes_fn): nodes per call of the QP / merit function, the per-lane
     * pointer tables, each lane's f and cost, and the sink for the outputs of the padding lanes
     * that fill the last batch (they repeat the last node's inputs) */
    int lanes_qp, lanes_merit;
    const double *lane_arg[CSQP_MAX_LANES * LANE_IN];
    double *lane_res[CSQP_MAX_LANES * LANE_OUT];
    double *lane_f, lane_cost[CSQP_MAX_LANES], *sink;

    double *filter_cost, *filter_h;
    int n_filter;

    /* CSQP_HESSIAN_QUASI_NEWTON: per stage t = 0..N a dense (nx+nu)^2 estimate qn_B of the
     * curvature the Gauss-Newton blocks leave out, in the order (x_t, u_t); the previous
     * linearisation's point and first derivatives (qn_have: stored in this solve); the QP's
     * blocks with the estimate added (qn_applied: qp_data passes these) */
    int hessian, qn_have, qn_applied;
    double *qn_B, *qn_X, *qn_U, *qn_q, *qn_r, *qn_A, *qn_Bu, *qn_C, *Qc, *Sc, *Rc;
};

/* ------------------------------------------------------------------ helpers */

static double now(void)
{
#if defined(CSQP_CLOCK_HOOK)
    return CSQP_CLOCK_HOOK();
#elif defined(_WIN32)
    LARGE_INTEGER frequency, count;
    QueryPerformanceFrequency(&frequency);
    QueryPerformanceCounter(&count);
    return (double)count.QuadPart / (double)frequency.QuadPart;
#else
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
#endif
}

static int finite_vec(const double *v, int n)
{
    int i;
    for (i = 0; i < n; ++i)
        if (!isfinite(v[i]))
            return 0;
    return 1;
}

static double norm_inf(const double *v, int n)
{
    double r = 0;
    int i;
    for (i = 0; i < n; ++i)
        r = fabs(v[i]) > r ? fabs(v[i]) : r;
    return r;
}

static int call(csqp_sqp *s, const csqp_fn *f)
{
    return f->eval(s->arg, s->res, s->iw, s->wk, 0) ? CSQP_ERR_EVAL : 0;
}

/* Counts a failed node-function call at `node` in the solve's stats (a coal query without an
 * answer: the caller rejects the trial point or stops at the iterate). */
static void eval_failed(csqp_sqp *s, int node)
{
    ++s->stats.eval_failures;
    s->stats.failed_node = node;
}

/* Offsets of the blocks of the duals vector: pi | lam | nu_u | nu_x. */
static int off_lam(const csqp_model *m) { return m->N * m->nx; }
static int off_nu_u(const csqp_model *m) { return off_lam(m) + m->N * m->ng; }
static int off_nu_x(const csqp_model *m) { return off_nu_u(m) + (m->u_lb ? m->N * m->nu : 0); }

/* ------------------------------------------------------------------ create / free */

/* One block of memory holds the solver: the struct, every array and both QP workspaces, carved
 * in this order by layout() (or only measured, s == NULL), so that create_in can run on memory
 * the caller owns and memsize can say how much without allocating. */
#define CSQP_ALIGN 64 /* bytes: a cache line, and any SIMD width */

static size_t aligned(size_t n) { return (n + CSQP_ALIGN - 1) & ~(size_t)(CSQP_ALIGN - 1); }

/* The next `count` elements of `size` bytes at *off (at least one element: no zero-size parts). */
static void *take(char *mem, size_t *off, size_t count, size_t size)
{
    void *p = mem ? mem + *off : NULL;
    *off += aligned((count ? count : 1) * size);
    return p;
}

static int model_valid(const csqp_model *m)
{
    int t, lq, lm;
    if (!m || m->N < 1 || m->nx < 1 || m->nu < 1 || m->ng < 0 || !m->node_rows || m->node_rows[0] != 0)
        return 0;
    if (m->gate_pairs < 0 || m->gate_rows < 0 || m->gate_rows > m->ng || (m->gate_pairs && m->gate_rows % m->gate_pairs))
        return 0;
    for (t = 1; t <= m->N; ++t)
        if (m->node_rows[t] != m->ng)
            return 0;
    lq = m->run_qp_lanes.width(), lm = m->run_merit_lanes.width();
    return lq >= 1 && lq <= CSQP_MAX_LANES && lm >= 1 && lm <= CSQP_MAX_LANES && m->term_qp.width() == 1;
}

static size_t layout(const csqp_model *m, csqp_sqp *s, char *mem)
{
    const int N = m->N, nx = m->nx, nu = m->nu, ng = m->ng, ngt = N * ng;
    const csqp_fn *fns[2];
    int sz_arg = 0, sz_res = 0, sz_iw = 0, sz_w = 0, i, n_duals;
    size_t off = aligned(sizeof(csqp_sqp)), node_scratch, qp_size, elastic_size = 0;
    csqp_qp_dims dims, dims_elastic;
#define TAKE(field, count, type)                                                      \
    do {                                                                              \
        void *p_ = take(mem, &off, (size_t)(count), sizeof(type));                    \
        if (s)                                                                        \
            s->field = p_;                                                            \
    } while (0)
    /* CasADi work memory of the scalar calls (the lane functions carry their own) */
    fns[0] = &m->term_merit, fns[1] = &m->gravity;
    for (i = 0; i < 2; ++i) {
        int a, r, iw, w;
        fns[i]->work(&a, &r, &iw, &w);
        sz_arg = a > sz_arg ? a : sz_arg, sz_res = r > sz_res ? r : sz_res;
        sz_iw = iw > sz_iw ? iw : sz_iw, sz_w = w > sz_w ? w : sz_w;
    }
    TAKE(arg, sz_arg + 1, double *);
    TAKE(res, sz_res + 1, double *);
    TAKE(iw, sz_iw + 1, int);
    TAKE(wk, sz_w, double);
    TAKE(lane_f, CSQP_MAX_LANES * nx, double);
    TAKE(sink, nx * (nx > ng ? nx : ng), double); /* the largest output, A or C (nu <= nx) */
    n_duals = off_nu_x(m) + (m->x_lb ? N * nx : 0);
    TAKE(p, (N + 1) * m->np, double);
    TAKE(x0, nx, double);
    TAKE(X, (N + 1) * nx, double);
    TAKE(U, N * nu, double);
    TAKE(Xt, (N + 1) * nx, double);
    TAKE(Ut, N * nu, double);
    TAKE(duals, n_duals, double);
    TAKE(duals_qp, n_duals, double);
    TAKE(A, N * nx * nx, double);
    TAKE(B, N * nx * nu, double);
    TAKE(b, N * nx, double);
    TAKE(Q, (N + 1) * nx * nx, double);
    TAKE(S, N * nu * nx, double);
    TAKE(R, N * nu * nu, double);
    TAKE(q, (N + 1) * nx, double);
    TAKE(r, N * nu, double);
    TAKE(C, ngt * nx, double);
    TAKE(lg, ngt, double);
    TAKE(w, ngt, double);
    TAKE(g, ngt, double);
    TAKE(gt, ngt, double);
    TAKE(live, ngt, int);
    TAKE(live_off, N + 2, int);
    TAKE(far, m->gate_pairs, int);
    TAKE(near, m->gate_pairs, int);
    node_scratch = (size_t)ng + (size_t)ng * nx + nu + nx; /* node 0's g and C, and the KKT's */
    if (node_scratch < (size_t)nu * nx) /* or K */
        node_scratch = (size_t)nu * nx;
    if (node_scratch < 4 * (size_t)(nx + nu)) /* or the quasi-Newton update's vectors */
        node_scratch = 4 * (size_t)(nx + nu);
    TAKE(scratch, node_scratch, double);
    TAKE(qn_B, (N + 1) * (nx + nu) * (nx + nu), double);
    TAKE(qn_X, (N + 1) * nx, double);
    TAKE(qn_U, N * nu, double);
    TAKE(qn_q, (N + 1) * nx, double);
    TAKE(qn_r, N * nu, double);
    TAKE(qn_A, N * nx * nx, double);
    TAKE(qn_Bu, N * nx * nu, double);
    TAKE(qn_C, ngt * nx, double);
    TAKE(Qc, (N + 1) * nx * nx, double);
    TAKE(Sc, N * nu * nx, double);
    TAKE(Rc, N * nu * nu, double);
    TAKE(filter_cost, CSQP_MAX_ITER_CAP + 2, double);
    TAKE(filter_h, CSQP_MAX_ITER_CAP + 2, double);
    TAKE(sol.u, N * nu, double);
    TAKE(sol.x, (N + 1) * nx, double);
    TAKE(sol.pi, N * nx, double);
    TAKE(sol.s, ngt, double);
    TAKE(sol.lam_lg, ngt, double);
    TAKE(sol.lam_s, ngt, double);
    if (m->u_lb) {
        TAKE(lbu, N * nu, double);
        TAKE(ubu, N * nu, double);
        TAKE(sol.lam_lbu, N * nu, double);
        TAKE(sol.lam_ubu, N * nu, double);
    }
    if (m->x_lb) {
        TAKE(lbx, (N + 1) * nx, double);
        TAKE(ubx, (N + 1) * nx, double);
        TAKE(sol.lam_lbx, (N + 1) * nx, double);
        TAKE(sol.lam_ubx, (N + 1) * nx, double);
    }
#undef TAKE
    dims.N = N, dims.nx = nx, dims.nu = nu, dims.ng = m->node_rows;
    dims.flags = (m->u_lb ? CSQP_QP_BOXU : 0) | (m->x_lb ? CSQP_QP_BOXX : 0);
    dims_elastic = dims;
    dims_elastic.flags |= CSQP_QP_ELASTIC;
    qp_size = csqp_qp_workspace_size(&dims);
    if (ng)
        elastic_size = csqp_qp_workspace_size(&dims_elastic);
    if (s) {
        s->n_duals = n_duals;
        s->dims = dims, s->dims_elastic = dims_elastic;
        s->qp = csqp_qp_init(take(mem, &off, qp_size, 1), qp_size, &s->dims);
        s->qp_elastic = ng ? csqp_qp_init(take(mem, &off, elastic_size, 1), elastic_size, &s->dims_elastic) : NULL;
    } else {
        take(NULL, &off, qp_size, 1);
        if (ng)
            take(NULL, &off, elastic_size, 1);
    }
    return qp_size && (!ng || elastic_size) ? off : 0;
}

size_t csqp_sqp_memsize(const csqp_model *m) { return model_valid(m) ? layout(m, NULL, NULL) : 0; }

csqp_sqp *csqp_sqp_create_in(const csqp_model *m, void *mem, size_t size)
{
    csqp_sqp *s = (csqp_sqp *)mem;
    int t, i;
    size_t needed = csqp_sqp_memsize(m);
    if (!mem || ((size_t)mem & (CSQP_ALIGN - 1)) || !needed || size < needed)
        return NULL;
    memset(mem, 0, needed);
    layout(m, s, (char *)mem);
    if (!s->qp || (m->ng && !s->qp_elastic))
        return NULL;
    s->m = m;
    s->opt.tolerance = 1e-6;
    s->opt.elastic_weight = 1e4;
    s->opt.filter_margin = 1e-5;
    s->opt.min_step = 1.0 / 1024.0;
    s->status = CSQP_MAX_ITER;
    s->lanes_qp = m->run_qp_lanes.width(), s->lanes_merit = m->run_merit_lanes.width();
    s->last_qp = -1;
    for (t = 0; t <= m->N; ++t)
        memcpy(s->p + t * m->np, m->p_default, sizeof(double) * (size_t)m->np);
    for (i = 0; i < m->N * m->ng; ++i)
        s->w[i] = s->opt.elastic_weight;
    return s;
}

csqp_sqp *csqp_sqp_create(const csqp_model *m)
{
    size_t size = csqp_sqp_memsize(m);
    void *mem = NULL;
    csqp_sqp *s;
    /* C99 has no aligned_alloc: over-allocate and keep the offset in front of the block */
    char *raw = size ? malloc(size + CSQP_ALIGN) : NULL;
    if (!raw)
        return NULL;
    mem = raw + (CSQP_ALIGN - ((size_t)raw & (CSQP_ALIGN - 1)));
    s = csqp_sqp_create_in(m, mem, size);
    if (!s) {
        free(raw);
        return NULL;
    }
    s->owned = raw;
    return s;
}

void csqp_sqp_free(csqp_sqp *s)
{
    if (s && s->owned)
        free(s->owned); /* memory of create_in stays the caller's */
}

int csqp_sqp_get_options(const csqp_sqp *s, csqp_sqp_options *options)
{
    if (!s || !options)
        return CSQP_ERR_NULL;
    *options = s->opt;
    return 0;
}

int csqp_sqp_set_options(csqp_sqp *s, const csqp_sqp_options *o)
{
    int i;
    if (!s || !o)
        return CSQP_ERR_NULL;
    if (!isfinite(o->tolerance) || !isfinite(o->elastic_weight) || !isfinite(o->filter_margin) ||
        !isfinite(o->min_step))
        return CSQP_ERR_NONFINITE;
    if (o->tolerance <= 0 || o->elastic_weight <= 0 || o->filter_margin < 0 || o->filter_margin >= 1 ||
        o->min_step <= 0 || o->min_step > 1)
        return CSQP_ERR_ARGUMENT;
    s->opt = *o;
    for (i = 0; i < s->m->N * s->m->ng; ++i)
        s->w[i] = o->elastic_weight;
    return 0;
}

/* ------------------------------------------------------------------ inputs */

int csqp_sqp_set_hessian(csqp_sqp *s, int hessian)
{
    if (!s)
        return CSQP_ERR_NULL;
    if (hessian != CSQP_HESSIAN_GAUSS_NEWTON && hessian != CSQP_HESSIAN_QUASI_NEWTON)
        return CSQP_ERR_ARGUMENT;
    s->hessian = hessian;
    return 0;
}

int csqp_sqp_get_hessian(const csqp_sqp *s) { return s ? s->hessian : CSQP_ERR_NULL; }

int csqp_sqp_set_x0(csqp_sqp *s, const double *x0)
{
    if (!s || !x0)
        return CSQP_ERR_NULL;
    if (!finite_vec(x0, s->m->nx))
        return CSQP_ERR_NONFINITE;
    memcpy(s->x0, x0, sizeof(double) * (size_t)s->m->nx);
    s->have_x0 = 1;
    return 0;
}

/* Writes v (n numbers) at `offset` of the parameters of node `node`, or of every node when
 * node == CSQP_ALL_NODES; nothing changes on an error. */
static int set_block(csqp_sqp *s, int node, int offset, const double *v, int n)
{
    int t, first, last;
    if (!s || !v)
        return CSQP_ERR_NULL;
    if (node != CSQP_ALL_NODES && (node < 0 || node > s->m->N))
        return CSQP_ERR_ARGUMENT;
    if (!finite_vec(v, n))
        return CSQP_ERR_NONFINITE;
    first = node == CSQP_ALL_NODES ? 0 : node;
    last = node == CSQP_ALL_NODES ? s->m->N : node;
    for (t = first; t <= last; ++t)
        memcpy(s->p + t * s->m->np + offset, v, sizeof(double) * (size_t)n);
    s->prepared = 0;
    return 0;
}

int csqp_sqp_set_params(csqp_sqp *s, const double *p) { return set_block(s, CSQP_ALL_NODES, 0, p, s ? s->m->np : 0); }

int csqp_sqp_set_node_params(csqp_sqp *s, int node, const double *p)
{
    return set_block(s, node, 0, p, s ? s->m->np : 0);
}

int csqp_sqp_set_params_horizon(csqp_sqp *s, const double *p)
{
    if (!s || !p)
        return CSQP_ERR_NULL;
    if (!finite_vec(p, (s->m->N + 1) * s->m->np))
        return CSQP_ERR_NONFINITE;
    memcpy(s->p, p, sizeof(double) * (size_t)((s->m->N + 1) * s->m->np));
    s->prepared = 0;
    return 0;
}

int csqp_sqp_set_goal(csqp_sqp *s, const double *pose)
{
    return set_block(s, CSQP_ALL_NODES, s ? s->m->p_goal : 0, pose, 12);
}

int csqp_sqp_set_eps(csqp_sqp *s, double eps) { return set_block(s, CSQP_ALL_NODES, s ? s->m->p_eps : 0, &eps, 1); }

int csqp_sqp_set_x_ref(csqp_sqp *s, const double *x_ref)
{
    return set_block(s, CSQP_ALL_NODES, s ? s->m->p_x_ref : 0, x_ref, s ? s->m->nx : 0);
}

int csqp_sqp_set_obstacle_pose(csqp_sqp *s, int node, int index, const double *pose)
{
    if (s && (index < 0 || index >= s->m->n_obstacles))
        return CSQP_ERR_ARGUMENT;
    return set_block(s, node, s ? s->m->p_obstacles + 12 * index : 0, pose, 12);
}

int csqp_sqp_set_obstacle_velocity(csqp_sqp *s, int node, int index, const double *velocity)
{
    if (s && (index < 0 || index >= s->m->n_obstacles))
        return CSQP_ERR_ARGUMENT;
    return set_block(s, node, s ? s->m->p_obstacle_velocities + 3 * index : 0, velocity, 3);
}

int csqp_sqp_get_params(const csqp_sqp *s, int node, double *p)
{
    if (!s || !p)
        return CSQP_ERR_NULL;
    if (node < 0 || node > s->m->N)
        return CSQP_ERR_ARGUMENT;
    memcpy(p, s->p + node * s->m->np, sizeof(double) * (size_t)s->m->np);
    return 0;
}

int csqp_sqp_set_warm_start(csqp_sqp *s, const double *xs, const double *us, const double *duals)
{
    const csqp_model *m;
    if (!s || !xs || !us)
        return CSQP_ERR_NULL;
    m = s->m;
    if (!finite_vec(xs, (m->N + 1) * m->nx) || !finite_vec(us, m->N * m->nu) ||
        (duals && !finite_vec(duals, s->n_duals)))
        return CSQP_ERR_NONFINITE;
    memcpy(s->X, xs, sizeof(double) * (size_t)((m->N + 1) * m->nx));
    memcpy(s->U, us, sizeof(double) * (size_t)(m->N * m->nu));
    if (duals)
        memcpy(s->duals, duals, sizeof(double) * (size_t)s->n_duals);
    else
        memset(s->duals, 0, sizeof(double) * (size_t)s->n_duals);
    s->have_guess = 1;
    s->prepared = 0;
    return 0;
}

/* Drops the first of `count` blocks of n, repeating the last one. */
static void shift(double *v, int count, int n)
{
    if (count > 1)
        memmove(v, v + n, sizeof(double) * (size_t)((count - 1) * n));
}

int csqp_sqp_shift_warm_start(csqp_sqp *s)
{
    const csqp_model *m;
    if (!s)
        return CSQP_ERR_NULL;
    m = s->m;
    if (!s->have_guess)
        return 0;
    s->prepared = 0;
    shift(s->X, m->N + 1, m->nx);
    shift(s->U, m->N, m->nu);
    shift(s->duals, m->N, m->nx);
    shift(s->duals + off_lam(m), m->N, m->ng);
    if (m->u_lb)
        shift(s->duals + off_nu_u(m), m->N, m->nu);
    if (m->x_lb)
        shift(s->duals + off_nu_x(m), m->N, m->nx);
    return 0;
}

int csqp_sqp_reset_warm_start(csqp_sqp *s)
{
    if (!s)
        return CSQP_ERR_NULL;
    s->have_guess = 0;
    s->qp_guess = 0; /* a reset solve is a cold solve, QPs included */
    s->prepared = 0;
    return 0;
}

/* x0 repeated and u = g(q0): crocoddyl's quasi-static start, as SQPSolver.initial_guess. */
static int initial_guess(csqp_sqp *s)
{
    const csqp_model *m = s->m;
    int t;
    s->arg[0] = s->x0;
    s->res[0] = s->scratch; /* nothing changes unless gravity evaluates */
    if (call(s, &m->gravity))
        return CSQP_ERR_EVAL;
    for (t = 0; t <= m->N; ++t)
        memcpy(s->X + t * m->nx, s->x0, sizeof(double) * (size_t)m->nx);
    for (t = 0; t < m->N; ++t)
        memcpy(s->U + t * m->nu, s->scratch, sizeof(double) * (size_t)m->nu);
    memset(s->duals, 0, sizeof(double) * (size_t)s->n_duals);
    return 0;
}

/* ------------------------------------------------------------------ evaluation */

/* Points arg / res at running node t's QP function: (X_t, U_t, p) -> f (into f), the node's QP
 * blocks, g and C (into scratch for node 0, whose rows are not constraints), its cost. */
static void running_qp_io(csqp_sqp *s, int t, const double **arg, double **res, double *f, double *cost)
{
    const csqp_model *m = s->m;
    const int nx = m->nx, nu = m->nu, ng = m->ng;
    arg[0] = s->X + t * nx, arg[1] = s->U + t * nu, arg[2] = s->p + t * m->np;
    res[0] = f;
    res[1] = s->A + t * nx * nx, res[2] = s->B + t * nx * nu;
    res[3] = s->Q + t * nx * nx, res[4] = s->S + t * nu * nx, res[5] = s->R + t * nu * nu;
    res[6] = s->q + t * nx, res[7] = s->r + t * nu;
    res[8] = t ? s->g + (t - 1) * ng : s->scratch;
    res[9] = t ? s->C + (t - 1) * ng * nx : s->scratch + ng;
    res[10] = cost;
}

/* A padding lane of a batch: the inputs of the lane before it, every output into the sink (the
 * lane functions only write their outputs, so the aliasing is harmless). */
static void padding_lane(csqp_sqp *s, int lane, int n_out)
{
    int i;
    for (i = 0; i < LANE_IN; ++i)
        s->lane_arg[lane * LANE_IN + i] = s->lane_arg[(lane - 1) * LANE_IN + i];
    for (i = 0; i < n_out; ++i)
        s->lane_res[lane * n_out + i] = s->sink;
}

static void dynamics_gap(csqp_sqp *s, int t, const double *f)
{
    const int nx = s->m->nx;
    int i;
    for (i = 0; i < nx; ++i)
        s->b[t * nx + i] = f[i] - s->X[(t + 1) * nx + i];
}

/* QP blocks of running nodes first..last-1 in lane batches. Returns the cost of nodes >= 1 summed
 * in node order (node 0's goes to *cost0, so that the total is summed alike whether or not nodes
 * 1..N were prepared); NaN on an evaluation error. */
static double eval_running(csqp_sqp *s, int first, int last, double *cost0)
{
    const csqp_model *m = s->m;
    const int nx = m->nx, L = s->lanes_qp;
    double cost = 0;
    int t, l;
    for (t = first; t < last; t += L) {
        for (l = 0; l < L; ++l)
            if (t + l < last)
                running_qp_io(s, t + l, s->lane_arg + l * LANE_IN, s->lane_res + l * LANE_OUT, s->lane_f + l * nx,
                              s->lane_cost + l);
            else
                padding_lane(s, l, LANE_OUT);
        if (m->run_qp_lanes.eval(s->lane_arg, s->lane_res)) {
            eval_failed(s, t);
            return NAN;
        }
        for (l = 0; l < L && t + l < last; ++l) {
            dynamics_gap(s, t + l, s->lane_f + l * nx);
            if (t + l)
                cost += s->lane_cost[l];
            else
                *cost0 = s->lane_cost[l];
        }
        if (isfinite(s->deadline) && t + L < last && now() >= s->deadline) {
            s->out_of_time = 1; /* the rest of the sweep would run past the deadline */
            return NAN;
        }
    }
    return cost;
}

/* QP blocks of the terminal node; returns its cost (NaN on an evaluation error). */
static double eval_terminal(csqp_sqp *s)
{
    const csqp_model *m = s->m;
    const int N = m->N, nx = m->nx, ng = m->ng;
    double node_cost;
    const double *arg[TERM_IN];
    double *res[TERM_OUT];
    arg[0] = s->X + N * nx, arg[1] = s->p + N * m->np;
    res[0] = s->Q + N * nx * nx, res[1] = s->q + N * nx;
    res[2] = s->g + (N - 1) * ng, res[3] = s->C + (N - 1) * ng * nx, res[4] = &node_cost;
    if (m->term_qp.eval(arg, res)) {
        eval_failed(s, N);
        return NAN;
    }
    return node_cost;
}

/* The rows that can bind (s->live): at the running nodes, the rows of the pairs the Jacobian gate
 * keeps, i.e. with a row below the gate (or NaN, which the QP then rejects: a row is only left out
 * when the generated gate has zeroed it for sure); every row of the terminal node, which is not
 * gated (its rows bound the step when every pair is far at every running node). */
static void select_live_rows(csqp_sqp *s)
{
    const csqp_model *m = s->m;
    const int N = m->N, ng = m->ng, K = m->gate_pairs, gate_rows = m->gate_rows;
    const double gate = m->jacobian_gate;
    int *live = s->live, *far = s->far, *near = s->near;
    int t, i, j, k, v, n = 0, n_near;
    for (t = 1; t <= N; ++t) {
        const double *g = s->g + (t - 1) * ng;
        const int base = (t - 1) * ng;
        s->live_off[t] = n;
        if (!K || t == N) {
            for (i = 0; i < ng; ++i)
                live[n++] = base + i;
            continue;
        }
        /* branch-free over the rows (row v + k is pair k's), then a list of the near pairs, so
         * that the rows are listed at the cost of the near ones (most pairs are far at large K) */
        for (k = 0; k < K; ++k)
            far[k] = 1;
        for (v = 0; v < gate_rows; v += K) {
            for (k = 0; k + 4 <= K; k += 4) /* four independent lanes: one vector compare */
                for (j = 0; j < 4; ++j)
                    far[k + j] &= g[v + k + j] >= gate;
            for (; k < K; ++k)
                far[k] &= g[v + k] >= gate;
        }
        for (k = 0, n_near = 0; k < K; ++k)
            if (!far[k])
                near[n_near++] = k;
        for (v = 0; v < gate_rows && n_near; v += K)
            for (j = 0; j < n_near; ++j)
                live[n++] = base + v + near[j];
        for (i = gate_rows; i < ng; ++i)
            live[n++] = base + i;
    }
    s->live_off[0] = 0, s->live_off[N + 1] = s->n_live = n;
}

/* Every node's QP blocks at the current iterate (nodes 1..N reused when prepared), the
 * constraint bounds, the rows that can bind, and the cost. */
static double eval_qp(csqp_sqp *s)
{
    const csqp_model *m = s->m;
    const int N = m->N, nx = m->nx, nu = m->nu, ng = m->ng;
    double cost0 = 0, after, *lg;
    const double *g;
    int t, i;
    /* nodes 1..N do not depend on x0: prepared ahead, or evaluated with node 0 in one sweep */
    if (s->prepared)
        after = eval_running(s, 0, 1, &cost0) + s->prepared_cost;
    else if (isfinite(after = eval_running(s, 0, N, &cost0))) /* a failed node ends the sweep */
        after += eval_terminal(s);
    s->prepared = 0; /* the iterate moves on from here */
    for (i = 0, lg = s->lg, g = s->g; i + 4 <= N * ng; i += 4) /* in fours: vector negations */
        lg[i] = -g[i], lg[i + 1] = -g[i + 1], lg[i + 2] = -g[i + 2], lg[i + 3] = -g[i + 3];
    for (; i < N * ng; ++i)
        lg[i] = -g[i];
    select_live_rows(s);
    if (m->u_lb)
        for (t = 0; t < N; ++t)
            for (i = 0; i < nu; ++i) {
                s->lbu[t * nu + i] = m->u_lb[i] - s->U[t * nu + i];
                s->ubu[t * nu + i] = m->u_ub[i] - s->U[t * nu + i];
            }
    if (m->x_lb)
        for (t = 1; t <= N; ++t)
            for (i = 0; i < nx; ++i) {
                s->lbx[t * nx + i] = m->x_lb[i] - s->X[t * nx + i];
                s->ubx[t * nx + i] = m->x_ub[i] - s->X[t * nx + i];
            }
    return cost0 + after;
}

int csqp_sqp_prepare(csqp_sqp *s)
{
    double start, cost, node0_cost = 0; /* node 0 is not in the sweep */
    int err;
    if (!s)
        return CSQP_ERR_NULL;
    if (!s->have_guess) { /* the quasi-static guess needs x0, as solve's own */
        if (!s->have_x0)
            return CSQP_ERR_NO_X0;
        if ((err = initial_guess(s)))
            return err;
        s->have_guess = 1;
    }
    start = now();
    s->prepared = 0;
    s->deadline = INFINITY; /* a preparation is not bounded by the last solve's budget */
    if (isfinite(cost = eval_running(s, 1, s->m->N, &node0_cost)))
        cost += eval_terminal(s);
    if (!isfinite(cost))
        return CSQP_ERR_EVAL;
    s->prepared = 1, s->prepared_cost = cost;
    s->t_prepare = now() - start;
    return 0;
}

/* L1 infeasibility (filter) and its inf-norm (reporting) of gaps and collision rows. */
typedef struct {
    double l1, inf;
} violation;

static void add_gap(violation *v, double gap)
{
    v->l1 += fabs(gap);
    v->inf = fabs(gap) > v->inf ? fabs(gap) : v->inf;
}

static void add_g(violation *v, double g)
{
    if (!(g >= 0)) /* a NaN row is not satisfied: it makes the L1 sum NaN (as NumPy's minimum does) */
        add_gap(v, g);
}

/* At the iterate just linearised: the rows left out of s->live are at or above the Jacobian
 * gate (> 0), satisfied. */
static violation current_violation(const csqp_sqp *s)
{
    violation v = {0, 0};
    const double *g = s->g;
    int i;
    for (i = 0; i < s->m->N * s->m->nx; ++i)
        add_gap(&v, s->b[i]);
    for (i = 0; i < s->n_live; ++i)
        add_g(&v, g[s->live[i]]);
    return v;
}

/* Cost, violation and constraint values (into s->gt) at the trial point (Xt, Ut), without
 * derivatives; the running nodes in lane batches, every sum in node order. */
static int eval_merit(csqp_sqp *s, double *cost, violation *v)
{
    const csqp_model *m = s->m;
    const int N = m->N, nx = m->nx, nu = m->nu, ng = m->ng, L = s->lanes_merit;
    double *g, node_cost;
    int t, l, i;
    *cost = 0, v->l1 = 0, v->inf = 0;
    for (t = 0; t < N; t += L) {
        for (l = 0; l < L; ++l) {
            const int k = t + l;
            const double **arg = s->lane_arg + l * LANE_IN;
            double **res = s->lane_res + l * LANE_OUT_MERIT;
            if (k >= N) {
                padding_lane(s, l, LANE_OUT_MERIT);
                continue;
            }
            arg[0] = s->Xt + k * nx, arg[1] = s->Ut + k * nu, arg[2] = s->p + k * m->np;
            res[0] = s->lane_f + l * nx, res[1] = s->lane_cost + l;
            res[2] = k ? s->gt + (k - 1) * ng : s->scratch; /* node 0's rows are not constraints */
        }
        if (m->run_merit_lanes.eval(s->lane_arg, s->lane_res)) {
            eval_failed(s, t);
            return CSQP_ERR_EVAL;
        }
        for (l = 0; l < L && t + l < N; ++l) {
            const int k = t + l;
            *cost += s->lane_cost[l];
            for (i = 0; i < nx; ++i)
                add_gap(v, s->lane_f[l * nx + i] - s->Xt[(k + 1) * nx + i]);
            if (k)
                for (i = 0; i < ng; ++i)
                    add_g(v, s->gt[(k - 1) * ng + i]);
        }
    }
    g = s->gt + (N - 1) * ng;
    s->arg[0] = s->Xt + N * nx, s->arg[1] = s->p + N * m->np;
    s->res[0] = &node_cost, s->res[1] = g;
    if (call(s, &m->term_merit)) {
        eval_failed(s, N);
        return CSQP_ERR_EVAL;
    }
    *cost += node_cost;
    for (i = 0; i < ng; ++i)
        add_g(v, g[i]);
    return 0;
}

/* y -= C_t' lam_t (C_t: ng x nx, leading dimension ng), over node t's live rows with a nonzero
 * multiplier only when the live rows are few (the other rows of C_t are zero; a row on its own
 * costs ~4x a row of the dense kernel). */
static void sub_live_rows_t(const csqp_sqp *s, int t, const double *C, const double *lam, double *y)
{
    const int ng = s->m->ng, nx = s->m->nx, base = (t - 1) * ng;
    const int *rows = s->live + s->live_off[t], n = s->live_off[t + 1] - s->live_off[t];
    int i, j;
    if (4 * n > ng) {
        csqp_gemv_t(ng, nx, -1.0, C, ng, lam, y);
        return;
    }
    for (i = 0; i < n; ++i) {
        const int r = rows[i] - base;
        const double l = lam[r];
        if (l != 0.0)
            for (j = 0; j < nx; ++j)
                y[j] -= C[r + j * ng] * l;
    }
}

/* max(stationarity, violation, complementarity) at the current point with s->duals, over the rows
 * the QP sees (s->live). */
static double kkt(csqp_sqp *s, double violation_inf)
{
    const csqp_model *m = s->m;
    const int N = m->N, nx = m->nx, nu = m->nu, ng = m->ng;
    const double *pi = s->duals, *lam = s->duals + off_lam(m);
    const double *nu_u = m->u_lb ? s->duals + off_nu_u(m) : NULL;
    const double *nu_x = m->x_lb ? s->duals + off_nu_x(m) : NULL;
    double worst = violation_inf, *gu = s->scratch, *gx = s->scratch + nu;
    const double *g;
    int t, i;
    for (t = 0; t <= N; ++t) {
        if (t < N) { /* d/du_t: r_t + B_t' pi_{t+1} */
            for (i = 0; i < nu; ++i)
                gu[i] = s->r[t * nu + i] + (nu_u ? nu_u[t * nu + i] : 0);
            csqp_gemv_t(nx, nu, 1.0, s->B + t * nx * nu, nx, pi + t * nx, gu);
            worst = fmax(worst, norm_inf(gu, nu));
        }
        if (t == 0)
            continue;
        /* d/dx_t: q_t + A_t' pi_{t+1} - pi_t - C_t' lam_t (no A term at t = N) */
        for (i = 0; i < nx; ++i)
            gx[i] = s->q[t * nx + i] - pi[(t - 1) * nx + i] + (nu_x ? nu_x[(t - 1) * nx + i] : 0);
        if (t < N)
            csqp_gemv_t(nx, nx, 1.0, s->A + t * nx * nx, nx, pi + t * nx, gx);
        sub_live_rows_t(s, t, s->C + (t - 1) * ng * nx, lam + (t - 1) * ng, gx);
        worst = fmax(worst, norm_inf(gx, nx));
    }
    { /* complementarity over the live rows, as the stationarity above: a far row's multiplier
       * (one kept from the warm start) is not the QP's, and its row is satisfied with the gate's
       * margin. As fmax (a library call) for worst not NaN, in four running maxima (the vector
       * max instruction's rule, a > b ? a : b): the same value in any order. */
        const int *live = s->live, n = s->n_live;
        double w[4];
        int j;
        g = s->g;
        for (j = 0; j < 4; ++j)
            w[j] = worst;
        for (i = 0; i + 4 <= n; i += 4)
            for (j = 0; j < 4; ++j) {
                const double c = fabs(lam[live[i + j]] * g[live[i + j]]);
                w[j] = c > w[j] ? c : w[j];
            }
        for (; i < n; ++i) {
            const double c = fabs(lam[live[i]] * g[live[i]]);
            w[0] = c > w[0] ? c : w[0];
        }
        for (j = 1; j < 4; ++j)
            w[0] = w[j] > w[0] ? w[j] : w[0];
        return w[0];
    }
}

/* ------------------------------------------------------------------ quasi-Newton Hessian */

/* Stage t's gradient of the Lagrangian in (x_t, u_t) with the current multipliers, from first
 * derivatives (q, r, A, B, C) taken at some point: q_t + A_t' pi_t - C_t' lam_t | r_t + B_t' pi_t.
 * The terms constant in the point (-pi_{t-1}, the bounds' multipliers) are left out: they cancel
 * in the difference of two points. x_0 is fixed and node N has no control: those parts are 0. */
static void lagrangian_gradient(const csqp_sqp *s, int t, const double *q, const double *r, const double *A,
                                const double *B, const double *C, double *out)
{
    const csqp_model *m = s->m;
    const int N = m->N, nx = m->nx, nu = m->nu, ng = m->ng;
    const double *pi = s->duals + t * nx; /* t = N: not read */
    int i, j;
    memset(out, 0, sizeof(double) * (size_t)(nx + nu));
    if (t > 0) {
        const double *lam = s->duals + off_lam(m) + (t - 1) * ng;
        memcpy(out, q + t * nx, sizeof(double) * (size_t)nx);
        if (t < N)
            csqp_gemv_t(nx, nx, 1.0, A + t * nx * nx, nx, pi, out);
        for (i = 0; i < ng; ++i) /* the rows with a multiplier: few */
            if (lam[i] != 0)
                for (j = 0; j < nx; ++j)
                    out[j] -= C[(t - 1) * ng * nx + i + j * ng] * lam[i];
    }
    if (t < N) {
        memcpy(out + nx, r + t * nu, sizeof(double) * (size_t)nu);
        csqp_gemv_t(nx, nu, 1.0, B + t * nx * nu, nx, pi, out + nx);
    }
}

/* One BFGS update of every stage's estimate from the step since the last linearisation (sv) and
 * the change of the Lagrangian's gradient less the Gauss-Newton part (y = grad L(z+) - grad L(z) -
 * H_GN(z+) sv, both gradients with the new multipliers): the curvature along the step that J'J
 * does not have. A pair whose curvature is not positive (avoiding a convex obstacle is a non-convex
 * constraint) is skipped (CSQP_QN_ANGLE), so that every stage's Hessian stays as convex as
 * Gauss-Newton's and the Riccati QP needs no safeguard. */
static void quasi_newton_update(csqp_sqp *s)
{
    const csqp_model *m = s->m;
    const int N = m->N, nx = m->nx, nu = m->nu, n = nx + nu;
    double *sv = s->scratch, *y = sv + n, *g0 = y + n, *Bs = g0 + n; /* 4 n <= the scratch */
    int t, i, j;
    for (t = 0; t <= N; ++t) {
        double *H = s->qn_B + (size_t)t * n * n, sBs = 0, sy = 0, ss = 0, yy = 0;
        for (i = 0; i < nx; ++i)
            sv[i] = t ? s->X[t * nx + i] - s->qn_X[t * nx + i] : 0;
        for (i = 0; i < nu; ++i)
            sv[nx + i] = t < N ? s->U[t * nu + i] - s->qn_U[t * nu + i] : 0;
        for (i = 0; i < n; ++i)
            ss += sv[i] * sv[i];
        if (!(ss > 0))
            continue;
        lagrangian_gradient(s, t, s->q, s->r, s->A, s->B, s->C, y);
        lagrangian_gradient(s, t, s->qn_q, s->qn_r, s->qn_A, s->qn_Bu, s->qn_C, g0);
        for (i = 0; i < n; ++i)
            y[i] -= g0[i];
        /* less H_GN sv: [Q sx + S' su; S sx + R su] at the new point */
        if (t > 0)
            csqp_gemv_n(nx, nx, -1.0, s->Q + t * nx * nx, nx, sv, y);
        if (t < N) {
            const double *S = s->S + t * nu * nx;
            if (t > 0) {
                csqp_gemv_t(nu, nx, -1.0, S, nu, sv + nx, y);
                csqp_gemv_n(nu, nx, -1.0, S, nu, sv, y + nx);
            }
            csqp_gemv_n(nu, nu, -1.0, s->R + t * nu * nu, nu, sv + nx, y + nx);
        }
        memset(Bs, 0, sizeof(double) * (size_t)n);
        csqp_gemv_n(n, n, 1.0, H, n, sv, Bs);
        for (i = 0; i < n; ++i)
            sBs += sv[i] * Bs[i], sy += sv[i] * y[i], yy += y[i] * y[i];
        if (!(sy > CSQP_QN_ANGLE * sqrt(ss * yy)))
            continue; /* no positive curvature along this step (or none that is finite): skipped */
        for (j = 0; j < n; ++j)
            for (i = 0; i < n; ++i)
                H[i + j * n] += y[i] * y[j] / sy - (sBs > 0 ? Bs[i] * Bs[j] / sBs : 0);
    }
}

/* Gauss-Newton again: the start of a solve, or after a QP that failed with the estimate. */
static void quasi_newton_restart(csqp_sqp *s)
{
    const int n = s->m->nx + s->m->nu;
    memset(s->qn_B, 0, sizeof(double) * (size_t)((s->m->N + 1) * n * n));
    s->qn_applied = 0;
}

/* The QP's blocks with the estimate added (s->Qc, Sc, Rc); x_0 fixed: stage 0 adds to R only. */
static void quasi_newton_apply(csqp_sqp *s)
{
    const csqp_model *m = s->m;
    const int N = m->N, nx = m->nx, nu = m->nu, n = nx + nu;
    int t, i, j;
    memcpy(s->Qc, s->Q, sizeof(double) * (size_t)((N + 1) * nx * nx));
    memcpy(s->Sc, s->S, sizeof(double) * (size_t)(N * nu * nx));
    memcpy(s->Rc, s->R, sizeof(double) * (size_t)(N * nu * nu));
    for (t = 0; t <= N; ++t) {
        const double *H = s->qn_B + (size_t)t * n * n;
        for (j = 0; t && j < nx; ++j)
            for (i = 0; i < nx; ++i)
                s->Qc[t * nx * nx + i + j * nx] += H[i + j * n];
        if (t == N)
            continue;
        for (j = 0; t && j < nx; ++j)
            for (i = 0; i < nu; ++i)
                s->Sc[t * nu * nx + i + j * nu] += H[nx + i + j * n];
        for (j = 0; j < nu; ++j)
            for (i = 0; i < nu; ++i)
                s->Rc[t * nu * nu + i + j * nu] += H[nx + i + (nx + j) * n];
    }
    s->qn_applied = 1;
}

/* Before the QP of the solve's iteration-th linearisation (1-based): update the estimate from the
 * last step (from the second on), add it to the QP's blocks (from CSQP_QN_FROM on), and keep this
 * point's derivatives for the next update when another linearisation will follow. */
static void quasi_newton_step(csqp_sqp *s, int iteration, int another_follows)
{
    const csqp_model *m = s->m;
    const int N = m->N, nx = m->nx, nu = m->nu, ng = m->ng;
    s->qn_applied = 0;
    if (s->hessian != CSQP_HESSIAN_QUASI_NEWTON)
        return;
    if (s->qn_have)
        quasi_newton_update(s);
    if (s->qn_have && iteration >= CSQP_QN_FROM)
        quasi_newton_apply(s);
    s->qn_have = another_follows;
    if (!another_follows)
        return;
    memcpy(s->qn_X, s->X, sizeof(double) * (size_t)((N + 1) * nx));
    memcpy(s->qn_U, s->U, sizeof(double) * (size_t)(N * nu));
    memcpy(s->qn_q, s->q, sizeof(double) * (size_t)((N + 1) * nx));
    memcpy(s->qn_r, s->r, sizeof(double) * (size_t)(N * nu));
    memcpy(s->qn_A, s->A, sizeof(double) * (size_t)(N * nx * nx));
    memcpy(s->qn_Bu, s->B, sizeof(double) * (size_t)(N * nx * nu));
    memcpy(s->qn_C, s->C, sizeof(double) * (size_t)(N * ng * nx));
}

/* ------------------------------------------------------------------ filter */

static int filter_acceptable(const csqp_sqp *s, double cost, double h)
{
    int i;
    for (i = 0; i < s->n_filter; ++i) {
        const double c = s->filter_cost[i], hf = s->filter_h[i];
        if (!(cost < c - s->opt.filter_margin * hf || h < (1 - s->opt.filter_margin) * hf))
            return 0;
    }
    return 1;
}

/* Adds (cost, h), dropping the entries it dominates. */
static void filter_add(csqp_sqp *s, double cost, double h)
{
    int i, kept = 0;
    for (i = 0; i < s->n_filter; ++i)
        if (s->filter_cost[i] < cost || s->filter_h[i] < h) {
            s->filter_cost[kept] = s->filter_cost[i];
            s->filter_h[kept++] = s->filter_h[i];
        }
    s->filter_cost[kept] = cost, s->filter_h[kept] = h;
    s->n_filter = kept + 1;
}

/* ------------------------------------------------------------------ QP */

/* Multipliers of the last QP in the duals layout (box duals as upper - lower). */
static void collect_qp_duals(csqp_sqp *s)
{
    const csqp_model *m = s->m;
    const int N = m->N, nx = m->nx, nu = m->nu;
    int i;
    memcpy(s->duals_qp, s->sol.pi, sizeof(double) * (size_t)(N * nx));
    memcpy(s->duals_qp + off_lam(m), s->sol.lam_lg, sizeof(double) * (size_t)(N * m->ng));
    if (m->u_lb)
        for (i = 0; i < N * nu; ++i)
            s->duals_qp[off_nu_u(m) + i] = s->sol.lam_ubu[i] - s->sol.lam_lbu[i];
    if (m->x_lb)
        for (i = 0; i < N * nx; ++i)
            s->duals_qp[off_nu_x(m) + i] = s->sol.lam_ubx[nx + i] - s->sol.lam_lbx[nx + i];
}

static void qp_data(const csqp_sqp *s, int elastic, csqp_qp_data *d)
{
    memset(d, 0, sizeof *d);
    d->A = s->A, d->B = s->B, d->b = s->b, d->q = s->q, d->r = s->r;
    d->Q = s->qn_applied ? s->Qc : s->Q, d->S = s->qn_applied ? s->Sc : s->S, d->R = s->qn_applied ? s->Rc : s->R;
    d->C = s->C, d->lg = s->lg, d->w = elastic ? s->w : NULL;
    d->lbu = s->lbu, d->ubu = s->ubu, d->lbx = s->lbx, d->ubx = s->ubx;
    if (!elastic && s->m->gate_pairs) /* the elastic QP keeps every row (and its slack) */
        d->rows = s->live, d->n_rows = s->n_live;
}

/* Solves the QP of the current iterate (elastic: with L1 slacks on the collision rows), at most
 * until `deadline` on the monotonic clock (CSQP_QP_DEADLINE then). */
static int qp_solve(csqp_sqp *s, int elastic, double deadline, int *iterations)
{
    csqp_qp_data d;
    csqp_qp_stats st;
    csqp_qp_settings settings;
    int ret;
    memset(&st, 0, sizeof st); /* hist = NULL: no per-iteration history */
    qp_data(s, elastic, &d);
    csqp_qp_default_settings(&settings);
    settings.objective = 0; /* the SQP measures its own cost */
    settings.screen = CSQP_SCREEN;
    if (isfinite(deadline))
        settings.deadline = deadline, settings.clock = now;
    if (isfinite(deadline) && now() >= deadline)
        return CSQP_QP_DEADLINE; /* not started: loading the data alone is ~20 us at K = 5 */
    ret = -1;
    if (!elastic && s->qp_guess) {
        /* Warm start: the last hard QP's multipliers with a zero primal step (the QPs of
         * consecutive iterations and MPC steps share most of their active set), clipped at
         * 1e-5 rather than the QP's default 1e-2: a larger floor gives every inactive row a
         * complementarity the barrier must first remove. Measured on the K = 5 closed loops
         * (static, moving obstacle, push), against 1e-3: 1.2-1.25x fewer QP iterations with
         * node rows, 1.35-1.5x with swept rows (1e-6 to 1e-8: no better, worse tails with
         * swept rows); 1e-3 itself was 1.6x (RTI 1.8x) faster than cold QPs. A failed warm
         * start is retried cold. */
        csqp_qp_sol guess = s->sol;
        csqp_qp_settings warm = settings;
        warm.warm_thr = 1e-5;
        warm.stall_iter = CSQP_WARM_STALL;
        guess.u = guess.x = guess.s = NULL;
        ret = csqp_qp_solve(s->qp, &d, &warm, &guess, &s->sol, &st);
        *iterations += ret >= 0 ? st.iter : 0;
    }
    if (ret != CSQP_QP_SOLVED && ret != CSQP_QP_DEADLINE) {
        if (isfinite(deadline) && now() >= deadline) {
            ret = CSQP_QP_DEADLINE;
        } else {
            ret = csqp_qp_solve(elastic ? s->qp_elastic : s->qp, &d, &settings, NULL, &s->sol, &st);
            *iterations += ret >= 0 ? st.iter : 0;
        }
    }
    s->last_qp = elastic;
    s->qp_guess = !elastic && ret == CSQP_QP_SOLVED;
    return ret;
}

/* ------------------------------------------------------------------ line search */

/* Whether the trial (s->gt) leaves below zero a row the QP did not see: one of a far pair's at a
 * running node, whose Jacobian the generated gate zeroed at this linearisation (not in s->live;
 * NaN rows are live). Such a step was taken blind to that pair: the line search shortens it, so
 * that the next linearisation sees the pair instead of an iterate inside it. */
static int unseen_row_violated(const csqp_sqp *s)
{
    const csqp_model *m = s->m;
    const int ng = m->ng;
    int t, i, j;
    if (!m->gate_pairs)
        return 0;
    for (t = 1; t < m->N; ++t) { /* the terminal node's rows are all live */
        const double *gt = s->gt + (t - 1) * ng;
        const int base = (t - 1) * ng, end = s->live_off[t + 1];
        for (i = 0, j = s->live_off[t]; i < m->gate_rows; ++i) {
            if (!(gt[i] < 0))
                continue;
            while (j < end && s->live[j] < base + i) /* live rows are ascending */
                ++j;
            if (j == end || s->live[j] != base + i)
                return 1;
        }
    }
    return 0;
}

/* Backtracks along the QP step until the filter accepts; the last trial is taken anyway.
 * A trial whose evaluation fails (a coal query without an answer) is rejected like one the
 * filter refuses; if even the shortest one fails, the iterate stays and CSQP_EVAL_FAILED is
 * returned, and CSQP_TIME_BUDGET (the iterate stays too) when the deadline comes before another
 * trial. A trial that leaves an unseen row below zero (unseen_row_violated) is refused whatever
 * the filter says. Returns the accepted point's cost and violation (its constraint values are in
 * s->gt). */
static int line_search(csqp_sqp *s, double *accepted_cost, violation *accepted)
{
    const csqp_model *m = s->m;
    const int N = m->N, nx = m->nx, nu = m->nu;
    double alpha = 1.0, cost = NAN;
    violation v;
    int i, err, failed;
    memcpy(s->Xt, s->X, sizeof(double) * (size_t)nx);
    for (;;) {
        for (i = nx; i < (N + 1) * nx; ++i)
            s->Xt[i] = s->X[i] + alpha * s->sol.x[i];
        for (i = 0; i < N * nu; ++i)
            s->Ut[i] = s->U[i] + alpha * s->sol.u[i];
        /* a trial whose merit overflowed (absurd but finite parameters) is no better than one
         * that failed to evaluate: accepting it would return a usable status with inf cost */
        failed = (err = eval_merit(s, &cost, &v)) || !isfinite(cost) || !isfinite(v.l1);
        if (!failed && ((filter_acceptable(s, cost, v.l1) && !unseen_row_violated(s)) || alpha <= s->opt.min_step)) {
            filter_add(s, cost, v.l1);
            *accepted_cost = cost, *accepted = v;
            break;
        }
        if (failed && alpha <= s->opt.min_step)
            return CSQP_EVAL_FAILED;
        if (isfinite(s->deadline) && now() >= s->deadline)
            return CSQP_TIME_BUDGET; /* no time for a shorter trial: no step, the iterate stays */
        alpha *= 0.5;
    }
    memcpy(s->X, s->Xt, sizeof(double) * (size_t)((N + 1) * nx));
    memcpy(s->U, s->Ut, sizeof(double) * (size_t)(N * nu));
    for (i = 0; i < s->n_duals; ++i)
        s->duals[i] = (1 - alpha) * s->duals[i] + alpha * s->duals_qp[i];
    return 0;
}

/* ------------------------------------------------------------------ solve */

int csqp_sqp_solve(csqp_sqp *s, int max_iter, double budget)
{
    const csqp_model *m;
    const double start = now();
    double tic, cost = NAN; /* unknown until the first linearisation completes */
    violation v = {NAN, NAN}; /* known after the first linearisation */
    int status, elastic = 0, iterations = 0, qp_iterations = 0, ret, err, i;
    double kkt_value = INFINITY, max_slack = 0;
    int retries0 = 0, failures0 = 0; /* the coal external's counts before this solve */
    csqp_sqp_stats *st;
    if (!s)
        return CSQP_ERR_NULL;
    m = s->m, st = &s->stats;
    if (isnan(budget))
        return CSQP_ERR_NONFINITE;
    if (max_iter < 0 || max_iter > CSQP_MAX_ITER_CAP || budget <= 0)
        return CSQP_ERR_ARGUMENT;
    if (!s->have_x0)
        return CSQP_ERR_NO_X0;
    if (!s->have_guess && (err = initial_guess(s)))
        return err;
    memcpy(s->X, s->x0, sizeof(double) * (size_t)m->nx);
    s->have_guess = 1;
    s->n_filter = 0;
    s->qn_have = s->qn_applied = 0;
    if (s->hessian == CSQP_HESSIAN_QUASI_NEWTON) /* each solve starts from Gauss-Newton */
        quasi_newton_restart(s);
    memset(st, 0, sizeof *st);
    st->t_prepare = s->prepared ? s->t_prepare : 0;
    st->failed_node = st->failed_pair = -1;
    if (m->distance_counters)
        m->distance_counters(&retries0, &failures0, NULL);
    s->deadline = start + budget, s->out_of_time = 0; /* INFINITY + start: none */
    for (;;) {
        double linearised;
        tic = now();
        linearised = eval_qp(s);
        if (s->out_of_time) {
            /* the budget ran out inside the linearisation: after a step, that step is the result
             * (its cost, violation and rows are the line search's, as below); before any, the
             * warm start, whose rows are not known */
            st->t_derivatives += now() - tic;
            if (iterations)
                memcpy(s->g, s->gt, sizeof(double) * (size_t)(m->N * m->ng));
            else
                for (i = 0; i < m->N * m->ng; ++i)
                    s->g[i] = NAN;
            kkt_value = NAN;
            status = CSQP_TIME_BUDGET;
            break;
        }
        cost = linearised;
        v = current_violation(s);
        /* the iterate (the warm start, or the last accepted point) cannot be linearised: a failed
         * evaluation (NaN), or values that overflowed (a finite but absurd x0 such as 1e300); a
         * row at +inf (an obstacle at 1e300) is satisfied */
        if (!isfinite(cost) || !isfinite(v.l1)) {
            status = CSQP_EVAL_FAILED;
            break;
        }
        kkt_value = kkt(s, v.inf);
        st->t_derivatives += now() - tic;
        if (!s->n_filter)
            filter_add(s, cost, v.l1);
        if (kkt_value <= s->opt.tolerance) {
            status = CSQP_CONVERGED;
            break;
        }
        if (iterations >= max_iter) {
            status = CSQP_MAX_ITER;
            break;
        }
        if (now() - start >= budget) {
            status = CSQP_TIME_BUDGET;
            break;
        }
        ++iterations;
        tic = now();
        quasi_newton_step(s, iterations, iterations < max_iter);
        ret = qp_solve(s, 0, start + budget, &qp_iterations);
        if (s->qn_applied && ret != CSQP_QP_SOLVED && ret != CSQP_QP_DEADLINE) {
            /* the estimate is convex, but a QP that fails with it gets the Gauss-Newton one
             * before the elastic retry, and the estimate restarts from zero */
            quasi_newton_restart(s);
            ret = qp_solve(s, 0, start + budget, &qp_iterations);
        }
        elastic = 0;
        if (ret != CSQP_QP_SOLVED && ret != CSQP_QP_DEADLINE && m->ng) {
            /* OSQP certifies infeasibility reliably, an interior point less so:
             * any failed hard QP gets the elastic retry. */
            int ret_el = qp_solve(s, 1, start + budget, &qp_iterations);
            elastic = ret_el == CSQP_QP_SOLVED;
            if (elastic || ret_el == CSQP_QP_DEADLINE)
                ret = ret_el;
        }
        st->t_qp += now() - tic;
        if (ret == CSQP_QP_DEADLINE) {
            /* the budget ran out inside the QP: no step (not counted as an iteration); the
             * iterate, its constraint values and cost are those of this linearisation (the warm
             * start or the last accepted point) */
            status = CSQP_TIME_BUDGET;
            elastic = 0;
            --iterations;
            break;
        }
        if (ret != CSQP_QP_SOLVED) {
            status = ret == CSQP_QP_INFEASIBLE ? CSQP_INFEASIBLE : CSQP_QP_FAILED;
            break;
        }
        max_slack = 0;
        if (elastic)
            for (i = 0; i < m->N * m->ng; ++i)
                max_slack = s->sol.s[i] > max_slack ? s->sol.s[i] : max_slack;
        collect_qp_duals(s);
        tic = now();
        err = line_search(s, &cost, &v);
        st->t_line_search += now() - tic;
        if (err == CSQP_EVAL_FAILED) {
            status = err;
            break;
        }
        if (err == CSQP_TIME_BUDGET) { /* no step: the iterate, its rows, cost and KKT are this linearisation's */
            status = CSQP_TIME_BUDGET;
            elastic = 0; /* as for a QP stopped by the deadline: its step was not taken */
            --iterations;
            break;
        }
        if (iterations >= max_iter || now() - start >= budget) {
            /* The iteration limit or the wall-clock budget is spent: return the step without
             * re-linearising (one derivative evaluation less per RTI step, and no evaluation
             * past the deadline); cost, violation and the constraint values are the line
             * search's, the KKT is not known. */
            memcpy(s->g, s->gt, sizeof(double) * (size_t)(m->N * m->ng));
            kkt_value = NAN;
            status = iterations >= max_iter ? CSQP_MAX_ITER : CSQP_TIME_BUDGET;
            break;
        }
    }
    if (status != CSQP_CONVERGED && elastic && max_slack > s->opt.tolerance)
        status = CSQP_INFEASIBLE;
    st->iterations = iterations, st->qp_iterations = qp_iterations, st->elastic = elastic;
    st->kkt = kkt_value, st->cost = cost, st->max_violation = v.inf, st->max_slack = max_slack;
    if (m->distance_counters) {
        int retries, failures, last_pair;
        m->distance_counters(&retries, &failures, &last_pair);
        st->distance_retries = retries - retries0;
        st->failed_pair = failures > failures0 ? last_pair : -1;
    }
    st->t_total = now() - start;
    s->status = status;
    return status;
}

/* ------------------------------------------------------------------ outputs */

static int copy_out(const csqp_sqp *s, double *dst, const double *src, int n)
{
    if (!s || !dst)
        return CSQP_ERR_NULL;
    memcpy(dst, src, sizeof(double) * (size_t)n);
    return 0;
}

int csqp_sqp_n_duals(const csqp_sqp *s) { return s ? s->n_duals : CSQP_ERR_NULL; }
int csqp_sqp_get_u0(const csqp_sqp *s, double *u0) { return copy_out(s, u0, s ? s->U : NULL, s ? s->m->nu : 0); }

int csqp_sqp_get_xs(const csqp_sqp *s, double *xs)
{
    return copy_out(s, xs, s ? s->X : NULL, s ? (s->m->N + 1) * s->m->nx : 0);
}

int csqp_sqp_get_us(const csqp_sqp *s, double *us)
{
    return copy_out(s, us, s ? s->U : NULL, s ? s->m->N * s->m->nu : 0);
}

int csqp_sqp_get_duals(const csqp_sqp *s, double *duals)
{
    return copy_out(s, duals, s ? s->duals : NULL, s ? s->n_duals : 0);
}

int csqp_sqp_get_constraints(const csqp_sqp *s, double *g)
{
    return copy_out(s, g, s ? s->g : NULL, s ? s->m->N * s->m->ng : 0);
}

int csqp_sqp_get_status(const csqp_sqp *s) { return s ? s->status : CSQP_ERR_NULL; }

int csqp_sqp_get_stats(const csqp_sqp *s, csqp_sqp_stats *stats)
{
    if (!s || !stats)
        return CSQP_ERR_NULL;
    *stats = s->stats;
    return 0;
}

const char *csqp_sqp_status_string(int code)
{
    switch (code) {
    case CSQP_CONVERGED: return "converged";
    case CSQP_MAX_ITER: return "max_iter";
    case CSQP_TIME_BUDGET: return "time_budget";
    case CSQP_QP_FAILED: return "qp_failed";
    case CSQP_INFEASIBLE: return "infeasible";
    case CSQP_EVAL_FAILED: return "evaluation failed";
    case CSQP_ERR_NULL: return "NULL pointer argument";
    case CSQP_ERR_NONFINITE: return "NaN or inf in an input";
    case CSQP_ERR_ARGUMENT: return "argument out of range";
    case CSQP_ERR_NO_X0: return "x0 not set";
    case CSQP_ERR_EVAL: return "generated function failed";
    case CSQP_ERR_NO_SOLVE: return "no QP solved yet";
    case CSQP_ERR_NUMERICAL: return "factorisation failed";
    default: return "unknown code";
    }
}

/* du_0 = K dx_0 around the last solve (K row-major nu x nx): the stage-0 Riccati gain of the
 * QP at the final iterate, with the active set of the last QP. Fails before any QP, and when
 * the gain is not finite: the last QP may have failed (an earlier solve's, when this one ran
 * none), and its rows then give a NaN factor although the iterate's data are finite. */
int csqp_sqp_get_feedback_gain(csqp_sqp *s, double *K)
{
    csqp_qp_data d;
    double *Kc;
    int nx, nu, i, j, ret;
    if (!s || !K)
        return CSQP_ERR_NULL;
    if (s->last_qp < 0)
        return CSQP_ERR_NO_SOLVE;
    nx = s->m->nx, nu = s->m->nu;
    Kc = s->scratch; /* nu x nx column-major from the QP, transposed below */
    qp_data(s, s->last_qp, &d);
    ret = csqp_qp_feedback_gain(s->last_qp ? s->qp_elastic : s->qp, &d, Kc);
    if (ret != 0 || !finite_vec(Kc, nu * nx))
        return CSQP_ERR_NUMERICAL;
    for (i = 0; i < nu; ++i)
        for (j = 0; j < nx; ++j)
            K[i * nx + j] = Kc[i + j * nu];
    return 0;
}
