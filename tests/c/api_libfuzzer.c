/* Coverage-guided fuzzing of the generated panda_sphere_k5 C API: libFuzzer's entry point.
 *
 * Each input is a byte stream decoded into a sequence of calls on a solver created for that input
 * (so every input replays on its own: a finding is one file) and freed at its end. Bytes choose
 * the call, its indices (in range, one past either end, INT_MIN / INT_MAX), and its doubles: raw
 * (any bit pattern), from the nasty set (NaN, +-inf, subnormals, +-1e300, -0.0) or mapped into
 * a realistic range; long arrays come from a byte-seeded generator. Poses may be rotations or
 * garbage matrices, solves are cheap (max_iter mostly <= 3) with now and then a real one, and an
 * input's solves share SQP_ITERATIONS iterations, so that no input costs more than a few
 * milliseconds. Checked after every call (tests/c/api_invariants.h): documented codes only, finite
 * outputs after a usable status, a rejected setter leaves the parameters unchanged, nothing
 * allocates after create.
 *
 * The solver's clock is fuzz_clock (build the runtime with -DCSQP_CLOCK_HOOK=fuzz_clock): it
 * advances CLOCK_TICK per read, so that a time budget ends a solve at the same point on every
 * replay (in the linearisation, part way through a factorisation, before a QP, after a step).
 *
 * Built with clang -fsanitize=fuzzer,address,undefined against a short-horizon copy of the solver
 * (scripts/fuzz_c_api.sh, tests/test_c_fuzz.py), or with gcc plus tests/c/fuzz_driver.c, which
 * replays files and pseudo-random inputs (against generated/panda_sphere_k5). The corpus,
 * tests/c/fuzz_corpus: seed-* (hand-made call sequences) and regress-* (the input of each fixed
 * finding, named after it). Changing the decoding changes what every corpus file means: keep it. */
#include <limits.h>
#include <stdint.h>
#include <string.h>

#include "api_invariants.h"
#include "malloc_count.h"

#define MAX_CALLS 48 /* per input: keeps executions cheap; libFuzzer's -max_len bounds it too */
#define SQP_ITERATIONS 16 /* per input, over all its solves: a solve gets what is left of them */
#define CLOCK_TICK 5e-5   /* seconds per clock read: a budget of 0.02 s lasts about 400 reads */

static double fuzz_time;
static int sqp_left; /* of the input's SQP_ITERATIONS */

double fuzz_clock(void);
double fuzz_clock(void) { return fuzz_time += CLOCK_TICK; }

typedef struct {
    const uint8_t *data;
    size_t size, at;
} bytes;

/* the next byte, 0 once the input is used up */
static unsigned take(bytes *b) { return b->at < b->size ? b->data[b->at++] : 0u; }
static int more(const bytes *b) { return b->at < b->size; }

static uint64_t take64(bytes *b)
{
    uint64_t v = 0;
    int i;
    for (i = 0; i < 8; ++i)
        v = v << 8 | take(b);
    return v;
}

static const double nasty_values[] = {NAN, INFINITY, -INFINITY, 4.9e-324, -4.9e-324, 2.2e-308, 1e300, -1e300, -0.0, 0.0, 1e-12, 1e12, -1.0};
#define N_NASTY (int)(sizeof nasty_values / sizeof nasty_values[0])

/* one double: 1 in 8 raw bits, 1 in 8 nasty, else 16 bits mapped into [lo, hi] */
static double number(bytes *b, double lo, double hi)
{
    unsigned mode = take(b);
    uint64_t raw;
    double v;
    if (mode % 8 == 0) {
        raw = take64(b);
        memcpy(&v, &raw, sizeof v);
        return v;
    }
    if (mode % 8 == 1)
        return nasty_values[take(b) % N_NASTY];
    raw = take(b);
    raw = raw << 8 | take(b); /* two statements: the order of the takes is fixed */
    return lo + (hi - lo) * (double)raw / 65535.0;
}

static void numbers(bytes *b, double *x, int n, double lo, double hi)
{
    int i;
    for (i = 0; i < n; ++i)
        x[i] = number(b, lo, hi);
}

/* a long array from a byte-seeded xorshift: realistic values, some nasty ones (1 in 2^rare) */
static void generated(bytes *b, double *x, int n, double lo, double hi)
{
    uint64_t state = take64(b) | 1u;
    unsigned rare = 1u + take(b) % 12u;
    int i;
    for (i = 0; i < n; ++i) {
        state ^= state << 13, state ^= state >> 7, state ^= state << 17;
        x[i] = (state & ((1u << rare) - 1u)) == 0 ? nasty_values[(state >> 20) % N_NASTY]
                                                   : lo + (hi - lo) * (double)(state >> 11) / 9007199254740992.0;
    }
}

/* an index into n things: mostly in range, sometimes one past either end or INT_MIN / INT_MAX */
static int index_of(bytes *b, int n)
{
    unsigned v = take(b);
    if (v >= 252)
        return v == 252 ? INT_MIN : v == 253 ? INT_MAX : v == 254 ? -1 : n;
    return (int)(v % (unsigned)n);
}

/* a pose: position near the arm; rotation from an axis-angle, scaled / sheared, or garbage */
static void pose(bytes *b, double *p)
{
    double axis[3], c, s, angle, t, scale;
    unsigned kind = take(b) % 4;
    int i;
    numbers(b, p, 3, -1.5, 1.5);
    if (kind == 0) {
        numbers(b, p + 3, 9, -2.0, 2.0);
        return;
    }
    numbers(b, axis, 3, -1.0, 1.0);
    t = sqrt(axis[0] * axis[0] + axis[1] * axis[1] + axis[2] * axis[2]) + 1e-12;
    for (i = 0; i < 3; ++i)
        axis[i] /= t;
    angle = number(b, -3.2, 3.2), c = cos(angle), s = sin(angle), t = 1 - c;
    p[3] = c + axis[0] * axis[0] * t, p[4] = axis[1] * axis[0] * t + axis[2] * s, p[5] = axis[2] * axis[0] * t - axis[1] * s;
    p[6] = axis[0] * axis[1] * t - axis[2] * s, p[7] = c + axis[1] * axis[1] * t, p[8] = axis[2] * axis[1] * t + axis[0] * s;
    p[9] = axis[0] * axis[2] * t + axis[1] * s, p[10] = axis[1] * axis[2] * t - axis[0] * s, p[11] = c + axis[2] * axis[2] * t;
    if (kind == 2) { /* not orthonormal: one column scaled, one entry sheared */
        scale = number(b, 0.0, 3.0);
        for (i = 3; i < 6; ++i)
            p[i] *= scale;
        i = 3 + (int)(take(b) % 9);
        p[i] += number(b, -1.0, 1.0);
    }
}

static int max_iter(bytes *b)
{
    unsigned v = take(b);
    if (v < 200)
        return (int)(v % 4);
    if (v < 240)
        return (int)(v % 16);
    switch (v % 6) {
    case 0: return -1;
    case 1: return PANDA_SPHERE_K5_MAX_ITER_CAP + 1;
    case 2: return INT_MAX;
    case 3: return INT_MIN;
    default: return 30; /* a real solve, now and then */
    }
}

static double budget(bytes *b)
{
    unsigned v = take(b) % 8;
    if (v < 4)
        return INFINITY;
    if (v == 4)
        return number(b, -1.0, 1.0);
    return number(b, 1e-6, 0.02);
}

static double params[(N + 1) * NP], params_before[(N + 1) * NP];

static void read_params(const P(solver) * s, double *p)
{
    int node;
    for (node = 0; node <= N; ++node)
        if (P(get_node_params)(s, node, p + node * NP) != 0)
            fail("get_node_params of a valid node", node);
}

/* a setter's code; when it refused, the parameters must be as before */
static void check_setter(const P(solver) * s, int code, const char *what)
{
    check_code(code, what);
    if (code < 0) {
        read_params(s, params);
        if (memcmp(params, params_before, sizeof params) != 0)
            fail("a refused setter changed the parameters", code);
    }
}

/* the error every function gives a NULL solver */
static void null_solver_calls(void)
{
    static double out[(N + 1) * NP];
    P(options) options;
    P(stats) stats;
    const int codes[] = {
        P(set_x0)(NULL, out), P(set_params)(NULL, out), P(set_node_params)(NULL, 0, out), P(set_params_horizon)(NULL, out),
        P(get_params)(NULL, out), P(get_node_params)(NULL, 0, out), P(set_goal)(NULL, out), P(set_obstacle_pose)(NULL, 0, out),
        P(set_obstacle_pose_node)(NULL, 0, 0, out), P(set_obstacle_velocity)(NULL, 0, out), P(set_eps)(NULL, 0.05),
        P(set_x_ref)(NULL, out), P(set_warm_start)(NULL, out, out, NULL), P(shift_warm_start)(NULL), P(reset_warm_start)(NULL),
        P(solve)(NULL, 1, 1.0), P(solve_rti)(NULL, 1.0), P(prepare)(NULL), P(get_u0)(NULL, out), P(get_xs)(NULL, out),
        P(get_us)(NULL, out), P(get_duals)(NULL, out), P(get_constraints)(NULL, out), P(get_feedback_gain)(NULL, out),
        P(get_stats)(NULL, &stats), P(get_options)(NULL, &options), P(set_options)(NULL, &options),
        P(set_hessian)(NULL, 0), P(get_hessian)(NULL), P(ee_position)(NULL, out), P(dimensions)(NULL)};
    size_t i;
    for (i = 0; i < sizeof codes / sizeof codes[0]; ++i)
        if (codes[i] != PANDA_SPHERE_K5_ERR_NULL)
            fail("a NULL argument did not give ERR_NULL", (int)i);
}

static void getters(bytes *b, P(solver) * s)
{
    static double out[(N + 1) * NP];
    P(stats) stats;
    int dims[6], code;
    double q[NX];
    check_code(P(get_u0)(s, out), "get_u0");
    check_code(P(get_xs)(s, out), "get_xs");
    check_code(P(get_us)(s, out), "get_us");
    check_code(P(get_duals)(s, out), "get_duals");
    check_code(P(get_constraints)(s, out), "get_constraints");
    check_code(P(get_stats)(s, &stats), "get_stats");
    check_code(P(get_node_params)(s, index_of(b, N + 1), out), "get_node_params");
    code = P(get_status)(s);
    if (code < PANDA_SPHERE_K5_ERR_NUMERICAL || code > PANDA_SPHERE_K5_EVAL_FAILED)
        fail("get_status", code);
    if (!P(status_string)((int)(int8_t)take(b)) || !P(version)() || P(abi_version)() != PANDA_SPHERE_K5_ABI_VERSION)
        fail("status_string, version or abi_version", 0);
    if (P(dimensions)(dims) != 0 || dims[0] != N || dims[1] != NX || dims[2] != NU || dims[3] != NG || dims[4] != NP || dims[5] != ND)
        fail("dimensions", 0);
    numbers(b, q, PANDA_SPHERE_K5_NQ, -3.0, 3.0);
    code = P(ee_position)(q, out);
    check_code(code, "ee_position");
    if (code == 0)
        check_finite(out, 3, "ee_position of an accepted q");
}

static void options_call(bytes *b, P(solver) * s)
{
    P(options) options;
    check_code(P(get_options)(s, &options), "get_options");
    switch (take(b) % 6) {
    case 0: options.tolerance = number(b, 1e-9, 1e-3); break;
    case 1: options.elastic_weight = number(b, 1.0, 1e6); break;
    case 2: options.filter_margin = number(b, 1e-8, 1e-3); break;
    case 3: options.min_step = number(b, 1e-6, 0.5); break;
    case 4: { /* the QP Hessian: either mode, or a code that is neither */
        const int mode = take(b) % 4 ? (int)(take(b) % 2) : (int)(take(b) % 7) - 3;
        const int code = P(set_hessian)(s, mode);
        check_code(code, "set_hessian");
        if ((mode == 0 || mode == 1) != (code == 0))
            fail("set_hessian accepted an unknown mode or refused a known one", mode);
        if (P(get_hessian)(s) != 0 && P(get_hessian)(s) != 1)
            fail("get_hessian is not a mode", P(get_hessian)(s));
        break;
    }
    default: break; /* the options as they are */
    }
    check_code(P(set_options)(s, &options), "set_options");
}

/* the SQP iterations a solve took, off the input's; a QP stopped by the budget counts as one (a
 * refused solve took none) */
static void spent(const P(solver) * s, int status)
{
    P(stats) stats;
    int took;
    if (status < 0 || P(get_stats)(s, &stats) != 0)
        return;
    took = stats.iterations > 0 ? stats.iterations : stats.qp_iterations > 0;
    sqp_left = took < sqp_left ? sqp_left - took : 0;
}

/* one call chosen by the next byte */
static void one_call(bytes *b, P(solver) * s)
{
    static double x[(N + 1) * NX + NP], u[N * NU], duals[ND]; /* x: states, a pose or one node's parameters */
    int node, index, limit, status;
    read_params(s, params_before);
    switch (take(b) % 22) {
    case 0: case 1: /* set_x0, the common case: a realistic state with now and then a bad entry */
        generated(b, x, NX, -2.0, 2.0);
        if (take(b) % 4 == 0) {
            index = (int)(take(b) % NX);
            x[index] = number(b, -2.0, 2.0);
        }
        check_code(P(set_x0)(s, take(b) % 32 ? x : NULL), "set_x0");
        break;
    case 2:
        numbers(b, x, NX, -2.0, 2.0);
        check_code(P(set_x0)(s, x), "set_x0 (byte by byte)");
        break;
    case 3:
        pose(b, x);
        check_setter(s, P(set_goal)(s, x), "set_goal");
        break;
    case 4:
        index = index_of(b, NO);
        pose(b, x);
        check_setter(s, P(set_obstacle_pose)(s, index, x), "set_obstacle_pose");
        break;
    case 5:
        node = index_of(b, N + 1), index = index_of(b, NO);
        pose(b, x);
        check_setter(s, P(set_obstacle_pose_node)(s, node, index, x), "set_obstacle_pose_node");
        break;
    case 6:
        index = index_of(b, NO);
        numbers(b, x, 3, -2.0, 2.0);
        check_setter(s, P(set_obstacle_velocity)(s, index, x), "set_obstacle_velocity");
        break;
    case 7:
        check_setter(s, P(set_eps)(s, number(b, -0.1, 0.2)), "set_eps");
        break;
    case 8:
        generated(b, x, NX, -2.0, 2.0);
        check_setter(s, P(set_x_ref)(s, x), "set_x_ref");
        break;
    case 9: /* node 0's parameters, one entry replaced */
        memcpy(x, params_before, NP * sizeof(double));
        index = (int)(take(b) % NP);
        x[index] = number(b, -2.0, 2.0);
        check_setter(s, P(set_params)(s, x), "set_params");
        break;
    case 10:
        node = index_of(b, N + 1);
        memcpy(x, params_before + (node >= 0 && node <= N ? node : 0) * NP, NP * sizeof(double));
        index = (int)(take(b) % NP);
        x[index] = number(b, -2.0, 2.0);
        check_setter(s, P(set_node_params)(s, node, x), "set_node_params");
        break;
    case 11:
        memcpy(params, params_before, sizeof params);
        index = (int)(take(b) << 8);
        index = (index | (int)take(b)) % ((N + 1) * NP);
        params[index] = number(b, -2.0, 2.0);
        check_setter(s, P(set_params_horizon)(s, params), "set_params_horizon");
        break;
    case 12:
        generated(b, x, (N + 1) * NX, -2.0, 2.0);
        generated(b, u, N * NU, -50.0, 50.0);
        generated(b, duals, ND, -1.0, 10.0);
        check_code(P(set_warm_start)(s, x, u, take(b) % 2 ? duals : NULL), "set_warm_start");
        break;
    case 13:
        check_code(P(shift_warm_start)(s), "shift_warm_start");
        break;
    case 14:
        check_code(P(reset_warm_start)(s), "reset_warm_start");
        break;
    case 15: case 16:
        limit = max_iter(b); /* an invalid limit goes through as it is, a valid one is capped */
        if (limit >= 0 && limit <= PANDA_SPHERE_K5_MAX_ITER_CAP && limit > sqp_left)
            limit = sqp_left;
        status = P(solve)(s, limit, budget(b));
        after_solve(s, status, "solve");
        spent(s, status);
        break;
    case 17: /* once the input's iterations are spent, a linearisation only (max_iter 0) */
        status = sqp_left ? P(solve_rti)(s, budget(b)) : P(solve)(s, 0, budget(b));
        after_solve(s, status, "solve_rti");
        spent(s, status);
        break;
    case 18:
        check_code(P(prepare)(s), "prepare");
        break;
    case 19:
        check_gain(s);
        break;
    case 20:
        options_call(b, s);
        break;
    default:
        getters(b, s);
        null_solver_calls();
        break;
    }
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    bytes b = {data, size, 0};
    long after_create;
    P(solver) *s = P(create)();
    if (!s)
        fail("create returned NULL", 0);
    after_create = allocations;
    last_status = -100;
    sqp_left = SQP_ITERATIONS;
    fuzz_time = 0.0;
    for (call = 0; call < MAX_CALLS && more(&b); ++call) {
        one_call(&b, s);
        if (allocations != after_create)
            fail("allocation after create", (int)(allocations - after_create));
    }
    P(free)(s);
    return 0;
}
