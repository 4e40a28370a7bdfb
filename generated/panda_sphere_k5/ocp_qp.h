/* csqp_qp: stage-wise (OCP-structured) convex QP solver, plain C99.
 *
 * Problem (variables u_0..u_{N-1}, x_1..x_N; x_0 = 0 is fixed):
 *
 *   min  sum_{t=0}^{N-1} [ 0.5 x_t'Q_t x_t + u_t'S_t x_t + 0.5 u_t'R_t u_t + q_t'x_t + r_t'u_t ]
 *        + 0.5 x_N'Q_N x_N + q_N'x_N  (+ sum_{t,i} w_{t,i} s_{t,i} in elastic mode)
 *   s.t. x_{t+1} = A_t x_t + B_t u_t + b_t                  t = 0..N-1
 *        lg_t <= C_t x_t (+ s_t),  s_t >= 0 (elastic only)   t = 1..N
 *        C_t x_t <= ug_t                                     (flag CSQP_QP_UG)
 *        lbu_t <= u_t <= ubu_t                               (flag CSQP_QP_BOXU)
 *        lbx_t <= x_t <= ubx_t, t = 1..N                     (flag CSQP_QP_BOXX)
 *
 * Algorithm: primal-dual interior point (Mehrotra predictor-corrector); each
 * Newton system is solved by a square-root Riccati recursion, O(N (nx+nu)^3).
 *
 * Data layout (all user-owned, read only during csqp_qp_solve):
 *   matrices are dense column-major, stage blocks stored back to back:
 *   A  : N blocks nx x nx        (A_t at A + t*nx*nx)
 *   B  : N blocks nx x nu        (B_t at B + t*nx*nu)
 *   b  : N vectors nx
 *   Q  : N+1 blocks nx x nx      (Q_0 ignored; only the lower triangle is read)
 *   S  : N blocks nu x nx        (S_0 ignored)
 *   R  : N blocks nu x nu        (positive definite; lower triangle read)
 *   q  : N+1 vectors nx (q_0 ignored),  r : N vectors nu
 *   C  : row blocks for t = 1..N, C_t is ng[t] x nx (leading dim ng[t]),
 *        at offset nx * (ng[0] + ... + ng[t-1]) (ng[0] must be 0)
 *   lg, ug, w : sum(ng) entries, row i of node t at (ng[0]+..+ng[t-1]) + i
 *   lbu, ubu  : N*nu (u_t at t*nu);  lbx, ubx : (N+1)*nx (x_t at t*nx, t=0 ignored)
 * Infinite bounds (+-INFINITY, or magnitude >= CSQP_QP_INF) disable a side.
 * NaN anywhere in the data, lg = +inf, ug = -inf, lb > ub or a nonpositive
 * elastic weight is an input error. Arrays for disabled flags may be NULL.
 *
 * Memory: all storage lives in one workspace block sized by
 * csqp_qp_workspace_size(); csqp_qp_solve never allocates. */
#ifndef CSQP_OCP_QP_H
#define CSQP_OCP_QP_H

#include "csqp_prefix.h"

#include <stddef.h>

#define CSQP_QP_INF 1e20

/* dims.flags bits */
#define CSQP_QP_UG 1      /* upper bounds ug on the general rows */
#define CSQP_QP_BOXU 2    /* box bounds on u_t */
#define CSQP_QP_BOXX 4    /* box bounds on x_t, t = 1..N */
#define CSQP_QP_ELASTIC 8 /* L1-penalised slacks on the lower general rows */

/* return / status codes */
#define CSQP_QP_SOLVED 0      /* tolerances met; or, when the iteration broke down numerically
                                 * after it, an iterate met them relative to the problem's scale
                                 * (tol_comp * max(1, max lam), tol_stat * max(1, max w)): that
                                 * iterate is returned and stats hold its residuals */
#define CSQP_QP_MAX_ITER 1    /* last iterate returned, tolerances not met */
#define CSQP_QP_INFEASIBLE 2  /* Farkas certificate found (or lg > ug) */
#define CSQP_QP_NUMERICAL 3   /* factorisation failure or stalled steps */
#define CSQP_QP_DEADLINE 4    /* settings.clock() reached settings.deadline before the tolerances
                               * were met: the last iterate is returned, it is not a solution */
#define CSQP_QP_ERR_INPUT -1  /* NaN / inconsistent data, nothing solved */
#define CSQP_QP_ERR_DIMS -2   /* bad dimensions or workspace too small */

typedef struct {
    int N, nx, nu;
    const int *ng; /* N+1 entries, ng[0] = 0 (x_0 is fixed) */
    int flags;
} csqp_qp_dims;

typedef struct {
    const double *A, *B, *b, *Q, *S, *R, *q, *r;
    const double *C, *lg, *ug, *w;
    const double *lbu, *ubu, *lbx, *ubx;
    /* Optional (NULL: every row): the general rows that may bind, as n_rows strictly ascending
     * flat indices (node t's row i at ng[0] + .. + ng[t-1] + i). Every other row must be a zero
     * row of C with lg <= 0, satisfied for any x (as for a collision pair whose Jacobian is gated
     * off far from the arm): it never enters the iteration, its multiplier is zero and its lg is
     * not read, so that rows which cannot bind cost next to nothing (its C entries are read only
     * where a node's block is cheaper to scan whole). Only without CSQP_QP_UG and
     * CSQP_QP_ELASTIC (an input error otherwise). */
    const int *rows;
    int n_rows;
} csqp_qp_data;

/* Primal-dual solution (also the warm-start guess). Convention: with
 *   L = f + sum_t pi_{t+1}'(A_t x_t + B_t u_t + b_t - x_{t+1})
 *         - lam_lg'(C x + s - lg) - lam_ug'(ug - C x) - lam_s's
 *         - lam_lbu'(u - lbu) - lam_ubu'(ubu - u) - lam_lbx'(x - lbx) - lam_ubx'(ubx - x)
 * the solution satisfies grad L = 0 and all lam >= 0 (zero for disabled sides).
 * Sizes: u N*nu, x (N+1)*nx (x_0 = 0), pi N*nx (pi_{t+1} at t*nx),
 * s, lam_lg, lam_ug, lam_s sum(ng), lam_*bu N*nu, lam_*bx (N+1)*nx (t=0 zero).
 * Pointers for disabled flags may be NULL. */
typedef struct {
    double *u, *x, *pi, *s;
    double *lam_lg, *lam_ug, *lam_s, *lam_lbu, *lam_ubu, *lam_lbx, *lam_ubx;
} csqp_qp_sol;

typedef struct {
    int max_iter;    /* default 50 */
    double tol_stat; /* inf-norm of the Lagrangian gradient, default 1e-8 */
    double tol_eq;   /* inf-norm of dynamics and inequality residuals, default 1e-8 */
    double tol_comp; /* max_k t_k lam_k, default 1e-8 */
    double mu0;      /* cold start: slack t = max(residual, 1), lam = mu0 / t; default 1 */
    double warm_thr; /* warm start: t, lam clipped from below to this; default 1e-2 */
    int objective;   /* compute stats->obj (a pass over the data); default 1 */
    /* wall-clock limit: clock() >= deadline stops the solve with CSQP_QP_DEADLINE (clock in the
     * caller's units, e.g. monotonic seconds), looked at before each iteration, every 4 stages of
     * its factorisation and before its corrector step, so that the limit is overrun by a fraction
     * of an iteration. Default: clock NULL, no limit. About N / 4 + 2 clock() calls per
     * iteration. */
    double deadline;
    double (*clock)(void);
    /* row screening: rows with lg < -screen (satisfied with that margin at z = 0) are left out of
     * the iteration; the solution is then checked against them, and violated ones join for
     * another run from its multipliers, until it satisfies every row: the result solves the whole
     * QP (zero multipliers on the rows left out), at the price of the rows in use. Only without
     * CSQP_QP_UG and CSQP_QP_ELASTIC; default INFINITY: every row. */
    double screen;
    /* stall exit: a run whose stationarity and equality residuals are within 1e3 x their
     * tolerances while its complementarity is above tol_comp and has not halved for `stall_iter`
     * iterations stops with CSQP_QP_NUMERICAL (or its last acceptable iterate, as a numerical
     * breakdown does), for a caller that has a better restart than more iterations (a warm start
     * that can go cold). Seen with nearly parallel active rows whose multiplier moves from one to
     * the other and back every iteration. Default 0: off. */
    int stall_iter;
} csqp_qp_settings;

typedef struct {
    int status, iter;
    double res_stat, res_eq, res_comp, obj; /* obj: NaN unless settings.objective */
    /* optional per-iteration history, caller-owned: hist_cap rows of
     * CSQP_QP_HIST_COLS doubles (res_stat, res_eq, res_comp, alpha, sigma) */
    double *hist;
    int hist_cap;
    int rows, rounds; /* general rows in use at the end, interior-point runs (screening) */
} csqp_qp_stats;
#define CSQP_QP_HIST_COLS 5

typedef struct csqp_qp_ws csqp_qp_ws;

void csqp_qp_default_settings(csqp_qp_settings *set);
/* Bytes needed for a workspace (0 for invalid dims). */
size_t csqp_qp_workspace_size(const csqp_qp_dims *dims);
/* Lay a workspace out in caller memory (8-byte aligned, >= workspace_size
 * bytes). Returns NULL for invalid dims or a too small buffer. */
csqp_qp_ws *csqp_qp_init(void *mem, size_t size, const csqp_qp_dims *dims);
/* Single malloc + init; free with csqp_qp_free. */
csqp_qp_ws *csqp_qp_create(const csqp_qp_dims *dims);
void csqp_qp_free(csqp_qp_ws *ws);

/* Solve. guess == NULL means cold start; with a guess, u, x, s and pi are
 * taken as they are and the multipliers / inequality slacks are clipped to
 * settings.warm_thr (the barrier parameter restarts from their products).
 * settings == NULL uses defaults, stats may be NULL. The solution arrays are
 * always written with finite values unless the return is negative.
 * Returns the status code (also in stats->status). */
int csqp_qp_solve(csqp_qp_ws *ws, const csqp_qp_data *data, const csqp_qp_settings *settings,
                  const csqp_qp_sol *guess, csqp_qp_sol *sol, csqp_qp_stats *stats);

/* Feedback of the first control on the fixed initial state, du_0 = K dx_0 (K is nu x nx,
 * column-major), for the QP `data` (usually the one just solved) with the active set of the
 * last solve's final iterate (Newton weights lam / t). Uses the workspace's factor storage,
 * no allocation. Returns 0, CSQP_QP_ERR_INPUT (bad data, or no solve yet), CSQP_QP_ERR_DIMS
 * (NULL pointers) or CSQP_QP_NUMERICAL (factorisation failure). */
int csqp_qp_feedback_gain(csqp_qp_ws *ws, const csqp_qp_data *data, double *K);

#endif
