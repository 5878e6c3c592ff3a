/* The hybrid's LSTM (ankle_estimator/core/lstm/infer.py and features.py): NumpyLSTM.step on the
 * prepared weights, LSTMPredictor.step (mean and variance in physical units),
 * FeatureMap.from_measurement (groups, normalization, clipping, missing flags) and
 * LSTMEstimator.step (one LSTM step per model tick, measurements merged between ticks, linear
 * extrapolation from the last two ticks, restart on a backward stamp or a long gap). The body
 * mass is the caller's (the hybrid shares the UKF's). Two deliberate differences in arithmetic,
 * both far below the 1e-9 the oracle test demands: the matrix-vector sums run in another
 * order, and tanh is computed from a vectorized exp (tanh_in_place). */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "native.h"

/* ------------------------------------------------------------------ the network */

/* Columns of layer `layer`'s weights: its inputs, its hidden state and the bias's constant 1. */
int layer_inputs(const Net *net, int layer)
{
    return (layer == 0 ? net->n_in : net->hidden) + net->hidden + 1;
}

/* Allocate the buffers of a Net whose sizes are set; 0, or -1 when out of memory. */
int lstm_alloc(Net *net)
{
    int H = net->hidden;
    for (int l = 0; l < net->layers; l++) {
        int K = layer_inputs(net, l);
        net->W[l] = calloc((size_t)(4 * H * K), sizeof(double));
        net->xh[l] = calloc((size_t)K, sizeof(double));
        net->cell[l] = calloc((size_t)H, sizeof(double));
        if (!net->W[l] || !net->xh[l] || !net->cell[l])
            return -1;
        net->xh[l][K - 1] = 1.0;                /* the bias input */
    }
    net->head = calloc((size_t)(net->n_head * (H + 1)), sizeof(double));
    net->z = calloc((size_t)(4 * H), sizeof(double));
    net->out = calloc((size_t)net->n_head, sizeof(double));
    return (net->head && net->z && net->out) ? 0 : -1;
}

void lstm_free(Net *net)
{
    for (int l = 0; l < net->layers; l++) {
        free(net->W[l]);
        free(net->xh[l]);
        free(net->cell[l]);
    }
    free(net->head);
    free(net->z);
    free(net->out);
    memset(net, 0, sizeof *net);
}

/* Weights are kept in panels of PANEL rows, column by column (W[r..r+PANEL) of column k side
 * by side), so that matvec runs PANEL independent sums over contiguous memory, which the
 * compiler turns into vector instructions; rows beyond the last full panel stay row-major. */
#define PANEL 8

/* Row-major W (rows x cols) into panel layout `out` (the same size). */
void pack_panels(int rows, int cols, const double *W, double *out)
{
    int r = 0;
    for (; r + PANEL <= rows; r += PANEL)
        for (int k = 0; k < cols; k++)
            for (int i = 0; i < PANEL; i++)
                out[r * cols + k * PANEL + i] = W[(r + i) * cols + k];
    for (; r < rows; r++)
        memcpy(out + r * cols, W + r * cols, sizeof(double) * (size_t)cols);
}

/* Four doubles as one vector (GCC vector extension; loads and stores need no alignment). */
typedef double v4 __attribute__((vector_size(32), aligned(8)));

/* y = W x, W (rows x cols) in panel layout. Two panels at a time: four independent vector sums,
 * so that the multiply-adds of one column do not wait for each other (each row's sum still
 * runs over k in order). On a CPU with AVX2 and FMA (x86-64-v3, chosen at load time) they are
 * fused multiply-adds on 4 doubles; elsewhere the baseline code (2 doubles per instruction). */
__attribute__((target_clones("arch=x86-64-v3", "default")))
static void matvec(int rows, int cols, const double *W, const double *x, double *y)
{
    _Static_assert(PANEL == 8, "a panel is two vectors of four");
    int r = 0;
    for (; r + 2 * PANEL <= rows; r += 2 * PANEL) {
        const double *a = W + r * cols, *b = a + PANEL * cols;
        v4 s0 = {0.0}, s1 = {0.0}, s2 = {0.0}, s3 = {0.0};
        for (int k = 0; k < cols; k++, a += PANEL, b += PANEL) {
            double xk = x[k];
            s0 += *(const v4 *)a * xk;
            s1 += *(const v4 *)(a + 4) * xk;
            s2 += *(const v4 *)b * xk;
            s3 += *(const v4 *)(b + 4) * xk;
        }
        *(v4 *)(y + r) = s0;
        *(v4 *)(y + r + 4) = s1;
        *(v4 *)(y + r + 8) = s2;
        *(v4 *)(y + r + 12) = s3;
    }
    for (; r + PANEL <= rows; r += PANEL) {
        const double *a = W + r * cols;
        v4 s0 = {0.0}, s1 = {0.0};
        for (int k = 0; k < cols; k++, a += PANEL) {
            double xk = x[k];
            s0 += *(const v4 *)a * xk;
            s1 += *(const v4 *)(a + 4) * xk;
        }
        *(v4 *)(y + r) = s0;
        *(v4 *)(y + r + 4) = s1;
    }
    for (; r < rows; r++)
        y[r] = vec_dot(cols, W + r * cols, x);
}

/* 64-bit integers as four (for the exponent bits of vexp). */
typedef long long v4i __attribute__((vector_size(32), aligned(8)));

/* e^x for four doubles, |x| <= 708: x = n ln 2 + r with |r| <= ln 2 / 2 (Cody-Waite, ln 2 in two
 * parts), e^r by its Taylor series to r^13 (truncation below 2e-17 relative), times 2^n built
 * in the exponent bits. Within 1 ulp of libm's exp (5e6 random points in +-708 and +-20). */
static inline __attribute__((always_inline)) v4 vexp(v4 x)
{
    const double shift = 0x1.8p52;                     /* adding it rounds to an integer */
    v4 t = x * 0x1.71547652b82fep0 + shift;            /* x / ln 2 + shift */
    v4 n = t - shift;
    v4 r = x - n * 0x1.62e42fefa3800p-1;               /* ln 2, high part (exact n * it) */
    r = r - n * 0x1.ef35793c76730p-45;                 /* ln 2, low part */
    v4 p = r * (1.0 / 6227020800.0) + 1.0 / 479001600.0;
    p = p * r + 1.0 / 39916800.0;
    p = p * r + 1.0 / 3628800.0;
    p = p * r + 1.0 / 362880.0;
    p = p * r + 1.0 / 40320.0;
    p = p * r + 1.0 / 5040.0;
    p = p * r + 1.0 / 720.0;
    p = p * r + 1.0 / 120.0;
    p = p * r + 1.0 / 24.0;
    p = p * r + 1.0 / 6.0;
    p = p * r + 0.5;
    p = p * r + 1.0;
    p = p * r + 1.0;
    v4i k = (v4i)t - (v4i)(v4){shift, shift, shift, shift};   /* n as an integer */
    v4i scale = (k + 1023) << 52;                              /* 2^n */
    return p * (v4)scale;
}

/* v[i] <- tanh(v[i]) for i < count: tanh(x) = 1 - 2 / (1 + e^2x) with 2x clamped to +-708 (where
 * tanh is +-1 to the last bit), four at a time; absolute error below 4.5e-16 of libm's tanh
 * (the LSTM adds these values, so the absolute error is what propagates). On a CPU with AVX2
 * and FMA in a clone of its own, as matvec. */
__attribute__((target_clones("arch=x86-64-v3", "default")))
static void tanh_in_place(int count, double *v)
{
    int i = 0;
    for (; i + 4 <= count; i += 4) {
        v4 x = *(v4 *)(v + i) * 2.0;
        v4 limit = {708.0, 708.0, 708.0, 708.0};
        v4i over = x > limit, under = x < -limit;            /* all ones where true */
        x = (v4)(((v4i)x & ~(over | under)) | ((v4i)limit & over) | ((v4i)(-limit) & under));
        *(v4 *)(v + i) = 1.0 - 2.0 / (1.0 + vexp(x));
    }
    if (i < count) {                                   /* the rest, padded to four */
        double tail[4] = {0.0, 0.0, 0.0, 0.0};
        memcpy(tail, v + i, sizeof(double) * (size_t)(count - i));
        tanh_in_place(4, tail);
        memcpy(v + i, tail, sizeof(double) * (size_t)(count - i));
    }
}

/* NumpyLSTM.reset: zero (h, c). */
static void net_reset(Net *net)
{
    for (int l = 0; l < net->layers; l++) {
        memset(net->xh[l], 0, sizeof(double) * (size_t)(layer_inputs(net, l) - 1));
        memset(net->cell[l], 0, sizeof(double) * (size_t)net->hidden);
    }
}

/* NumpyLSTM.step: gates i, f, o = sigmoid = 0.5 + 0.5 tanh (rows pre-scaled by 0.5), g = tanh;
 * c <- f c + i g, h <- o tanh(c); the head on [h_last, 1] into net->out. */
static void net_step(Net *net, const double *features)
{
    int H = net->hidden;
    double *z = net->z;
    memcpy(net->xh[0], features, sizeof(double) * (size_t)net->n_in);
    for (int l = 0; l < net->layers; l++) {
        int K = layer_inputs(net, l);
        double *c = net->cell[l], *h = net->xh[l] + (K - H - 1);
        matvec(4 * H, K, net->W[l], net->xh[l], z);
        tanh_in_place(4 * H, z);
        for (int i = 0; i < 3 * H; i++)
            z[i] = z[i] * 0.5 + 0.5;
        for (int j = 0; j < H; j++) {
            c[j] = c[j] * z[H + j] + z[j] * z[3 * H + j];
            h[j] = c[j];
        }
        tanh_in_place(H, h);
        for (int j = 0; j < H; j++)
            h[j] *= z[2 * H + j];
        if (l + 1 < net->layers)
            memcpy(net->xh[l + 1], h, sizeof(double) * (size_t)H);
    }
    int K = layer_inputs(net, net->layers - 1);
    matvec(net->n_head, H + 1, net->head, net->xh[net->layers - 1] + (K - H - 1), net->out);
}

/* LSTMPredictor.step: mean = out * sd + mu, var = exp(clip(log-variance)) * var_factor. */
static void predictor_step(Lstm *l, const double *features)
{
    int n = l->n_out;
    net_step(&l->net, features);
    for (int i = 0; i < n; i++) {
        double logvar = l->net.out[n + i];
        logvar = logvar > l->logvar_max ? l->logvar_max : logvar;
        logvar = logvar < l->logvar_min ? l->logvar_min : logvar;
        l->mean[i] = l->net.out[i] * l->sd[i] + l->mu[i];
        l->var[i] = exp(logvar) * l->var_factor[i];
    }
}

/* ------------------------------------------------------------------ features */

/* features.measurement_groups for one group: its raw values into v; 0 if missing (absent,
 * not finite or, for EMG, not emg_size values). */
static int group_values(const Features *ft, const Reading *r, int group, double inv_weight, double *v)
{
    int size = 0;
    switch (group) {
    case G_IMU:
        if (!(r->gyro.has && r->acc.has))
            return 0;
        v[size++] = r->gyro.v;
        v[size++] = r->acc.v / ft->g;
        break;
    case G_EMG:
        if (r->emg_state != EMG_VALUES)
            return 0;
        for (; size < ft->emg_size; size++)
            v[size] = r->emg[size];
        break;
    case G_GRF:
        if (!r->grf_z.has)
            return 0;
        v[size++] = r->grf_z.v * inv_weight;
        v[size++] = (r->grf_x.has ? r->grf_x.v : 0.0) * inv_weight;
        v[size++] = (r->torque.has ? r->torque.v : 0.0) * inv_weight;
        break;
    default:
        if (!r->knee.has)
            return 0;
        v[size++] = r->knee.v;
    }
    double sum = 0.0;                           /* NaN and Inf propagate through the sum */
    for (int i = 0; i < size; i++)
        sum += v[i];
    return isfinite(sum) ? size : 0;
}

/* FeatureMap.from_measurement: normalized, clipped values (0 where missing), then one missing
 * flag per group, into ft->x. */
static void make_features(Features *ft, const Reading *r, double body_mass_kg)
{
    double inv_weight = 1.0 / (body_mass_kg * ft->g), v[FEATURES_MAX];
    for (int j = 0; j < ft->n_groups; j++) {
        int start = ft->start[j], present = group_values(ft, r, ft->group[j], inv_weight, v);
        ft->x[ft->n_values + j] = present ? 0.0 : 1.0;
        for (int k = 0; k < ft->size[j]; k++) {
            int i = start + k;
            double z = present ? (v[k] - ft->mean[i]) * ft->inv_std[i] : 0.0;
            z = z > ft->clip ? ft->clip : z;
            ft->x[i] = z < -ft->clip ? -ft->clip : z;
        }
    }
}

/* ------------------------------------------------------------------ LSTMEstimator */

void lstm_reset(Lstm *l)
{
    net_reset(&l->net);
    l->started = 0;
    l->has_pending = 0;
    l->has_mean = 0;
}

/* LSTMEstimator._merge: the newest value of each field wins. */
static void merge(Reading *pending, const Reading *r)
{
    Opt *to[] = {&pending->gyro, &pending->acc, &pending->grf_z, &pending->grf_x, &pending->torque,
                 &pending->knee};
    const Opt *from[] = {&r->gyro, &r->acc, &r->grf_z, &r->grf_x, &r->torque, &r->knee};
    for (int i = 0; i < 6; i++)
        if (from[i]->has)
            *to[i] = *from[i];
    if (r->emg_state != EMG_ABSENT) {
        pending->emg_state = r->emg_state;
        memcpy(pending->emg, r->emg, sizeof r->emg);
    }
}

/* LSTMEstimator._estimate: extrapolated from the last tick, F_z >= 0 in newtons. */
static void lstm_estimate(const Lstm *l, double stamp, double body_mass_kg, LstmEstimate *out)
{
    double since = stamp - l->tick_stamp;
    double theta = l->mean[l->out_theta] + l->slope[l->out_theta] * since;
    double grf_bw = l->mean[l->out_grf] + l->slope[l->out_grf] * since;
    out->weight = body_mass_kg * l->features.g;
    out->theta = theta;
    out->grf_z = (0.0 > grf_bw ? 0.0 : grf_bw) * out->weight;
    out->var_theta = l->var[l->out_theta];
    out->var_grf = l->var[l->out_grf] * (out->weight * out->weight);
}

/* One LSTMEstimator step at a finite `stamp` with the values of `r`. */
void lstm_step(Lstm *l, double stamp, const Reading *r, double body_mass_kg, LstmEstimate *out)
{
    double rate = l->rate_hz, previous[OUTPUTS_MAX];
    if (l->started && !(l->tick_stamp - 0.5 / rate <= stamp && stamp <= l->tick_stamp + l->max_gap_s)) {
        net_reset(&l->net);
        l->started = 0;
    }
    if (!l->started) {
        l->started = 1;
        l->t0 = stamp;
        l->tick = -1.0;
        l->has_pending = 0;
    }
    double tick = nearbyint((stamp - l->t0) * rate);   /* Python round(): half to even */
    if (tick <= l->tick) {                              /* same model tick: merge, extrapolate */
        if (!l->has_pending) {
            memset(&l->pending, 0, sizeof l->pending);
            l->has_pending = 1;
        }
        merge(&l->pending, r);
        lstm_estimate(l, stamp, body_mass_kg, out);
        return;
    }
    if (l->has_pending)
        merge(&l->pending, r);
    make_features(&l->features, l->has_pending ? &l->pending : r, body_mass_kg);
    l->has_pending = 0;
    memcpy(previous, l->mean, sizeof previous);
    for (double k = l->tick; k < tick; k++)             /* a missed tick repeats the inputs */
        predictor_step(l, l->features.x);
    for (int i = 0; i < l->n_out; i++)
        l->slope[i] = (!l->has_mean || tick - l->tick > 1) ? 0.0 : (l->mean[i] - previous[i]) * rate;
    l->has_mean = 1;
    l->tick = tick;
    l->tick_stamp = stamp;
    lstm_estimate(l, stamp, body_mass_kg, out);
}
