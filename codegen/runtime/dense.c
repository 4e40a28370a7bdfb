#include "dense.h"

#include <math.h>
#include <stddef.h>

#define CHOL_NOISE 1e-14 /* ~ 64 eps: rounding level of a pivot, relative to the largest diagonal */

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

/* ---- padded kernels: rows in blocks of 4, register-blocked ---- */

/* C(4 x 4) += sign * sum_k A(0:4, k) B(0:4, k)', where B(j, k) = b[j * incc + k * incp].
 * Sixteen scalar accumulators, which gcc packs into vector registers. */
static void kern4(int kk, const double *restrict a, int lda, const double *restrict b, int incc,
                  int incp, double sign, double *restrict c, int ldc)
{
    double c00 = 0.0, c10 = 0.0, c20 = 0.0, c30 = 0.0, c01 = 0.0, c11 = 0.0, c21 = 0.0, c31 = 0.0;
    double c02 = 0.0, c12 = 0.0, c22 = 0.0, c32 = 0.0, c03 = 0.0, c13 = 0.0, c23 = 0.0, c33 = 0.0;
    int k;
    for (k = 0; k < kk; ++k) {
        const double *ak = a + (size_t)k * (size_t)lda, *bk = b + (size_t)k * (size_t)incp;
        const double a0 = ak[0], a1 = ak[1], a2 = ak[2], a3 = ak[3];
        const double b0 = bk[0], b1 = bk[incc], b2 = bk[2 * incc], b3 = bk[3 * incc];
        c00 += a0 * b0, c10 += a1 * b0, c20 += a2 * b0, c30 += a3 * b0;
        c01 += a0 * b1, c11 += a1 * b1, c21 += a2 * b1, c31 += a3 * b1;
        c02 += a0 * b2, c12 += a1 * b2, c22 += a2 * b2, c32 += a3 * b2;
        c03 += a0 * b3, c13 += a1 * b3, c23 += a2 * b3, c33 += a3 * b3;
    }
    c[0] += sign * c00, c[1] += sign * c10, c[2] += sign * c20, c[3] += sign * c30;
    c += ldc;
    c[0] += sign * c01, c[1] += sign * c11, c[2] += sign * c21, c[3] += sign * c31;
    c += ldc;
    c[0] += sign * c02, c[1] += sign * c12, c[2] += sign * c22, c[3] += sign * c32;
    c += ldc;
    c[0] += sign * c03, c[1] += sign * c13, c[2] += sign * c23, c[3] += sign * c33;
}

/* y(0:np) += s0 x0 + s1 x1 + s2 x2 + s3 x3 */
static void axpy4(int np, const double *restrict x0, const double *restrict x1,
                  const double *restrict x2, const double *restrict x3, double s0, double s1,
                  double s2, double s3, double *restrict y)
{
    int i, r;
    for (i = 0; i < np; i += 4)
        for (r = 0; r < 4; ++r)
            y[i + r] += x0[i + r] * s0 + x1[i + r] * s1 + x2[i + r] * s2 + x3[i + r] * s3;
}

void csqp_gemv_np(int np, int n, const double *a, int lda, const double *x, double *y)
{
    int i;
    for (i = 0; i < np; ++i)
        y[i] = 0.0;
    csqp_gemv_na(np, n, 1.0, a, lda, x, y);
}

void csqp_gemv_na(int np, int n, double alpha, const double *a, int lda, const double *x,
                  double *restrict y)
{
    int i, k;
    for (k = 0; k + 3 < n; k += 4) {
        const double *ak = a + (size_t)k * (size_t)lda;
        axpy4(np, ak, ak + lda, ak + 2 * lda, ak + 3 * lda, alpha * x[k], alpha * x[k + 1],
              alpha * x[k + 2], alpha * x[k + 3], y);
    }
    for (; k < n; ++k) {
        const double *restrict ak = a + (size_t)k * (size_t)lda;
        const double xk = alpha * x[k];
        int r;
        for (i = 0; i < np; i += 4)
            for (r = 0; r < 4; ++r)
                y[i + r] += ak[i + r] * xk;
    }
}

void csqp_gemv_tp(int np, int n, double alpha, const double *a, int lda, const double *x,
                  double *restrict y)
{
    int i, j;
    /* four columns per sweep, one partial sum per column and row residue:
     * sixteen scalar accumulators, which gcc packs into vector registers */
    for (j = 0; j + 3 < n; j += 4) {
        const double *restrict a0 = a + (size_t)j * (size_t)lda, *restrict a1 = a0 + lda,
                     *restrict a2 = a1 + lda, *restrict a3 = a2 + lda;
        double s00 = 0.0, s01 = 0.0, s02 = 0.0, s03 = 0.0, s10 = 0.0, s11 = 0.0, s12 = 0.0,
               s13 = 0.0;
        double s20 = 0.0, s21 = 0.0, s22 = 0.0, s23 = 0.0, s30 = 0.0, s31 = 0.0, s32 = 0.0,
               s33 = 0.0;
        for (i = 0; i < np; i += 4) {
            const double x0 = x[i], x1 = x[i + 1], x2 = x[i + 2], x3 = x[i + 3];
            s00 += a0[i] * x0, s01 += a0[i + 1] * x1, s02 += a0[i + 2] * x2, s03 += a0[i + 3] * x3;
            s10 += a1[i] * x0, s11 += a1[i + 1] * x1, s12 += a1[i + 2] * x2, s13 += a1[i + 3] * x3;
            s20 += a2[i] * x0, s21 += a2[i + 1] * x1, s22 += a2[i + 2] * x2, s23 += a2[i + 3] * x3;
            s30 += a3[i] * x0, s31 += a3[i + 1] * x1, s32 += a3[i + 2] * x2, s33 += a3[i + 3] * x3;
        }
        y[j] += alpha * ((s00 + s02) + (s01 + s03));
        y[j + 1] += alpha * ((s10 + s12) + (s11 + s13));
        y[j + 2] += alpha * ((s20 + s22) + (s21 + s23));
        y[j + 3] += alpha * ((s30 + s32) + (s31 + s33));
    }
    for (; j < n; ++j) {
        const double *restrict a0 = a + (size_t)j * (size_t)lda;
        double s00 = 0.0, s01 = 0.0, s02 = 0.0, s03 = 0.0;
        for (i = 0; i < np; i += 4) {
            s00 += a0[i] * x[i], s01 += a0[i + 1] * x[i + 1];
            s02 += a0[i + 2] * x[i + 2], s03 += a0[i + 3] * x[i + 3];
        }
        y[j] += alpha * ((s00 + s02) + (s01 + s03));
    }
}

void csqp_trmv_lnp(int np, const double *l, int ldl, const double *x, double *restrict y)
{
    int i, j;
    for (i = 0; i < np; ++i)
        y[i] = 0.0;
    for (j = 0; j < np; j += 4)
        csqp_gemv_na(np - j, 4, 1.0, l + j + (size_t)j * (size_t)ldl, ldl, x + j, y + j);
}

void csqp_trmv_unp(int np, const double *u, int ldu, const double *x, double *restrict y)
{
    int i, j;
    for (i = 0; i < np; ++i)
        y[i] = 0.0;
    for (j = 0; j < np; j += 4)
        csqp_gemv_na(j + 4, 4, 1.0, u + (size_t)j * (size_t)ldu, ldu, x + j, y);
}

void csqp_gemm_nl(int np, int n, int nk, const double *x, int ldx, const double *l, int ldl,
                  double *y, int ldy)
{
    int i, j, p;
    for (j = 0; j < n; ++j)
        for (p = 0; p < np; ++p)
            y[p + (size_t)j * (size_t)ldy] = 0.0;
    /* Y(:, j:j+4) = X(:, j:nk) L(j:nk, j:j+4): L is zero above its diagonal */
    for (j = 0; j < n && j < nk; j += 4)
        for (i = 0; i < np; i += 4)
            kern4(nk - j, x + i + (size_t)j * (size_t)ldx, ldx, l + j + (size_t)j * (size_t)ldl, ldl,
                  1, 1.0, y + i + (size_t)j * (size_t)ldy, ldy);
}

void csqp_syrk_ln(int np, int j0, int n, int k, const double *y, int ldy, double *m, int ldm)
{
    int i, j;
    for (j = j0; j < n; j += 4)
        for (i = j; i < np; i += 4)
            kern4(k, y + i, ldy, y + j, 1, ldy, 1.0, m + i + (size_t)j * (size_t)ldm, ldm);
}

int csqp_potrf_lp(int np, int n, int nstrict, double *a, int lda)
{
    int i, j, c, k, r;
    double noise = 0.0;
    /* rounding level of the eliminations: huge interior-point weights in other columns leave
     * errors of O(eps * max diag) in every pivot, so a negative pivot within it is a PSD direction
     * (dropped), not a failure; small positive pivots are kept as they are */
    for (i = 0; i < n; ++i)
        noise = fabs(a[i + (size_t)i * (size_t)lda]) > noise ? fabs(a[i + (size_t)i * (size_t)lda]) : noise;
    noise *= CHOL_NOISE;
    /* left-looking over panels of 4 columns: update the panel with all
     * finished columns (register-blocked), factor its 4 x 4 diagonal block,
     * then solve the blocks below with fixed-size 4-row loops */
    for (j = 0; j < n; j += 4) {
        double *panel = a + (size_t)j * (size_t)lda, *dg = panel + j, d0[4], inv[4];
        for (c = 0; c < 4; ++c)
            d0[c] = fabs(dg[c + (size_t)c * (size_t)lda]);
        for (i = j; i < np; i += 4)
            kern4(j, a + i, lda, a + j, 1, lda, -1.0, panel + i, lda);
        for (c = 0; c < 4; ++c) {
            const int jc = j + c;
            double *col = dg + (size_t)c * (size_t)lda, d;
            for (k = 0; k < c; ++k) {
                const double *ck = dg + (size_t)k * (size_t)lda;
                const double l = ck[c];
                for (r = c; r < 4; ++r)
                    col[r] -= ck[r] * l;
            }
            for (r = 0; r < c; ++r) /* strict upper part of the diagonal block */
                col[r] = 0.0;
            d = col[c];
            inv[c] = 0.0;
            if (jc < nstrict) {
                if (!(d > 0.0))
                    return -1 - jc;
            } else if (d < -1e-6 * d0[c] - noise || d != d) {
                return -1 - jc; /* clearly indefinite */
            } else if (!(d > 1e-15 * d0[c]) || !(d > 1e-300)) {
                /* PSD direction with (numerically) zero pivot: drop it */
                for (r = c; r < 4; ++r)
                    col[r] = 0.0;
                continue;
            }
            d = sqrt(d);
            col[c] = d;
            inv[c] = 1.0 / d;
            for (r = c + 1; r < 4; ++r)
                col[r] *= inv[c];
        }
        {
            const double l10 = dg[1], l20 = dg[2], l30 = dg[3], l21 = dg[2 + lda],
                         l31 = dg[3 + lda], l32 = dg[3 + 2 * (size_t)lda];
            for (i = j + 4; i < np; i += 4) { /* X L_D' = B for the 4 x 4 block rows below */
                double *restrict b0 = panel + i, *restrict b1 = b0 + lda,
                                 *restrict b2 = b1 + lda, *restrict b3 = b2 + lda;
                double x0[4], x1[4], x2[4];
                for (r = 0; r < 4; ++r)
                    x0[r] = b0[r] * inv[0];
                for (r = 0; r < 4; ++r)
                    x1[r] = (b1[r] - x0[r] * l10) * inv[1];
                for (r = 0; r < 4; ++r)
                    x2[r] = (b2[r] - x0[r] * l20 - x1[r] * l21) * inv[2];
                for (r = 0; r < 4; ++r) {
                    b3[r] = (b3[r] - x0[r] * l30 - x1[r] * l31 - x2[r] * l32) * inv[3];
                    b0[r] = x0[r];
                    b1[r] = x1[r];
                    b2[r] = x2[r];
                }
            }
        }
    }
    return 0;
}
