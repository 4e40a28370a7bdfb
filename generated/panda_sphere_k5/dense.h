/* Small dense linear-algebra kernels for the stage-wise QP solver.
 *
 * All matrices are column-major: element (i, j) of a matrix with leading
 * dimension ld is a[i + j * ld]. Sizes are small (tens), so the kernels are
 * plain loops; no BLAS dependency. */
#ifndef CSQP_DENSE_H
#define CSQP_DENSE_H

#include "csqp_prefix.h"

#define CSQP_PAD4(n) (((n) + 3) & ~3)

/* y += alpha A x, A is m x n. */
void csqp_gemv_n(int m, int n, double alpha, const double *a, int lda, const double *x,
                 double *y);
/* y += alpha A' x, A is m x n (x has m entries, y has n). */
void csqp_gemv_t(int m, int n, double alpha, const double *a, int lda, const double *x,
                 double *y);
/* y += S x, S symmetric n x n, only its lower triangle is read. */
void csqp_symv_l(int n, const double *s, int lds, const double *x, double *y);
/* y = L x and y = L' x, L lower triangular n x n; y must not alias x. */
void csqp_trmv_ln(int n, const double *l, int ldl, const double *x, double *y);
void csqp_trmv_lt(int n, const double *l, int ldl, const double *x, double *y);
/* In-place solves L x = b and L' x = b, L lower triangular, nonzero diagonal. */
void csqp_trsv_ln(int n, const double *l, int ldl, double *x);
void csqp_trsv_lt(int n, const double *l, int ldl, double *x);

/* Padded kernels: every row count np and every column count n passed to them
 * is a multiple of 4 (blocks are zero-padded); inner loops are 4 x 4 register
 * blocks, which gcc vectorises even at -O2. */
/* y = X x and y += alpha X x, X is np x n (any n); y must not alias X or x. */
void csqp_gemv_np(int np, int n, const double *a, int lda, const double *x, double *y);
void csqp_gemv_na(int np, int n, double alpha, const double *a, int lda, const double *x,
                  double *y);
/* y += alpha X' x, X is np x n (any n). */
void csqp_gemv_tp(int np, int n, double alpha, const double *a, int lda, const double *x,
                  double *y);
/* y = L x for an np x np lower triangular L stored with zeros in the strict
 * upper part of its 4 x 4 diagonal blocks (as left by potrf_lp). */
void csqp_trmv_lnp(int np, const double *l, int ldl, const double *x, double *y);
/* y = U x, U upper triangular np x np with zeros in the strict lower part of
 * its 4 x 4 diagonal blocks (a transposed potrf_lp factor). L' x is computed
 * this way: axpy form vectorises at -O2, dot products do not. */
void csqp_trmv_unp(int np, const double *u, int ldu, const double *x, double *y);
/* Y(:, 0:n) = X(:, 0:nk) L(0:nk, 0:n), L lower triangular with zeros stored
 * above the diagonal (n may exceed nk: those columns are zero). */
void csqp_gemm_nl(int np, int n, int nk, const double *x, int ldx, const double *l, int ldl,
                  double *y, int ldy);
/* M += Y Y' on the lower 4 x 4 blocks of the block columns j0..n (Y is
 * np x k, any k); the diagonal blocks are updated in full. */
void csqp_syrk_ln(int np, int j0, int n, int k, const double *y, int ldy, double *m, int ldm);
/* In-place lower Cholesky factor of the first n columns of the np-row
 * symmetric matrix whose lower triangle is stored in a; entries above the
 * diagonal blocks must be zero (rows past the matrix size too), the strict
 * upper part of the diagonal blocks is set to zero. The first nstrict pivots
 * must be positive (returns -1 - j for the first failing pivot j). Later
 * pivots may be (numerically) zero: the matrix is then treated as positive
 * semidefinite and the column is zeroed, which keeps L L' = A exact for PSD
 * input. A clearly negative pivot (below -1e-6 times the diagonal entry, minus
 * the rounding level 1e-14 * max diag that huge weights in other columns impose
 * on every pivot) is a failure; a negative one within it is dropped as zero.
 * Returns 0 on success. */
int csqp_potrf_lp(int np, int n, int nstrict, double *a, int lda);

#endif
