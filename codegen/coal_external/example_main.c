/* Plain-C driver proving that CasADi-generated code can call the coal external without libcasadi.
 *
 * Expects a generated `coal_example.c/.h` (CodeGenerator with `with_header`) defining
 *   coal_example(x[n]) -> (d, jac_d_x[1 x n])
 * built on csqp_coal_distance; link it with libcsqp_coal_distance.so. Usage: example x_0 ... x_{n-1}
 * Prints d, then the n Jacobian entries, one per line; exits 1 if the evaluation reports an error.
 */
#include <stdio.h>
#include <stdlib.h>

#include "coal_example.h"

int main(int argc, char** argv) {
  enum { kMaxInputs = 64 };
  const casadi_int n = coal_example_sparsity_in(0)[0];
  if (argc != n + 1 || n > kMaxInputs) {
    fprintf(stderr, "expected %lld arguments\n", (long long)n);
    return 2;
  }
  double x[kMaxInputs], d, jac[kMaxInputs];
  for (casadi_int i = 0; i < n; ++i) x[i] = strtod(argv[i + 1], NULL);

  const casadi_real* arg[coal_example_SZ_ARG] = {x};
  casadi_real* res[coal_example_SZ_RES] = {&d, jac};
  casadi_int iw[coal_example_SZ_IW + 1];
  casadi_real w[coal_example_SZ_W + 1];
  if (coal_example(arg, res, iw, w, 0)) {
    fprintf(stderr, "coal_example failed\n");
    return 1;
  }
  printf("%.17g\n", d);
  for (casadi_int i = 0; i < n; ++i) printf("%.17g\n", jac[i]);
  return 0;
}
