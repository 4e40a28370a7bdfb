/* csqp_sqp: the SQP loop of csqp/solver/sqp.py in C99, for one generated OCP.
 *
 * Internal header of a generated solver: the public API is NAME.h, whose
 * functions forward here with the model table of NAME.c. Per iteration:
 * evaluate the stage-wise Gauss-Newton QP blocks at the current point, test
 * KKT (stationarity with the last QP's multipliers, dynamics gaps, collision
 * violation, complementarity), solve the QP with csqp_qp (re-solved with L1
 * slacks when the hard QP fails), then a backtracking filter line search on
 * (cost, L1 infeasibility). Memory is allocated by csqp_sqp_create only. */
#ifndef CSQP_SQP_H
#define CSQP_SQP_H

#include "csqp_prefix.h"

#include <stddef.h> /* size_t */

/* Signatures of CasADi-generated functions (casadi_int = int, casadi_real = double). */
typedef int (*csqp_eval_fn)(const double **arg, double **res, int *iw, double *w, int mem);
typedef int (*csqp_work_fn)(int *sz_arg, int *sz_res, int *sz_iw, int *sz_w);

typedef struct {
    csqp_eval_fn eval;
    csqp_work_fn work;
} csqp_fn;

/* A node function batched over SIMD lanes (codegen/lanes.py): eval(arg, res) evaluates width()
 * nodes, arg[l * n_in + i] / res[l * n_out + o] being lane l's input i / output o. */
#define CSQP_MAX_LANES 4
typedef int (*csqp_lanes_eval_fn)(const double *const *arg, double *const *res);
typedef struct {
    csqp_lanes_eval_fn eval;
    int (*width)(void);
} csqp_lanes_fn;

/* What a generated OCP provides; see codegen/functions.py for the functions. */
typedef struct {
    int N, nx, nu, ng, np, n_obstacles;
    int p_goal, p_x_ref, p_eps, p_obstacles, p_obstacle_velocities; /* offsets inside p */
    const double *x_lb, *x_ub;               /* nx each, NULL: no state bounds */
    const double *u_lb, *u_ub;               /* nu each, NULL: no control bounds */
    const double *p_default;                 /* np */
    const int *node_rows;                    /* N+1 constraint rows per node: 0 at node 0, ng after */
    /* the Jacobian gate of the nodes (OCP._gated): rows 0..gate_rows-1 belong to
     * gate_pairs pairs (row i to pair i % gate_pairs), and a pair whose rows are all at or above
     * jacobian_gate has zero Jacobian rows there; gate_pairs 0: no gate */
    double jacobian_gate;
    int gate_pairs, gate_rows;
    csqp_fn term_merit, gravity;
    csqp_lanes_fn term_qp; /* one node per call (width 1): the lane form (selects, not libm) */
    csqp_lanes_fn run_qp_lanes, run_merit_lanes; /* the running nodes, in lane batches */
    /* the coal external's per-thread counts (csqp_coal_counters); NULL without coal pairs */
    void (*distance_counters)(int *retries, int *failures, int *last_failed_pair);
} csqp_model;

/* Status (>= 0) and error codes (< 0); NAME.h repeats them under its prefix. */
#define CSQP_CONVERGED 0
#define CSQP_MAX_ITER 1
#define CSQP_TIME_BUDGET 2
#define CSQP_QP_FAILED 3
#define CSQP_INFEASIBLE 4
#define CSQP_EVAL_FAILED 5 /* a generated function failed at the iterate (e.g. coal found no answer) */
#define CSQP_ERR_NULL -1      /* a NULL pointer argument */
#define CSQP_ERR_NONFINITE -2 /* NaN or inf in an input */
#define CSQP_ERR_ARGUMENT -3  /* out-of-range value (iterations, budget, index) */
#define CSQP_ERR_NO_X0 -4     /* solve before set_x0 */
#define CSQP_ERR_EVAL -5      /* a generated function reported an error */
#define CSQP_ERR_NO_SOLVE -6  /* a result was asked for before any QP was solved */
#define CSQP_ERR_NUMERICAL -7 /* a factorisation failed (feedback gain) */

#define CSQP_MAX_ITER_CAP 1000 /* bounds the filter's memory */

typedef struct {
    int iterations, qp_iterations, elastic;
    double kkt, cost, max_violation, max_slack; /* kkt NaN: stopped at max_iter after a step */
    double t_total, t_derivatives, t_qp, t_line_search; /* seconds */
    double t_prepare; /* the csqp_sqp_prepare this solve used (not in t_total), else 0 */
    int eval_failures;    /* generated-function calls that failed: rejected trials, a failed linearisation */
    int distance_retries; /* distance queries coal answered only at a looser tolerance */
    int failed_node;      /* the last failure's node (first of its lane batch), -1: none */
    int failed_pair;      /* the last failed query's coal pair (index in coal_shapes.h), -1: none */
} csqp_sqp_stats;

typedef struct {
    double tolerance;      /* KKT, default 1e-6 */
    double elastic_weight; /* L1 price of the slacks, default 1e4 */
    double filter_margin;  /* default 1e-5 */
    double min_step;       /* smallest line-search step, default 2^-10 */
} csqp_sqp_options;

typedef struct csqp_sqp csqp_sqp;

/* create allocates one block; create_in carves the solver out of `size` bytes at `mem` (aligned
 * to 64 bytes, size >= memsize(model)), which stay the caller's: nothing is allocated, and free
 * releases nothing. NULL / 0 for an invalid model (or memory too small or misaligned). */
size_t csqp_sqp_memsize(const csqp_model *model);
csqp_sqp *csqp_sqp_create_in(const csqp_model *model, void *mem, size_t size);
csqp_sqp *csqp_sqp_create(const csqp_model *model);
void csqp_sqp_free(csqp_sqp *s);
int csqp_sqp_get_options(const csqp_sqp *s, csqp_sqp_options *options);
int csqp_sqp_set_options(csqp_sqp *s, const csqp_sqp_options *options);

/* The QP's Hessian: Gauss-Newton (the cost residuals' J'J, the default), or Gauss-Newton plus a
 * per-stage damped BFGS estimate of the curvature it leaves out (the residuals', the dynamics'
 * and the collision rows' second derivatives, from the change of the Lagrangian's gradient
 * between iterates; positive semidefinite; restarted at zero by every solve). */
#define CSQP_HESSIAN_GAUSS_NEWTON 0
#define CSQP_HESSIAN_QUASI_NEWTON 1
int csqp_sqp_set_hessian(csqp_sqp *s, int hessian);
int csqp_sqp_get_hessian(const csqp_sqp *s);

/* Parameters are per node (N+1 vectors of np); `node` selects one, CSQP_ALL_NODES every one. */
#define CSQP_ALL_NODES -1
int csqp_sqp_set_x0(csqp_sqp *s, const double *x0);
int csqp_sqp_set_params(csqp_sqp *s, const double *p);
int csqp_sqp_set_node_params(csqp_sqp *s, int node, const double *p);
int csqp_sqp_set_params_horizon(csqp_sqp *s, const double *p); /* (N+1) x np, node-major */
int csqp_sqp_get_params(const csqp_sqp *s, int node, double *p);
int csqp_sqp_set_goal(csqp_sqp *s, const double *pose);
int csqp_sqp_set_obstacle_pose(csqp_sqp *s, int node, int index, const double *pose);
int csqp_sqp_set_obstacle_velocity(csqp_sqp *s, int node, int index, const double *velocity);
int csqp_sqp_set_eps(csqp_sqp *s, double eps);
int csqp_sqp_set_x_ref(csqp_sqp *s, const double *x_ref);

int csqp_sqp_set_warm_start(csqp_sqp *s, const double *xs, const double *us, const double *duals);
int csqp_sqp_shift_warm_start(csqp_sqp *s);
int csqp_sqp_reset_warm_start(csqp_sqp *s);

/* Preparation phase of a real-time iteration: the node functions of nodes 1..N at the current
 * warm start and parameters, before the measured state is known; the next solve then evaluates
 * only node 0, unless the warm start or the parameters change in between. */
int csqp_sqp_prepare(csqp_sqp *s);
int csqp_sqp_solve(csqp_sqp *s, int max_iter, double time_budget);

int csqp_sqp_n_duals(const csqp_sqp *s);
int csqp_sqp_get_u0(const csqp_sqp *s, double *u0);
int csqp_sqp_get_xs(const csqp_sqp *s, double *xs);
int csqp_sqp_get_us(const csqp_sqp *s, double *us);
int csqp_sqp_get_duals(const csqp_sqp *s, double *duals);
int csqp_sqp_get_constraints(const csqp_sqp *s, double *g);
int csqp_sqp_get_status(const csqp_sqp *s);
int csqp_sqp_get_feedback_gain(csqp_sqp *s, double *K);
int csqp_sqp_get_stats(const csqp_sqp *s, csqp_sqp_stats *stats);
const char *csqp_sqp_status_string(int code);

#endif
