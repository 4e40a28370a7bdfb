/* Stage-wise QP solver: Mehrotra predictor-corrector interior point method
 * with a square-root Riccati recursion for every Newton system. See ocp_qp.h
 * for the problem, the data layout and the sign conventions. */
#include "ocp_qp.h"

#include "dense.h"

#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

/* Inequalities are kept in one flat array of m entries, grouped in segments
 * (empty when the flag is off). Each entry k reads val_k - d_k = t_k >= 0
 * where val = (signed) D z:
 *   LG : C_t x_t + s   (d = lg)      UG : -C_t x_t (d = -ug)   S : s (d = 0)
 *   LBU: u  (d = lbu)  UBU: -u (d = -ubu)   LBX: x (d = lbx)  UBX: -x (d = -ubx) */
enum { SEG_LBU, SEG_UBU, SEG_LBX, SEG_UBX, SEG_UG, SEG_S, SEG_LG, SEG_COUNT };
/* LG comes last: with row screening, the iteration's loops over inequalities stop at the rows in
 * use (mu = seg[SEG_LG] + ngtu), the LG positions past them are never touched. */

#define STALL_NEAR 1e3 /* stall exit: stationarity and equality this close to their tolerances */
#define STEP_FRACTION 0.995 /* fraction to the boundary */
#define ALPHA_STALL 1e-10   /* steps shorter than this mean the method is stuck */
#define EPS_INFEAS 1e-7     /* relative accuracy of a Farkas certificate */
#define W_REFINE 1e6        /* below this Newton weight the Riccati step is accurate enough */
#define GAIN_W_CAP 1e10     /* Newton weights of the feedback gain's factorisation are capped here */

/* A primal-dual point (or step): u N*nu, x (N+1)*nx with x_0 = 0, s sum(ng),
 * pi N*nx, t and lam m. */
typedef struct {
    double *u, *x, *s, *pi, *t, *lam;
} qp_point;

/* Right-hand side of a Newton system: stationarity (ru, rx, rs), dynamics,
 * inequality residual val - d - t and complementarity target residual. */
typedef struct {
    double *ru, *rx, *rs, *rdyn, *rp, *rc;
} qp_rhs;

struct csqp_qp_ws {
    int N, nx, nu, flags;
    int nup, np; /* factor blocks: u rows 0..nup, x rows nup..np, both padded to 4 */
    int ngt, ngmax, m; /* sum(ng), max(ng), inequality count */
    int seg[SEG_COUNT + 1]; /* segment offsets into the flat arrays */
    int *ng, *ngoff;        /* N+1 each */
    /* row screening (settings.screen): the iteration uses ngu[t] rows of node t, at positions
     * uoff[t].. of the compacted row arrays (ngtu in all, mu inequalities); rowmap gives the
     * original (flat) index of each position, inuse flags rows by original index. Without
     * screening, ngu = ng, uoff = ngoff, mu = m and rowmap is the identity. The rows screened
     * are the candidates: data.rows (node t's at cand[coff[t]] .. cand[coff[t+1] - 1]), every
     * row when it is NULL (then cand is the identity and coff = ngoff, as whenever
     * coff[N+1] = ngt); inuse is only read at candidates. */
    int *ngu, *uoff, *rowmap, *inuse, *cand, *coff;
    int ngtu, mu;
    int owns_memory;

    double *L;   /* N+1 blocks np x np: chol of [Rbar Sbar; Sbar' Qbar], P_t at (nup, nup) */
    double *H;   /* N+1 blocks np x np: full symmetric [R_t S_t; S_t' Q_t], zero padded */
    double *XT;  /* N blocks np x nx: [B_t A_t]' (zero padded), copied per solve */
    double *CT;  /* sum(ng) columns of nxp: rows of C_t, zero padded, copied per solve */
    double *LPT; /* N+1 blocks nxp x nxp: transposed factors of P_t */
    double *pp;  /* N+1 vectors nxp: Riccati p_t, zero padded */
    double *vb;  /* 4 np scratch for padded stage vectors */
    double *hc;  /* nxp scratch: a zero-padded x_t for C_t x_t */
    double *Y;   /* np x (nxp + ngmax) scratch: XT L_P and sqrt(W) C' columns */
    double *tmp; /* np scratch */
    int has_iterate; /* a solve has left a primal-dual iterate (for the feedback gain) */

    qp_point it, st, cr; /* iterate, step, refinement correction */
    qp_point keep;       /* last acceptable iterate (see csqp_qp_solve) */
    qp_rhs res, cres;    /* KKT residuals at the iterate, residuals of the step */

    /* per-solve inequality data and Newton weights */
    double *d, *mask, *W, *yk, *val;
    double *wg, *yg, *sden, *sg; /* per general row */
    double *qt, *rt, *p, *wv;    /* Riccati right-hand sides and backward-pass vectors */
};

/* ---------------------------------------------------------------- layout */

static int dims_valid(const csqp_qp_dims *dims)
{
    int t;
    if (!dims || dims->N < 1 || dims->nx < 1 || dims->nu < 1 || !dims->ng)
        return 0;
    if (dims->flags & ~(CSQP_QP_UG | CSQP_QP_BOXU | CSQP_QP_BOXX | CSQP_QP_ELASTIC))
        return 0;
    if (dims->ng[0] != 0)
        return 0;
    for (t = 1; t <= dims->N; ++t)
        if (dims->ng[t] < 0)
            return 0;
    return 1;
}

/* Computes the flat segment offsets; returns m. */
static int segment_offsets(const csqp_qp_dims *dims, int ngt, int seg[SEG_COUNT + 1])
{
    const int N = dims->N, f = dims->flags;
    int sz[SEG_COUNT], k;
    sz[SEG_LG] = ngt;
    sz[SEG_UG] = (f & CSQP_QP_UG) ? ngt : 0;
    sz[SEG_S] = (f & CSQP_QP_ELASTIC) ? ngt : 0;
    sz[SEG_LBU] = sz[SEG_UBU] = (f & CSQP_QP_BOXU) ? N * dims->nu : 0;
    sz[SEG_LBX] = sz[SEG_UBX] = (f & CSQP_QP_BOXX) ? N * dims->nx : 0;
    seg[0] = 0;
    for (k = 0; k < SEG_COUNT; ++k)
        seg[k + 1] = seg[k] + sz[k];
    return seg[SEG_COUNT];
}

/* Carves the workspace out of mem (or just measures it when ws == NULL). */
static size_t layout(const csqp_qp_dims *dims, struct csqp_qp_ws *ws, char *mem)
{
    const int N = dims->N, nx = dims->nx, nu = dims->nu, nup = CSQP_PAD4(nu);
    const int nxp = CSQP_PAD4(nx), np = nup + nxp;
    int t, ngt = 0, ngmax = 0, seg[SEG_COUNT + 1], m;
    size_t off = 0;
    for (t = 0; t <= N; ++t) {
        ngt += dims->ng[t];
        if (dims->ng[t] > ngmax)
            ngmax = dims->ng[t];
    }
    m = segment_offsets(dims, ngt, seg);

#define CARVE(ptr, type, count)                                                         \
    do {                                                                                \
        if (ws)                                                                         \
            ws->ptr = (type *)(void *)(mem + off);                                      \
        off += (((size_t)(count) * sizeof(type)) + 7u) & ~(size_t)7u;                   \
    } while (0)

    off = (sizeof(struct csqp_qp_ws) + 7u) & ~(size_t)7u;
    CARVE(ng, int, N + 1);
    CARVE(ngoff, int, N + 2);
    CARVE(ngu, int, N + 1);
    CARVE(uoff, int, N + 2);
    CARVE(rowmap, int, ngt);
    CARVE(inuse, int, ngt);
    CARVE(cand, int, ngt);
    CARVE(coff, int, N + 2);
    CARVE(L, double, (size_t)(N + 1) * np * np);
    CARVE(H, double, (size_t)(N + 1) * np * np);
    CARVE(XT, double, (size_t)N * np * nx);
    CARVE(CT, double, (size_t)ngt * nxp);
    CARVE(LPT, double, (size_t)(N + 1) * nxp * nxp);
    CARVE(pp, double, (size_t)(N + 1) * nxp);
    CARVE(vb, double, (size_t)4 * np);
    CARVE(hc, double, nxp);
    CARVE(Y, double, (size_t)np * (nxp + ngmax));
    CARVE(tmp, double, np);
#define CARVE_POINT(pt)                                                                 \
    do {                                                                                \
        CARVE(pt.u, double, N * nu);                                                    \
        CARVE(pt.x, double, (N + 1) * nx);                                              \
        CARVE(pt.s, double, ngt);                                                       \
        CARVE(pt.pi, double, N * nx);                                                   \
        CARVE(pt.t, double, m);                                                         \
        CARVE(pt.lam, double, m);                                                       \
    } while (0)
#define CARVE_RHS(r)                                                                    \
    do {                                                                                \
        CARVE(r.ru, double, N * nu);                                                    \
        CARVE(r.rx, double, (N + 1) * nx);                                              \
        CARVE(r.rs, double, ngt);                                                       \
        CARVE(r.rdyn, double, N * nx);                                                  \
        CARVE(r.rp, double, m);                                                         \
        CARVE(r.rc, double, m);                                                         \
    } while (0)
    CARVE_POINT(it);
    CARVE_POINT(st);
    CARVE_POINT(cr);
    CARVE_POINT(keep);
    CARVE_RHS(res);
    CARVE_RHS(cres);
#undef CARVE_POINT
#undef CARVE_RHS
    CARVE(d, double, m);
    CARVE(mask, double, m);
    CARVE(W, double, m);
    CARVE(yk, double, m);
    CARVE(val, double, m);
    CARVE(wg, double, ngt);
    CARVE(yg, double, ngt);
    CARVE(sden, double, ngt);
    CARVE(sg, double, ngt);
    CARVE(qt, double, (N + 1) * nx);
    CARVE(rt, double, N * nu);
    CARVE(p, double, (N + 1) * nx);
    CARVE(wv, double, N * nu);
#undef CARVE

    if (ws) {
        ws->N = N;
        ws->nx = nx;
        ws->nu = nu;
        ws->nup = nup;
        ws->np = np;
        ws->flags = dims->flags;
        ws->ngt = ngt;
        ws->ngmax = ngmax;
        ws->m = m;
        memcpy(ws->seg, seg, sizeof(seg));
        ws->ngoff[0] = ws->uoff[0] = ws->coff[0] = 0;
        for (t = 0; t <= N; ++t) {
            ws->ng[t] = ws->ngu[t] = dims->ng[t];
            ws->ngoff[t + 1] = ws->uoff[t + 1] = ws->coff[t + 1] = ws->ngoff[t] + dims->ng[t];
        }
        ws->ngtu = ngt;
        ws->mu = m;
        for (t = 0; t < ngt; ++t) {
            ws->rowmap[t] = ws->cand[t] = t;
            ws->inuse[t] = 1;
        }
        ws->owns_memory = 0;
    }
    return off;
}

size_t csqp_qp_workspace_size(const csqp_qp_dims *dims)
{
    return dims_valid(dims) ? layout(dims, NULL, NULL) : 0;
}

csqp_qp_ws *csqp_qp_init(void *mem, size_t size, const csqp_qp_dims *dims)
{
    struct csqp_qp_ws *ws = (struct csqp_qp_ws *)mem;
    if (!mem || ((size_t)mem & 7u) || !dims_valid(dims) || size < layout(dims, NULL, NULL))
        return NULL;
    memset(mem, 0, layout(dims, NULL, NULL));
    layout(dims, ws, (char *)mem);
    return ws;
}

csqp_qp_ws *csqp_qp_create(const csqp_qp_dims *dims)
{
    size_t size = csqp_qp_workspace_size(dims);
    void *mem = size ? malloc(size) : NULL;
    csqp_qp_ws *ws = csqp_qp_init(mem, size, dims);
    if (!ws) {
        free(mem);
        return NULL;
    }
    ws->owns_memory = 1;
    return ws;
}

void csqp_qp_free(csqp_qp_ws *ws)
{
    if (ws && ws->owns_memory)
        free(ws);
}

void csqp_qp_default_settings(csqp_qp_settings *set)
{
    set->max_iter = 50;
    set->tol_stat = 1e-8;
    set->tol_eq = 1e-8;
    set->tol_comp = 1e-8;
    set->mu0 = 1.0;
    set->warm_thr = 1e-2;
    set->objective = 1;
    set->deadline = INFINITY;
    set->clock = NULL;
    set->screen = INFINITY;
    set->stall_iter = 0;
}

/* ------------------------------------------------------------ validation */

/* The exponent bits of x plus one exponent unit: the sign bit of the sum is set iff x is inf or
 * NaN (all exponent bits set), so OR-ing these over many entries tests them all without a branch. */
static uint64_t nonfinite_bits(double x)
{
    uint64_t bits;
    memcpy(&bits, &x, sizeof bits);
    return (bits & UINT64_C(0x7ff0000000000000)) + UINT64_C(0x0010000000000000);
}

/* Every entry finite; four independent accumulators (this check reads QP vectors every solve). */
static int all_finite(const double *v, int n)
{
    uint64_t acc0 = 0, acc1 = 0, acc2 = 0, acc3 = 0;
    int i;
    for (i = 0; i + 3 < n; i += 4) {
        acc0 |= nonfinite_bits(v[i]);
        acc1 |= nonfinite_bits(v[i + 1]);
        acc2 |= nonfinite_bits(v[i + 2]);
        acc3 |= nonfinite_bits(v[i + 3]);
    }
    for (; i < n; ++i)
        acc0 |= nonfinite_bits(v[i]);
    return !((acc0 | acc1 | acc2 | acc3) >> 63);
}

/* Bound value -> (d, mask). Returns 0 for NaN or a bound that forbids
 * everything (lower = +inf / upper = -inf). */
static int set_bound(double bnd, double sign, double *d, double *mask)
{
    if (isnan(bnd) || sign * bnd >= CSQP_QP_INF)
        return 0;
    if (sign * bnd <= -CSQP_QP_INF) {
        *d = 0.0;
        *mask = 0.0;
    } else {
        *d = sign * bnd;
        *mask = 1.0;
    }
    return 1;
}

/* Every row is a candidate (a list of them all, ascending, is the identity). */
static int every_row_candidate(const struct csqp_qp_ws *ws) { return ws->coff[ws->N + 1] == ws->ngt; }

/* The candidate rows (ws->cand, ws->coff) from data.rows. Returns 0 or CSQP_QP_ERR_INPUT
 * (indices out of range or not ascending, or a list with UG / ELASTIC). */
static int select_rows(struct csqp_qp_ws *ws, const csqp_qp_data *dt)
{
    const int N = ws->N;
    int t, k = 0, prev = -1;
    if (!dt->rows) {
        if (!every_row_candidate(ws)) {
            for (k = 0; k < ws->ngt; ++k)
                ws->cand[k] = k;
            memcpy(ws->coff, ws->ngoff, sizeof(int) * (size_t)(N + 2));
        }
        return 0;
    }
    if (dt->n_rows < 0 || dt->n_rows > ws->ngt || (ws->flags & (CSQP_QP_UG | CSQP_QP_ELASTIC)))
        return CSQP_QP_ERR_INPUT;
    ws->coff[N + 1] = -1; /* cand is being overwritten: not the identity, even if this list fails */
    for (t = 0; t <= N; ++t) {
        ws->coff[t] = k;
        for (; k < dt->n_rows && dt->rows[k] < ws->ngoff[t + 1]; ++k) {
            if (dt->rows[k] <= prev)
                return CSQP_QP_ERR_INPUT;
            ws->cand[k] = prev = dt->rows[k];
        }
    }
    if (k != dt->n_rows)
        return CSQP_QP_ERR_INPUT;
    ws->coff[N + 1] = k;
    return 0;
}

/* Every entry of C that the candidate rows read (every row: `all`) finite: a node's block at once
 * unless few of its rows are candidates (a row on its own costs ~10x its share of the block). */
static int rows_finite(const struct csqp_qp_ws *ws, const double *C, int all)
{
    const int nx = ws->nx;
    uint64_t bad = 0;
    int t, k, j;
    if (all || every_row_candidate(ws))
        return all_finite(C, ws->ngt * nx);
    for (t = 1; t <= ws->N; ++t) {
        const int ng = ws->ng[t], o = ws->ngoff[t];
        const double *Ct = C + (size_t)nx * o;
        if (8 * (ws->coff[t + 1] - ws->coff[t]) > ng) {
            if (!all_finite(Ct, ng * nx))
                return 0;
            continue;
        }
        for (k = ws->coff[t]; k < ws->coff[t + 1]; ++k)
            for (j = 0; j < nx; ++j)
                bad |= nonfinite_bits(Ct[ws->cand[k] - o + (size_t)j * ng]);
    }
    return !(bad >> 63);
}

/* Checks the data of the candidate rows (`all`: of every row) and the rest, and fills d / mask.
 * Returns 0, CSQP_QP_ERR_INPUT, or CSQP_QP_INFEASIBLE for lg > ug without elastic slacks. */
static int load_data(struct csqp_qp_ws *ws, const csqp_qp_data *dt, int all)
{
    const int N = ws->N, nx = ws->nx, nu = ws->nu, f = ws->flags, ngt = ws->ngt;
    const int *seg = ws->seg;
    const int nrows = all ? ngt : ws->coff[N + 1], *cand = all || every_row_candidate(ws) ? NULL : ws->cand;
    int t, i, k, infeasible = 0;
    uint64_t bad = 0;
    if (!dt->A || !dt->B || !dt->b || !dt->Q || !dt->S || !dt->R || !dt->q || !dt->r)
        return CSQP_QP_ERR_INPUT;
    if (ngt > 0 && (!dt->C || !dt->lg))
        return CSQP_QP_ERR_INPUT;
    if (((f & CSQP_QP_UG) && ngt > 0 && !dt->ug) || ((f & CSQP_QP_ELASTIC) && ngt > 0 && !dt->w) ||
        ((f & CSQP_QP_BOXU) && (!dt->lbu || !dt->ubu)) ||
        ((f & CSQP_QP_BOXX) && (!dt->lbx || !dt->ubx)))
        return CSQP_QP_ERR_INPUT;

    for (k = 0; k < nrows; ++k) {
        i = cand ? cand[k] : k;
        if (!set_bound(dt->lg[i], 1.0, ws->d + seg[SEG_LG] + i, ws->mask + seg[SEG_LG] + i))
            return CSQP_QP_ERR_INPUT;
        if (f & CSQP_QP_UG) {
            if (!set_bound(dt->ug[i], -1.0, ws->d + seg[SEG_UG] + i, ws->mask + seg[SEG_UG] + i))
                return CSQP_QP_ERR_INPUT;
            if (dt->lg[i] > dt->ug[i])
                infeasible = 1;
        }
        if (f & CSQP_QP_ELASTIC) {
            if (!(dt->w[i] > 0.0) || !isfinite(dt->w[i]))
                return CSQP_QP_ERR_INPUT;
            ws->d[seg[SEG_S] + i] = 0.0;
            ws->mask[seg[SEG_S] + i] = 1.0;
        }
    }
    if (f & CSQP_QP_BOXU)
        for (i = 0; i < N * nu; ++i)
            if (!set_bound(dt->lbu[i], 1.0, ws->d + seg[SEG_LBU] + i, ws->mask + seg[SEG_LBU] + i) ||
                !set_bound(dt->ubu[i], -1.0, ws->d + seg[SEG_UBU] + i, ws->mask + seg[SEG_UBU] + i) ||
                dt->lbu[i] > dt->ubu[i])
                return CSQP_QP_ERR_INPUT;
    if (f & CSQP_QP_BOXX)
        for (i = 0; i < N * nx; ++i) {
            const double lo = dt->lbx[nx + i], hi = dt->ubx[nx + i];
            if (!set_bound(lo, 1.0, ws->d + seg[SEG_LBX] + i, ws->mask + seg[SEG_LBX] + i) ||
                !set_bound(hi, -1.0, ws->d + seg[SEG_UBX] + i, ws->mask + seg[SEG_UBX] + i) ||
                lo > hi)
                return CSQP_QP_ERR_INPUT;
        }
    /* the copies below read every entry the solver uses (lower triangles of R and Q, S_t for
     * t > 0, A, B, C) once: their finiteness is tested on the way (into bad) */
    for (t = 0; t <= N; ++t) { /* H_t, mirrored; the R part for t = N and S_0, Q_0 stay zero */
        const int np = ws->np, nup = ws->nup;
        const double *R = dt->R + (size_t)t * nu * nu, *S = dt->S + (size_t)t * nu * nx;
        const double *Q = dt->Q + (size_t)t * nx * nx;
        double *H = ws->H + (size_t)t * np * np;
        int j;
        for (j = 0; j < nu && t < N; ++j)
            for (i = j; i < nu; ++i) {
                H[i + j * np] = H[j + i * np] = R[i + j * nu];
                bad |= nonfinite_bits(R[i + j * nu]);
            }
        for (j = 0; j < nx && t > 0; ++j) {
            for (i = 0; i < nu && t < N; ++i) {
                H[nup + j + i * np] = H[i + (nup + j) * np] = S[i + j * nu];
                bad |= nonfinite_bits(S[i + j * nu]);
            }
            for (i = j; i < nx; ++i) {
                H[nup + i + (nup + j) * np] = H[nup + j + (nup + i) * np] = Q[i + j * nx];
                bad |= nonfinite_bits(Q[i + j * nx]);
            }
        }
    }
    if (ngt > 0 && !rows_finite(ws, dt->C, all))
        return CSQP_QP_ERR_INPUT;
    for (t = 0; t < N; ++t) { /* XT_t = [B_t A_t]', the padding rows stay zero */
        const double *A = dt->A + (size_t)t * nx * nx, *B = dt->B + (size_t)t * nx * nu;
        double *X = ws->XT + (size_t)t * ws->np * nx;
        int p;
        for (i = 0; i < nu; ++i) /* column by column: contiguous reads */
            for (p = 0; p < nx; ++p) {
                X[i + p * ws->np] = B[p + i * nx];
                bad |= nonfinite_bits(B[p + i * nx]);
            }
        for (i = 0; i < nx; ++i)
            for (p = 0; p < nx; ++p) {
                X[ws->nup + i + p * ws->np] = A[p + i * nx];
                bad |= nonfinite_bits(A[p + i * nx]);
            }
    }
    if ((bad >> 63) || !all_finite(dt->b, N * nx) || !all_finite(dt->r, N * nu) || !all_finite(dt->q + nx, N * nx))
        return CSQP_QP_ERR_INPUT;
    return (infeasible && !(f & CSQP_QP_ELASTIC)) ? CSQP_QP_INFEASIBLE : 0;
}

/* The rows the iteration uses (ws->rowmap, ws->ngu, ws->uoff), after load_data: CT holds their
 * rows of C_t as padded columns and the LG segment of d / mask their bounds, at their positions. */
static void load_rows(struct csqp_qp_ws *ws, const csqp_qp_data *dt)
{
    const int nx = ws->nx, nxp = ws->np - ws->nup, lg0 = ws->seg[SEG_LG];
    int t, i, j;
    for (t = 1; t <= ws->N; ++t) {
        const int ng = ws->ng[t], nu_ = ws->ngu[t], o = ws->ngoff[t], u = ws->uoff[t];
        const double *C = dt->C + (size_t)nx * o;
        if (nu_ == ng) /* every row, in order: column by column, contiguous reads */
            for (j = 0; j < nx; ++j)
                for (i = 0; i < ng; ++i)
                    ws->CT[(size_t)(u + i) * nxp + j] = C[i + j * ng];
        else
            for (i = 0; i < nu_; ++i) {
                const int r = ws->rowmap[u + i] - o;
                double *c = ws->CT + (size_t)(u + i) * nxp;
                for (j = 0; j < nx; ++j)
                    c[j] = C[r + j * ng];
            }
        for (i = 0; i < nu_; ++i)
            set_bound(dt->lg[ws->rowmap[u + i]], 1.0, ws->d + lg0 + u + i, ws->mask + lg0 + u + i);
    }
}

/* rowmap, ngu, uoff, ngtu and mu from inuse (at the candidates). */
static void map_rows(struct csqp_qp_ws *ws)
{
    int t, c, k = 0;
    for (t = 0; t <= ws->N; ++t) {
        ws->uoff[t] = k;
        for (c = ws->coff[t]; c < ws->coff[t + 1]; ++c)
            if (ws->inuse[ws->cand[c]])
                ws->rowmap[k++] = ws->cand[c];
        ws->ngu[t] = k - ws->uoff[t];
    }
    ws->uoff[ws->N + 1] = ws->ngtu = k;
    ws->mu = ws->seg[SEG_LG] + k;
}

/* Row screening: with settings.screen finite (and neither upper rows nor elastic slacks), the
 * candidate rows with lg < -screen (satisfied with that margin at z = 0, the SQP's step origin)
 * are left out of the iteration; after it, csqp_qp_solve checks them at the solution and solves
 * again with the violated ones. Selects the rows (inuse, rowmap, ngu); returns the count left
 * out. */
static int screen_rows(struct csqp_qp_ws *ws, const csqp_qp_data *dt, double screen)
{
    int c, out = 0;
    const int can = isfinite(screen) && !(ws->flags & (CSQP_QP_UG | CSQP_QP_ELASTIC));
    for (c = 0; c < ws->coff[ws->N + 1]; ++c) {
        const int i = ws->cand[c];
        ws->inuse[i] = !can || !(dt->lg[i] < -screen);
        out += !ws->inuse[i];
    }
    map_rows(ws);
    return out;
}

/* Every candidate row in use (the last resort of csqp_qp_solve). */
static void use_every_row(struct csqp_qp_ws *ws)
{
    int c;
    for (c = 0; c < ws->coff[ws->N + 1]; ++c)
        ws->inuse[ws->cand[c]] = 1;
    map_rows(ws);
}

/* Candidate rows left out whose value at x is below lg - tol join the rows in use. Returns the
 * number added. */
static int add_violated_rows(struct csqp_qp_ws *ws, const csqp_qp_data *dt, const double *x, double tol)
{
    const int nx = ws->nx;
    int t, c, j, added = 0;
    double *v = ws->val; /* scratch here */
    for (t = 1; t <= ws->N; ++t) {
        const int ng = ws->ng[t], o = ws->ngoff[t], out = ws->coff[t + 1] - ws->coff[t] - ws->ngu[t];
        const int every = 4 * out > ng; /* a row on its own costs ~4x its share of C_t x_t */
        const double *C = dt->C + (size_t)nx * o, *xt = x + t * nx;
        if (!out)
            continue;
        if (every) { /* C_t x_t, every row: contiguous columns */
            memset(v, 0, sizeof(double) * (size_t)ng);
            csqp_gemv_n(ng, nx, 1.0, C, ng, xt, v);
        }
        for (c = ws->coff[t]; c < ws->coff[t + 1]; ++c) {
            const int i = ws->cand[c] - o;
            double value = 0.0;
            if (ws->inuse[o + i])
                continue;
            if (every)
                value = v[i];
            else /* a few rows: each on its own */
                for (j = 0; j < nx; ++j)
                    value += C[i + (size_t)j * ng] * xt[j];
            if (value - dt->lg[o + i] < -tol) {
                ws->inuse[o + i] = 1;
                ++added;
            }
        }
    }
    if (added)
        map_rows(ws);
    return added;
}

/* --------------------------------------------------------------- helpers */

static double norm_inf(const double *v, int n)
{
    double r = 0.0;
    int i;
    for (i = 0; i < n; ++i)
        if (fabs(v[i]) > r)
            r = fabs(v[i]);
    return r;
}

/* Zero padded stage vector [u; x] (np entries) for the padded kernels; u or x
 * NULL means zero. */
static void stage_vec(const struct csqp_qp_ws *ws, const double *u, const double *x, double *zu)
{
    int i;
    for (i = 0; i < ws->np; ++i)
        zu[i] = 0.0;
    if (u)
        memcpy(zu, u, sizeof(double) * (size_t)ws->nu);
    if (x)
        memcpy(zu + ws->nup, x, sizeof(double) * (size_t)ws->nx);
}

/* out = C_t x_t stacked over t = 1..N (sum(ng) entries), as CT_t' x_t with x_t zero padded. */
static void eval_c(const struct csqp_qp_ws *ws, const double *x, double *out)
{
    const int nxp = ws->np - ws->nup;
    double *xp = ws->hc;
    int t, i;
    for (i = ws->nx; i < nxp; ++i)
        xp[i] = 0.0;
    for (t = 1; t <= ws->N; ++t) {
        const int ng = ws->ngu[t], o = ws->uoff[t];
        memcpy(xp, x + t * ws->nx, sizeof(double) * (size_t)ws->nx);
        for (i = 0; i < ng; ++i)
            out[o + i] = 0.0;
        csqp_gemv_tp(nxp, ng, 1.0, ws->CT + (size_t)o * nxp, nxp, xp, out + o);
    }
}

/* val = signed D z for (u, x, s); x_0 is never read. */
static void ineq_eval(const struct csqp_qp_ws *ws, const double *u,
                      const double *x, const double *s, double *val)
{
    const int nx = ws->nx;
    const int *seg = ws->seg;
    int i;
    eval_c(ws, x, val + seg[SEG_LG]);
    for (i = 0; i < seg[SEG_UG + 1] - seg[SEG_UG]; ++i)
        val[seg[SEG_UG] + i] = -val[seg[SEG_LG] + i];
    if (ws->flags & CSQP_QP_ELASTIC)
        for (i = 0; i < ws->ngt; ++i) {
            val[seg[SEG_LG] + i] += s[i];
            val[seg[SEG_S] + i] = s[i];
        }
    for (i = 0; i < seg[SEG_LBU + 1] - seg[SEG_LBU]; ++i) {
        val[seg[SEG_LBU] + i] = u[i];
        val[seg[SEG_UBU] + i] = -u[i];
    }
    for (i = 0; i < seg[SEG_LBX + 1] - seg[SEG_LBX]; ++i) {
        val[seg[SEG_LBX] + i] = x[nx + i];
        val[seg[SEG_UBX] + i] = -x[nx + i];
    }
}

/* y += [B_t A_t] zu = XT_t' zu for a zero-padded stage vector zu. */
static void xdyn(const struct csqp_qp_ws *ws, int t, const double *zu, double *y)
{
    csqp_gemv_tp(ws->np, ws->nx, 1.0, ws->XT + (size_t)t * ws->np * ws->nx, ws->np, zu, y);
}

/* Gradient of the Lagrangian at z: H z + G'pi - D'lam (+ the linear cost
 * terms when affine), stage by stage with the padded blocks. The dual part
 * G'pi - D'lam is formed first; its inf-norm is returned (the Farkas test
 * needs it). */
static double stationarity(struct csqp_qp_ws *ws, const csqp_qp_data *dt, const qp_point *z,
                           int affine, double *ru, double *rx, double *rs)
{
    const int N = ws->N, nx = ws->nx, nu = ws->nu, ngt = ws->ngtu;
    const int np = ws->np, nup = ws->nup, nxp = np - nup;
    const int *seg = ws->seg;
    const int ug = ws->flags & CSQP_QP_UG, elastic = ws->flags & CSQP_QP_ELASTIC;
    const int boxu = ws->flags & CSQP_QP_BOXU, boxx = ws->flags & CSQP_QP_BOXX;
    double *zu = ws->vb, *h = ws->vb + np, dual_norm = 0.0;
    int t, i;

    for (i = 0; i < ngt; ++i) /* lam_lg - lam_ug, yg is scratch here */
        ws->yg[i] = z->lam[seg[SEG_LG] + i] - (ug ? z->lam[seg[SEG_UG] + i] : 0.0);
    memset(rx, 0, sizeof(double) * (size_t)nx);
    for (t = 0; t <= N; ++t) {
        const int ng = ws->ngu[t], o = ws->uoff[t];
        const int c0 = t < N ? 0 : nup, c1 = t > 0 ? np : nup;
        /* dual part: [B'pi_t; A'pi_t - pi_{t-1} - C'(lam_lg - lam_ug)] - box multipliers */
        if (t < N)
            csqp_gemv_np(np, nx, ws->XT + (size_t)t * np * nx, np, z->pi + t * nx, h);
        else
            for (i = 0; i < np; ++i)
                h[i] = 0.0;
        if (t > 0 && ng > 0)
            csqp_gemv_na(nxp, ng, -1.0, ws->CT + (size_t)o * nxp, nxp, ws->yg + o, h + nup);
        if (t < N) {
            double *r = ru + t * nu;
            for (i = 0; i < nu; ++i) {
                r[i] = h[i];
                if (boxu)
                    r[i] -= z->lam[seg[SEG_LBU] + t * nu + i] - z->lam[seg[SEG_UBU] + t * nu + i];
                dual_norm = fabs(r[i]) > dual_norm ? fabs(r[i]) : dual_norm;
            }
        }
        if (t > 0) {
            double *r = rx + t * nx;
            const double *pp = z->pi + (t - 1) * nx;
            for (i = 0; i < nx; ++i) {
                r[i] = h[nup + i] - pp[i];
                if (boxx)
                    r[i] -= z->lam[seg[SEG_LBX] + (t - 1) * nx + i] -
                            z->lam[seg[SEG_UBX] + (t - 1) * nx + i];
                dual_norm = fabs(r[i]) > dual_norm ? fabs(r[i]) : dual_norm;
            }
        }
        /* primal part: H_t [u_t; x_t] (+ [r_t; q_t]) */
        stage_vec(ws, t < N ? z->u + t * nu : NULL, t > 0 ? z->x + t * nx : NULL, zu);
        for (i = 0; i < np; ++i)
            h[i] = 0.0;
        csqp_gemv_na(np, c1 - c0, 1.0, ws->H + (size_t)t * np * np + (size_t)c0 * np, np, zu + c0,
                     h);
        if (t < N)
            for (i = 0; i < nu; ++i)
                ru[t * nu + i] += h[i] + (affine ? dt->r[t * nu + i] : 0.0);
        if (t > 0)
            for (i = 0; i < nx; ++i)
                rx[t * nx + i] += h[nup + i] + (affine ? dt->q[t * nx + i] : 0.0);
    }
    if (elastic) {
        for (i = 0; i < ngt; ++i) {
            rs[i] = -z->lam[seg[SEG_LG] + i] - z->lam[seg[SEG_S] + i];
            dual_norm = fabs(rs[i]) > dual_norm ? fabs(rs[i]) : dual_norm;
        }
        if (affine)
            for (i = 0; i < ngt; ++i)
                rs[i] += dt->w[i];
    }
    return dual_norm;
}

/* KKT residuals at the iterate into ws->res. Returns the inf-norm of the dual
 * part of the stationarity and stores the Farkas value d'lam + b'pi. */
static double residuals(struct csqp_qp_ws *ws, const csqp_qp_data *dt, double *farkas)
{
    const int N = ws->N, nx = ws->nx, nu = ws->nu, m = ws->mu;
    const qp_point *z = &ws->it;
    const qp_rhs *r = &ws->res;
    int t, i;
    double fk = 0.0, dual_norm = stationarity(ws, dt, z, 1, r->ru, r->rx, r->rs);

    for (i = 0; i < N * nx; ++i)
        fk += dt->b[i] * z->pi[i];
    for (i = 0; i < m; ++i)
        fk += ws->d[i] * z->lam[i]; /* d = 0 where masked */
    *farkas = fk;

    for (t = 0; t < N; ++t) { /* A x + B u + b - x_next = XT' [u; x] + b - x_next */
        double *rd = r->rdyn + t * nx;
        stage_vec(ws, z->u + t * nu, t > 0 ? z->x + t * nx : NULL, ws->vb);
        for (i = 0; i < nx; ++i)
            rd[i] = dt->b[t * nx + i] - z->x[(t + 1) * nx + i];
        xdyn(ws, t, ws->vb, rd);
    }
    ineq_eval(ws, z->u, z->x, z->s, ws->val);
    for (i = 0; i < m; ++i)
        r->rp[i] = ws->mask[i] * (ws->val[i] - ws->d[i] - z->t[i]);
    return dual_norm;
}

/* --------------------------------------------------------------- Riccati */

#define LBLK(ws, t) ((ws)->L + (size_t)(t) * (size_t)(ws)->np * (size_t)(ws)->np)
#define PBLK(ws, t) (LBLK(ws, t) + (ws)->nup + (size_t)(ws)->nup * (size_t)(ws)->np)

/* Writes the lower block triangle of the node-t block [Rtil S_t'; S_t Qtil]
 * into M (copied from H_t, so u rows 0..nu, x rows nup..nup+nx), where Rtil
 * and Qtil carry the box weights. The padding u's get a unit diagonal, and so
 * does the whole R part for t = N, so that every node uses the same padded
 * Cholesky. Entries above the diagonal blocks are never written (zero). */
static void build_stage(struct csqp_qp_ws *ws, int t, double *M)
{
    const int N = ws->N, nx = ws->nx, nu = ws->nu, nup = ws->nup, np = ws->np;
    const double *H = ws->H + (size_t)t * np * np;
    int i, j;
    for (j = 0; j < np; ++j) {
        const int i0 = j & ~3;
        memcpy(M + (size_t)j * np + i0, H + (size_t)j * np + i0, sizeof(double) * (size_t)(np - i0));
    }
    for (j = t < N ? nu : 0; j < nup; ++j)
        M[j + j * np] = 1.0;
    if ((ws->flags & CSQP_QP_BOXU) && t < N)
        for (i = 0; i < nu; ++i)
            M[i + i * np] += ws->W[ws->seg[SEG_LBU] + t * nu + i] + ws->W[ws->seg[SEG_UBU] + t * nu + i];
    if (t > 0 && (ws->flags & CSQP_QP_BOXX))
        for (i = 0; i < nx; ++i)
            M[nup + i + (nup + i) * np] += ws->W[ws->seg[SEG_LBX] + (t - 1) * nx + i] +
                                           ws->W[ws->seg[SEG_UBX] + (t - 1) * nx + i];
}

/* Builds and factorises the node-t block. With P_{t+1} = L L':
 *   M = [Rtil S'; S Qtil] + (XT L)(XT L)' + (sqrt(W) C)'(sqrt(W) C) on the x part,
 * then M = chol; its (nup, nup) block is the factor of P_t. The sqrt(W) C'
 * columns are stored right after the nx columns of XT L, so the x block
 * columns take both products in one rank-(nx + ng) update. shift * max(diag
 * Rbar) is added to the R diagonal before factorising. */
static int factor_stage(struct csqp_qp_ws *ws, int t, double shift)
{
    const int N = ws->N, nx = ws->nx, nu = ws->nu, nup = ws->nup, np = ws->np;
    const int nxp = np - nup, ng = t > 0 ? ws->ngu[t] : 0, o = ws->uoff[t];
    const int koff = t < N ? nx : 0;
    double *M = LBLK(ws, t), *Yc = ws->Y + (size_t)np * koff, dmax = 0.0;
    int i, j;
    build_stage(ws, t, M);
    if (t < N) { /* for t = 0 only the u rows are needed */
        const int nr = t > 0 ? np : nup;
        csqp_gemm_nl(nr, nxp, nx, ws->XT + (size_t)t * np * nx, np, PBLK(ws, t + 1), np, ws->Y, np);
        csqp_syrk_ln(nr, 0, nup, nx, ws->Y, np, M, np);
    }
    for (i = 0; i < ng; ++i) { /* only the x rows are read */
        const double sw = sqrt(ws->wg[o + i]), *c = ws->CT + (size_t)(o + i) * nxp;
        double *yi = Yc + (size_t)i * np + nup;
        for (j = 0; j < nxp; ++j)
            yi[j] = sw * c[j];
    }
    if (t > 0 && koff + ng > 0)
        csqp_syrk_ln(np, nup, np, koff + ng, ws->Y, np, M, np);
    if (shift > 0.0) {
        for (i = 0; i < nu; ++i)
            dmax = fabs(M[i + i * np]) > dmax ? fabs(M[i + i * np]) : dmax;
        for (i = 0; i < nu; ++i)
            M[i + i * np] += shift * dmax;
    }
    if (csqp_potrf_lp(np, t > 0 ? np : nup, nu, M, np) != 0)
        return -1;
    if (t > 0) { /* L_P' for the axpy-form products L_P' v of the solves */
        double *U = ws->LPT + (size_t)t * nxp * nxp;
        const double *P = PBLK(ws, t);
        for (j = 0; j < nxp; ++j)
            for (i = 0; i < nxp; ++i)
                U[j + i * nxp] = P[i + (size_t)j * np];
    }
    return 0;
}

/* The factorisation is most of an interior-point iteration (about 0.1 ms for the Panda at
 * N = 20): with a deadline it looks at the clock every FACTOR_CLOCK_STAGES stages, so that a
 * budget is overrun by a few stages' work rather than a whole iteration. */
#define FACTOR_CLOCK_STAGES 4

static int past_deadline(const csqp_qp_settings *set)
{
    return set && set->clock && set->clock() >= set->deadline;
}

/* Factorises the Newton matrix for the current weights W (and wg). Very large
 * weights near convergence can make Rbar numerically indefinite; the node is
 * then refactorised with a diagonal shift just above the rounding level (an
 * inexact Newton step; the residuals stay exact). Returns 0, -1 (numerical) or
 * 1 (set's deadline reached part way: the factor is incomplete, the iterate untouched). */
static int factorize(struct csqp_qp_ws *ws, const csqp_qp_settings *set)
{
    int t;
    for (t = ws->N; t >= 0; --t) {
        if (factor_stage(ws, t, 0.0) != 0 && (t == ws->N || factor_stage(ws, t, 1e-12) != 0))
            return -1;
        if (t > 0 && t % FACTOR_CLOCK_STAGES == 0 && past_deadline(set))
            return 1;
    }
    return 0;
}

/* Solves the factorised LQ system for the right-hand sides ws->qt, ws->rt and
 * the dynamics offsets rdyn; writes out->u, out->x (and out->pi). Stage
 * vectors are kept zero padded (ws->vb, ws->pp) for the padded kernels. */
static void riccati_solve(struct csqp_qp_ws *ws, const double *rdyn, qp_point *out, int want_pi)
{
    const int N = ws->N, nx = ws->nx, nu = ws->nu, nup = ws->nup, np = ws->np, nxp = np - nup;
    double *zu = ws->vb, *v = ws->vb + np, *z = ws->vb + 2 * np, *rb = ws->vb + 3 * np;
    double *g = ws->tmp;
    int t, i;

    for (i = nx; i < nxp; ++i)
        rb[i] = 0.0;
    memcpy(ws->pp + (size_t)N * nxp, ws->qt + N * nx, sizeof(double) * (size_t)nx);
    for (t = N - 1; t >= 0; --t) {
        const double *M = LBLK(ws, t), *Pn = PBLK(ws, t + 1), *pn = ws->pp + (size_t)(t + 1) * nxp;
        double *w = ws->wv + t * nu;
        /* v = P_{t+1} b_t + p_{t+1}, g = [B'v; A'v] */
        memcpy(rb, rdyn + t * nx, sizeof(double) * (size_t)nx);
        csqp_trmv_unp(nxp, ws->LPT + (size_t)(t + 1) * nxp * nxp, nxp, rb, z);
        csqp_trmv_lnp(nxp, Pn, np, z, v);
        for (i = 0; i < nxp; ++i)
            v[i] += pn[i];
        csqp_gemv_np(np, nx, ws->XT + (size_t)t * np * nx, np, v, g);
        for (i = 0; i < nu; ++i)
            w[i] = ws->rt[t * nu + i] + g[i];
        csqp_trsv_ln(nu, M, np, w);
        if (t > 0) { /* the padding of p stays zero: those rows of M are zero */
            double *pt = ws->pp + (size_t)t * nxp;
            for (i = 0; i < nx; ++i)
                pt[i] = ws->qt[t * nx + i] + g[nup + i];
            csqp_gemv_na(nxp, nu, -1.0, M + nup, np, w, pt);
        }
    }

    memset(out->x, 0, sizeof(double) * (size_t)nx);
    for (i = 0; i < np; ++i) /* [u_t; x_t], x_0 = 0 */
        zu[i] = 0.0;
    for (t = 0; t < N; ++t) {
        const double *M = LBLK(ws, t);
        double *ut = out->u + t * nu, *xn = out->x + (t + 1) * nx;
        memcpy(ut, ws->wv + t * nu, sizeof(double) * (size_t)nu);
        if (t > 0)
            csqp_gemv_tp(nxp, nu, 1.0, M + nup, np, zu + nup, ut);
        csqp_trsv_lt(nu, M, np, ut);
        for (i = 0; i < nu; ++i)
            zu[i] = ut[i] = -ut[i];
        memcpy(xn, rdyn + t * nx, sizeof(double) * (size_t)nx);
        xdyn(ws, t, zu, xn);
        memcpy(zu + nup, xn, sizeof(double) * (size_t)nx);
        if (want_pi) { /* pi_{t+1} = P_{t+1} x_{t+1} + p_{t+1} */
            const double *Pn = PBLK(ws, t + 1), *pn = ws->pp + (size_t)(t + 1) * nxp;
            double *dp = out->pi + t * nx;
            csqp_trmv_unp(nxp, ws->LPT + (size_t)(t + 1) * nxp * nxp, nxp, zu + nup, z);
            csqp_trmv_lnp(nxp, Pn, np, z, v);
            for (i = 0; i < nx; ++i)
                dp[i] = v[i] + pn[i];
        }
    }
}

/* ----------------------------------------------------------- Newton step */

/* Newton weights W = lam / t and the row weights wg used by the factorisation.
 * Returns max W. */
static double newton_weights(struct csqp_qp_ws *ws, double cap)
{
    const int *seg = ws->seg, ngt = ws->ngtu;
    double wmax = 0.0;
    int i;
    for (i = 0; i < ws->mu; ++i) {
        ws->W[i] = fmin(ws->mask[i] * ws->it.lam[i] / ws->it.t[i], cap);
        wmax = ws->W[i] > wmax ? ws->W[i] : wmax;
    }
    for (i = 0; i < ngt; ++i) {
        double wl = ws->W[seg[SEG_LG] + i];
        if (ws->flags & CSQP_QP_ELASTIC) { /* slack eliminated: series weight */
            const double w2 = ws->W[seg[SEG_S] + i];
            ws->sden[i] = wl + w2;
            wl = wl * w2 / ws->sden[i];
        }
        ws->wg[i] = wl + ((ws->flags & CSQP_QP_UG) ? ws->W[seg[SEG_UG] + i] : 0.0);
    }
    return wmax;
}

/* Solves the Newton system with right-hand side r (linearised at ws->it) for
 * the step out. Inequalities are eliminated through
 *   dlam = -(rc + lam dt) / t,  dt = D dz + rp,
 * the elastic slacks row by row, and the rest is an LQ problem for Riccati. */
static void newton_step(struct csqp_qp_ws *ws, const qp_rhs *r,
                        qp_point *out, int want_pi)
{
    const int N = ws->N, nx = ws->nx, nu = ws->nu, ngt = ws->ngtu, m = ws->mu;
    const int *seg = ws->seg;
    const int elastic = ws->flags & CSQP_QP_ELASTIC;
    const double *t_ = ws->it.t, *lam = ws->it.lam;
    int t, i;

    for (i = 0; i < m; ++i)
        ws->yk[i] = ws->mask[i] * (lam[i] * r->rp[i] + r->rc[i]) / t_[i];
    for (i = 0; i < ngt; ++i) {
        double yl = ws->yk[seg[SEG_LG] + i];
        if (elastic) {
            /* written without differences of large terms: W_lg ~ 1 / t_lg
             * explodes on rows that end up active */
            const int k = seg[SEG_LG] + i;
            const double w1 = ws->W[k], w2 = ws->W[seg[SEG_S] + i];
            const double rsy = r->rs[i] + ws->yk[seg[SEG_S] + i];
            ws->sg[i] = rsy + ws->mask[k] * r->rc[k] / t_[k];
            yl = (w2 * yl - w1 * rsy) / ws->sden[i];
        }
        ws->yg[i] = yl - ((ws->flags & CSQP_QP_UG) ? ws->yk[seg[SEG_UG] + i] : 0.0);
    }

    /* LQ right-hand sides: stationarity residual + D'y */
    memcpy(ws->rt, r->ru, sizeof(double) * (size_t)(N * nu));
    memcpy(ws->qt, r->rx, sizeof(double) * (size_t)((N + 1) * nx));
    for (t = 1; t <= N; ++t) { /* qt_t += C_t' yg_t */
        const int ng = ws->ngu[t], o = ws->uoff[t], nxp = ws->np - ws->nup;
        double *h = ws->tmp;
        if (ng == 0)
            continue;
        for (i = 0; i < nxp; ++i)
            h[i] = 0.0;
        csqp_gemv_na(nxp, ng, 1.0, ws->CT + (size_t)o * nxp, nxp, ws->yg + o, h);
        for (i = 0; i < nx; ++i)
            ws->qt[t * nx + i] += h[i];
    }
    for (i = 0; i < seg[SEG_LBU + 1] - seg[SEG_LBU]; ++i)
        ws->rt[i] += ws->yk[seg[SEG_LBU] + i] - ws->yk[seg[SEG_UBU] + i];
    for (i = 0; i < seg[SEG_LBX + 1] - seg[SEG_LBX]; ++i)
        ws->qt[nx + i] += ws->yk[seg[SEG_LBX] + i] - ws->yk[seg[SEG_UBX] + i];

    riccati_solve(ws, r->rdyn, out, want_pi);

    if (elastic) { /* recover the eliminated slack step, a = C dx + rp_lg */
        eval_c(ws, out->x, ws->val);
        for (i = 0; i < ngt; ++i) {
            const double a = ws->val[i] + r->rp[seg[SEG_LG] + i];
            out->s[i] = -(ws->sg[i] + ws->W[seg[SEG_LG] + i] * a) / ws->sden[i];
        }
    }
    ineq_eval(ws, out->u, out->x, out->s, out->t);
    for (i = 0; i < m; ++i)
        out->t[i] = ws->mask[i] * (out->t[i] + r->rp[i]);
    if (elastic) /* dt_lg = a + ds without the cancellation */
        for (i = 0; i < ngt; ++i) {
            const int k = seg[SEG_LG] + i;
            const double a = ws->val[i] + r->rp[k];
            out->t[k] = ws->mask[k] * (ws->W[seg[SEG_S] + i] * a - ws->sg[i]) / ws->sden[i];
        }
    for (i = 0; i < m; ++i)
        out->lam[i] = -ws->mask[i] * (r->rc[i] + lam[i] * out->t[i]) / t_[i];
}

/* One step of iterative refinement: with huge weights W the Riccati solve
 * loses accuracy in proportion to W (about 1e-16 W |dz|), which shows up in the
 * stationarity of the step. Its residual (free of W) is re-solved with the
 * same factors when above tol. Returns the residual before the correction. */
static double refine_step(struct csqp_qp_ws *ws, const csqp_qp_data *dt, double tol)
{
    const int N = ws->N, nx = ws->nx, nu = ws->nu, ngt = ws->ngtu, m = ws->mu;
    const qp_rhs *r = &ws->res, *e = &ws->cres;
    qp_point *s = &ws->st, *c = &ws->cr;
    double err;
    int i;
    stationarity(ws, dt, s, 0, e->ru, e->rx, e->rs);
    for (i = 0; i < N * nu; ++i)
        e->ru[i] += r->ru[i];
    for (i = nx; i < (N + 1) * nx; ++i)
        e->rx[i] += r->rx[i];
    for (i = 0; i < ((ws->flags & CSQP_QP_ELASTIC) ? ngt : 0); ++i)
        e->rs[i] += r->rs[i];
    err = norm_inf(e->ru, N * nu);
    if (norm_inf(e->rx + nx, N * nx) > err)
        err = norm_inf(e->rx + nx, N * nx);
    if ((ws->flags & CSQP_QP_ELASTIC) && norm_inf(e->rs, ngt) > err)
        err = norm_inf(e->rs, ngt);
    if (err <= tol)
        return err;
    newton_step(ws, e, c, 1); /* rdyn, rp, rc of the step are zero */
    for (i = 0; i < N * nu; ++i)
        s->u[i] += c->u[i];
    for (i = nx; i < (N + 1) * nx; ++i)
        s->x[i] += c->x[i];
    for (i = 0; i < ngt; ++i)
        s->s[i] += c->s[i];
    for (i = 0; i < N * nx; ++i)
        s->pi[i] += c->pi[i];
    for (i = 0; i < m; ++i) {
        s->t[i] += c->t[i];
        s->lam[i] += c->lam[i];
    }
    return err;
}

/* Largest alpha in (0, 1] keeping t + alpha dt and lam + alpha dlam >= 0. */
static double max_step(const struct csqp_qp_ws *ws)
{
    const double *t = ws->it.t, *lam = ws->it.lam, *dt = ws->st.t, *dlam = ws->st.lam;
    double a = 1.0;
    int i;
    for (i = 0; i < ws->mu; ++i) {
        if (dt[i] < 0.0 && a * dt[i] < -t[i])
            a = -t[i] / dt[i];
        if (dlam[i] < 0.0 && a * dlam[i] < -lam[i])
            a = -lam[i] / dlam[i];
    }
    return a;
}

static int point_finite(const struct csqp_qp_ws *ws, const qp_point *z)
{
    const int N = ws->N, nx = ws->nx, nu = ws->nu;
    return all_finite(z->u, N * nu) && all_finite(z->x, (N + 1) * nx) && all_finite(z->s, ws->ngtu) &&
           all_finite(z->pi, N * nx) && all_finite(z->t, ws->mu) && all_finite(z->lam, ws->mu);
}

static void copy_point(const struct csqp_qp_ws *ws, qp_point *dst, const qp_point *src)
{
    const int N = ws->N, nx = ws->nx, nu = ws->nu;
    memcpy(dst->u, src->u, sizeof(double) * (size_t)(N * nu));
    memcpy(dst->x, src->x, sizeof(double) * (size_t)((N + 1) * nx));
    memcpy(dst->s, src->s, sizeof(double) * (size_t)ws->ngtu);
    memcpy(dst->pi, src->pi, sizeof(double) * (size_t)(N * nx));
    memcpy(dst->t, src->t, sizeof(double) * (size_t)ws->mu);
    memcpy(dst->lam, src->lam, sizeof(double) * (size_t)ws->mu);
}

static void axpy(int n, double a, const double *x, double *y)
{
    int i;
    for (i = 0; i < n; ++i)
        y[i] += a * x[i];
}

/* ------------------------------------------------------------ start/end */

/* The starting point from the guess g (NULL: cold). internal_lam (or NULL): multipliers in the
 * workspace's segment layout, LG part in the caller's row order, instead of g's. */
static void initialize(struct csqp_qp_ws *ws, const csqp_qp_data *dt, const csqp_qp_settings *set,
                       const csqp_qp_sol *g, const double *internal_lam)
{
    const int N = ws->N, nx = ws->nx, nu = ws->nu, ngt = ws->ngt;
    const int *seg = ws->seg;
    const double *lam_in[SEG_COUNT] = {0};
    const double thr = g ? set->warm_thr : 1.0;
    qp_point *z = &ws->it;
    int k, i, src;

    memset(z->u, 0, sizeof(double) * (size_t)(N * nu));
    memset(z->x, 0, sizeof(double) * (size_t)((N + 1) * nx));
    memset(z->s, 0, sizeof(double) * (size_t)ws->ngtu);
    memset(z->pi, 0, sizeof(double) * (size_t)(N * nx));
    if (g) {
        if (g->u)
            memcpy(z->u, g->u, sizeof(double) * (size_t)(N * nu));
        if (g->x)
            memcpy(z->x + nx, g->x + nx, sizeof(double) * (size_t)(N * nx));
        if (g->s && (ws->flags & CSQP_QP_ELASTIC))
            memcpy(z->s, g->s, sizeof(double) * (size_t)ngt);
        if (g->pi)
            memcpy(z->pi, g->pi, sizeof(double) * (size_t)(N * nx));
        lam_in[SEG_LG] = g->lam_lg;
        lam_in[SEG_UG] = g->lam_ug;
        lam_in[SEG_S] = g->lam_s;
        lam_in[SEG_LBU] = g->lam_lbu;
        lam_in[SEG_UBU] = g->lam_ubu;
        lam_in[SEG_LBX] = g->lam_lbx ? g->lam_lbx + nx : NULL;
        lam_in[SEG_UBX] = g->lam_ubx ? g->lam_ubx + nx : NULL;
        if (internal_lam)
            for (k = 0; k < SEG_COUNT; ++k)
                lam_in[k] = internal_lam + seg[k];
        /* a non-finite guess is ignored rather than propagated */
        if (!all_finite(z->u, N * nu) || !all_finite(z->x, (N + 1) * nx) || !all_finite(z->s, ws->ngtu) ||
            !all_finite(z->pi, N * nx)) {
            memset(z->u, 0, sizeof(double) * (size_t)(N * nu));
            memset(z->x, 0, sizeof(double) * (size_t)((N + 1) * nx));
            memset(z->s, 0, sizeof(double) * (size_t)ws->ngtu);
            memset(z->pi, 0, sizeof(double) * (size_t)(N * nx));
        }
    }
    ineq_eval(ws, z->u, z->x, z->s, ws->val);
    for (k = 0; k < SEG_COUNT; ++k)
        for (i = seg[k]; i < (k == SEG_LG ? ws->mu : seg[k + 1]); ++i) {
            const double r = ws->val[i] - ws->d[i];
            const double *li = lam_in[k];
            if (ws->mask[i] == 0.0) {
                z->t[i] = 1.0;
                z->lam[i] = 0.0;
                continue;
            }
            z->t[i] = r > thr ? r : thr;
            /* guesses are in the caller's row order; the LG positions in use follow rowmap */
            src = k == SEG_LG ? ws->rowmap[i - seg[k]] : i - seg[k];
            if (li && isfinite(li[src]))
                z->lam[i] = li[src] > thr ? li[src] : thr;
            else if ((k == SEG_S || k == SEG_LG) && (ws->flags & CSQP_QP_ELASTIC))
                z->lam[i] = 0.5 * dt->w[i - seg[k]]; /* slack stationarity holds */
            else
                z->lam[i] = (g ? thr : set->mu0) / z->t[i];
        }
}

static double objective(const struct csqp_qp_ws *ws, const csqp_qp_data *dt)
{
    const int N = ws->N, nx = ws->nx, nu = ws->nu;
    const qp_point *z = &ws->it;
    double f = 0.0, *h = ws->tmp;
    int t, i;
    for (t = 0; t < N; ++t) {
        const double *ut = z->u + t * nu;
        memset(h, 0, sizeof(double) * (size_t)nu);
        csqp_symv_l(nu, dt->R + (size_t)t * nu * nu, nu, ut, h);
        for (i = 0; i < nu; ++i)
            h[i] = 0.5 * h[i] + dt->r[t * nu + i];
        if (t > 0)
            csqp_gemv_n(nu, nx, 1.0, dt->S + (size_t)t * nu * nx, nu, z->x + t * nx, h);
        for (i = 0; i < nu; ++i)
            f += ut[i] * h[i];
    }
    for (t = 1; t <= N; ++t) {
        const double *xt = z->x + t * nx;
        memset(h, 0, sizeof(double) * (size_t)nx);
        csqp_symv_l(nx, dt->Q + (size_t)t * nx * nx, nx, xt, h);
        for (i = 0; i < nx; ++i)
            f += xt[i] * (0.5 * h[i] + dt->q[t * nx + i]);
    }
    if (ws->flags & CSQP_QP_ELASTIC)
        for (i = 0; i < ws->ngt; ++i)
            f += dt->w[i] * z->s[i];
    return f;
}

static void copy_out(double *dst, const double *src, int n)
{
    if (dst)
        memcpy(dst, src, sizeof(double) * (size_t)n);
}

static void write_solution(const struct csqp_qp_ws *ws, csqp_qp_sol *sol)
{
    const int N = ws->N, nx = ws->nx, nu = ws->nu, ngt = ws->ngt, f = ws->flags;
    const int *seg = ws->seg;
    const qp_point *z = &ws->it;
    if (!sol)
        return;
    copy_out(sol->u, z->u, N * nu);
    copy_out(sol->x, z->x, (N + 1) * nx);
    copy_out(sol->pi, z->pi, N * nx);
    if (sol->lam_lg) { /* rows left out by the screening have lam = 0 */
        int i;
        memset(sol->lam_lg, 0, sizeof(double) * (size_t)ngt);
        for (i = 0; i < ws->ngtu; ++i)
            sol->lam_lg[ws->rowmap[i]] = z->lam[seg[SEG_LG] + i];
    }
    if (f & CSQP_QP_UG)
        copy_out(sol->lam_ug, z->lam + seg[SEG_UG], ngt);
    if (f & CSQP_QP_ELASTIC) {
        copy_out(sol->s, z->s, ngt);
        copy_out(sol->lam_s, z->lam + seg[SEG_S], ngt);
    }
    if (f & CSQP_QP_BOXU) {
        copy_out(sol->lam_lbu, z->lam + seg[SEG_LBU], N * nu);
        copy_out(sol->lam_ubu, z->lam + seg[SEG_UBU], N * nu);
    }
    if (f & CSQP_QP_BOXX) {
        if (sol->lam_lbx) {
            memset(sol->lam_lbx, 0, sizeof(double) * (size_t)nx);
            copy_out(sol->lam_lbx + nx, z->lam + seg[SEG_LBX], N * nx);
        }
        if (sol->lam_ubx) {
            memset(sol->lam_ubx, 0, sizeof(double) * (size_t)nx);
            copy_out(sol->lam_ubx + nx, z->lam + seg[SEG_UBX], N * nx);
        }
    }
}

/* ----------------------------------------------------------------- solve */

/* One interior-point run over the rows in use, from the guess (initialize), counting iterations
 * from iter0 (the limit and the history are over all runs of a solve). Returns the status;
 * *iter_out is the iteration count after it, res the final residuals. */
static int ipm(struct csqp_qp_ws *ws, const csqp_qp_data *data, const csqp_qp_settings *set,
               const csqp_qp_sol *guess, const double *internal_lam, int status, int iter0,
               int *iter_out, double res[3], csqp_qp_stats *stats)
{
    const int N = ws->N, nx = ws->nx, nu = ws->nu, m = ws->mu;
    qp_point *z = &ws->it, *st = &ws->st;
    int m_act = 0, iter, i, have_keep = 0, stalled = 0;
    double res_stat = 0.0, res_eq = 0.0, res_comp = 0.0, price_scale = 1.0, kept[3] = {0.0, 0.0, 0.0};
    double best_comp = INFINITY;

    load_rows(ws, data);
    initialize(ws, data, set, guess, internal_lam);
    ws->has_iterate = 1;
    for (i = 0; i < m; ++i)
        m_act += ws->mask[i] != 0.0;
    /* An iterate is acceptable when it meets the tolerances relative to the problem's scale:
     * complementarity relative to the largest multiplier, stationarity relative to the slack prices
     * in elastic mode. Driving rows with large multipliers to the absolute targets can push their
     * slacks t to 1e-13 and the Newton weights lam / t past 1e16, where the Riccati steps are
     * rounding noise: when the iteration then breaks down, the last acceptable iterate is returned
     * as solved instead of a failure. */
    for (i = 0; i < ((ws->flags & CSQP_QP_ELASTIC) ? ws->ngt : 0); ++i)
        price_scale = data->w[i] > price_scale ? data->w[i] : price_scale;

    for (iter = iter0; status != CSQP_QP_INFEASIBLE; ++iter) {
        double farkas, dual_norm, mu = 0.0, alpha, sigma = 0.0, wmax, lam_scale;
        const qp_rhs *r = &ws->res;
        status = CSQP_QP_MAX_ITER;
        dual_norm = residuals(ws, data, &farkas);
        res_stat = norm_inf(r->ru, N * nu);
        if (norm_inf(r->rx + nx, N * nx) > res_stat)
            res_stat = norm_inf(r->rx + nx, N * nx);
        if ((ws->flags & CSQP_QP_ELASTIC) && norm_inf(r->rs, ws->ngt) > res_stat)
            res_stat = norm_inf(r->rs, ws->ngt);
        res_eq = norm_inf(r->rdyn, N * nx);
        if (norm_inf(r->rp, m) > res_eq)
            res_eq = norm_inf(r->rp, m);
        res_comp = 0.0, lam_scale = 1.0;
        for (i = 0; i < m; ++i) {
            const double c = z->t[i] * z->lam[i];
            mu += c;
            if (c > res_comp)
                res_comp = c;
            if (ws->mask[i] * z->lam[i] > lam_scale)
                lam_scale = z->lam[i];
        }
        mu = m_act ? mu / m_act : 0.0;

        if (res_stat <= set->tol_stat && res_eq <= set->tol_eq && res_comp <= set->tol_comp) {
            status = CSQP_QP_SOLVED;
            break;
        }
        if (res_stat <= set->tol_stat * price_scale && res_eq <= set->tol_eq && res_comp <= set->tol_comp * lam_scale) {
            copy_point(ws, &ws->keep, z);
            kept[0] = res_stat, kept[1] = res_eq, kept[2] = res_comp, have_keep = 1;
        }
        if (res_eq > set->tol_eq && farkas > 0.0 && dual_norm <= EPS_INFEAS * farkas) {
            status = CSQP_QP_INFEASIBLE;
            break;
        }
        if (iter >= set->max_iter)
            break;
        if (set->stall_iter > 0 && res_comp > set->tol_comp && res_stat <= STALL_NEAR * set->tol_stat * price_scale &&
            res_eq <= STALL_NEAR * set->tol_eq) {
            if (res_comp <= 0.5 * best_comp)
                best_comp = res_comp, stalled = 0;
            else if (++stalled >= set->stall_iter) {
                status = CSQP_QP_NUMERICAL;
                break;
            }
        }
        if (past_deadline(set)) {
            status = CSQP_QP_DEADLINE;
            break;
        }

        wmax = newton_weights(ws, INFINITY);
        i = factorize(ws, set);
        if (i != 0) {
            status = i > 0 ? CSQP_QP_DEADLINE : CSQP_QP_NUMERICAL;
            break;
        }
        /* predictor: pure Newton (affine scaling) direction */
        for (i = 0; i < m; ++i)
            r->rc[i] = z->t[i] * z->lam[i];
        newton_step(ws, r, st, 0);
        if (m_act > 0) {
            double mu_aff = 0.0;
            alpha = max_step(ws);
            for (i = 0; i < m; ++i)
                mu_aff += (z->t[i] + alpha * st->t[i]) * (z->lam[i] + alpha * st->lam[i]);
            mu_aff /= m_act;
            sigma = mu > 0.0 ? mu_aff / mu : 0.0;
            sigma = sigma > 1.0 ? 1.0 : sigma * sigma * sigma;
            /* corrector: centring + second-order term */
            for (i = 0; i < m; ++i)
                r->rc[i] = ws->mask[i] * (z->t[i] * z->lam[i] + st->t[i] * st->lam[i] - sigma * mu);
        }
        if (past_deadline(set)) { /* the corrector and refinement cost as much again */
            status = CSQP_QP_DEADLINE;
            break;
        }
        newton_step(ws, r, st, 1);
        if (wmax > W_REFINE)
            refine_step(ws, data, 0.1 * set->tol_stat);
        if (!point_finite(ws, st)) {
            status = CSQP_QP_NUMERICAL;
            break;
        }
        alpha = max_step(ws);
        if (alpha < 1.0) /* fraction to the boundary, closer to 1 as mu -> 0 (IPOPT's tau rule) */
            alpha *= fmax(STEP_FRACTION, 1.0 - mu);
        if (stats && stats->hist && iter < stats->hist_cap) {
            double *h = stats->hist + (size_t)iter * CSQP_QP_HIST_COLS;
            h[0] = res_stat;
            h[1] = res_eq;
            h[2] = res_comp;
            h[3] = alpha;
            h[4] = sigma;
        }
        if (alpha < ALPHA_STALL) {
            status = CSQP_QP_NUMERICAL;
            break;
        }
        axpy(N * nu, alpha, st->u, z->u);
        axpy(N * nx, alpha, st->x + nx, z->x + nx);
        axpy(ws->ngtu, alpha, st->s, z->s);
        axpy(N * nx, alpha, st->pi, z->pi);
        axpy(m, alpha, st->t, z->t);
        axpy(m, alpha, st->lam, z->lam);
    }

    if (status == CSQP_QP_NUMERICAL && have_keep) {
        copy_point(ws, z, &ws->keep);
        res_stat = kept[0], res_eq = kept[1], res_comp = kept[2];
        status = CSQP_QP_SOLVED;
    }
    res[0] = res_stat, res[1] = res_eq, res[2] = res_comp;
    *iter_out = iter;
    return status;
}

int csqp_qp_solve(csqp_qp_ws *ws, const csqp_qp_data *data, const csqp_qp_settings *settings,
                  const csqp_qp_sol *guess, csqp_qp_sol *sol, csqp_qp_stats *stats)
{
    csqp_qp_settings set;
    csqp_qp_sol again;
    int N, nx, m, iter = 0, status, left_out, rounds = 1, i;
    double res[3] = {0.0, 0.0, 0.0};

    if (!ws || !data)
        return CSQP_QP_ERR_DIMS;
    if (settings)
        set = *settings;
    else
        csqp_qp_default_settings(&set);
    N = ws->N, nx = ws->nx;

    status = select_rows(ws, data);
    if (!status)
        status = load_data(ws, data, 0);
    if (status == CSQP_QP_ERR_INPUT) {
        if (stats)
            stats->status = status;
        return status;
    }
    /* the refinement step has no dynamics, inequality or complementarity residual (entries past
     * the candidate rows are never in use) */
    m = ws->seg[SEG_LG] + ws->coff[N + 1];
    memset(ws->cres.rdyn, 0, sizeof(double) * (size_t)(N * nx));
    memset(ws->cres.rp, 0, sizeof(double) * (size_t)m);
    memset(ws->cres.rc, 0, sizeof(double) * (size_t)m);
    left_out = screen_rows(ws, data, set.screen);
    status = ipm(ws, data, &set, guess, NULL, status, 0, &iter, res, stats);
    /* Rows left out that the solution violates join, and the solve runs again from this one's
     * multipliers (the primal start as the caller's): the returned point then satisfies every
     * row, and with zero multipliers on the rows left out it solves the whole QP. */
    while (left_out && status == CSQP_QP_SOLVED) {
        const int lg0 = ws->seg[SEG_LG];
        double *lam = ws->keep.lam; /* free between runs */
        if (guess)
            again = *guess;
        else
            memset(&again, 0, sizeof again);
        memcpy(lam, ws->it.lam, sizeof(double) * (size_t)lg0);
        memset(lam + lg0, 0, sizeof(double) * (size_t)ws->ngt);
        for (i = 0; i < ws->ngtu; ++i)
            lam[lg0 + ws->rowmap[i]] = ws->it.lam[lg0 + i];
        memcpy(ws->keep.pi, ws->it.pi, sizeof(double) * (size_t)(N * nx));
        again.pi = ws->keep.pi;
        i = add_violated_rows(ws, data, ws->it.x, set.tol_eq);
        if (!i)
            break;
        left_out -= i;
        if (rounds >= 2) { /* a third run takes every row: the runs stay at most three */
            use_every_row(ws);
            left_out = 0;
        }
        ++rounds;
        status = ipm(ws, data, &set, &again, lam, status, iter, &iter, res, stats);
    }
    if ((left_out || rounds > 1) && (status == CSQP_QP_NUMERICAL || status == CSQP_QP_MAX_ITER)) {
        /* a run over fewer rows broke down (rounding, at tight tolerances) or used up the
         * iterations: every row, from the caller's guess, with max_iter more iterations, so that
         * screening does not fail where the whole QP does not */
        csqp_qp_settings more = set;
        more.max_iter = set.max_iter + iter;
        use_every_row(ws);
        left_out = 0;
        ++rounds;
        status = ipm(ws, data, &more, guess, NULL, CSQP_QP_SOLVED, iter, &iter, res, stats);
    }
    write_solution(ws, sol);
    if (stats) {
        stats->status = status;
        stats->iter = iter;
        stats->res_stat = res[0];
        stats->res_eq = res[1];
        stats->res_comp = res[2];
        stats->obj = set.objective ? objective(ws, data) : NAN;
        stats->rows = ws->ngtu;
        stats->rounds = rounds;
    }
    return status;
}

/* The stage-0 Riccati gain K = -(Rbar_0)^-1 (S_0 + B_0' P_1 A_0), Rbar_0 = R_0 + B_0' P_1 B_0
 * (+ box weights), refactorised for `data` with the Newton weights lam / t of the last
 * solve's final iterate standing in for its active set: du_0 = K dx_0 to first order. */
int csqp_qp_feedback_gain(csqp_qp_ws *ws, const csqp_qp_data *data, double *K)
{
    int nx, nu, nup, np, i, j, k, status;
    const double *Y, *L0;
    double *col;
    if (!ws || !data || !K)
        return CSQP_QP_ERR_DIMS;
    if (!ws->has_iterate)
        return CSQP_QP_ERR_INPUT;
    status = load_data(ws, data, 1); /* every row: data.rows may differ from the last solve's */
    if (status == CSQP_QP_ERR_INPUT)
        return status;
    load_rows(ws, data); /* the rows of the last solve's final iterate */
    /* capped: rows this strongly active stay enforced to 1e-10 relative, and weights of 1e16 and
     * more (a solve converged far below its tolerances) would leave the factor at rounding noise */
    newton_weights(ws, GAIN_W_CAP);
    if (factorize(ws, NULL) != 0)
        return CSQP_QP_NUMERICAL;
    nx = ws->nx, nu = ws->nu, nup = ws->nup, np = ws->np;
    csqp_gemm_nl(np, np - nup, nx, ws->XT, np, PBLK(ws, 1), np, ws->Y, np); /* [B' L; A' L] */
    Y = ws->Y, L0 = LBLK(ws, 0), col = ws->tmp;
    for (j = 0; j < nx; ++j) {
        for (i = 0; i < nu; ++i) {
            double c = data->S[i + j * nu];
            for (k = 0; k < nx; ++k)
                c += Y[i + k * np] * Y[nup + j + k * np];
            col[i] = c;
        }
        csqp_trsv_ln(nu, L0, np, col);
        csqp_trsv_lt(nu, L0, np, col);
        for (i = 0; i < nu; ++i)
            K[i + j * nu] = -col[i];
    }
    return 0;
}
