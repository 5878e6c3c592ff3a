/* The C backend of the 'ukf' and 'hybrid' estimators (ankle_estimator.core._native).
 *
 * It ports one estimator step of the Python reference, operation for operation:
 *   filter.c     FilterEstimator.step_with + FastUKF (ankle_estimator/core/filters/)
 *   body_mass.c  BodyMassEstimator (ankle_estimator/core/body_mass.py)
 *   lstm.c       NumpyLSTM, LSTMPredictor, FeatureMap.from_measurement, LSTMEstimator.step
 *   hybrid.c     HybridEstimator.step (ankle_estimator/core/hybrid.py)
 *   memory.c     StrideMemory (ankle_estimator/core/stride_memory.py)
 *   linalg.c     the small dense matrix operations they need
 *   module.c     the Python type: specification, Measurement in, Estimate out, counters
 * Nothing of the ankle model is written here: the state size, F(dt), u(dt), Q(dt), the prior,
 * the bounds, the measurement rows and every state index come from Python (see
 * ankle_estimator/core/native.py), so a changed model needs no change in C.
 */
#ifndef ANKLE_NATIVE_H
#define ANKLE_NATIVE_H

#define N_MAX 8                     /* largest state size */
#define M_MAX 8                     /* most measurements fused jointly in one batch */
#define SIGMA_MAX (2 * N_MAX + 1)   /* sigma points of the largest state */
#define TRANSITION_MEMO 8           /* (F, u, Q) kept per exact dt (see ProcessCache) */

/* Status of a step's parts. NUMERIC_FAILURE is the reference's NumericalFailure /
 * LinAlgError: the filter re-initializes. PYTHON_ERROR: a Python call failed (exception set). */
enum { OK = 0, NUMERIC_FAILURE = 1, PYTHON_ERROR = 2 };

/* ------------------------------------------------------------------ linalg.c */
void mat_mul(int r, int k, int c, const double *A, const double *B, double *C);     /* C = A B */
void mat_mul_bt(int r, int k, int c, const double *A, const double *B, double *C);  /* C = A B^T */
double vec_dot(int n, const double *a, const double *b);
double vec_sum(int n, const double *a);
int cholesky_lower(int n, const double *A, double *L);
int guarded_cholesky(int n, double *A, double *L, int *repaired);
int invert(int n, const double *A, double *inverse);

/* ------------------------------------------------------------------ measurements */
/* One scalar measurement: linear z = row . x, or the product z = x[a] * x[b]. */
typedef struct {
    int linear;
    double row[N_MAX];
    int a, b;
} MeasSpec;

/* The sensors, in the order the reference validates and counts them (health dict names are
 * given by Python in this order). */
enum Sensor { S_GYRO, S_ACC, S_GRF, S_TORQUE, S_THETA_PRIOR, S_LSTM_THETA, S_LSTM_GRF, N_SENSORS };
#define N_VALIDATED 4               /* gyro, acc, grf, grf_torque: range and stuck checks */
_Static_assert(N_SENSORS <= M_MAX, "a batch holds at most one measurement per sensor");

/* Per-sensor dicts of the health: rejected, stuck, gated, gate_released counts and last NIS. */
enum Kind { K_REJECTED, K_STUCK, K_GATED, K_RELEASED, K_NIS, N_KINDS };

/* health_counts of the reference, in its key order. */
enum Count { C_STEPS, C_RESETS, C_TIME_BACKWARD, C_TIME_GAPS, C_BAD_STAMPS, C_DUPLICATES,
             C_OUT_OF_ORDER, C_BOUNDED, N_COUNTS };

/* ------------------------------------------------------------------ body_mass.c */
typedef struct {
    int fixed;                      /* 1: the mass was given (never estimated) */
    double fixed_kg, prior_kg, value;
    long window, min_samples, every, cluster_min, search_every, count;
    int converged;                  /* the single-support cluster was found (source 'estimated') */
    double stride_s, min_acc, min_force_n, swing_share, above_share, g;
    double last_swing;              /* stamp of the last unloaded sample, -inf if none */
    double *ratios;                 /* ring buffer of F_z / acc_z, `window` long */
    double *scratch;                /* `window` doubles for the median */
} BodyMass;

void body_mass_reset(BodyMass *m);
void body_mass_add(BodyMass *m, double grf_z, double acc_z, double stamp);
int body_mass_is_prior(const BodyMass *m);

/* ------------------------------------------------------------------ filter.c */
typedef struct {
    double dt, F[N_MAX * N_MAX], u[N_MAX], Q[N_MAX * N_MAX];
} Transition;

/* Python's ProcessModel(dt) -> (F, u, Q); returns OK or PYTHON_ERROR. */
typedef int (*TransitionFetch)(void *context, double dt, Transition *out);

typedef struct {
    int n;
    double x0[N_MAX], P0[N_MAX * N_MAX], lo[N_MAX], hi[N_MAX];
    double Wm[SIGMA_MAX], Wc[SIGMA_MAX], c;     /* Merwe weights, c = n + lambda */
    int grf, gyro_bias;                         /* state indices */
    int out[3];                                 /* states of Estimate theta, theta_dot, grf_z */
    double torque_row[N_MAX];                   /* torque = torque_row . x - x[ta] x[tb] */
    int torque_a, torque_b;
    MeasSpec meas[N_SENSORS];
    double valid_lo[N_VALIDATED], valid_hi[N_VALIDATED];
    double var_gyro, var_grf, var_torque;
    double load_share, load_share_std, acc_std, acc_bound_sigmas;
    double theta_prior_density, theta_eq;
    double gate;
    long gate_max_consecutive, stuck_repeats;
    double max_backstep_s, max_gap_s;
    int theta_dot;                              /* state index of the adapted Q scale */
    double q_adapt_time_s, q_adapt_max;         /* FilterEstimator._adapt_q */
} FilterParams;

/* The reference's single-entry cache of ProcessModel._for_dt: `key` is the dt its cache holds.
 * The (F, u, Q) of a key are kept in a small memo by exact dt, so that alternating dts (float
 * stamps of an epoch clock) do not call Python at every step; F(key) is a pure function of key. */
typedef struct {
    int has_key;
    double key;
    Transition memo[TRANSITION_MEMO];
    int memo_used, memo_next;
    TransitionFetch fetch;
    void *context;
} ProcessCache;

typedef struct {
    double x[N_MAX], P[N_MAX * N_MAX];
    double L[N_MAX * N_MAX];        /* lower Cholesky factor of c*P, while L_valid */
    int L_valid;
} Core;

typedef struct {
    long count[K_NIS];              /* rejected, stuck, gated, gate_released */
    double nis;                     /* last NIS (K_NIS entry) */
    unsigned long first[N_KINDS];   /* order of first entry per dict (0 = no entry) */
    long gated_in_row;
    int has_last;                   /* stuck detection: last valid value and its repeats */
    double last;
    long repeats;
} SensorStat;

typedef struct {
    double stamp, theta, theta_dot, grf_z, torque, cov[9];
} Output;

/* A value of the Measurement: has = 0 for None. */
typedef struct {
    int has;
    double v;
} Opt;

typedef struct {
    int sensor;
    double value, variance;
} Extra;

typedef struct {
    FilterParams p;
    ProcessCache process;
    Core core;
    BodyMass mass;
    SensorStat s[N_SENSORS];
    long counts[N_COUNTS];
    long repairs;                   /* covariance repairs since reset */
    unsigned long entries;          /* per-sensor dict entries made since reset */
    double last_nis;
    double q_theta_dot_scale;       /* the adapted scale of Q of theta_dot (_adapt_q) */
    int has_gyro_nis;               /* the gyro was fused this step, with NIS gyro_nis */
    double gyro_nis;
    int has_t;
    double t;                       /* the filter's clock [s] */
    int has_last;
    Output last;                    /* the last estimate (returned again on a bad stamp) */
} Filter;

void filter_reset(Filter *f);
/* The sensor's reading if finite and within its valid range (valid_lo, valid_hi), else absent. */
Opt in_range(const FilterParams *p, int sensor, Opt in);
const double *scale_state(const double *q_scale, int n, int index, double factor, double *buf);
int filter_step(Filter *f, double stamp, int stamp_ok, const Opt sensors[N_VALIDATED],
                const Extra *extra, int n_extra, const double *q_scale, Output *out);

/* ------------------------------------------------------------------ lstm.c */
#define LAYERS_MAX 4
#define FEATURES_MAX 32
#define OUTPUTS_MAX 8
#define EMG_MAX 8

enum Group { G_IMU, G_EMG, G_GRF, G_KNEE, N_GROUPS };
enum EmgState { EMG_ABSENT, EMG_INVALID, EMG_VALUES };

/* The Measurement's sensor values (module.c reads them once per step). */
typedef struct {
    Opt gyro, acc, grf_z, grf_x, torque, knee;
    int emg_state;
    double emg[EMG_MAX];
} Reading;

typedef struct {
    int layers, hidden, n_in, n_head;           /* n_head = 2 * outputs */
    double *W[LAYERS_MAX];                      /* (4H, inputs + H + 1), NumpyLSTM.W, in panels */
    double *head;                               /* (n_head, H + 1), NumpyLSTM.head_W, in panels */
    double *xh[LAYERS_MAX];                     /* [x, h, 1] per layer */
    double *cell[LAYERS_MAX];
    double *z, *out;
} Net;

typedef struct {
    int n_groups, group[N_GROUPS], start[N_GROUPS], size[N_GROUPS];
    int n_values, n_features, emg_size;
    double mean[FEATURES_MAX], inv_std[FEATURES_MAX], clip, g;
    double x[FEATURES_MAX];
} Features;

typedef struct {
    Net net;
    Features features;
    int n_out, out_theta, out_grf;              /* outputs; indices of theta and F_z / (m g) */
    double mu[OUTPUTS_MAX], sd[OUTPUTS_MAX], var_factor[OUTPUTS_MAX], logvar_min, logvar_max;
    double rate_hz, max_gap_s;
    int started;                    /* LSTMEstimator._t0 is not None */
    double t0, tick, tick_stamp;
    int has_pending;
    Reading pending;                /* values merged since the last tick */
    int has_mean;
    double mean[OUTPUTS_MAX], var[OUTPUTS_MAX], slope[OUTPUTS_MAX];
} Lstm;

typedef struct {
    double theta, grf_z, var_theta, var_grf, weight;   /* weight = m g [N] */
} LstmEstimate;

int layer_inputs(const Net *net, int layer);
int lstm_alloc(Net *net);
void pack_panels(int rows, int cols, const double *W, double *out);
void lstm_free(Net *net);
void lstm_reset(Lstm *l);
void lstm_step(Lstm *l, double stamp, const Reading *r, double body_mass_kg, LstmEstimate *out);

/* ------------------------------------------------------------------ memory.c */
/* ErrorCheck (stride_memory.py): a prediction's windowed mean square error against a sensor. */
typedef struct {
    double window_s, mean_square, seconds;
} ErrorCheck;

void error_check_reset(ErrorCheck *c);
void error_check_add(ErrorCheck *c, double error, double dt);
/* The mean square with its window's weight divided out; INFINITY before min_s of checking. */
double error_check_variance(const ErrorCheck *c, double min_s);

/* StrideMemory: bins of (scaled gyro, knee) and measured F_z in rings of `size` bins, D(l) per lag. */
typedef struct {
    double bin_s, match_ratio, check_min_s;
    long window, lags, min_lag, size;           /* in bins, as the Python object computed them */
    double *x;                                  /* size x 2: scaled gyro and knee per bin */
    double *f;                                  /* size: mean measured F_z per bin [N], NaN if none */
    double *d;                                  /* lags + 1: D(l) (index 0 unused) */
    char *usable;                               /* size: F_z of the bin and the two after it known */
    long bins, open;                            /* bins closed; index of the bin being filled */
    int started;
    double t0;
    double sums[3];                             /* gyro, knee, F_z of the open bin */
    long counts[3];
    double held[2];                             /* the last bin's channels */
    long lag;                                   /* l* of the newest bin, 0: no match */
    ErrorCheck check;                           /* the predictions against the sensor */
} Memory;

int memory_alloc(Memory *m);
void memory_free(Memory *m);
void memory_reset(Memory *m);
/* One sample: 1 with the prediction [N] and its variance (INFINITY until checked), or 0. */
int memory_step(Memory *m, double stamp, const Opt *gyro, const Opt *knee, const Opt *grf, double dt,
                double *prediction, double *variance);

/* ------------------------------------------------------------------ hybrid.c */
typedef struct {
    double theta_corr_time_s, grf_corr_time_s, theta_r_scale, grf_r_scale, theta_offset_rad;
    double min_variance_theta, min_variance_grf_bw;
    double q_dropout[N_MAX];                    /* Q_t scale per state while F_z is missing */
    int theta_error;                            /* the state index of the LSTM angle's slow error e */
    double nominal_dt, dt_min, dt_max;          /* HybridEstimator._dt */
    int calibrated;
    double cal_scale[2][9];                     /* per grf_missing: outer(s, s) of the variance scales */
    double calibration_drift_var;               /* added to the calibrated angle variance [rad^2] */
    /* the noise adaptation (HybridConfig.noise_adaptation and the fields after it) */
    int adaptation;
    double theta_check_time_s, theta_check_window_s, theta_check_start_s;
    double theta_r_scale_max, theta_error_var, theta_error_time_s;   /* e: sigma_e^2, T_e */
    double grf_fit_window_s, grf_fit_prior_s, grf_fit_mean_bw;
    double grf_check_min_s;                     /* the LSTM's F_z check without the sensor */
} HybridParams;

/* The angle check's state (HybridEstimator._check_*): the last sample it took, the high-passed
 * disagreement d of the LSTM angle with the gyro, the windowed means of d^2 and of its model
 * value, and the R scale they give. */
typedef struct {
    int has_last;
    double last_theta, last_stamp, d, ms, expected, scale;
} AngleCheck;

typedef struct {
    Filter filter;
    Lstm lstm;
    int has_grf_lstm;               /* a second LSTM gives the F_z pseudo-measurement */
    Lstm grf_lstm;
    HybridParams p;
    int has_last_stamp;
    double last_stamp;
    AngleCheck check;
    double grf_sums[2];             /* the F_z scale fit: windowed means of x and y */
    int has_memory;                 /* the stride memory and the LSTM's F_z check are on */
    Memory memory;
    Lstm check_lstm;                /* the F_z LSTM stepped without the force sensor */
    ErrorCheck grf_check;           /* its F_z against the sensor */
    double memory_weight;           /* the memory's weight in the last F_z pseudo-measurement */
} Hybrid;

void hybrid_reset(Hybrid *h);
int hybrid_step(Hybrid *h, double stamp, int stamp_ok, const Reading *r, Output *out);
/* HybridEstimator.adaptation: out = theta_check, theta_r_scale, grf_gain, grf_memory_weight. */
void hybrid_adaptation(const Hybrid *h, double out[4]);

#endif
