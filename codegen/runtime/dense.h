/* Small dense linear-algebra kernels for the stage-wise QP solver.
 *
 * All matrices are column-major: element (i, j) of a matrix with leading
 * dimension ld is a[i + j * ld]. Sizes are small (tens), so the kernels are
 * plain loops written so that the compiler can keep partial sums in
 * registers; no BLAS dependency. */
#ifndef CSQP_DENSE_H
#define CSQP_DENSE_H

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
/* Y = L' X, L lower triangular n x n, X is n x m. */
void csqp_trmm_lt(int n, int m, const double *l, int ldl, const double *x, int ldx,
                  double *y, int ldy);
/* Lower triangle of C (n x n) += A' B, A and B are k x n. */
void csqp_gemm_tn_l(int n, int k, const double *a, int lda, const double *b, int ldb,
                    double *c, int ldc);
/* In-place lower Cholesky factor of the symmetric matrix whose lower triangle
 * is stored in a (n x n). The first nstrict pivots must be positive (returns
 * -1 - j for the first failing pivot j). Later pivots may be (numerically)
 * zero: the matrix is then treated as positive semidefinite and the column is
 * zeroed, which keeps L L' = A exact for PSD input; a clearly negative pivot
 * (below -1e-6 times the diagonal entry) is a failure. Returns 0 on success. */
int csqp_potrf_l(int n, int nstrict, double *a, int lda);

#endif
