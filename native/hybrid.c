/* HybridEstimator.step (ankle_estimator/core/hybrid.py): the LSTM step, its angle (always) and F_z
 * (while the force sensor is missing; from the second LSTM if there is one) as pseudo-measurements with variances inflated to one
 * independent look per correlation time, the raised Q_t of F_z in dropouts, the UKF step, and
 * the per-user calibration's covariance scales and angle drift variance. The LSTM scales
 * forces with the UKF's body mass (one estimator, fed by the UKF). */
#include <math.h>
#include <stddef.h>

#include "native.h"

/* Python's max(a, b): a unless b > a. */
static double py_max(double a, double b)
{
    return b > a ? b : a;
}

void hybrid_reset(Hybrid *h)
{
    filter_reset(&h->filter);
    lstm_reset(&h->lstm);
    if (h->has_grf_lstm)
        lstm_reset(&h->grf_lstm);
    h->has_last_stamp = 0;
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

/* The LSTM's pseudo-measurements of this step into extra; returns how many. */
static int pseudo_measurements(const HybridParams *p, const LstmEstimate *e, double dt, int grf_missing,
                               Extra extra[2])
{
    double c_theta = p->theta_r_scale * py_max(p->theta_corr_time_s / dt, 1.0);
    extra[0].sensor = S_LSTM_THETA;
    extra[0].value = e->theta + p->theta_offset_rad;
    extra[0].variance = c_theta * py_max(e->var_theta, p->min_variance_theta);
    if (!grf_missing)
        return 1;
    double c_grf = p->grf_r_scale * py_max(p->grf_corr_time_s / dt, 1.0);
    extra[1].sensor = S_LSTM_GRF;
    extra[1].value = e->grf_z;
    extra[1].variance = c_grf * py_max(e->var_grf, p->min_variance_grf_bw * (e->weight * e->weight));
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
    LstmEstimate lstm, grf;
    Extra extra[2];
    int n_extra = 0, lstm_on = isfinite(stamp);
    if (lstm_on) {
        lstm_step(&h->lstm, stamp, r, h->filter.mass.value, &lstm);
        if (h->has_grf_lstm) {       /* the F_z pseudo-measurement from the second LSTM */
            lstm_step(&h->grf_lstm, stamp, r, h->filter.mass.value, &grf);
            lstm.grf_z = grf.grf_z;
            lstm.var_grf = grf.var_grf;
        }
    }
    double dt = sample_dt(h, stamp);
    int grf_missing = !r->grf_z.has || !isfinite(r->grf_z.v);
    if (lstm_on)
        n_extra = pseudo_measurements(&h->p, &lstm, dt, grf_missing, extra);
    Opt sensors[N_VALIDATED] = {r->gyro, r->acc, r->grf_z, r->torque};
    int status = filter_step(&h->filter, stamp, stamp_ok, sensors, extra, n_extra,
                             grf_missing ? h->p.q_dropout : NULL, out);
    if (status != OK || !h->p.calibrated)
        return status;
    calibrate(&h->p, grf_missing, out->cov);   /* the filter's own last estimate stays unscaled */
    return OK;
}
