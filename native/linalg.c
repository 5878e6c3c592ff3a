/* Small dense matrices (row-major, at most N_MAX x N_MAX): what the UKF needs, in the same
 * arithmetic as numpy/LAPACK where a decision depends on it (Cholesky: the lower triangle,
 * failure on a pivot <= 0 or NaN; inverse: partial pivoting, failure on an exact zero pivot). */
#include <float.h>
#include <math.h>

#include "native.h"

/* C (r x c) = A (r x k) B (k x c) */
void mat_mul(int r, int k, int c, const double *A, const double *B, double *C)
{
    for (int i = 0; i < r; i++)
        for (int j = 0; j < c; j++) {
            double s = 0.0;
            for (int l = 0; l < k; l++)
                s += A[i * k + l] * B[l * c + j];
            C[i * c + j] = s;
        }
}

/* C (r x c) = A (r x k) B^T, B (c x k) */
void mat_mul_bt(int r, int k, int c, const double *A, const double *B, double *C)
{
    for (int i = 0; i < r; i++)
        for (int j = 0; j < c; j++)
            C[i * c + j] = vec_dot(k, A + i * k, B + j * k);
}

double vec_dot(int n, const double *a, const double *b)
{
    double s = 0.0;
    for (int i = 0; i < n; i++)
        s += a[i] * b[i];
    return s;
}

double vec_sum(int n, const double *a)
{
    double s = 0.0;
    for (int i = 0; i < n; i++)
        s += a[i];
    return s;
}

/* Lower factor L of A = L L^T from A's lower triangle (numpy.linalg.cholesky); returns
 * NUMERIC_FAILURE if A is not numerically positive definite or a factor is not finite
 * (numpy raises, or returns NaN that ukf.guarded_cholesky then detects). */
int cholesky_lower(int n, const double *A, double *L)
{
    for (int i = 0; i < n * n; i++)
        L[i] = 0.0;
    for (int j = 0; j < n; j++) {
        double d = A[j * n + j] - vec_dot(j, L + j * n, L + j * n);
        if (!(d > 0.0) || !isfinite(d))
            return NUMERIC_FAILURE;
        double ljj = sqrt(d);
        L[j * n + j] = ljj;
        for (int i = j + 1; i < n; i++)
            L[i * n + j] = (A[i * n + j] - vec_dot(j, L + i * n, L + j * n)) / ljj;
    }
    return OK;
}

/* ukf.guarded_cholesky: factor A; if that fails, symmetrize A and add the smallest
 * eps * |diag(A)| (eps = 1e-12, 1e-11, ..., 1e-3) that makes it factorable. A is replaced by
 * the matrix factored, *repaired tells whether it changed. NUMERIC_FAILURE when A is not finite
 * or no jitter helps. */
int guarded_cholesky(int n, double *A, double *L, int *repaired)
{
    double S[N_MAX * N_MAX], B[N_MAX * N_MAX];
    *repaired = 0;
    if (cholesky_lower(n, A, L) == OK)
        return OK;
    for (int i = 0; i < n * n; i++)
        if (!isfinite(A[i]))
            return NUMERIC_FAILURE;
    for (int i = 0; i < n; i++)
        for (int j = 0; j < n; j++)
            S[i * n + j] = 0.5 * (A[i * n + j] + A[j * n + i]);
    for (int exponent = -12; exponent <= -3; exponent++) {
        double eps = pow(10.0, exponent);
        for (int i = 0; i < n * n; i++)
            B[i] = S[i];
        for (int i = 0; i < n; i++) {
            double d = fabs(S[i * n + i]);
            B[i * n + i] += eps * (d > DBL_MIN ? d : DBL_MIN);
        }
        if (cholesky_lower(n, B, L) == OK) {
            for (int i = 0; i < n * n; i++)
                A[i] = B[i];
            *repaired = 1;
            return OK;
        }
    }
    return NUMERIC_FAILURE;
}

/* inverse = A^-1 by Gauss-Jordan elimination with partial pivoting; NUMERIC_FAILURE on an
 * exact zero pivot (numpy's "Singular matrix"). */
int invert(int n, const double *A, double *inverse)
{
    double M[M_MAX * M_MAX];
    for (int i = 0; i < n * n; i++) {
        M[i] = A[i];
        inverse[i] = (i / n == i % n) ? 1.0 : 0.0;
    }
    for (int col = 0; col < n; col++) {
        int pivot = col;
        for (int i = col + 1; i < n; i++)
            if (fabs(M[i * n + col]) > fabs(M[pivot * n + col]))
                pivot = i;
        if (M[pivot * n + col] == 0.0)
            return NUMERIC_FAILURE;
        for (int j = 0; j < n; j++) {           /* swap rows col and pivot */
            double t = M[col * n + j]; M[col * n + j] = M[pivot * n + j]; M[pivot * n + j] = t;
            t = inverse[col * n + j]; inverse[col * n + j] = inverse[pivot * n + j];
            inverse[pivot * n + j] = t;
        }
        double scale = 1.0 / M[col * n + col];
        for (int j = 0; j < n; j++) {
            M[col * n + j] *= scale;
            inverse[col * n + j] *= scale;
        }
        for (int i = 0; i < n; i++) {
            double f = M[i * n + col];
            if (i == col || f == 0.0)
                continue;
            for (int j = 0; j < n; j++) {
                M[i * n + j] -= f * M[col * n + j];
                inverse[i * n + j] -= f * inverse[col * n + j];
            }
        }
    }
    return OK;
}
