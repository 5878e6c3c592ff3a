/* ankle_estimator.core.body_mass.BodyMassEstimator: the body mass from F_z / acc_z over loaded
 * samples of stepping, the centre of the single-support cluster of those ratios. */
#include <math.h>

#include "native.h"

/* The histogram of BodyMassEstimator._cluster_centre: bins [20, 20.5), ..., [199.5, 200] kg,
 * smoothed by [1, 2, 3, 2, 1]; the median of the ratios within NEAR_KG of its peak. */
#define HIST_LO_KG 20.0
#define HIST_BINS_PER_KG 2.0
#define HIST_BINS 360
#define NEAR_KG 2.0

void body_mass_reset(BodyMass *m)
{
    m->value = m->fixed ? m->fixed_kg : m->prior_kg;
    m->count = 0;
    m->converged = 0;
    m->last_swing = -INFINITY;
}

/* 'prior': not given and not yet converged (BodyMassEstimator.source). */
int body_mass_is_prior(const BodyMass *m)
{
    return !m->fixed && !m->converged;
}

/* np.histogram(ratios, np.arange(20.0, 200.5, 0.5)): bin i holds edges[i] <= r < edges[i+1],
 * the last one also r == 200 (x - 20 is exact in this range, so the bin index is too).
 * Returns the number of ratios counted. */
static long histogram(const double *ratios, long n, long counts[HIST_BINS])
{
    long total = 0;
    for (int i = 0; i < HIST_BINS; i++)
        counts[i] = 0;
    for (long k = 0; k < n; k++) {
        double r = ratios[k];
        if (!(r >= HIST_LO_KG && r <= HIST_LO_KG + HIST_BINS / HIST_BINS_PER_KG))
            continue;
        long bin = (long)floor((r - HIST_LO_KG) * HIST_BINS_PER_KG);
        counts[bin < HIST_BINS ? bin : HIST_BINS - 1]++;
        total++;
    }
    return total;
}

/* Index of the first maximum of np.convolve(counts, [1, 2, 3, 2, 1], mode='same'). */
static int smoothed_peak(const long counts[HIST_BINS])
{
    static const long kernel[5] = {1, 2, 3, 2, 1};
    int best = 0;
    long best_value = -1;
    for (int i = 0; i < HIST_BINS; i++) {
        long s = 0;
        for (int k = -2; k <= 2; k++)
            if (i + k >= 0 && i + k < HIST_BINS)
                s += kernel[k + 2] * counts[i + k];
        if (s > best_value) {
            best_value = s;
            best = i;
        }
    }
    return best;
}

/* The k-th smallest of v[0..n) (0-based), v reordered: Hoare's quickselect (no sort: the
 * cluster can hold thousands of ratios, and its median is looked at every 10 or 100 samples). */
static double kth_smallest(double *v, long n, long k)
{
    long lo = 0, hi = n - 1;
    while (lo < hi) {
        double pivot = v[lo + (hi - lo) / 2];
        long i = lo, j = hi;
        while (i <= j) {
            while (v[i] < pivot)
                i++;
            while (v[j] > pivot)
                j--;
            if (i <= j) {
                double t = v[i];
                v[i++] = v[j];
                v[j--] = t;
            }
        }
        if (k <= j)
            hi = j;
        else if (k >= i)
            lo = i;
        else
            break;
    }
    return v[k];
}

/* np.median of the ratios within NEAR_KG of `mode` (gathered in `scratch`), or `mode` if none;
 * their number into *size. */
static double median_near(const double *ratios, long n, double mode, double *scratch, long *size)
{
    long k = 0;
    for (long i = 0; i < n; i++)
        if (fabs(ratios[i] - mode) <= NEAR_KG)
            scratch[k++] = ratios[i];
    *size = k;
    if (k == 0)
        return mode;
    double upper = kth_smallest(scratch, k, k / 2);
    if (k % 2)
        return upper;
    double lower = scratch[0];                  /* the largest of the k / 2 below it */
    for (long i = 1; i < k / 2; i++)
        lower = scratch[i] > lower ? scratch[i] : lower;
    return (lower + upper) / 2.0;
}

/* BodyMassEstimator._cluster: the cluster's centre [kg] and size; 0, or -1 if no ratio is in
 * 20-200 kg. */
static int cluster(const double *ratios, long n, double *scratch, double *centre, long *size)
{
    long counts[HIST_BINS];
    if (histogram(ratios, n, counts) == 0)
        return -1;
    int peak = smoothed_peak(counts);
    double lower = HIST_LO_KG + peak / HIST_BINS_PER_KG;
    double upper = HIST_LO_KG + (peak + 1) / HIST_BINS_PER_KG;
    *centre = median_near(ratios, n, 0.5 * (lower + upper), scratch, size);
    return 0;
}

static long count_above(const double *ratios, long n, double limit)
{
    long k = 0;
    for (long i = 0; i < n; i++)
        k += ratios[i] > limit;
    return k;
}

/* BodyMassEstimator.add: one pair of valid readings (force [N], specific force [m/s^2]). */
void body_mass_add(BodyMass *m, double grf_z, double acc_z, double stamp)
{
    if (m->fixed)
        return;
    if (grf_z < m->swing_share * m->value * m->g)
        m->last_swing = stamp;
    double since_swing = stamp - m->last_swing;
    if (acc_z < m->min_acc || grf_z < m->min_force_n || !(0.0 <= since_swing && since_swing < m->stride_s))
        return;
    m->ratios[m->count % m->window] = grf_z / acc_z;
    m->count++;
    long every = m->converged || m->count > m->window ? m->every : m->search_every;
    if (m->count < m->min_samples || m->count % every != 0)
        return;
    long n = m->count < m->window ? m->count : m->window, size;
    double centre;
    if (cluster(m->ratios, n, m->scratch, &centre, &size) < 0)
        return;
    if (m->converged)
        m->value = centre;
    else if (size >= m->cluster_min && count_above(m->ratios, n, centre + NEAR_KG) <= m->above_share * n) {
        m->value = centre;
        m->converged = 1;
    }
}
