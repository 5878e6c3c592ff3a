/* ankle_estimator.core._native: the Python type Estimator around filter.c / hybrid.c.
 *
 *   Estimator(filter_spec, hybrid_spec, estimate_type, new_matrix, emg_values)
 *
 * filter_spec / hybrid_spec (None for the UKF alone): dicts of numbers, float64 arrays and
 * callables built by ankle_estimator/core/native.py from the Python reference objects (names as the
 * struct fields in native.h). estimate_type: interface.Estimate; new_matrix(): a new (3, 3)
 * float64 ndarray; emg_values(emg): tuple(float(v) for v in np.ravel(emg)), used for EMG values
 * that are not a float64 buffer.
 *
 * step(m) reads the Measurement's attributes (None = absent), runs one step in C and returns a
 * new Estimate; reset(); counters() and mass() give what health is built from; state() (x, P).
 * F(dt), u(dt), Q(dt) come from filter_spec['process'](dt), called only for a dt not seen yet.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <limits.h>
#include <math.h>
#include <stddef.h>
#include <stdlib.h>
#include <string.h>

#include "native.h"

typedef struct {
    PyObject_HEAD
    int hybrid;                 /* 1: the hybrid (UKF + LSTM); 0: the UKF alone (h.filter) */
    Hybrid h;
    PyObject *process, *estimate_type, *new_matrix, *emg_values;
} Estimator;

/* Attribute names, interned once. */
enum { A_STAMP, A_GYRO, A_ACC, A_GRF_Z, A_GRF_X, A_TORQUE, A_KNEE, A_EMG, N_NAMES };
static const char *const NAME_TEXT[N_NAMES] = {"stamp", "gyro_y", "acc_z", "grf_z", "grf_x",
                                               "grf_torque_y", "knee", "emg"};
static PyObject *names[N_NAMES];

/* ================================================================== specification */

typedef struct {
    const char *key;
    size_t offset;
} Field;

#define FP(name) {#name, offsetof(FilterParams, name)}
static const Field FILTER_DOUBLES[] = {
    FP(c), FP(var_gyro), FP(var_grf), FP(var_torque), FP(load_share), FP(load_share_std),
    FP(acc_std), FP(acc_bound_sigmas), FP(theta_prior_density), FP(theta_eq), FP(gate),
    FP(max_backstep_s), FP(max_gap_s), FP(q_adapt_time_s), FP(q_adapt_max)};
#define BM(name) {"mass_" #name, offsetof(BodyMass, name)}
static const Field MASS_DOUBLES[] = {BM(prior_kg), BM(stride_s), BM(min_acc), BM(min_force_n),
                                     BM(swing_share), BM(above_share), BM(g)};
#define LS(name) {#name, offsetof(Lstm, name)}
static const Field LSTM_DOUBLES[] = {LS(logvar_min), LS(logvar_max), LS(rate_hz), LS(max_gap_s)};
#define HP(name) {#name, offsetof(HybridParams, name)}
static const Field HYBRID_DOUBLES[] = {
    HP(theta_corr_time_s), HP(grf_corr_time_s), HP(theta_r_scale), HP(grf_r_scale),
    HP(theta_offset_rad), HP(min_variance_theta), HP(min_variance_grf_bw), HP(nominal_dt),
    HP(dt_min), HP(dt_max), HP(theta_check_time_s), HP(theta_check_window_s), HP(theta_check_start_s),
    HP(theta_r_scale_max), HP(theta_error_var), HP(theta_error_time_s),
    HP(grf_fit_window_s), HP(grf_fit_prior_s), HP(grf_fit_mean_bw), HP(grf_check_min_s)};
#define MD(name) {"memory_" #name, offsetof(Memory, name)}
static const Field MEMORY_DOUBLES[] = {MD(bin_s), MD(match_ratio), MD(check_min_s),
                                       {"memory_check_window_s", offsetof(Memory, check.window_s)}};
#define COUNT(table) ((int)(sizeof(table) / sizeof(table[0])))

static PyObject *spec_item(PyObject *spec, const char *key)
{
    PyObject *value = PyDict_GetItemString(spec, key);     /* borrowed */
    if (value == NULL)
        PyErr_Format(PyExc_KeyError, "native estimator spec lacks %s", key);
    return value;
}

static int spec_double(PyObject *spec, const char *key, double *out)
{
    PyObject *value = spec_item(spec, key);
    if (value == NULL)
        return -1;
    *out = PyFloat_AsDouble(value);
    return (*out == -1.0 && PyErr_Occurred()) ? -1 : 0;
}

static int spec_long(PyObject *spec, const char *key, long lo, long hi, long *out)
{
    PyObject *value = spec_item(spec, key);
    if (value == NULL)
        return -1;
    *out = PyLong_AsLong(value);
    if (*out == -1 && PyErr_Occurred())
        return -1;
    if (*out < lo || *out > hi) {
        PyErr_Format(PyExc_ValueError, "native estimator spec: %s = %ld is not in [%ld, %ld]", key,
                     *out, lo, hi);
        return -1;
    }
    return 0;
}

static int spec_int(PyObject *spec, const char *key, long lo, long hi, int *out)
{
    long value;
    if (spec_long(spec, key, lo, hi, &value) < 0)
        return -1;
    *out = (int)value;
    return 0;
}

static int read_fields(PyObject *spec, const Field *table, int count, void *base)
{
    for (int i = 0; i < count; i++)
        if (spec_double(spec, table[i].key, (double *)((char *)base + table[i].offset)) < 0)
            return -1;
    return 0;
}

static int is_float64(const Py_buffer *view)
{
    const char *f = view->format ? view->format : "B";
    if (*f == '@' || *f == '=')
        f++;
    return view->itemsize == 8 && strcmp(f, "d") == 0;
}

/* rows x cols float64 values of a C-contiguous buffer (a numpy array) into out, as they are
 * or (panels) in the LSTM's panel layout. */
static int read_matrix(PyObject *obj, double *out, int rows, int cols, int panels, const char *what)
{
    Py_buffer view;
    Py_ssize_t n = (Py_ssize_t)rows * cols;
    if (PyObject_GetBuffer(obj, &view, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0)
        return -1;
    int ok = is_float64(&view) && view.len == n * 8;
    if (ok && panels)
        pack_panels(rows, cols, view.buf, out);
    else if (ok)
        memcpy(out, view.buf, (size_t)n * 8);
    PyBuffer_Release(&view);
    if (!ok)
        PyErr_Format(PyExc_ValueError, "native estimator: %s must be %zd contiguous float64 values",
                     what, n);
    return ok ? 0 : -1;
}

/* n float64 values of a C-contiguous buffer into out. */
static int buffer_doubles(PyObject *obj, double *out, Py_ssize_t n, const char *what)
{
    return read_matrix(obj, out, 1, (int)n, 0, what);
}

static int spec_doubles(PyObject *spec, const char *key, double *out, Py_ssize_t n)
{
    PyObject *value = spec_item(spec, key);
    return value ? buffer_doubles(value, out, n, key) : -1;
}

/* A tuple of `count` ints in [0, hi) into out; `what` names it in errors. */
static int tuple_indices(PyObject *value, const char *what, int *out, int count, int hi)
{
    if (!PyTuple_Check(value) || PyTuple_GET_SIZE(value) != count) {
        PyErr_Format(PyExc_ValueError, "native estimator spec: %s must be a tuple of %d ints", what, count);
        return -1;
    }
    for (int i = 0; i < count; i++) {
        long v = PyLong_AsLong(PyTuple_GET_ITEM(value, i));
        if (v == -1 && PyErr_Occurred())
            return -1;
        if (v < 0 || v >= hi) {
            PyErr_Format(PyExc_ValueError, "native estimator spec: %s holds %ld, not in [0, %d)", what, v, hi);
            return -1;
        }
        out[i] = (int)v;
    }
    return 0;
}

static int spec_indices(PyObject *spec, const char *key, int *out, int count, int hi)
{
    PyObject *value = spec_item(spec, key);
    return value ? tuple_indices(value, key, out, count, hi) : -1;
}

/* measurements: one entry per sensor, a float64 row (linear) or a tuple (a, b) (x[a] x[b]). */
static int parse_measurements(PyObject *spec, FilterParams *p)
{
    PyObject *list = spec_item(spec, "measurements");
    if (list == NULL)
        return -1;
    if (!PyTuple_Check(list) || PyTuple_GET_SIZE(list) != N_SENSORS) {
        PyErr_Format(PyExc_ValueError, "native estimator spec: measurements must be a tuple of %d",
                     N_SENSORS);
        return -1;
    }
    for (int s = 0; s < N_SENSORS; s++) {
        PyObject *item = PyTuple_GET_ITEM(list, s);
        MeasSpec *h = &p->meas[s];
        int ab[2] = {0, 0};
        h->linear = !PyTuple_Check(item);
        if (h->linear ? buffer_doubles(item, h->row, p->n, "measurement row") < 0
                      : tuple_indices(item, "measurement product", ab, 2, p->n) < 0)
            return -1;
        h->a = ab[0];
        h->b = ab[1];
    }
    return 0;
}

static int parse_mass(PyObject *spec, BodyMass *m)
{
    PyObject *fixed = spec_item(spec, "mass_fixed_kg");
    if (fixed == NULL || read_fields(spec, MASS_DOUBLES, COUNT(MASS_DOUBLES), m) < 0)
        return -1;
    m->fixed = fixed != Py_None;
    if (m->fixed && spec_double(spec, "mass_fixed_kg", &m->fixed_kg) < 0)
        return -1;
    if (spec_long(spec, "mass_window", 1, 1L << 24, &m->window) < 0
        || spec_long(spec, "mass_min_samples", 0, LONG_MAX, &m->min_samples) < 0
        || spec_long(spec, "mass_every", 1, LONG_MAX, &m->every) < 0
        || spec_long(spec, "mass_cluster_min", 0, LONG_MAX, &m->cluster_min) < 0
        || spec_long(spec, "mass_search_every", 1, LONG_MAX, &m->search_every) < 0)
        return -1;
    m->ratios = calloc((size_t)m->window, sizeof(double));
    m->scratch = calloc((size_t)m->window, sizeof(double));
    if (m->ratios == NULL || m->scratch == NULL) {
        PyErr_NoMemory();
        return -1;
    }
    return 0;
}

static int parse_filter(PyObject *spec, Filter *f)
{
    FilterParams *p = &f->p;
    if (!PyDict_Check(spec)) {
        PyErr_SetString(PyExc_TypeError, "native estimator: filter_spec must be a dict");
        return -1;
    }
    if (spec_int(spec, "n", 1, N_MAX, &p->n) < 0)
        return -1;
    int n = p->n;
    if (spec_doubles(spec, "x0", p->x0, n) < 0 || spec_doubles(spec, "P0", p->P0, n * n) < 0
        || spec_doubles(spec, "lo", p->lo, n) < 0 || spec_doubles(spec, "hi", p->hi, n) < 0
        || spec_doubles(spec, "Wm", p->Wm, 2 * n + 1) < 0 || spec_doubles(spec, "Wc", p->Wc, 2 * n + 1) < 0
        || spec_doubles(spec, "torque_row", p->torque_row, n) < 0
        || spec_doubles(spec, "valid_lo", p->valid_lo, N_VALIDATED) < 0
        || spec_doubles(spec, "valid_hi", p->valid_hi, N_VALIDATED) < 0
        || read_fields(spec, FILTER_DOUBLES, COUNT(FILTER_DOUBLES), p) < 0
        || spec_int(spec, "grf", 0, n - 1, &p->grf) < 0
        || spec_int(spec, "gyro_bias", 0, n - 1, &p->gyro_bias) < 0
        || spec_int(spec, "theta_dot", 0, n - 1, &p->theta_dot) < 0
        || spec_indices(spec, "out", p->out, 3, n) < 0
        || spec_int(spec, "torque_a", 0, n - 1, &p->torque_a) < 0
        || spec_int(spec, "torque_b", 0, n - 1, &p->torque_b) < 0
        || spec_long(spec, "gate_max_consecutive", 0, LONG_MAX, &p->gate_max_consecutive) < 0
        || spec_long(spec, "stuck_repeats", 1, LONG_MAX, &p->stuck_repeats) < 0
        || parse_measurements(spec, p) < 0)
        return -1;
    return parse_mass(spec, &f->mass);
}

/* Feature groups: their codes (enum Group) and value counts, which must be those of C's
 * measurement_groups. */
static int parse_groups(PyObject *spec, Features *ft)
{
    long n_groups;
    if (spec_long(spec, "n_groups", 1, N_GROUPS, &n_groups) < 0)
        return -1;
    ft->n_groups = (int)n_groups;
    if (spec_indices(spec, "groups", ft->group, ft->n_groups, N_GROUPS) < 0
        || spec_indices(spec, "group_sizes", ft->size, ft->n_groups, FEATURES_MAX) < 0)
        return -1;
    const int expected[N_GROUPS] = {2, ft->emg_size, 3, 1};
    ft->n_values = 0;
    for (int j = 0; j < ft->n_groups; j++) {
        if (ft->size[j] != expected[ft->group[j]]) {
            PyErr_Format(PyExc_ValueError, "native estimator: feature group %d has %d values, C reads %d",
                         ft->group[j], ft->size[j], expected[ft->group[j]]);
            return -1;
        }
        ft->start[j] = ft->n_values;
        ft->n_values += ft->size[j];
    }
    ft->n_features = ft->n_values + ft->n_groups;
    return 0;
}

static int parse_features(PyObject *spec, Features *ft, int n_in)
{
    if (spec_int(spec, "emg_size", 1, EMG_MAX, &ft->emg_size) < 0 || parse_groups(spec, ft) < 0
        || spec_double(spec, "clip", &ft->clip) < 0 || spec_double(spec, "g", &ft->g) < 0)
        return -1;
    if (ft->n_features != n_in || ft->n_features > FEATURES_MAX) {
        PyErr_Format(PyExc_ValueError, "native estimator: %d features, the LSTM takes %d", ft->n_features, n_in);
        return -1;
    }
    return (spec_doubles(spec, "feature_mean", ft->mean, ft->n_values) < 0
            || spec_doubles(spec, "feature_inv_std", ft->inv_std, ft->n_values) < 0) ? -1 : 0;
}

static int parse_net(PyObject *spec, Net *net, int n_out)
{
    if (spec_int(spec, "layers", 1, LAYERS_MAX, &net->layers) < 0
        || spec_int(spec, "hidden", 1, 4096, &net->hidden) < 0
        || spec_int(spec, "n_in", 1, FEATURES_MAX, &net->n_in) < 0)
        return -1;
    net->n_head = 2 * n_out;
    if (lstm_alloc(net) < 0) {
        PyErr_NoMemory();
        return -1;
    }
    PyObject *W = spec_item(spec, "W");
    if (W == NULL)
        return -1;
    if (!PyTuple_Check(W) || PyTuple_GET_SIZE(W) != net->layers) {
        PyErr_SetString(PyExc_ValueError, "native estimator: W must be a tuple, one array per layer");
        return -1;
    }
    int H = net->hidden;
    for (int l = 0; l < net->layers; l++) {
        if (read_matrix(PyTuple_GET_ITEM(W, l), net->W[l], 4 * H, layer_inputs(net, l), 1, "LSTM layer weights") < 0)
            return -1;
    }
    PyObject *head = spec_item(spec, "head");
    return head ? read_matrix(head, net->head, net->n_head, H + 1, 1, "LSTM head weights") : -1;
}

static int parse_lstm(PyObject *spec, Lstm *l)
{
    if (spec_int(spec, "n_out", 1, OUTPUTS_MAX, &l->n_out) < 0
        || spec_int(spec, "out_theta", 0, l->n_out - 1, &l->out_theta) < 0
        || spec_int(spec, "out_grf", 0, l->n_out - 1, &l->out_grf) < 0
        || parse_net(spec, &l->net, l->n_out) < 0
        || parse_features(spec, &l->features, l->net.n_in) < 0
        || read_fields(spec, LSTM_DOUBLES, COUNT(LSTM_DOUBLES), l) < 0
        || spec_doubles(spec, "mu", l->mu, l->n_out) < 0 || spec_doubles(spec, "sd", l->sd, l->n_out) < 0
        || spec_doubles(spec, "var_factor", l->var_factor, l->n_out) < 0)
        return -1;
    return 0;
}

/* spec[key] into *out: a dict, or None (*out = NULL) where `optional`; else a TypeError naming it. */
static int spec_dict(PyObject *spec, const char *key, int optional, PyObject **out)
{
    PyObject *value = spec_item(spec, key);
    if (value == NULL)
        return -1;
    *out = (optional && value == Py_None) ? NULL : value;
    if (*out != NULL && !PyDict_Check(*out)) {
        PyErr_Format(PyExc_TypeError, "native estimator: %s must be a dict%s", key, optional ? " or None" : "");
        return -1;
    }
    return 0;
}

/* The stride memory ("memory": None, or a dict of its sizes and numbers) and the F_z check's
 * LSTM ("grf_check_lstm"). */
static int parse_memory(PyObject *spec, Hybrid *h)
{
    PyObject *memory, *check;
    if (spec_dict(spec, "memory", 1, &memory) < 0)
        return -1;
    h->has_memory = memory != NULL;
    if (!h->has_memory)
        return 0;
    Memory *m = &h->memory;
    if (read_fields(memory, MEMORY_DOUBLES, COUNT(MEMORY_DOUBLES), m) < 0
        || spec_long(memory, "memory_window", 2, 1000000, &m->window) < 0
        || spec_long(memory, "memory_lags", 2, 10000000, &m->lags) < 0
        || spec_long(memory, "memory_min_lag", 2, m->lags, &m->min_lag) < 0
        || spec_long(memory, "memory_size", m->lags + m->window + 1, m->lags + m->window + 1, &m->size) < 0)
        return -1;
    if (memory_alloc(m) < 0) {
        PyErr_NoMemory();
        return -1;
    }
    return (spec_dict(spec, "grf_check_lstm", 0, &check) < 0) ? -1 : parse_lstm(check, &h->check_lstm);
}

static int parse_hybrid(PyObject *spec, Hybrid *h)
{
    HybridParams *p = &h->p;
    if (!PyDict_Check(spec)) {
        PyErr_SetString(PyExc_TypeError, "native estimator: hybrid_spec must be a dict or None");
        return -1;
    }
    if (parse_lstm(spec, &h->lstm) < 0 || read_fields(spec, HYBRID_DOUBLES, COUNT(HYBRID_DOUBLES), p) < 0
        || spec_doubles(spec, "q_dropout", p->q_dropout, h->filter.p.n) < 0
        || spec_int(spec, "adaptation", 0, 1, &p->adaptation) < 0
        || spec_int(spec, "theta_error", 0, h->filter.p.n - 1, &p->theta_error) < 0
        || spec_double(spec, "grf_check_window_s", &h->grf_check.window_s) < 0)
        return -1;
    PyObject *grf;
    if (spec_dict(spec, "grf_lstm", 1, &grf) < 0)
        return -1;
    h->has_grf_lstm = grf != NULL;
    if (h->has_grf_lstm) {
        if (parse_lstm(grf, &h->grf_lstm) < 0)
            return -1;
        if (h->grf_lstm.features.emg_size != h->lstm.features.emg_size) {
            PyErr_SetString(PyExc_ValueError, "native estimator: the two LSTMs read different EMG sizes");
            return -1;
        }
    }
    if (parse_memory(spec, h) < 0)
        return -1;
    PyObject *cal = spec_item(spec, "calibration");
    if (cal == NULL)
        return -1;
    p->calibrated = cal != Py_None;
    if (!p->calibrated)
        return 0;
    PyObject *with_grf, *without_grf;
    if (!PyArg_ParseTuple(cal, "OOd;calibration must be the two 3x3 variance scales and the drift variance",
                          &with_grf, &without_grf, &p->calibration_drift_var))
        return -1;
    return (buffer_doubles(with_grf, p->cal_scale[0], 9, "calibration scales with the force sensor") < 0
            || buffer_doubles(without_grf, p->cal_scale[1], 9, "calibration scales without it") < 0) ? -1 : 0;
}

/* ================================================================== per step */

/* filter_spec['process'](dt) -> (F, u, Q) into t. */
static int fetch_transition(void *context, double dt, Transition *t)
{
    Estimator *self = context;
    int n = self->h.filter.p.n;
    PyObject *result = PyObject_CallFunction(self->process, "d", dt);
    if (result == NULL)
        return PYTHON_ERROR;
    int ok = PyTuple_Check(result) && PyTuple_GET_SIZE(result) == 3
             && buffer_doubles(PyTuple_GET_ITEM(result, 0), t->F, n * n, "F(dt)") == 0
             && buffer_doubles(PyTuple_GET_ITEM(result, 1), t->u, n, "u(dt)") == 0
             && buffer_doubles(PyTuple_GET_ITEM(result, 2), t->Q, n * n, "Q(dt)") == 0;
    Py_DECREF(result);
    if (!ok && !PyErr_Occurred())
        PyErr_SetString(PyExc_ValueError, "native estimator: process(dt) must return (F, u, Q)");
    return ok ? OK : PYTHON_ERROR;
}

/* An optional value of m: None -> absent, else float(value) (as FilterEstimator._valid). */
static int read_opt(PyObject *m, int name, Opt *out)
{
    PyObject *value = PyObject_GetAttr(m, names[name]);
    if (value == NULL)
        return -1;
    out->has = value != Py_None;
    if (out->has && !PyFloat_CheckExact(value))
        Py_SETREF(value, PyNumber_Float(value));
    if (value == NULL)
        return -1;
    if (out->has)
        out->v = PyFloat_AS_DOUBLE(value);
    Py_DECREF(value);
    return 0;
}

/* m.stamp: *stamp as a float (the hybrid needs a number, as math.isfinite does; the UKF alone
 * takes only int and float, anything else is a bad stamp), *stamp_ok for the filter. */
static int read_stamp(PyObject *m, int need_number, double *stamp, int *stamp_ok)
{
    PyObject *value = PyObject_GetAttr(m, names[A_STAMP]);
    if (value == NULL)
        return -1;
    int real = PyFloat_Check(value) || PyLong_Check(value);
    *stamp = NAN;
    if (real || need_number)
        *stamp = PyFloat_AsDouble(value);
    Py_DECREF(value);
    if (*stamp == -1.0 && PyErr_Occurred())
        return -1;
    *stamp_ok = real && isfinite(*stamp);
    return 0;
}

/* EMG from a float64 buffer, read in C order (np.ravel); 1 if emg is no such buffer. */
static int emg_from_buffer(PyObject *emg, Reading *r, int size)
{
    Py_buffer view;
    if (!PyObject_CheckBuffer(emg))
        return 1;
    if (PyObject_GetBuffer(emg, &view, PyBUF_RECORDS_RO) < 0) {
        PyErr_Clear();
        return 1;
    }
    if (!is_float64(&view)) {
        PyBuffer_Release(&view);
        return 1;
    }
    Py_ssize_t count = 1;
    for (int d = 0; d < view.ndim; d++)
        count *= view.shape[d];
    r->emg_state = count == size ? EMG_VALUES : EMG_INVALID;
    for (Py_ssize_t i = 0; r->emg_state == EMG_VALUES && i < count; i++) {
        Py_ssize_t rest = i, offset = 0;
        for (int d = view.ndim - 1; d >= 0; d--) {
            offset += (rest % view.shape[d]) * view.strides[d];
            rest /= view.shape[d];
        }
        r->emg[i] = *(const double *)((const char *)view.buf + offset);
    }
    PyBuffer_Release(&view);
    return 0;
}

/* EMG of any other type through emg_values (the reference's float() of each raveled value). */
static int emg_from_python(Estimator *self, PyObject *emg, Reading *r)
{
    int size = self->h.lstm.features.emg_size;
    PyObject *values = PyObject_CallOneArg(self->emg_values, emg);
    if (values == NULL)
        return -1;
    if (!PyTuple_Check(values)) {
        Py_DECREF(values);
        PyErr_SetString(PyExc_TypeError, "native estimator: emg_values must return a tuple");
        return -1;
    }
    r->emg_state = PyTuple_GET_SIZE(values) == size ? EMG_VALUES : EMG_INVALID;
    for (int i = 0; r->emg_state == EMG_VALUES && i < size; i++)
        r->emg[i] = PyFloat_AsDouble(PyTuple_GET_ITEM(values, i));
    Py_DECREF(values);
    return PyErr_Occurred() ? -1 : 0;
}

static int read_emg(Estimator *self, PyObject *m, Reading *r)
{
    PyObject *emg = PyObject_GetAttr(m, names[A_EMG]);
    int status = 0;
    if (emg == NULL)
        return -1;
    if (emg == Py_None)
        r->emg_state = EMG_ABSENT;
    else if (emg_from_buffer(emg, r, self->h.lstm.features.emg_size) != 0)
        status = emg_from_python(self, emg, r);
    Py_DECREF(emg);
    return status;
}

/* The Measurement's values: the four the filter uses; for the hybrid also grf_x, knee, emg. */
static int read_measurement(Estimator *self, PyObject *m, Reading *r)
{
    if (read_opt(m, A_GYRO, &r->gyro) < 0 || read_opt(m, A_ACC, &r->acc) < 0
        || read_opt(m, A_GRF_Z, &r->grf_z) < 0 || read_opt(m, A_TORQUE, &r->torque) < 0)
        return -1;
    if (!self->hybrid)
        return 0;
    if (read_opt(m, A_GRF_X, &r->grf_x) < 0 || read_opt(m, A_KNEE, &r->knee) < 0)
        return -1;
    return read_emg(self, m, r);
}

/* A new Estimate(stamp, theta, theta_dot, grf_z, torque, covariance (3, 3) ndarray). */
static PyObject *build_estimate(Estimator *self, const Output *o)
{
    Py_buffer view;
    PyObject *cov = PyObject_CallNoArgs(self->new_matrix);
    if (cov == NULL)
        return NULL;
    if (PyObject_GetBuffer(cov, &view, PyBUF_WRITABLE | PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0) {
        Py_DECREF(cov);
        return NULL;
    }
    int ok = is_float64(&view) && view.len == 9 * 8;
    if (ok)
        memcpy(view.buf, o->cov, 9 * sizeof(double));
    PyBuffer_Release(&view);
    if (!ok) {
        Py_DECREF(cov);
        PyErr_SetString(PyExc_ValueError, "native estimator: new_matrix() must give a (3, 3) float64 array");
        return NULL;
    }
    PyObject *args[6] = {PyFloat_FromDouble(o->stamp), PyFloat_FromDouble(o->theta),
                         PyFloat_FromDouble(o->theta_dot), PyFloat_FromDouble(o->grf_z),
                         PyFloat_FromDouble(o->torque), cov};
    PyObject *estimate = NULL;
    if (args[0] && args[1] && args[2] && args[3] && args[4])
        estimate = PyObject_Vectorcall(self->estimate_type, args, 6, NULL);
    for (int i = 0; i < 6; i++)
        Py_XDECREF(args[i]);
    return estimate;
}

/* ================================================================== the type */

static void Estimator_dealloc(Estimator *self)
{
    free(self->h.filter.mass.ratios);
    free(self->h.filter.mass.scratch);
    if (self->hybrid) {
        lstm_free(&self->h.lstm.net);
        lstm_free(&self->h.grf_lstm.net);     /* zeroed if there is none */
        lstm_free(&self->h.check_lstm.net);   /* zeroed without the memory */
        memory_free(&self->h.memory);
    }
    Py_XDECREF(self->process);
    Py_XDECREF(self->estimate_type);
    Py_XDECREF(self->new_matrix);
    Py_XDECREF(self->emg_values);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

static void reset(Estimator *self)
{
    if (self->hybrid)
        hybrid_reset(&self->h);
    else
        filter_reset(&self->h.filter);
}

static PyObject *Estimator_new(PyTypeObject *type, PyObject *args, PyObject *kwds)
{
    PyObject *filter_spec, *hybrid_spec, *estimate_type, *new_matrix, *emg_values;
    static char *keywords[] = {"filter_spec", "hybrid_spec", "estimate_type", "new_matrix", "emg_values", NULL};
    if (!PyArg_ParseTupleAndKeywords(args, kwds, "OOOOO", keywords, &filter_spec, &hybrid_spec,
                                     &estimate_type, &new_matrix, &emg_values))
        return NULL;
    Estimator *self = (Estimator *)type->tp_alloc(type, 0);    /* zero-filled */
    if (self == NULL)
        return NULL;
    self->hybrid = hybrid_spec != Py_None;
    self->estimate_type = Py_NewRef(estimate_type);
    self->new_matrix = Py_NewRef(new_matrix);
    self->emg_values = Py_NewRef(emg_values);
    if (parse_filter(filter_spec, &self->h.filter) < 0 || (self->hybrid && parse_hybrid(hybrid_spec, &self->h) < 0)
        || (self->process = Py_XNewRef(spec_item(filter_spec, "process"))) == NULL) {
        Py_DECREF(self);
        return NULL;
    }
    self->h.filter.process.fetch = fetch_transition;
    self->h.filter.process.context = self;
    reset(self);
    return (PyObject *)self;
}

/* One step on what read_measurement (or the batch's arrays) gave: what step and step_many share. */
static int step_reading(Estimator *self, double stamp, int stamp_ok, const Reading *r, Output *out)
{
    if (self->hybrid)
        return hybrid_step(&self->h, stamp, stamp_ok, r, out);
    Opt sensors[N_VALIDATED] = {r->gyro, r->acc, r->grf_z, r->torque};
    return filter_step(&self->h.filter, stamp, stamp_ok, sensors, NULL, 0, NULL, out);
}

static PyObject *Estimator_step(Estimator *self, PyObject *m)
{
    Reading r;
    Output out;
    double stamp;
    int stamp_ok;
    memset(&r, 0, sizeof r);
    if (read_stamp(m, self->hybrid, &stamp, &stamp_ok) < 0 || read_measurement(self, m, &r) < 0)
        return NULL;
    return step_reading(self, stamp, stamp_ok, &r, &out) == OK ? build_estimate(self, &out) : NULL;
}

/* step_many: the columns of values and present, in Reading's order; present has one more, EMG. */
enum { B_GYRO, B_ACC, B_GRF_Z, B_GRF_X, B_TORQUE, B_KNEE, N_BATCH_VALUES };
#define SUM_SAFE_ABS 1e300      /* interface.SUM_SAFE_ABS: 9 entries this large sum to a finite number */

/* A C-contiguous buffer of rows (x cols; 0: 1-d; -1: any count) items of `format` ('d'
 * float64, '?' bool). */
static int batch_buffer(PyObject *obj, Py_buffer *view, int flags, Py_ssize_t rows, Py_ssize_t cols,
                        char format, const char *what)
{
    if (PyObject_GetBuffer(obj, view, flags | PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0)
        return -1;
    const char *f = view->format ? view->format : "B";
    if (*f == '@' || *f == '=')
        f++;
    int ok = f[0] == format && f[1] == '\0' && view->itemsize == (format == 'd' ? 8 : 1)
             && view->ndim == (cols ? 2 : 1) && view->shape[0] == rows
             && (cols <= 0 || view->shape[1] == cols);
    if (!ok) {
        PyBuffer_Release(view);
        PyErr_Format(PyExc_ValueError, "native estimator: step_many: %s must be a contiguous %s array "
                     "of %zd rows", what, format == 'd' ? "float64" : "bool", rows);
        return -1;
    }
    return 0;
}

/* True if an estimate is finite as interface.estimate_is_finite decides it without numpy's sum:
 * every field finite, every covariance entry at most SUM_SAFE_ABS. */
static int surely_finite(const Output *o)
{
    if (!(isfinite(o->theta) && isfinite(o->theta_dot) && isfinite(o->grf_z) && isfinite(o->torque)))
        return 0;
    for (int i = 0; i < 9; i++)
        if (!(fabs(o->cov[i]) <= SUM_SAFE_ABS))
            return 0;
    return 1;
}

enum { V_STAMPS, V_VALUES, V_PRESENT, V_EMG, V_OUT, N_VIEWS };

/* step_many(stamps, values, present, emg, out, start) -> (stop, error): the steps of rows
 * start, start + 1, ... as step() on the Measurements they hold, each estimate into its row of
 * out (stamp, theta, theta_dot, grf_z, torque, covariance row-major). Stops after a row whose
 * estimate is not surely finite (the caller checks it) and at a row whose step raises:
 * stop = the index after the last row written, error = None or that exception. */
static PyObject *Estimator_step_many(Estimator *self, PyObject *args)
{
    PyObject *obj[N_VIEWS];
    Py_ssize_t start;
    if (!PyArg_ParseTuple(args, "OOOOOn", &obj[V_STAMPS], &obj[V_VALUES], &obj[V_PRESENT], &obj[V_EMG],
                          &obj[V_OUT], &start))
        return NULL;
    static const char *const what[N_VIEWS] = {"stamps", "values", "present", "emg", "out"};
    static const char format[N_VIEWS] = {'d', 'd', '?', 'd', 'd'};
    const Py_ssize_t cols[N_VIEWS] = {0, N_BATCH_VALUES, N_BATCH_VALUES + 1, -1, 14};
    Py_buffer view[N_VIEWS];
    Py_ssize_t n = PyObject_Length(obj[V_STAMPS]);
    if (n < 0)
        return NULL;
    for (int k = 0; k < N_VIEWS; k++)
        if (batch_buffer(obj[k], &view[k], k == V_OUT ? PyBUF_WRITABLE : PyBUF_SIMPLE, n, cols[k],
                         format[k], what[k]) < 0) {
            while (k-- > 0)
                PyBuffer_Release(&view[k]);
            return NULL;
        }
    const double *t = view[V_STAMPS].buf, *v = view[V_VALUES].buf, *e = view[V_EMG].buf;
    const unsigned char *has = view[V_PRESENT].buf;
    double *o = view[V_OUT].buf;
    Py_ssize_t emg_cols = view[V_EMG].shape[1];
    Py_ssize_t emg_size = self->hybrid ? self->h.lstm.features.emg_size : 0;
    PyObject *error = NULL;
    Py_ssize_t i = start < 0 ? 0 : start;
    for (; i < n; i++) {
        const double *row = v + i * N_BATCH_VALUES;
        const unsigned char *p = has + i * (N_BATCH_VALUES + 1);
        Reading r;
        Output est;
        memset(&r, 0, sizeof r);
        Opt *opts[N_BATCH_VALUES] = {&r.gyro, &r.acc, &r.grf_z, &r.grf_x, &r.torque, &r.knee};
        for (int k = 0; k < N_BATCH_VALUES; k++) {
            opts[k]->has = p[k] != 0;
            opts[k]->v = p[k] ? row[k] : 0.0;
        }
        if (!p[N_BATCH_VALUES])
            r.emg_state = EMG_ABSENT;
        else if (emg_cols != emg_size || emg_cols > EMG_MAX)
            r.emg_state = EMG_INVALID;
        else {
            r.emg_state = EMG_VALUES;
            memcpy(r.emg, e + i * emg_cols, (size_t)emg_cols * sizeof(double));
        }
        if (step_reading(self, t[i], isfinite(t[i]), &r, &est) != OK) {
            PyObject *type, *value, *traceback;
            PyErr_Fetch(&type, &value, &traceback);
            PyErr_NormalizeException(&type, &value, &traceback);
            if (traceback != NULL && value != NULL)
                PyException_SetTraceback(value, traceback);
            Py_XDECREF(type);
            Py_XDECREF(traceback);
            error = value != NULL ? value : PyObject_CallOneArg(PyExc_SystemError, Py_None);
            break;
        }
        double *dst = o + i * 14;
        dst[0] = est.stamp;
        dst[1] = est.theta;
        dst[2] = est.theta_dot;
        dst[3] = est.grf_z;
        dst[4] = est.torque;
        memcpy(dst + 5, est.cov, 9 * sizeof(double));
        if (!surely_finite(&est)) {
            i++;
            break;
        }
    }
    for (int k = 0; k < N_VIEWS; k++)
        PyBuffer_Release(&view[k]);
    return error == NULL ? Py_BuildValue("(nO)", i, Py_None) : Py_BuildValue("(nN)", i, error);
}

static PyObject *Estimator_reset(Estimator *self, PyObject *unused)
{
    reset(self);
    Py_RETURN_NONE;
}

/* (counts in enum Count order, covariance repairs, last joint NIS, [(order, kind, sensor,
 * value)] of the per-sensor dict entries). */
static PyObject *Estimator_counters(Estimator *self, PyObject *unused)
{
    const Filter *f = &self->h.filter;
    PyObject *counts = PyTuple_New(N_COUNTS), *entries = PyList_New(0);
    if (counts == NULL || entries == NULL)
        goto fail;
    for (int i = 0; i < N_COUNTS; i++) {
        PyObject *v = PyLong_FromLong(f->counts[i]);
        if (v == NULL)
            goto fail;
        PyTuple_SET_ITEM(counts, i, v);
    }
    for (int s = 0; s < N_SENSORS; s++)
        for (int k = 0; k < N_KINDS; k++) {
            if (f->s[s].first[k] == 0)
                continue;
            PyObject *entry = k == K_NIS ? Py_BuildValue("(kiid)", f->s[s].first[k], k, s, f->s[s].nis)
                                         : Py_BuildValue("(kiil)", f->s[s].first[k], k, s, f->s[s].count[k]);
            int status = entry ? PyList_Append(entries, entry) : -1;
            Py_XDECREF(entry);
            if (status < 0)
                goto fail;
        }
    return Py_BuildValue("(NlddN)", counts, f->repairs, f->last_nis, f->q_theta_dot_scale, entries);
fail:
    Py_XDECREF(counts);
    Py_XDECREF(entries);
    return NULL;
}

/* (body mass in use [kg], 'config' | 'estimated' | 'prior'). */
static PyObject *Estimator_mass(Estimator *self, PyObject *unused)
{
    const BodyMass *m = &self->h.filter.mass;
    const char *source = m->fixed ? "config" : (body_mass_is_prior(m) ? "prior" : "estimated");
    return Py_BuildValue("(ds)", m->value, source);
}

static PyObject *doubles_tuple(const double *v, int n)
{
    PyObject *t = PyTuple_New(n);
    for (int i = 0; t != NULL && i < n; i++) {
        PyObject *x = PyFloat_FromDouble(v[i]);
        if (x == NULL) {
            Py_CLEAR(t);
            break;
        }
        PyTuple_SET_ITEM(t, i, x);
    }
    return t;
}

/* (theta_check, theta_r_scale, grf_gain, grf_memory_weight) of the hybrid's noise adaptation. */
static PyObject *Estimator_adaptation(Estimator *self, PyObject *unused)
{
    if (!self->hybrid) {
        PyErr_SetString(PyExc_TypeError, "native estimator: the UKF alone has no noise adaptation");
        return NULL;
    }
    double v[4];
    hybrid_adaptation(&self->h, v);
    return doubles_tuple(v, 4);
}

/* (x, P row-major) of the full state, as tuples. */
static PyObject *Estimator_state(Estimator *self, PyObject *unused)
{
    const Filter *f = &self->h.filter;
    return Py_BuildValue("(NN)", doubles_tuple(f->core.x, f->p.n), doubles_tuple(f->core.P, f->p.n * f->p.n));
}

static PyMethodDef Estimator_methods[] = {
    {"step", (PyCFunction)Estimator_step, METH_O, "step(m) -> Estimate: one estimator step on Measurement m."},
    {"step_many", (PyCFunction)Estimator_step_many, METH_VARARGS,
     "step_many(stamps, values, present, emg, out, start) -> (stop, error): step() on rows of arrays."},
    {"reset", (PyCFunction)Estimator_reset, METH_NOARGS, "Forget everything; the next step starts from the prior."},
    {"counters", (PyCFunction)Estimator_counters, METH_NOARGS,
     "(counts, covariance repairs, last joint NIS, [(order, kind, sensor, value)]) for health."},
    {"mass", (PyCFunction)Estimator_mass, METH_NOARGS, "(body mass in use [kg], its source)."},
    {"state", (PyCFunction)Estimator_state, METH_NOARGS, "(x, P row-major) of the full state, tuples."},
    {"adaptation", (PyCFunction)Estimator_adaptation, METH_NOARGS,
     "(theta_check, theta_r_scale, grf_gain, grf_memory_weight) of the hybrid's noise adaptation."},
    {NULL, NULL, 0, NULL},
};

static PyTypeObject EstimatorType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "ankle_estimator.core._native.Estimator",
    .tp_doc = "One UKF or hybrid LSTM-UKF estimator step in C (see ankle_estimator/core/native.py).",
    .tp_basicsize = sizeof(Estimator),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_new = Estimator_new,
    .tp_dealloc = (destructor)Estimator_dealloc,
    .tp_methods = Estimator_methods,
};

static struct PyModuleDef native_module = {
    PyModuleDef_HEAD_INIT,
    .m_name = "_native",
    .m_doc = "C backend of the 'ukf' and 'hybrid' estimators (ankle_estimator.core.native wraps it).",
    .m_size = -1,
};

PyMODINIT_FUNC PyInit__native(void)
{
    for (int i = 0; i < N_NAMES; i++)
        if ((names[i] = PyUnicode_InternFromString(NAME_TEXT[i])) == NULL)
            return NULL;
    if (PyType_Ready(&EstimatorType) < 0)
        return NULL;
    PyObject *module = PyModule_Create(&native_module);
    if (module == NULL)
        return NULL;
    if (PyModule_AddObjectRef(module, "Estimator", (PyObject *)&EstimatorType) < 0) {
        Py_DECREF(module);
        return NULL;
    }
    return module;
}
