#include "dense.h"

#include <math.h>
#include <stddef.h>

#define AT(a, ld, i, j) ((a)[(i) + (size_t)(j) * (size_t)(ld)])

void csqp_gemv_n(int m, int n, double alpha, const double *a, int lda, const double *x,
                 double *y)
{
    int i, j;
    for (j = 0; j < n; ++j) {
        const double xj = alpha * x[j];
        const double *aj = a + (size_t)j * (size_t)lda;
        for (i = 0; i < m; ++i)
            y[i] += aj[i] * xj;
    }
}

void csqp_gemv_t(int m, int n, double alpha, const double *a, int lda, const double *x,
                 double *y)
{
    int i, j;
    for (j = 0; j < n; ++j) {
        const double *aj = a + (size_t)j * (size_t)lda;
        double s0 = 0.0, s1 = 0.0;
        /* two partial sums break the add dependency chain */
        for (i = 0; i + 1 < m; i += 2) {
            s0 += aj[i] * x[i];
            s1 += aj[i + 1] * x[i + 1];
        }
        if (i < m)
            s0 += aj[i] * x[i];
        y[j] += alpha * (s0 + s1);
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

void csqp_trmm_lt(int n, int m, const double *l, int ldl, const double *x, int ldx,
                  double *y, int ldy)
{
    int i, j, p;
    /* Y(i, j) = sum_{p >= i} L(p, i) X(p, j); 2 x 2 output blocks share loads. */
    for (j = 0; j + 1 < m; j += 2) {
        const double *x0 = x + (size_t)j * (size_t)ldx, *x1 = x0 + ldx;
        for (i = 0; i + 1 < n; i += 2) {
            const double *l0 = l + (size_t)i * (size_t)ldl, *l1 = l0 + ldl;
            double c00 = l0[i] * x0[i], c01 = l0[i] * x1[i], c10 = 0.0, c11 = 0.0;
            for (p = i + 1; p < n; ++p) {
                c00 += l0[p] * x0[p];
                c01 += l0[p] * x1[p];
                c10 += l1[p] * x0[p];
                c11 += l1[p] * x1[p];
            }
            AT(y, ldy, i, j) = c00;
            AT(y, ldy, i, j + 1) = c01;
            AT(y, ldy, i + 1, j) = c10;
            AT(y, ldy, i + 1, j + 1) = c11;
        }
        if (i < n) {
            const double lii = AT(l, ldl, i, i);
            AT(y, ldy, i, j) = lii * x0[i];
            AT(y, ldy, i, j + 1) = lii * x1[i];
        }
    }
    if (j < m)
        csqp_trmv_lt(n, l, ldl, x + (size_t)j * (size_t)ldx, y + (size_t)j * (size_t)ldy);
}

void csqp_gemm_tn_l(int n, int k, const double *a, int lda, const double *b, int ldb,
                    double *c, int ldc)
{
    int i, j, p;
    for (j = 0; j + 1 < n; j += 2) {
        const double *b0 = b + (size_t)j * (size_t)ldb, *b1 = b0 + ldb;
        for (i = j; i + 1 < n; i += 2) {
            const double *a0 = a + (size_t)i * (size_t)lda, *a1 = a0 + lda;
            double c00 = 0.0, c01 = 0.0, c10 = 0.0, c11 = 0.0;
            for (p = 0; p < k; ++p) {
                c00 += a0[p] * b0[p];
                c01 += a0[p] * b1[p];
                c10 += a1[p] * b0[p];
                c11 += a1[p] * b1[p];
            }
            AT(c, ldc, i, j) += c00;
            AT(c, ldc, i + 1, j) += c10;
            AT(c, ldc, i + 1, j + 1) += c11;
            if (i > j) /* (j, j + 1) is in the upper triangle */
                AT(c, ldc, i, j + 1) += c01;
        }
        if (i < n) { /* last odd row */
            const double *a0 = a + (size_t)i * (size_t)lda;
            double c00 = 0.0, c01 = 0.0;
            for (p = 0; p < k; ++p) {
                c00 += a0[p] * b0[p];
                c01 += a0[p] * b1[p];
            }
            AT(c, ldc, i, j) += c00;
            AT(c, ldc, i, j + 1) += c01;
        }
    }
    if (j < n) { /* last odd column: only its diagonal entry */
        double c00 = 0.0;
        for (p = 0; p < k; ++p)
            c00 += AT(a, lda, p, j) * AT(b, ldb, p, j);
        AT(c, ldc, j, j) += c00;
    }
}

int csqp_potrf_l(int n, int nstrict, double *a, int lda)
{
    int i, j, k;
    for (j = 0; j < n; ++j) {
        double *aj = a + (size_t)j * (size_t)lda;
        const double ajj0 = aj[j];
        double d;
        /* left-looking: subtract contributions of the finished columns */
        for (k = 0; k < j; ++k) {
            const double *ak = a + (size_t)k * (size_t)lda;
            const double ljk = ak[j];
            if (ljk == 0.0)
                continue;
            for (i = j; i < n; ++i)
                aj[i] -= ak[i] * ljk;
        }
        d = aj[j];
        if (j < nstrict) {
            if (!(d > 0.0))
                return -1 - j;
        } else if (!(d > -1e-6 * fabs(ajj0)) || d != d) {
            return -1 - j; /* clearly indefinite */
        } else if (!(d > 1e-15 * fabs(ajj0)) || !(d > 1e-300)) {
            /* PSD direction with (numerically) zero pivot: drop it */
            for (i = j; i < n; ++i)
                aj[i] = 0.0;
            continue;
        }
        d = sqrt(d);
        aj[j] = d;
        d = 1.0 / d;
        for (i = j + 1; i < n; ++i)
            aj[i] *= d;
    }
    return 0;
}
