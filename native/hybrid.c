/* HybridEstimator.step (ankle_estimator/core/hybrid.py): the LSTM step, its angle (always) and F_z
 * (while the force sensor is missing; from the second LSTM if there is one) as pseudo-measurements with variances inflated to one
 * independent look per correlation time, the noise adaptation (the angle check against the
 * gyro scaling the angle's R and, uncalibrated, the Q of its slow error e; the F_z scale fit against the force sensor while the body mass
 * is the prior's), the raised
 * Q_t of F_z in dropouts, the UKF step, and
 * the per-user calibration's covariance scales and angle drift variance; in dropouts the
 * stride memory's F_z weighed in by how much its checked error beat the LSTM's. The LSTM scales
 * forces with the UKF's body mass (one estimator, fed by the UKF). */
#include <math.h>
#include <stddef.h>

#include "native.h"

/* Python's max(a, b): a unless b > a. */
static double py_max(double a, double b)
{
    return b > a ? b : a;
}

/* Python's min(a, b): a unless b < a. */
static double py_min(double a, double b)
{
    return b < a ? b : a;
}

void hybrid_reset(Hybrid *h)
{
    filter_reset(&h->filter);
    lstm_reset(&h->lstm);
    if (h->has_grf_lstm)
        lstm_reset(&h->grf_lstm);
    h->has_last_stamp = 0;
    h->check.has_last = 0;
    h->check.d = h->check.ms = h->check.expected = 0.0;
    h->check.scale = 1.0;
    h->grf_sums[0] = h->grf_sums[1] = 0.0;
    if (h->has_memory) {
        memory_reset(&h->memory);
        lstm_reset(&h->check_lstm);
    }
    error_check_reset(&h->grf_check);
    h->memory_weight = 0.0;
}

/* HybridEstimator._dt: time since the previous sample for the variance inflation (nominal when
 * unknown, non-positive or absurd). */
static double sample_dt(Hybrid *h, double stamp)
{
    int had_last = h->has_last_stamp;
    double last = h->last_stamp;
    h->has_last_stamp = 1;
    h->last_stamp = stamp;
    if (!had_last || !isfinite(stamp))
        return h->p.nominal_dt;
    double dt = stamp - last;
    return (h->p.dt_min <= dt && dt <= h->p.dt_max) ? dt : h->p.nominal_dt;
}

/* HybridEstimator._check_angle: the LSTM angle's change against the gyro's, high-passed into d;
 * its windowed mean square over its model value, rho, sets the angle's R scale (rho where > 1). */
static void check_angle(Hybrid *h, double stamp, const Reading *r, double theta, double var_v)
{
    const HybridParams *p = &h->p;
    const FilterParams *fp = &h->filter.p;
    AngleCheck *c = &h->check;
    if (stamp - h->lstm.t0 < p->theta_check_start_s) {      /* the LSTM is still settling */
        c->has_last = 0;
        c->d = 0.0;
        return;
    }
    int had_last = c->has_last;
    double last_theta = c->last_theta, last_stamp = c->last_stamp;
    c->has_last = 1;
    c->last_theta = theta;
    c->last_stamp = stamp;
    if (!had_last)
        return;
    double dt = stamp - last_stamp;
    if (!(p->dt_min <= dt && dt <= p->dt_max)) {
        c->d = 0.0;
        return;
    }
    double tau = p->theta_check_time_s;
    double decay = exp(-dt / tau);
    Opt gyro = in_range(fp, S_GYRO, r->gyro);
    if (!gyro.has) {                                        /* nothing to compare with: d decays */
        c->d *= decay;
        return;
    }
    double d = decay * c->d + (theta - last_theta) - (gyro.v - h->filter.core.x[fp->gyro_bias]) * dt;
    double expected = var_v * tau / (tau + p->theta_corr_time_s)
                      + p->theta_error_var * tau / (tau + p->theta_error_time_s)
                      + 0.5 * fp->var_gyro * dt * tau;
    double w = -expm1(-dt / p->theta_check_window_s);
    c->d = d;
    c->ms += w * (d * d - c->ms);
    c->expected += w * (expected - c->expected);
    c->scale = py_min(py_max(c->ms / c->expected, 1.0), p->theta_r_scale_max);
}

/* HybridEstimator._grf_gain: a of the F_z scale fit. */
static double grf_gain(const Hybrid *h, double prior_a)
{
    double k = h->p.grf_fit_mean_bw * h->p.grf_fit_prior_s / h->p.grf_fit_window_s;
    return (h->grf_sums[1] + k * prior_a) / (h->grf_sums[0] + k);
}

/* HybridEstimator._fitted: an F_z of the LSTM [N] with the F_z scale fit as it stands. */
static double fitted(const Hybrid *h, double f_lstm)
{
    const BodyMass *mass = &h->filter.mass;
    if (!body_mass_is_prior(mass))
        return f_lstm;
    double weight = mass->value * mass->g, unit = mass->prior_kg * mass->g;
    return grf_gain(h, weight / unit) * (f_lstm / weight) * unit;
}

/* HybridEstimator._fit_grf: update the F_z scale fit with a valid force reading (sensor_ok,
 * sensor [N]); the F_z pseudo-measurement (the LSTM's own once the body mass is estimated or
 * given). */
static double fit_grf(Hybrid *h, int sensor_ok, double sensor, double f_lstm, double dt)
{
    const BodyMass *mass = &h->filter.mass;
    double weight = mass->value * mass->g, unit = mass->prior_kg * mass->g;
    if (sensor_ok) {
        double w = -expm1(-dt / h->p.grf_fit_window_s);
        h->grf_sums[0] += w * (f_lstm / weight - h->grf_sums[0]);
        h->grf_sums[1] += w * (sensor / unit - h->grf_sums[1]);
    }
    return fitted(h, f_lstm);
}

/* HybridEstimator._check_grf: the check LSTM's F_z against the sensor. */
static void check_grf(Hybrid *h, double f_check, double sensor, double dt)
{
    if (h->p.adaptation)
        f_check = fitted(h, f_check);
    error_check_add(&h->grf_check, f_check - sensor, dt);
}

/* HybridEstimator._with_memory: the dropout's F_z value and variance with the stride memory's
 * checked prediction (has, remembered, var_memory) weighed in by how much it beat the LSTM. */
static void with_memory(Hybrid *h, double *z_grf, double *var_grf, int has, double remembered,
                        double var_memory)
{
    double s = error_check_variance(&h->grf_check, h->p.grf_check_min_s);
    if (!has || !isfinite(var_memory) || !isfinite(s))
        return;
    double w = (s - var_memory) / (s + var_memory);
    if (!(w > 0.0))
        return;
    h->memory_weight = w;
    *z_grf = w * remembered + (1.0 - w) * *z_grf;
    *var_grf = *var_grf * (1.0 - w);
}

void hybrid_adaptation(const Hybrid *h, double out[4])
{
    const BodyMass *mass = &h->filter.mass;
    double weight = mass->value * mass->g, unit = mass->prior_kg * mass->g;
    out[0] = h->check.expected > 0 ? h->check.ms / h->check.expected : 0.0;
    out[1] = h->check.scale;
    out[2] = body_mass_is_prior(mass) ? grf_gain(h, weight / unit) * unit / weight : 1.0;
    out[3] = h->memory_weight;
}

/* The LSTM's pseudo-measurements of this step into extra (F_z: z_grf, the fitted one with the
 * adaptation, and in a dropout the stride memory's prediction `remembered` weighed in);
 * returns how many. */
static int pseudo_measurements(Hybrid *h, const LstmEstimate *e, double dt, int grf_missing,
                               double var_v, double z_grf, int has_memory, double remembered,
                               double var_memory, Extra extra[2])
{
    const HybridParams *p = &h->p;
    double c_theta = h->check.scale * py_max(p->theta_corr_time_s / dt, 1.0);
    extra[0].sensor = S_LSTM_THETA;
    extra[0].value = e->theta + p->theta_offset_rad;
    extra[0].variance = c_theta * var_v;
    if (!grf_missing)
        return 1;
    double c_grf = p->grf_r_scale * py_max(p->grf_corr_time_s / dt, 1.0), var_grf = e->var_grf;
    with_memory(h, &z_grf, &var_grf, has_memory, remembered, var_memory);
    extra[1].sensor = S_LSTM_GRF;
    extra[1].value = z_grf;
    extra[1].variance = c_grf * py_max(var_grf, p->min_variance_grf_bw * (e->weight * e->weight));
    return 2;
}

/* cov <- cov * outer(s, s), s = sqrt of the calibration's variance scales (HybridEstimator's
 * _cal_scales), plus the variance of the angle offset's drift. */
static void calibrate(const HybridParams *p, int grf_missing, double cov[9])
{
    for (int k = 0; k < 9; k++)
        cov[k] *= p->cal_scale[grf_missing][k];
    cov[0] += p->calibration_drift_var;
}

/* One hybrid step; `stamp` is the Measurement's stamp as a float, `stamp_ok` whether the
 * filter takes it (a finite int or float). Returns OK or PYTHON_ERROR. */
int hybrid_step(Hybrid *h, double stamp, int stamp_ok, const Reading *r, Output *out)
{
    LstmEstimate lstm, grf, check;
    Extra extra[2];
    int n_extra = 0, lstm_on = isfinite(stamp);
    if (lstm_on) {
        lstm_step(&h->lstm, stamp, r, h->filter.mass.value, &lstm);
        if (h->has_grf_lstm) {       /* the F_z pseudo-measurement from the second LSTM */
            lstm_step(&h->grf_lstm, stamp, r, h->filter.mass.value, &grf);
            lstm.grf_z = grf.grf_z;
            lstm.var_grf = grf.var_grf;
        }
        if (h->has_memory) {         /* the F_z LSTM without the force sensor, for its check */
            Reading without = *r;
            without.grf_z.has = without.grf_x.has = without.torque.has = 0;
            lstm_step(&h->check_lstm, stamp, &without, h->filter.mass.value, &check);
        }
    }
    double dt = sample_dt(h, stamp);
    int grf_missing = !r->grf_z.has || !isfinite(r->grf_z.v);
    const FilterParams *fp = &h->filter.p;
    Opt sensor = in_range(fp, S_GRF, r->grf_z);                 /* HybridEstimator._valid_grf */
    int sensor_ok = sensor.has;
    int has_memory = 0;
    double remembered = 0.0, var_memory = INFINITY;
    if (h->has_memory && isfinite(stamp)) {
        Opt gyro = in_range(fp, S_GYRO, r->gyro), knee = r->knee;
        knee.has = knee.has && isfinite(knee.v);
        has_memory = memory_step(&h->memory, stamp, &gyro, &knee, &sensor, dt, &remembered, &var_memory);
    }
    h->memory_weight = 0.0;
    if (lstm_on) {
        const HybridParams *p = &h->p;
        double var_v = p->theta_r_scale * py_max(lstm.var_theta, p->min_variance_theta);
        double z_grf = lstm.grf_z;
        if (p->adaptation) {
            check_angle(h, stamp, r, lstm.theta, var_v);
            z_grf = fit_grf(h, sensor_ok, r->grf_z.v, z_grf, dt);
        }
        if (h->has_memory && sensor_ok)
            check_grf(h, check.grf_z, r->grf_z.v, dt);
        n_extra = pseudo_measurements(h, &lstm, dt, grf_missing, var_v, z_grf, has_memory, remembered,
                                      var_memory, extra);
    }
    Opt sensors[N_VALIDATED] = {r->gyro, r->acc, r->grf_z, r->torque};
    const double *q_scale = grf_missing ? h->p.q_dropout : NULL;
    double q_buf[N_MAX];
    if (!h->p.calibrated)                       /* the slow error e: Q scaled as R */
        q_scale = scale_state(q_scale, h->filter.p.n, h->p.theta_error, h->check.scale, q_buf);
    int status = filter_step(&h->filter, stamp, stamp_ok, sensors, extra, n_extra, q_scale, out);
    if (status != OK || !h->p.calibrated)
        return status;
    calibrate(&h->p, grf_missing, out->cov);   /* the filter's own last estimate stays unscaled */
    return OK;
}
