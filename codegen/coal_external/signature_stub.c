/* The calling signature of coal_distance_external.cpp without coal behind it.
 *
 * The code generator needs `csqp_coal_distance` (its Jacobian `jac_csqp_coal_distance`, and the
 * one-query value + gradient `csqp_coal_distance_gradient`) as a
 * CasADi External to place calls to them in generated node functions; CasADi reads the external's
 * inputs, outputs and sparsity from a loaded library. This stub supplies exactly that metadata in
 * plain C (compiled in a fraction of a second), so generating a solver never needs coal or a C++
 * compiler: the generated code only names the symbols, and the generated build compiles the real
 * external next to it. Evaluating the stub fails (returns 1). tests/test_generated_coal.py checks
 * that its signature equals the real external's.
 */
typedef long long int casadi_int; /* CasADi's Python build: 64-bit casadi_int */
typedef double casadi_real;

#define STUB_EXPORT __attribute__((visibility("default")))

static const casadi_int kScalar[3] = {1, 1, 1};
static const casadi_int kPose[3] = {12, 1, 1};
static const casadi_int kRow[3] = {1, 12, 1};
static const casadi_int kEmptyScalar[4] = {1, 1, 0, 0};

STUB_EXPORT int csqp_coal_distance(const casadi_real **arg, casadi_real **res, casadi_int *iw, casadi_real *w, int mem)
{
    (void)arg, (void)res, (void)iw, (void)w, (void)mem;
    return 1;
}
STUB_EXPORT casadi_int csqp_coal_distance_n_in(void) { return 3; }
STUB_EXPORT casadi_int csqp_coal_distance_n_out(void) { return 1; }
STUB_EXPORT const char *csqp_coal_distance_name_in(casadi_int i)
{
    static const char *const names[] = {"pair_index", "pose_a", "pose_b"};
    return i >= 0 && i < 3 ? names[i] : 0;
}
STUB_EXPORT const char *csqp_coal_distance_name_out(casadi_int i) { return i == 0 ? "d" : 0; }
STUB_EXPORT const casadi_int *csqp_coal_distance_sparsity_in(casadi_int i)
{
    return i == 0 ? kScalar : (i == 1 || i == 2) ? kPose : 0;
}
STUB_EXPORT const casadi_int *csqp_coal_distance_sparsity_out(casadi_int i) { return i == 0 ? kScalar : 0; }
STUB_EXPORT int csqp_coal_distance_work(casadi_int *sz_arg, casadi_int *sz_res, casadi_int *sz_iw, casadi_int *sz_w)
{
    *sz_arg = 3, *sz_res = 1, *sz_iw = 0, *sz_w = 0;
    return 0;
}

STUB_EXPORT int jac_csqp_coal_distance(const casadi_real **arg, casadi_real **res, casadi_int *iw, casadi_real *w, int mem)
{
    (void)arg, (void)res, (void)iw, (void)w, (void)mem;
    return 1;
}
STUB_EXPORT casadi_int jac_csqp_coal_distance_n_in(void) { return 4; }
STUB_EXPORT casadi_int jac_csqp_coal_distance_n_out(void) { return 3; }
STUB_EXPORT const char *jac_csqp_coal_distance_name_in(casadi_int i)
{
    static const char *const names[] = {"pair_index", "pose_a", "pose_b", "out_d"};
    return i >= 0 && i < 4 ? names[i] : 0;
}
STUB_EXPORT const char *jac_csqp_coal_distance_name_out(casadi_int i)
{
    static const char *const names[] = {"jac_d_pair_index", "jac_d_pose_a", "jac_d_pose_b"};
    return i >= 0 && i < 3 ? names[i] : 0;
}
STUB_EXPORT const casadi_int *jac_csqp_coal_distance_sparsity_in(casadi_int i)
{
    return i == 0 ? kScalar : (i == 1 || i == 2) ? kPose : i == 3 ? kEmptyScalar : 0;
}
STUB_EXPORT const casadi_int *jac_csqp_coal_distance_sparsity_out(casadi_int i)
{
    return i == 0 ? kEmptyScalar : (i == 1 || i == 2) ? kRow : 0;
}
STUB_EXPORT int jac_csqp_coal_distance_work(casadi_int *sz_arg, casadi_int *sz_res, casadi_int *sz_iw, casadi_int *sz_w)
{
    *sz_arg = 4, *sz_res = 3, *sz_iw = 0, *sz_w = 0;
    return 0;
}

STUB_EXPORT int csqp_coal_distance_gradient(const casadi_real **arg, casadi_real **res, casadi_int *iw, casadi_real *w, int mem)
{
    (void)arg, (void)res, (void)iw, (void)w, (void)mem;
    return 1;
}
STUB_EXPORT casadi_int csqp_coal_distance_gradient_n_in(void) { return 3; }
STUB_EXPORT casadi_int csqp_coal_distance_gradient_n_out(void) { return 2; }
STUB_EXPORT const char *csqp_coal_distance_gradient_name_in(casadi_int i)
{
    static const char *const names[] = {"pair_index", "pose_a", "pose_b"};
    return i >= 0 && i < 3 ? names[i] : 0;
}
STUB_EXPORT const char *csqp_coal_distance_gradient_name_out(casadi_int i)
{
    static const char *const names[] = {"d", "dd_dpose_a"};
    return i >= 0 && i < 2 ? names[i] : 0;
}
STUB_EXPORT const casadi_int *csqp_coal_distance_gradient_sparsity_in(casadi_int i)
{
    return i == 0 ? kScalar : (i == 1 || i == 2) ? kPose : 0;
}
STUB_EXPORT const casadi_int *csqp_coal_distance_gradient_sparsity_out(casadi_int i) { return i == 0 ? kScalar : i == 1 ? kRow : 0; }
STUB_EXPORT int csqp_coal_distance_gradient_work(casadi_int *sz_arg, casadi_int *sz_res, casadi_int *sz_iw, casadi_int *sz_w)
{
    *sz_arg = 3, *sz_res = 2, *sz_iw = 0, *sz_w = 0;
    return 0;
}
