/* Random call sequences over the generated panda_sphere_k5 C API, built by tests/test_generated.py
 * with ASan + UBSan (no recovery) and malloc counting (-Wl,--wrap).
 *
 * usage: api_fuzz SEED CALLS
 *
 * A xorshift generator seeded by SEED picks CALLS calls of the public API (setters per node and
 * for all nodes, warm starts, shift / reset, solve with garbage budgets and limits, RTI, prepare,
 * every getter, options, status strings), with doubles drawn from a nasty set (NaN, +-inf,
 * subnormals, +-1e300, -0.0) or from realistic ranges, rotations that are not orthonormal, poses
 * that teleport, out-of-range indices and NULL pointers. Checked after every call: the return
 * code is one the header documents; after a usable solve status (converged, max_iter,
 * time_budget) every output is finite (the constraint values may be +inf, for an obstacle
 * placed at 1e300, never NaN); nothing allocates after create (the checks: tests/c/api_invariants.h).
 * Prints a summary; aborts at the first violation, printing the call number (a failing SEED replays it). */
#include <stdint.h>

#include "api_invariants.h"
#include "malloc_count.h"
#include "xorshift.h"

static int below(int n) { return (int)(next() % (uint64_t)n); }
static double uniform(double lo, double hi) { return lo + (hi - lo) * (double)(next() >> 11) / 9007199254740992.0; }

static double nasty(void)
{
    static const double values[] = {NAN, INFINITY, -INFINITY, 4.9e-324, -4.9e-324, 2.2e-308, 1e300, -1e300, -0.0, 0.0, 1e-12, 1e12};
    return values[below((int)(sizeof values / sizeof values[0]))];
}

/* mostly realistic numbers in [lo, hi], sometimes a nasty one */
static double draw(double lo, double hi) { return below(16) == 0 ? nasty() : uniform(lo, hi); }

static void fill(double *x, int n, double lo, double hi)
{
    int i;
    for (i = 0; i < n; ++i)
        x[i] = draw(lo, hi);
}

/* a pose: position near the arm, rotation orthonormal (a random axis-angle) or plain garbage */
static void pose(double *p)
{
    double axis[3], c, s, angle, t;
    int i;
    fill(p, 3, -1.5, 1.5);
    if (below(4) == 0) {
        fill(p + 3, 9, -2.0, 2.0);
        return;
    }
    for (i = 0; i < 3; ++i)
        axis[i] = uniform(-1, 1);
    t = sqrt(axis[0] * axis[0] + axis[1] * axis[1] + axis[2] * axis[2]) + 1e-12;
    for (i = 0; i < 3; ++i)
        axis[i] /= t;
    angle = uniform(-3.2, 3.2), c = cos(angle), s = sin(angle), t = 1 - c;
    /* column-major */
    p[3] = c + axis[0] * axis[0] * t, p[4] = axis[1] * axis[0] * t + axis[2] * s, p[5] = axis[2] * axis[0] * t - axis[1] * s;
    p[6] = axis[0] * axis[1] * t - axis[2] * s, p[7] = c + axis[1] * axis[1] * t, p[8] = axis[2] * axis[1] * t + axis[0] * s;
    p[9] = axis[0] * axis[2] * t + axis[1] * s, p[10] = axis[1] * axis[2] * t - axis[0] * s, p[11] = c + axis[2] * axis[2] * t;
}

static double xs[(N + 1) * NX], us[N * NU], duals[ND], g[N * NG], params[(N + 1) * NP];

int main(int argc, char **argv)
{
    long calls, after_create;
    double x[(N + 1) * NX], v[(N + 1) * NP], budget;
    P(solver) *s;
    P(options) options;
    int op, code, node, index, status_hist[6] = {0};
    if (argc != 3)
        return 2;
    state = strtoull(argv[1], NULL, 10) * 2654435761u + 88172645463325252ull;
    calls = strtol(argv[2], NULL, 10);
    s = P(create)();
    if (!s)
        return 3;
    after_create = allocations;
    for (call = 0; call < calls; ++call) {
        op = below(24);
        node = below(N + 3) - 1; /* -1 .. N + 1: one out of range on each side */
        index = below(NO + 2) - 1;
        switch (op) {
        case 0: case 1: case 2: /* set_x0, the common case */
            fill(x, NX, -2.0, 2.0);
            if (below(8) == 0)
                x[below(NX)] = nasty();
            check_code(P(set_x0)(s, below(50) ? x : NULL), "set_x0");
            break;
        case 3:
            pose(x);
            check_code(P(set_goal)(s, x), "set_goal");
            break;
        case 4:
            pose(x);
            check_code(P(set_obstacle_pose)(s, index, x), "set_obstacle_pose");
            break;
        case 5:
            pose(x);
            check_code(P(set_obstacle_pose_node)(s, node, index, x), "set_obstacle_pose_node");
            break;
        case 6:
            fill(x, 3, -2.0, 2.0);
            check_code(P(set_obstacle_velocity)(s, index, x), "set_obstacle_velocity");
            break;
        case 7:
            check_code(P(set_eps)(s, draw(-0.1, 0.2)), "set_eps");
            break;
        case 8:
            fill(x, NX, -2.0, 2.0);
            check_code(P(set_x_ref)(s, x), "set_x_ref");
            break;
        case 9: /* a whole parameter vector: the current one, perturbed */
            check_code(P(get_params)(s, v), "get_params");
            v[below(NP)] = below(2) ? nasty() : uniform(-2, 2);
            check_code(P(set_params)(s, v), "set_params");
            break;
        case 10:
            if (P(get_node_params)(s, node < 0 || node > N ? 0 : node, v) != 0)
                fail("get_node_params", node);
            v[below(NP)] = draw(-2, 2);
            check_code(P(set_node_params)(s, node, v), "set_node_params");
            break;
        case 11:
            for (index = 0; index <= N; ++index)
                check_code(P(get_node_params)(s, index, v + index * NP), "get_node_params");
            v[below((N + 1) * NP)] = draw(-2, 2);
            check_code(P(set_params_horizon)(s, v), "set_params_horizon");
            break;
        case 12:
            fill(x, (N + 1) * NX, -2.0, 2.0);
            fill(us, N * NU, -50, 50);
            fill(duals, ND, -1, 10);
            check_code(P(set_warm_start)(s, x, us, below(2) ? duals : NULL), "set_warm_start");
            break;
        case 13:
            check_code(P(shift_warm_start)(s), "shift_warm_start");
            break;
        case 14:
            check_code(P(reset_warm_start)(s), "reset_warm_start");
            break;
        case 15: case 16: case 17: /* solve: realistic limits mostly, garbage sometimes */
            budget = below(6) == 0 ? nasty() : (below(2) ? INFINITY : uniform(1e-4, 0.02));
            after_solve(s, P(solve)(s, below(10) == 0 ? (below(2) ? -1 : PANDA_SPHERE_K5_MAX_ITER_CAP + 1) : below(15), budget), "solve");
            break;
        case 18:
            after_solve(s, P(solve_rti)(s, below(6) == 0 ? nasty() : INFINITY), "solve_rti");
            break;
        case 19:
            check_code(P(prepare)(s), "prepare");
            break;
        case 20:
            check_gain(s);
            break;
        case 21:
            check_code(P(get_options)(s, &options), "get_options");
            if (below(2)) {
                options.tolerance = draw(1e-9, 1e-3);
                options.elastic_weight = draw(1, 1e6);
                options.filter_margin = draw(1e-8, 1e-3);
                options.min_step = draw(1e-6, 0.5);
            }
            check_code(P(set_options)(s, &options), "set_options");
            code = below(4) ? below(2) : below(7) - 3; /* the QP Hessian: a mode, or a code that is neither */
            if ((P(set_hessian)(s, code) == 0) != (code == 0 || code == 1))
                fail("set_hessian accepted an unknown mode or refused a known one", code);
            break;
        case 22:
            if (!P(status_string)(below(40) - 20))
                fail("status_string returned NULL", 0);
            code = P(get_status)(s);
            if (code < PANDA_SPHERE_K5_ERR_NUMERICAL || code > PANDA_SPHERE_K5_EVAL_FAILED)
                fail("get_status", code);
            break;
        default: /* getters without a solve, or after any */
            check_code(P(get_xs)(s, xs), "get_xs");
            check_code(P(get_us)(s, us), "get_us");
            check_code(P(get_duals)(s, duals), "get_duals");
            check_code(P(get_constraints)(s, g), "get_constraints");
            check_code(P(get_params)(NULL, params), "get_params(NULL)");
            break;
        }
        if (last_status >= 0 && last_status <= PANDA_SPHERE_K5_EVAL_FAILED && (op >= 15 && op <= 18))
            ++status_hist[last_status];
        if (allocations != after_create)
            fail("allocation after create", (int)(allocations - after_create));
    }
    P(free)(s);
    printf("ok %ld calls, seed %s; solve statuses converged %d, max_iter %d, time_budget %d, qp_failed %d, infeasible %d, eval_failed %d\n",
           calls, argv[1], status_hist[0], status_hist[1], status_hist[2], status_hist[3], status_hist[4], status_hist[5]);
    return 0;
}
