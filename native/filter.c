/* One step of FilterEstimator.step_with with the FastUKF core (ankle_estimator/core/filters/
 * estimators.py and ukf.py): stamp checks and prediction, validation of each sensor value
 * (range, stuck), the scalar measurements (the accelerometer's load pseudo-measurement from the
 * body mass, the angle prior, the caller's extras), per-measurement NIS gating with release
 * after gate_max_consecutive, the joint update of the linear batch (closed form) then of the
 * nonlinear batch (sigma points), and the consistency step (bounds, F_z <= m acc_z while the
 * force sensor is missing, SPD covariance). A numerical failure re-initializes from the prior. */
#include <math.h>
#include <string.h>

#include "native.h"

typedef struct {
    int sensor;
    double z, r;
} Item;

typedef struct {
    Item linear[M_MAX], nonlinear[M_MAX];
    int n_linear, n_nonlinear;
} Batches;

/* ------------------------------------------------------------------ process model */

static Transition *memo_find(ProcessCache *pc, double dt)
{
    for (int i = 0; i < pc->memo_used; i++)
        if (pc->memo[i].dt == dt)
            return &pc->memo[i];
    return NULL;
}

/* (F, u, Q) the reference uses for dt: those of its cache key, which moves to dt when dt is
 * more than 1 ns away from it (ProcessModel._for_dt). */
static int transition_for(ProcessCache *pc, double dt, const Transition **out)
{
    double key = (pc->has_key && fabs(dt - pc->key) <= 1e-9) ? pc->key : dt;
    Transition *t = memo_find(pc, key);
    if (t == NULL) {
        t = &pc->memo[pc->memo_next];
        t->dt = NAN;                            /* matches nothing until filled */
        if (pc->fetch(pc->context, key, t) != OK)
            return PYTHON_ERROR;
        t->dt = key;
        pc->memo_next = (pc->memo_next + 1) % TRANSITION_MEMO;
        if (pc->memo_used < TRANSITION_MEMO)
            pc->memo_used++;
    }
    pc->key = key;
    pc->has_key = 1;
    *out = t;
    return OK;
}

/* ------------------------------------------------------------------ UKF core (FastUKF) */

/* FastUKF.ensure_spd: factor c P once per P (repairing P if needed). */
static int ensure_spd(Filter *f)
{
    Core *core = &f->core;
    int n = f->p.n, repaired;
    double A[N_MAX * N_MAX];
    if (core->L_valid)
        return OK;
    for (int i = 0; i < n * n; i++)
        A[i] = f->p.c * core->P[i];
    if (guarded_cholesky(n, A, core->L, &repaired) != OK)
        return NUMERIC_FAILURE;
    if (repaired) {
        f->repairs++;
        for (int i = 0; i < n * n; i++)
            core->P[i] = A[i] / f->p.c;
    }
    core->L_valid = 1;
    return OK;
}

/* FastUKF.predict with a transition: x <- F x + u, P <- F P F^T + Q_t, with Q_t = D Q D,
 * D = diag(sqrt(q_scale)) (q_scale NULL: Q). */
static int predict(Filter *f, double dt, const double *q_scale)
{
    const Transition *T;
    Core *core = &f->core;
    int n = f->p.n;
    double x[N_MAX], FP[N_MAX * N_MAX], s[N_MAX];
    if (transition_for(&f->process, dt, &T) != OK)
        return PYTHON_ERROR;
    for (int i = 0; i < n; i++)
        s[i] = q_scale ? sqrt(q_scale[i]) : 1.0;
    for (int i = 0; i < n; i++)
        x[i] = vec_dot(n, T->F + i * n, core->x) + T->u[i];
    memcpy(core->x, x, sizeof(double) * n);
    mat_mul(n, n, n, T->F, core->P, FP);
    mat_mul_bt(n, n, n, FP, T->F, core->P);
    for (int i = 0; i < n; i++)
        for (int j = 0; j < n; j++)
            core->P[i * n + j] += q_scale ? T->Q[i * n + j] * (s[i] * s[j]) : T->Q[i * n + j];
    core->L_valid = 0;
    return OK;
}

/* Predicted measurements zp, innovation covariance S (without R) and cross covariance Pxz
 * (n x m) of a linear batch, in closed form. */
static void linear_moments(const Filter *f, const Item *items, int m, double *zp, double *S,
                           double *Pxz)
{
    int n = f->p.n;
    double H[M_MAX * N_MAX];
    for (int j = 0; j < m; j++) {
        memcpy(H + j * n, f->p.meas[items[j].sensor].row, sizeof(double) * n);
        zp[j] = vec_dot(n, H + j * n, f->core.x);
    }
    mat_mul_bt(n, n, m, f->core.P, H, Pxz);
    mat_mul(m, n, m, H, Pxz, S);
}

/* The same by the unscented transform, for the nonlinear batch (products x[a] * x[b]; add()
 * puts every linear measurement in the linear one): sigma points x + rows of [0; L^T; -L^T]. */
static int sigma_moments(Filter *f, const Item *items, int m, double *zp, double *S, double *Pxz)
{
    int n = f->p.n, N = 2 * n + 1;
    double D[SIGMA_MAX * N_MAX], X[N_MAX], dZ[SIGMA_MAX * M_MAX];
    if (ensure_spd(f) != OK)
        return NUMERIC_FAILURE;
    for (int k = 0; k < n; k++)
        D[k] = 0.0;
    for (int i = 0; i < n; i++)
        for (int k = 0; k < n; k++) {
            D[(1 + i) * n + k] = f->core.L[k * n + i];
            D[(1 + n + i) * n + k] = -f->core.L[k * n + i];
        }
    for (int s = 0; s < N; s++) {
        for (int k = 0; k < n; k++)
            X[k] = f->core.x[k] + D[s * n + k];
        for (int j = 0; j < m; j++)
            dZ[s * m + j] = X[f->p.meas[items[j].sensor].a] * X[f->p.meas[items[j].sensor].b];
    }
    for (int j = 0; j < m; j++) {
        zp[j] = 0.0;
        for (int s = 0; s < N; s++)
            zp[j] += f->p.Wm[s] * dZ[s * m + j];
    }
    for (int s = 0; s < N; s++)
        for (int j = 0; j < m; j++)
            dZ[s * m + j] -= zp[j];
    for (int a = 0; a < m; a++)
        for (int b = 0; b < m; b++) {
            S[a * m + b] = 0.0;
            for (int s = 0; s < N; s++)
                S[a * m + b] += dZ[s * m + a] * (f->p.Wc[s] * dZ[s * m + b]);
        }
    for (int k = 0; k < n; k++)
        for (int b = 0; b < m; b++) {
            Pxz[k * m + b] = 0.0;
            for (int s = 0; s < N; s++)
                Pxz[k * m + b] += D[s * n + k] * (f->p.Wc[s] * dZ[s * m + b]);
        }
    return OK;
}

/* Kalman update with the accepted measurements idx[0..q) of (y, S, Pxz); *joint = their NIS. */
static int kalman_update(Filter *f, int m, const int *idx, int q, const double *y, const double *S,
                         const double *Pxz, double *joint)
{
    int n = f->p.n;
    double *x = f->core.x, *P = f->core.P;
    double Sq[M_MAX * M_MAX], SI[M_MAX * M_MAX], yq[M_MAX], K[N_MAX * M_MAX], SKt[M_MAX * N_MAX];
    double P_xz[N_MAX * M_MAX], ySI[M_MAX];
    for (int a = 0; a < q; a++) {
        yq[a] = y[idx[a]];
        for (int b = 0; b < q; b++)
            Sq[a * q + b] = S[idx[a] * m + idx[b]];
        for (int k = 0; k < n; k++)
            P_xz[k * q + a] = Pxz[k * m + idx[a]];
    }
    if (q == 1) {                               /* scalar: no matrix inverse */
        double s = Sq[0];
        for (int k = 0; k < n; k++)
            K[k] = P_xz[k] / s;
        for (int k = 0; k < n; k++)
            x[k] += K[k] * yq[0];
        for (int i = 0; i < n; i++)
            for (int j = 0; j < n; j++)
                P[i * n + j] -= (K[i] * s) * K[j];
        *joint = yq[0] * yq[0] / s;
    } else {
        if (invert(q, Sq, SI) != OK)
            return NUMERIC_FAILURE;
        mat_mul(n, q, q, P_xz, SI, K);
        for (int k = 0; k < n; k++)
            x[k] += vec_dot(q, K + k * q, yq);
        mat_mul_bt(q, q, n, Sq, K, SKt);
        for (int i = 0; i < n; i++)
            for (int j = 0; j < n; j++) {
                double s = 0.0;
                for (int a = 0; a < q; a++)
                    s += K[i * q + a] * SKt[a * n + j];
                P[i * n + j] -= s;
            }
        mat_mul(1, q, q, yq, SI, ySI);
        *joint = vec_dot(q, ySI, yq);
    }
    f->core.L_valid = 0;
    return OK;
}

/* FastUKF.update: moments, R on the diagonal, per-measurement NIS y_i^2 / S_ii against gate[i],
 * joint update of the accepted ones. */
static int core_update(Filter *f, const Item *items, int m, int linear, const double *gate, int *ok,
                       double *nis, double *joint)
{
    double zp[M_MAX], S[M_MAX * M_MAX], Pxz[N_MAX * M_MAX], y[M_MAX];
    int idx[M_MAX], q = 0;
    if (linear)
        linear_moments(f, items, m, zp, S, Pxz);
    else if (sigma_moments(f, items, m, zp, S, Pxz) != OK)
        return NUMERIC_FAILURE;
    for (int j = 0; j < m; j++) {
        S[j * m + j] += items[j].r;
        y[j] = items[j].z - zp[j];
        nis[j] = y[j] * y[j] / S[j * m + j];
        ok[j] = nis[j] <= gate[j];
        if (ok[j])
            idx[q++] = j;
    }
    *joint = 0.0;
    return q ? kalman_update(f, m, idx, q, y, S, Pxz, joint) : OK;
}

/* ------------------------------------------------------------------ per-sensor bookkeeping */

static void note_entry(Filter *f, int sensor, int kind)
{
    if (f->s[sensor].first[kind] == 0)
        f->s[sensor].first[kind] = ++f->entries;
}

static void bump(Filter *f, int sensor, int kind)
{
    note_entry(f, sensor, kind);
    f->s[sensor].count[kind]++;
}

/* in_range (filters/estimators.py): `in` if it is finite within the sensor's valid range, else
 * not present. */
Opt in_range(const FilterParams *p, int sensor, Opt in)
{
    in.has = in.has && isfinite(in.v) && p->valid_lo[sensor] <= in.v && in.v <= p->valid_hi[sensor];
    return in;
}

/* FilterEstimator._valid: 1 and *value if usable; counts a rejected or stuck value. */
static int valid(Filter *f, int sensor, Opt in, double *value)
{
    SensorStat *st = &f->s[sensor];
    if (!in.has)
        return 0;
    if (!in_range(&f->p, sensor, in).has) {
        bump(f, sensor, K_REJECTED);
        return 0;
    }
    /* exact zeros of the load channels are an unloaded sensor, never stuck (ZERO_WHEN_UNLOADED) */
    int unloaded = in.v == 0.0 && (sensor == S_GRF || sensor == S_TORQUE || sensor == S_ACC);
    st->repeats = (st->has_last && in.v == st->last && !unloaded) ? st->repeats + 1 : 1;
    st->last = in.v;
    st->has_last = 1;
    if (st->repeats >= f->p.stuck_repeats) {
        bump(f, sensor, K_STUCK);
        return 0;
    }
    *value = in.v;
    return 1;
}

/* FilterEstimator._update: gate (released after gate_max_consecutive, never for the angle
 * prior), fuse, count per sensor; *joint = the joint NIS. */
static int update_batch(Filter *f, const Item *items, int m, int linear, double *joint)
{
    double gate[M_MAX] = {0.0}, nis[M_MAX];
    int ok[M_MAX], released[M_MAX];
    for (int j = 0; j < m; j++) {
        int sensor = items[j].sensor;
        released[j] = sensor == S_THETA_PRIOR || f->s[sensor].gated_in_row >= f->p.gate_max_consecutive;
        gate[j] = released[j] ? INFINITY : f->p.gate;
    }
    if (core_update(f, items, m, linear, gate, ok, nis, joint) != OK)
        return NUMERIC_FAILURE;
    for (int j = 0; j < m; j++) {
        SensorStat *st = &f->s[items[j].sensor];
        note_entry(f, items[j].sensor, K_NIS);
        st->nis = nis[j];
        if (items[j].sensor == S_GYRO) {
            f->has_gyro_nis = 1;
            f->gyro_nis = nis[j];
        }
        if (!ok[j]) {
            bump(f, items[j].sensor, K_GATED);
            st->gated_in_row++;
        } else {
            if (released[j] && items[j].sensor != S_THETA_PRIOR)
                bump(f, items[j].sensor, K_RELEASED);
            st->gated_in_row = 0;
        }
    }
    return OK;
}

/* ------------------------------------------------------------------ the step's parts */

static void add(const Filter *f, Batches *b, int sensor, double z, double r)
{
    Item item = {sensor, z, r};
    if (f->p.meas[sensor].linear)
        b->linear[b->n_linear++] = item;
    else
        b->nonlinear[b->n_nonlinear++] = item;
}

/* FilterEstimator._sensor_measurements (UKF: the GRF moment as it is). */
static void sensor_measurements(Filter *f, const Opt in[N_VALIDATED], double stamp, Batches *b,
                                int *grf_valid, int *acc_valid, double *acc)
{
    const FilterParams *p = &f->p;
    double gyro, grf, torque;
    int has_gyro = valid(f, S_GYRO, in[S_GYRO], &gyro);
    *acc_valid = valid(f, S_ACC, in[S_ACC], acc);
    *grf_valid = valid(f, S_GRF, in[S_GRF], &grf);
    int has_torque = valid(f, S_TORQUE, in[S_TORQUE], &torque);
    if (has_gyro)
        add(f, b, S_GYRO, gyro, p->var_gyro);
    if (*grf_valid)
        add(f, b, S_GRF, grf, p->var_grf);
    if (has_torque)
        add(f, b, S_TORQUE, torque, p->var_torque);
    if (*acc_valid) {
        if (*grf_valid)
            body_mass_add(&f->mass, grf, *acc, stamp);
        double mass = f->mass.value, share = p->load_share;
        double loaded = (0.0 > *acc) ? 0.0 : *acc;
        double sd_share = p->load_share_std * mass * loaded, sd_noise = share * mass * p->acc_std;
        add(f, b, S_ACC, share * mass * *acc, sd_share * sd_share + sd_noise * sd_noise);
    }
}

/* FilterEstimator._fuse: the sensors, the angle prior (R = S_theta / dt), the extras; the
 * linear batch, then the nonlinear one. */
static int fuse(Filter *f, const Opt in[N_VALIDATED], double stamp, double dt, const Extra *extra,
                int n_extra, int *grf_valid, int *acc_valid, double *acc)
{
    Batches b;
    double joint;
    b.n_linear = b.n_nonlinear = 0;
    sensor_measurements(f, in, stamp, &b, grf_valid, acc_valid, acc);
    if (dt > 0.0 && isfinite(f->p.theta_prior_density))
        add(f, &b, S_THETA_PRIOR, f->p.theta_eq, f->p.theta_prior_density / dt);
    for (int i = 0; i < n_extra; i++) {
        const Extra *e = &extra[i];
        if (isfinite(e->value) && isfinite(e->variance) && e->variance > 0)
            add(f, &b, e->sensor, e->value, e->variance);
        else
            bump(f, e->sensor, K_REJECTED);
    }
    f->last_nis = 0.0;
    if (b.n_linear) {
        if (update_batch(f, b.linear, b.n_linear, 1, &joint) != OK)
            return NUMERIC_FAILURE;
        f->last_nis += joint;
    }
    if (b.n_nonlinear) {
        if (update_batch(f, b.nonlinear, b.n_nonlinear, 0, &joint) != OK)
            return NUMERIC_FAILURE;
        f->last_nis += joint;
    }
    return OK;
}

/* ukf.scale_state: q_scale (NULL = 1) of n states with state `index` times `factor`, in buf;
 * q_scale itself when the factor is 1. */
const double *scale_state(const double *q_scale, int n, int index, double factor, double *buf)
{
    if (factor == 1.0)
        return q_scale;
    for (int i = 0; i < n; i++)
        buf[i] = q_scale ? q_scale[i] : 1.0;
    buf[index] *= factor;
    return buf;
}

/* FilterEstimator._adapted: q_scale (NULL = 1) with the adapted scale on theta_dot, in buf. */
static const double *adapted(const Filter *f, const double *q_scale, double *buf)
{
    return scale_state(q_scale, f->p.n, f->p.theta_dot, f->q_theta_dot_scale, buf);
}

/* FilterEstimator._adapt_q: covariance matching of the gyro, log s += dt/T (min(nis, 50) - 1),
 * s in [1, q_adapt_max]. */
static void adapt_q(Filter *f, double dt)
{
    if (!f->has_gyro_nis || dt <= 0.0 || f->p.q_adapt_max == 1.0)
        return;
    double step = dt / f->p.q_adapt_time_s * (fmin(f->gyro_nis, 50.0) - 1.0);
    double s = f->q_theta_dot_scale * exp(step);
    f->q_theta_dot_scale = fmin(fmax(s, 1.0), f->p.q_adapt_max);
}

/* FilterEstimator._init_core: the prior, keeping the gyro bias if asked and finite. */
static void init_core(Filter *f, int keep_sensor_state)
{
    Core *core = &f->core;
    int n = f->p.n, b = f->p.gyro_bias;
    double bias = core->x[b], var = core->P[b * n + b];
    memcpy(core->x, f->p.x0, sizeof(double) * n);
    memcpy(core->P, f->p.P0, sizeof(double) * n * n);
    if (keep_sensor_state && isfinite(bias) && isfinite(var)) {
        core->x[b] = bias;
        core->P[b * n + b] = var;
    }
    core->L_valid = 0;
}

/* FilterEstimator._advance: predict to stamp, or re-initialize on a backward jump / long gap;
 * *dt_done = the dt predicted over (0 if none). */
static int advance(Filter *f, double stamp, const double *q_scale, double *dt_done)
{
    int n = f->p.n;
    *dt_done = 0.0;
    if (!isfinite(vec_sum(n, f->core.x)) || !isfinite(vec_sum(n * n, f->core.P)))
        return NUMERIC_FAILURE;
    if (f->has_t) {
        double dt = stamp - f->t;
        if (dt < -f->p.max_backstep_s || dt > f->p.max_gap_s) {
            f->counts[dt < 0.0 ? C_TIME_BACKWARD : C_TIME_GAPS]++;
            init_core(f, 1);
        } else if (dt < 0.0) {                  /* slightly out of order: fuse now, keep the clock */
            f->counts[C_OUT_OF_ORDER]++;
            return OK;
        } else if (dt == 0.0) {
            f->counts[C_DUPLICATES]++;
        } else {
            int status = predict(f, dt, q_scale);
            if (status != OK)
                return status;
            *dt_done = dt;
        }
    }
    f->t = stamp;
    f->has_t = 1;
    return OK;
}

/* FilterEstimator._enforce_consistency: bounds (F_z <= m (acc_z + k sigma) while the force
 * sensor is missing and the mass is known), then an SPD covariance. */
static int enforce_consistency(Filter *f, int grf_valid, int acc_valid, double acc)
{
    const FilterParams *p = &f->p;
    double *x = f->core.x, hi[N_MAX];
    int n = p->n, clipped = 0;
    if (!isfinite(vec_sum(n, x)))
        return NUMERIC_FAILURE;
    memcpy(hi, p->hi, sizeof(double) * n);
    if (!grf_valid && acc_valid && !body_mass_is_prior(&f->mass)) {
        double bound = f->mass.value * (acc + p->acc_bound_sigmas * p->acc_std);
        bound = bound > 0.0 ? bound : 0.0;
        hi[p->grf] = bound < hi[p->grf] ? bound : hi[p->grf];
    }
    for (int i = 0; i < n; i++) {
        double v = x[i] < p->lo[i] ? p->lo[i] : x[i];
        v = v > hi[i] ? hi[i] : v;
        if (v != x[i]) {
            x[i] = v;
            clipped = 1;
        }
    }
    f->counts[C_BOUNDED] += clipped;
    return ensure_spd(f);
}

/* FilterEstimator._estimate: the three published states, their symmetrized covariance and the
 * ankle torque torque_row . x - x[a] x[b]. */
static void estimate(const Filter *f, double stamp, Output *o)
{
    const FilterParams *p = &f->p;
    const double *x = f->core.x, *P = f->core.P;
    int n = p->n;
    o->stamp = stamp;
    o->theta = x[p->out[0]];
    o->theta_dot = x[p->out[1]];
    o->grf_z = x[p->out[2]];
    o->torque = vec_dot(n, p->torque_row, x) - x[p->torque_a] * x[p->torque_b];
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++)
            o->cov[i * 3 + j] = 0.5 * (P[p->out[i] * n + p->out[j]] + P[p->out[j] * n + p->out[i]]);
}

/* ------------------------------------------------------------------ protocol */

/* FilterEstimator.reset: prior state, fresh body mass and counters. */
void filter_reset(Filter *f)
{
    body_mass_reset(&f->mass);
    memset(f->counts, 0, sizeof f->counts);
    memset(f->s, 0, sizeof f->s);
    f->repairs = 0;
    f->entries = 0;
    f->last_nis = 0.0;
    f->q_theta_dot_scale = 1.0;
    f->has_t = 0;
    f->has_last = 0;
    init_core(f, 0);
}

/* FilterEstimator.step_with(m, extra, q_scale): `sensors` = gyro_y, acc_z, grf_z, grf_torque_y;
 * `stamp_ok` = the stamp is a finite int or float; `q_scale` per state or NULL (1).
 * Returns OK (estimate in *out) or PYTHON_ERROR. */
int filter_step(Filter *f, double stamp, int stamp_ok, const Opt sensors[N_VALIDATED],
                const Extra *extra, int n_extra, const double *q_scale, Output *out)
{
    int grf_valid = 0, acc_valid = 0, status;
    double dt, acc = 0.0, scaled[N_MAX];
    f->counts[C_STEPS]++;
    if (!stamp_ok) {
        f->counts[C_BAD_STAMPS]++;
        if (f->has_last)
            *out = f->last;
        else
            estimate(f, 0.0, out);
        return OK;
    }
    status = advance(f, stamp, adapted(f, q_scale, scaled), &dt);
    f->has_gyro_nis = 0;
    if (status == OK)
        status = fuse(f, sensors, stamp, dt, extra, n_extra, &grf_valid, &acc_valid, &acc);
    if (status == OK)
        adapt_q(f, dt);
    if (status == OK)
        status = enforce_consistency(f, grf_valid, acc_valid, acc);
    if (status == PYTHON_ERROR)
        return status;
    if (status == NUMERIC_FAILURE) {
        f->counts[C_RESETS]++;
        init_core(f, 0);
    }
    estimate(f, stamp, &f->last);
    f->has_last = 1;
    *out = f->last;
    return OK;
}
