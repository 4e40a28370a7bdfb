#include "dense.h"

#include <math.h>
#include <stddef.h>

#define AT(a, ld, i, j) ((a)[(i) + (size_t)(j) * (size_t)(ld)])

void csqp_gemv_n(int m, int n, double alpha, const double *a, int lda, const double *x,
                 double *y)
{
    int i, j;
    /* four columns per sweep: y is loaded and stored once per four columns */
    for (j = 0; j + 3 < n; j += 4) {
        const double *a0 = a + (size_t)j * (size_t)lda, *a1 = a0 + lda, *a2 = a1 + lda,
                     *a3 = a2 + lda;
        const double x0 = alpha * x[j], x1 = alpha * x[j + 1], x2 = alpha * x[j + 2],
                     x3 = alpha * x[j + 3];
        for (i = 0; i < m; ++i)
            y[i] += a0[i] * x0 + a1[i] * x1 + a2[i] * x2 + a3[i] * x3;
    }
    for (; j < n; ++j) {
        const double *aj = a + (size_t)j * (size_t)lda;
        const double xj = alpha * x[j];
        for (i = 0; i < m; ++i)
            y[i] += aj[i] * xj;
    }
}

void csqp_gemv_t(int m, int n, double alpha, const double *a, int lda, const double *x,
                 double *y)
{
    int i, j;
    /* four dot products per sweep share the loads of x */
    for (j = 0; j + 3 < n; j += 4) {
        const double *a0 = a + (size_t)j * (size_t)lda, *a1 = a0 + lda, *a2 = a1 + lda,
                     *a3 = a2 + lda;
        double s0 = 0.0, s1 = 0.0, s2 = 0.0, s3 = 0.0;
        for (i = 0; i < m; ++i) {
            const double xi = x[i];
            s0 += a0[i] * xi;
            s1 += a1[i] * xi;
            s2 += a2[i] * xi;
            s3 += a3[i] * xi;
        }
        y[j] += alpha * s0;
        y[j + 1] += alpha * s1;
        y[j + 2] += alpha * s2;
        y[j + 3] += alpha * s3;
    }
    for (; j < n; ++j) {
        const double *aj = a + (size_t)j * (size_t)lda;
        double s0 = 0.0;
        for (i = 0; i < m; ++i)
            s0 += aj[i] * x[i];
        y[j] += alpha * s0;
    }
}

void csqp_symv_l(int n, const double *s, int lds, const double *x, double *y)
{
    int i, j;
    for (j = 0; j < n; ++j) {
        const double *sj = s + (size_t)j * (size_t)lds;
        const double xj = x[j];
        double acc = sj[j] * xj;
        for (i = j + 1; i < n; ++i) {
            y[i] += sj[i] * xj;
            acc += sj[i] * x[i];
        }
        y[j] += acc;
    }
}

void csqp_trmv_ln(int n, const double *l, int ldl, const double *x, double *y)
{
    int i, j;
    for (i = 0; i < n; ++i)
        y[i] = 0.0;
    for (j = 0; j < n; ++j) {
        const double *lj = l + (size_t)j * (size_t)ldl;
        const double xj = x[j];
        for (i = j; i < n; ++i)
            y[i] += lj[i] * xj;
    }
}

void csqp_trmv_lt(int n, const double *l, int ldl, const double *x, double *y)
{
    int i, j;
    for (j = 0; j < n; ++j) {
        const double *lj = l + (size_t)j * (size_t)ldl;
        double acc = 0.0;
        for (i = j; i < n; ++i)
            acc += lj[i] * x[i];
        y[j] = acc;
    }
}

void csqp_trsv_ln(int n, const double *l, int ldl, double *x)
{
    int i, j;
    for (j = 0; j < n; ++j) {
        const double *lj = l + (size_t)j * (size_t)ldl;
        const double xj = x[j] / lj[j];
        x[j] = xj;
        for (i = j + 1; i < n; ++i)
            x[i] -= lj[i] * xj;
    }
}

void csqp_trsv_lt(int n, const double *l, int ldl, double *x)
{
    int i, j;
    for (j = n - 1; j >= 0; --j) {
        const double *lj = l + (size_t)j * (size_t)ldl;
        double acc = x[j];
        for (i = j + 1; i < n; ++i)
            acc -= lj[i] * x[i];
        x[j] = acc / lj[j];
    }
}

/* ---- padded kernels: loops over [i0, np) in fixed chunks of 4 rows ---- */

/* y[i0:np] += s0 x0 + s1 x1 + s2 x2 + s3 x3 */
static void axpy4(int i0, int np, const double *restrict x0, const double *restrict x1,
                  const double *restrict x2, const double *restrict x3, double s0, double s1,
                  double s2, double s3, double *restrict y)
{
    int i, r;
    for (i = i0; i < np; i += 4)
        for (r = 0; r < 4; ++r)
            y[i + r] += x0[i + r] * s0 + x1[i + r] * s1 + x2[i + r] * s2 + x3[i + r] * s3;
}

static void axpy1(int i0, int np, const double *restrict x0, double s0, double *restrict y)
{
    int i, r;
    for (i = i0; i < np; i += 4)
        for (r = 0; r < 4; ++r)
            y[i + r] += x0[i + r] * s0;
}

/* y[i0:np] += sum_k X(:, k) s[k] for k < n */
static void axpy_cols(int i0, int np, int n, const double *x, int ldx, const double *s,
                      int incs, double sign, double *y)
{
    int k = 0;
    for (; k + 3 < n; k += 4) {
        const double *xk = x + (size_t)k * (size_t)ldx;
        axpy4(i0, np, xk, xk + ldx, xk + 2 * ldx, xk + 3 * ldx, sign * s[k * incs],
              sign * s[(k + 1) * incs], sign * s[(k + 2) * incs], sign * s[(k + 3) * incs], y);
    }
    for (; k < n; ++k)
        axpy1(i0, np, x + (size_t)k * (size_t)ldx, sign * s[k * incs], y);
}

void csqp_gemv_np(int np, int n, const double *a, int lda, const double *x, double *y)
{
    int i;
    for (i = 0; i < np; ++i)
        y[i] = 0.0;
    axpy_cols(0, np, n, a, lda, x, 1, 1.0, y);
}

void csqp_gemm_nl(int np, int n, const double *x, int ldx, const double *l, int ldl, double *y,
                  int ldy)
{
    int i, p;
    /* Y(:, i) = sum_{p >= i} X(:, p) L(p, i) */
    for (i = 0; i < n; ++i) {
        double *yi = y + (size_t)i * (size_t)ldy;
        for (p = 0; p < np; ++p)
            yi[p] = 0.0;
        axpy_cols(0, np, n - i, x + (size_t)i * (size_t)ldx, ldx, l + i + (size_t)i * (size_t)ldl,
                  1, 1.0, yi);
    }
}

void csqp_syrk_ln(int np, int j0, int n, int k, const double *y, int ldy, double *m, int ldm)
{
    int j;
    /* M(:, j) += sum_i Y(:, i) Y(j, i) */
    for (j = j0; j < n; ++j)
        axpy_cols(j & ~3, np, k, y, ldy, y + j, ldy, 1.0, m + (size_t)j * (size_t)ldm);
}

int csqp_potrf_lp(int np, int n, int nstrict, double *a, int lda)
{
    int i, j;
    for (j = 0; j < n; ++j) {
        double *aj = a + (size_t)j * (size_t)lda;
        const double ajj0 = aj[j];
        double d;
        /* left-looking: A(:, j) -= L(:, 0:j) L(j, 0:j)' on rows from j & ~3;
         * the strict upper entries of earlier columns are zero */
        axpy_cols(j & ~3, np, j, a, lda, a + j, lda, -1.0, aj);
        for (i = j & ~3; i < j; ++i)
            aj[i] = 0.0;
        d = aj[j];
        if (j < nstrict) {
            if (!(d > 0.0))
                return -1 - j;
        } else if (!(d > -1e-6 * fabs(ajj0)) || d != d) {
            return -1 - j; /* clearly indefinite */
        } else if (!(d > 1e-15 * fabs(ajj0)) || !(d > 1e-300)) {
            /* PSD direction with (numerically) zero pivot: drop it */
            for (i = j; i < np; ++i)
                aj[i] = 0.0;
            continue;
        }
        d = sqrt(d);
        aj[j] = d;
        d = 1.0 / d;
        for (i = j + 1; i < np; ++i)
            aj[i] *= d;
    }
    return 0;
}
