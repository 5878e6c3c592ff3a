"""Per-user calibration, the clinic's workflow: adapt the hybrid to a new user from a short
calibration walk recorded with a lab reference (``/ankle/ground_truth``, ``/grf/ground_truth``).

What is adapted (all observable from such a walk, none of it from the wearable sensors alone):

* ``body_mass_kg`` -- the online estimate from the force sensor at the end of the walk;
* ``theta_offset_rad`` -- the user's constant angle offset (prosthesis alignment, the LSTM's
  bias for this person), added to the LSTM's angle: the mean of (reference - the LSTM's angle)
  over the walk after the LSTM's first :data:`LSTM_SETTLE_S` when the LSTM's angles are given
  (``ankle_calibrate``), else the mean of (reference - the hybrid's estimate). On the LSTM it is
  measured where it is applied: the estimate's level also holds the filter's settling, which on
  a short walk is not the LSTM's (docs/real_data.md, "Calibration across speeds");
* ``covariance_scale`` -- per output, the factor on the estimate's variance that makes its 95 %
  intervals hold 95 % of the reference on this walk: for the angle, for F_z while the force
  sensor works and for F_z inside dropout windows. To see the dropout case the calibration
  replays the walk a second time with the force sensor removed in windows of ``dropout_s``
  every ``dropout_every_s``.

The calibration also records its own error on the walk (``fit``): the calibrated estimator's
angle RMSE, its F_z RMSE with the force sensor and inside the dropout windows, and the standard
error of the offset (from the spread of the offset over :data:`OFFSET_BLOCKS` equal parts of the
walk). These are in-sample figures: how well the walk is fitted, not what other walks will give.

The result is a small JSON file (:meth:`Calibration.save`, written by ``ankle_calibrate``) that
the node's ``calibration`` parameter and ``ankle_replay --calibration`` load; it holds numbers
only.
"""
import json
import math
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import List, Optional, Sequence

import numpy as np

from ankle_estimator.interface import Measurement
from ankle_estimator.core.metrics import Z95

FORMAT = 'ankle_estimator.calibration/1'
#: What a calibration may say: a larger angle offset is a wrong reference (another zero angle,
#: degrees), a variance factor outside these bounds a broken estimator or reference.
RANGES = {'theta_offset_rad': (-0.5, 0.5), 'theta_var_scale': (1e-3, 1e4),
          'grf_var_scale': (1e-3, 1e4), 'grf_dropout_var_scale': (1e-3, 1e4),
          'body_mass_kg': (20.0, 300.0)}
#: The reference of a calibration walk must lie in these ranges: [rad] (an ankle never bends
#: 86 degrees; a larger value is in degrees) and [N] (the sensor validation's bounds).
TRUTH_THETA_RAD = (-1.5, 1.5)
TRUTH_GRF_N = (-500.0, 10000.0)
OFFSET_BLOCKS = 5                  # parts of the walk whose offsets give the offset's standard error
LSTM_SETTLE_S = 0.3                # the LSTM's start from a zero state, not in the offset [s]
#: The fit record's entries and their units (the calibrated estimator on the calibration walk).
FIT_FIELDS = {'theta_rmse_rad': 'rad', 'theta_offset_se_rad': 'rad', 'grf_rmse_n': 'N',
              'grf_dropout_rmse_n': 'N'}


class CalibrationError(ValueError):
    """A calibration that cannot be made or loaded; the message names the file and problem."""


@dataclass
class Calibration:
    body_mass_kg: Optional[float] = None      # [kg]; None = keep estimating online
    theta_offset_rad: float = 0.0              # added to the estimated angle [rad]
    theta_var_scale: float = 1.0               # variance factor of theta [1]
    grf_var_scale: float = 1.0                 # variance factor of F_z, force sensor working [1]
    grf_dropout_var_scale: float = 1.0         # variance factor of F_z, force sensor missing [1]
    source: str = ''                           # what it was made from (bag path)
    samples: int = 0                           # calibration samples used
    fit: dict = field(default_factory=dict)    # its own error on the walk (FIT_FIELDS) [rad, N]

    def summary(self) -> str:
        """One line: offset, mass, variance scales and (if recorded) the fit's own error."""
        mass = 'estimated online' if self.body_mass_kg is None else f'{self.body_mass_kg:.1f} kg'
        line = (f'angle offset {math.degrees(self.theta_offset_rad):+.2f} deg, body mass {mass}, '
                f'variance scales angle {self.theta_var_scale:.3g}, F_z {self.grf_var_scale:.3g}, '
                f'F_z in dropouts {self.grf_dropout_var_scale:.3g}')
        if self.fit:
            def show(name, scale, digits):
                value = self.fit[name]
                return 'n/a' if value is None else f'{value * scale:.{digits}f}'
            line += (f'; fit on the walk ({self.samples} samples): angle RMSE '
                     f'{show("theta_rmse_rad", 180 / math.pi, 2)} deg, offset +- '
                     f'{show("theta_offset_se_rad", 180 / math.pi, 2)} deg, F_z RMSE '
                     f'{show("grf_rmse_n", 1, 1)} N with the sensor, '
                     f'{show("grf_dropout_rmse_n", 1, 1)} N in dropouts')
        return line

    def save(self, path) -> Path:
        path = Path(path)
        data = {'format': FORMAT, **asdict(self)}
        path.write_text(json.dumps(data, indent=2) + '\n')
        return path

    @classmethod
    def load(cls, path) -> 'Calibration':
        path = Path(path)
        if path.is_dir():
            raise CalibrationError(f'calibration {path} is a folder, neither a calibration file '
                                   'nor a bag (no metadata.yaml or .mcap in it)')
        if not path.is_file():
            raise CalibrationError(f'calibration file {path} does not exist')
        try:
            data = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
            raise CalibrationError(f'calibration file {path} is not valid JSON ({err})') from None
        if not isinstance(data, dict) or data.get('format') != FORMAT:
            raise CalibrationError(f'calibration file {path} is not an ankle_estimator calibration '
                                   f'(expected "format": "{FORMAT}")')
        data.pop('format')
        known = set(cls.__dataclass_fields__)
        unknown = sorted(set(data) - known)
        if unknown:
            raise CalibrationError(f'calibration file {path} has unknown field(s) {", ".join(unknown)}')
        cal = cls(**data)
        for name in ('theta_offset_rad', 'theta_var_scale', 'grf_var_scale', 'grf_dropout_var_scale'):
            value = getattr(cal, name)
            if not isinstance(value, (int, float)) or not math.isfinite(value) or \
                    (name.endswith('scale') and value <= 0):
                raise CalibrationError(f'calibration file {path}: {name} = {value!r} is not valid')
        if not isinstance(cal.fit, dict) or (cal.fit and (
                set(cal.fit) != set(FIT_FIELDS) or not all(
                    v is None or (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0)
                    for v in cal.fit.values()))):
            raise CalibrationError(f'calibration file {path}: fit = {cal.fit!r} is not valid '
                                   f'(expected {", ".join(FIT_FIELDS)}: numbers >= 0 or null)')
        if cal.body_mass_kg is not None and not isinstance(cal.body_mass_kg, (int, float)):
            raise CalibrationError(f'calibration file {path}: body_mass_kg = {cal.body_mass_kg!r} '
                                   'is not a mass [kg]')
        try:
            cal.check()
        except CalibrationError as err:
            raise CalibrationError(f'calibration file {path}: {err}') from None
        return cal

    def check(self) -> None:
        """CalibrationError naming the first value outside :data:`RANGES`."""
        for name, (lo, hi) in RANGES.items():
            value = getattr(self, name)
            if value is not None and not lo <= value <= hi:
                raise CalibrationError(f'{name} = {value!r} is outside the plausible range '
                                       f'[{lo:g}, {hi:g}]')


def with_dropouts(measurements: Sequence[Measurement], dropout_s: float, every_s: float
                  ) -> List[Measurement]:
    """Copies of ``measurements`` with the force sensor removed for ``dropout_s`` out of every
    ``every_s`` seconds (starting ``every_s - dropout_s`` after the first stamp)."""
    if not measurements:
        return []
    t0 = measurements[0].stamp
    out = []
    for m in measurements:
        phase = (m.stamp - t0) % every_s
        if phase >= every_s - dropout_s:
            m = replace(m, grf_z=None, grf_x=None, grf_torque_y=None)
        out.append(m)
    return out


def _variance_scale(error: np.ndarray, variance: np.ndarray) -> float:
    """Factor k on ``variance`` so that 95 % of |error| <= 1.96 sqrt(k variance)."""
    ok = np.isfinite(error) & np.isfinite(variance) & (variance > 0)
    if ok.sum() < 20:
        return 1.0
    ratio = np.abs(error[ok]) / np.sqrt(variance[ok])
    return float(max((np.quantile(ratio, 0.95) / Z95) ** 2, 1e-3))


def _rmse(error: np.ndarray) -> Optional[float]:
    """RMS of the finite values of ``error``; None when there are none."""
    ok = np.isfinite(error)
    return float(np.sqrt(np.mean(error[ok] ** 2))) if ok.any() else None


def _offset_standard_error(difference: np.ndarray) -> Optional[float]:
    """Standard error [rad] of the mean of ``difference`` (reference - estimate), from the means
    of OFFSET_BLOCKS consecutive equal parts (the error is correlated from sample to sample);
    None with fewer than two parts."""
    means = [np.nanmean(part) for part in np.array_split(difference, OFFSET_BLOCKS)
             if np.isfinite(part).any()]
    return float(np.std(means, ddof=1) / math.sqrt(len(means))) if len(means) > 1 else None


def _run(estimator, measurements):
    estimator.reset()
    rows = [estimator.step(m) for m in measurements]
    x = np.array([[e.theta, e.grf_z] for e in rows])
    var = np.array([[e.covariance[0, 0], e.covariance[2, 2]] for e in rows])
    return x, var


def calibrate(make_estimator, measurements: Sequence[Measurement], truth_theta: np.ndarray,
              truth_grf: np.ndarray, source: str = '', dropout_s: float = 1.5,
              dropout_every_s: float = 5.0, lstm_theta: Optional[np.ndarray] = None) -> Calibration:
    """Calibrate from a walk: ``measurements`` (one per IMU sample) with the reference
    ``truth_theta`` [rad] and ``truth_grf`` [N] at the same samples (NaN where unknown).

    ``make_estimator(calibration)`` builds the estimator calibrated with ``calibration`` (the
    hybrid), with ``body_mass_kg`` and ``body_mass_source`` properties. The offset is measured
    on an estimator with the identity calibration, i.e. run as calibrated ones run (the hybrid
    drops its population prior on the angle when calibrated). ``lstm_theta``: the angles [rad]
    of the estimator's LSTM at the same samples (NaN where none); with them the offset is
    measured on the LSTM (the module docstring), without them on the estimate.
    """
    truth_theta = np.asarray(truth_theta, dtype=float)
    truth_grf = np.asarray(truth_grf, dtype=float)
    if len(measurements) != len(truth_theta) or len(measurements) != len(truth_grf):
        raise CalibrationError('calibration needs one reference value per IMU sample')
    for values, (lo, hi), what in ((truth_theta, TRUTH_THETA_RAD, 'ankle angle [rad]'),
                                   (truth_grf, TRUTH_GRF_N, 'F_z [N]')):
        bad = values[np.isfinite(values) & ((values < lo) | (values > hi))]
        if bad.size:
            hint = ' (degrees instead of radians?)' if what.startswith('ankle') else ''
            raise CalibrationError(f'calibration walk {source}: its reference {what} reaches '
                                   f'{bad[np.argmax(np.abs(bad))]:g}, outside [{lo:g}, {hi:g}]{hint}')
    if np.isfinite(truth_theta).sum() < 200 or np.isfinite(truth_grf).sum() < 200:
        raise CalibrationError(f'calibration walk {source or ""} has too little reference data '
                               '(needs /ankle/ground_truth and /grf/ground_truth)'.replace('  ', ' '))
    base = make_estimator(Calibration(source=str(source)))
    x, _ = _run(base, measurements)
    difference = truth_theta - x[:, 0]
    if lstm_theta is not None:
        stamps = np.array([m.stamp for m in measurements], dtype=float)
        difference = np.where(stamps >= stamps[0] + LSTM_SETTLE_S,
                              truth_theta - np.asarray(lstm_theta, dtype=float), np.nan)
    offset = float(np.nanmean(difference))
    offset_se = _offset_standard_error(difference)
    mass = float(base.body_mass_kg) if base.body_mass_source == 'estimated' else None
    cal = Calibration(body_mass_kg=mass, theta_offset_rad=offset, source=str(source),
                      samples=len(measurements))
    lo, hi = RANGES['theta_offset_rad']
    if not lo <= offset <= hi:
        raise CalibrationError(f'calibration walk {source}: the estimate is {offset:+.2f} rad off '
                               f'its reference on average, beyond [{lo:g}, {hi:g}] rad: a reference '
                               'with another zero angle or unit?')

    # variance scales, measured with the offset and mass in place
    dropped = with_dropouts(measurements, dropout_s, dropout_every_s)
    missing = np.array([m.grf_z is None for m in dropped])
    x, var = _run(make_estimator(cal), dropped)
    cal.theta_var_scale = _variance_scale(truth_theta - x[:, 0], var[:, 0])
    cal.grf_var_scale = _variance_scale(np.where(missing, np.nan, truth_grf - x[:, 1]), var[:, 1])
    cal.grf_dropout_var_scale = _variance_scale(np.where(missing, truth_grf - x[:, 1], np.nan), var[:, 1])
    try:
        cal.check()
    except CalibrationError as err:
        raise CalibrationError(f'calibration walk {source}: {err}') from None
    cal.fit = {'theta_rmse_rad': _rmse(truth_theta - x[:, 0]), 'theta_offset_se_rad': offset_se,
               'grf_rmse_n': _rmse(np.where(missing, np.nan, truth_grf - x[:, 1])),
               'grf_dropout_rmse_n': _rmse(np.where(missing, truth_grf - x[:, 1], np.nan))}
    return cal
