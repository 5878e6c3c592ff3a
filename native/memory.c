/* StrideMemory and ErrorCheck (ankle_estimator/core/stride_memory.py): this person's force curve recalled by the
 * gait phase. Bins of gyro, knee and measured F_z; D(l), the distance of the last window to
 * the window l bins before, kept as a sliding sum per lag; the best lag whose F_z is known,
 * if it explains the window; its F_z as the prediction, checked against the sensor while it
 * works. Operation for operation as the Python class (its tests demand the same results). */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "native.h"

#define GYRO_SCALE 1.0              /* stride_memory.GYRO_SCALE [rad/s] */
#define KNEE_SCALE 0.25             /* stride_memory.KNEE_SCALE [rad] */
#define MAX_EMPTY_BINS 10           /* stride_memory.MAX_EMPTY_BINS */

/* Python's i % n for n > 0 (never negative). */
static long ring(long i, long n)
{
    long k = i % n;
    return k < 0 ? k + n : k;
}

void error_check_reset(ErrorCheck *c)
{
    c->mean_square = c->seconds = 0.0;
}

void error_check_add(ErrorCheck *c, double error, double dt)
{
    double w = -expm1(-dt / c->window_s);
    c->mean_square += w * (error * error - c->mean_square);
    c->seconds += dt;
}

double error_check_variance(const ErrorCheck *c, double min_s)
{
    if (c->seconds < min_s)
        return INFINITY;
    return c->mean_square / -expm1(-c->seconds / c->window_s);
}

int memory_alloc(Memory *m)
{
    m->x = calloc((size_t)(2 * m->size), sizeof(double));
    m->f = calloc((size_t)m->size, sizeof(double));
    m->d = calloc((size_t)(m->lags + 1), sizeof(double));
    m->usable = calloc((size_t)m->size, sizeof(char));
    return (m->x && m->f && m->d && m->usable) ? 0 : -1;
}

void memory_free(Memory *m)
{
    free(m->x);
    free(m->f);
    free(m->d);
    free(m->usable);
    m->x = m->f = m->d = NULL;
    m->usable = NULL;
}

static void clear_sums(Memory *m)
{
    for (int c = 0; c < 3; c++) {
        m->sums[c] = 0.0;
        m->counts[c] = 0;
    }
}

void memory_reset(Memory *m)
{
    memset(m->x, 0, sizeof(double) * (size_t)(2 * m->size));
    for (long i = 0; i < m->size; i++)
        m->f[i] = NAN;
    memset(m->d, 0, sizeof(double) * (size_t)(m->lags + 1));
    memset(m->usable, 0, (size_t)m->size);
    m->bins = 0;
    m->started = 0;
    m->t0 = 0.0;
    m->open = 0;
    clear_sums(m);
    m->held[0] = m->held[1] = 0.0;
    m->lag = 0;
    error_check_reset(&m->check);
}

/* d[l] += sign * |x[a] - x[j(l)]|^2 (both channels) for l in [1, last], j(l) the ring slot of bin
 * l before the bin in slot a: D(l)'s sliding sum, in two runs without a wrap inside. A term of
 * an l beyond `last` is 0 and is left out (adding or taking 0.0 changes nothing). */
static void slide(double *d, const double *x, long a, long last, long size, int add)
{
    double xa = x[2 * a], ka = x[2 * a + 1];
    long split = a < last ? a : last;               /* l <= a: j = a - l, no wrap */
    for (long l = 1; l <= split; l++) {
        const double *xj = x + 2 * (a - l);
        double g = xa - xj[0], k = ka - xj[1], v = g * g + k * k;
        d[l] = add ? d[l] + v : d[l] - v;
    }
    for (long l = split + 1; l <= last; l++) {      /* l > a: j = a - l + size */
        const double *xj = x + 2 * (a - l + size);
        double g = xa - xj[0], k = ka - xj[1], v = g * g + k * k;
        d[l] = add ? d[l] + v : d[l] - v;
    }
}

/* StrideMemory._spread: the window's sum of squares about its mean, in bin order. */
static double spread(const Memory *m, long i)
{
    double total = 0.0;
    for (int c = 0; c < 2; c++) {
        double mean = 0.0;
        for (long k = m->window - 1; k >= 0; k--)
            mean += m->x[2 * ring(i - k, m->size) + c];
        mean /= m->window;
        for (long k = m->window - 1; k >= 0; k--) {
            double v = m->x[2 * ring(i - k, m->size) + c] - mean;
            total += v * v;
        }
    }
    return total;
}

/* StrideMemory._match: l* for the window ending at bin i, 0 for none. `usable[slot]`: the F_z of
 * that bin and of the two after it is known (set in close_bin). */
static long match(const Memory *m, long i)
{
    long W = m->window, size = m->size, at = ring(i, size);
    if (i + 1 < W + m->min_lag)
        return 0;
    long last = m->lags < i - W + 1 ? m->lags : i - W + 1, best = 0;
    double nearest = INFINITY;                      /* D is finite: the first usable lag wins ties */
    for (long l = m->min_lag; l <= last; l++) {
        long j = at - l < 0 ? at - l + size : at - l;
        if (m->usable[j] && m->d[l] < nearest) {
            nearest = m->d[l];
            best = l;
        }
    }
    if (best == 0 || m->d[best] > m->match_ratio * spread(m, i))
        return 0;
    return best;
}

/* StrideMemory._close_bin. */
static void close_bin(Memory *m)
{
    if (m->counts[0])
        m->held[0] = m->sums[0] / (double)m->counts[0] / GYRO_SCALE;
    if (m->counts[1])
        m->held[1] = m->sums[1] / (double)m->counts[1] / KNEE_SCALE;
    long i = m->bins, W = m->window, size = m->size;
    long at = ring(i, size);
    m->x[2 * at] = m->held[0];
    m->x[2 * at + 1] = m->held[1];
    m->f[at] = m->counts[2] ? m->sums[2] / (double)m->counts[2] : NAN;
    m->usable[at] = 0;
    if (i >= 2) {                                   /* bin i - 2 and the two after it */
        long j = ring(i - 2, size), j1 = ring(i - 1, size);
        m->usable[j] = isfinite(m->f[j]) && isfinite(m->f[j1]) && isfinite(m->f[at]);
    }
    clear_sums(m);
    m->bins++;
    slide(m->d, m->x, at, m->lags < i ? m->lags : i, size, 1);
    if (i - W >= 1)
        slide(m->d, m->x, ring(i - W, size), m->lags < i - W ? m->lags : i - W, size, 0);
    m->lag = match(m, i);
}

/* StrideMemory._predict; 1 with *out, or 0. */
static int predict(const Memory *m, double stamp, double *out)
{
    if (m->lag == 0)
        return 0;
    double position = (stamp - m->t0) / m->bin_s - 0.5 - (double)m->lag;
    double kf = floor(position);
    long k = (long)kf, newest = m->bins - 1;
    if (k < m->bins - m->size || k + 1 > newest)
        return 0;
    double f0 = m->f[ring(k, m->size)], f1 = m->f[ring(k + 1, m->size)];
    if (!(isfinite(f0) && isfinite(f1)))
        return 0;
    *out = f0 + (position - kf) * (f1 - f0);
    return 1;
}

int memory_step(Memory *m, double stamp, const Opt *gyro, const Opt *knee, const Opt *grf, double dt,
                double *prediction, double *variance)
{
    if (!m->started) {
        m->started = 1;
        m->t0 = stamp;
    }
    double b = floor((stamp - m->t0) / m->bin_s);
    if (b < (double)m->open || b - (double)m->open > MAX_EMPTY_BINS) {   /* back in time, or a gap */
        memory_reset(m);
        m->started = 1;
        m->t0 = stamp;
        b = 0.0;
    }
    while ((double)m->open < b) {
        close_bin(m);
        m->open++;
    }
    double p = 0.0;
    int has = predict(m, stamp, &p);
    if (gyro->has) {
        m->sums[0] += gyro->v;
        m->counts[0]++;
    }
    if (knee->has) {
        m->sums[1] += knee->v;
        m->counts[1]++;
    }
    if (grf->has) {
        m->sums[2] += grf->v;
        m->counts[2]++;
        if (has)
            error_check_add(&m->check, p - grf->v, dt);
    }
    *prediction = p;
    *variance = has ? error_check_variance(&m->check, m->check_min_s) : INFINITY;
    return has;
}
