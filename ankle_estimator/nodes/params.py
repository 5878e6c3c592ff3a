"""The parameters of ``hybrid_node``: names, defaults, what is allowed, and their validation.

No ROS here: the node reads its parameter values into a plain dict and calls
:func:`load_node_config`, which returns a :class:`NodeConfig` or raises :class:`ConfigError`
whose message is one line naming the parameter and what is allowed. Parameters under the
``filter.`` prefix (``filter.alpha``, ...) are passed through to
:func:`ankle_estimator.core.factory.make_estimator` as keyword arguments, which validates them.
"""
from dataclasses import dataclass
import math
from typing import Any, Dict, Tuple

from ankle_estimator.contract import INPUT_CASES
from ankle_estimator.core.auto_case import AUTO
from ankle_estimator.core.factory import BACKENDS, ESTIMATORS
from ankle_estimator.core.sync import SENSORS, SyncConfig, config_for_case

ESTIMATOR_PREFIX = 'filter.'
EXECUTORS = ('events', 'single')
#: make_estimator's own arguments (see NodeConfig.estimator_kwargs) -> the node parameter that
#: sets each; a ``filter.`` parameter of such a name would clash with it.
FACTORY_ARGUMENTS = {'name': 'estimator', 'backend': 'backend', 'input_case': 'input_case',
                     'model_path': 'model_path', 'calibration': 'calibration',
                     'body_mass_kg': 'body_mass_kg'}


@dataclass(frozen=True)
class Param:
    name: str
    default: Any
    help: str
    choices: Tuple = ()
    minimum: float = None        # inclusive lower bound for numbers
    positive: bool = False       # number must be > 0
    maximum: float = None        # inclusive upper bound for numbers
    off: float = None            # a value outside the bounds that is allowed (it means 'off')


PARAMETERS = (
    Param('estimator', 'hybrid', 'which estimator runs', choices=ESTIMATORS),
    Param('backend', 'native', "native: the hybrid's and the ukf's step in C; python: the "
          'reference classes (the same numbers, ~13x slower)', choices=BACKENDS),
    Param('input_case', 'auto', "sensors besides the IMU: I EMG+GRF, II EMG+knee, III GRF+knee, "
          'IV all, imu_grf the force sensor, imu_only none (unused sensors are not subscribed); '
          'auto: the richest case of the sensors received in the first second, a smaller one '
          'while a sensor it needs is out (see case_switch_s)', choices=INPUT_CASES + (AUTO,)),
    Param('model_path', '', "LSTM model file; '' = the shipped default of the input case (for "
          "case IV the hybrid then takes F_z in dropouts from the shipped end-to-end model)"),
    Param('calibration', '', "per-user calibration file written by ankle_calibrate; '' = none"),
    Param('body_mass_kg', 0.0, 'user body mass [kg]; 0 = estimate online', minimum=20.0,
          maximum=300.0, off=0.0),
    Param('imu_timeout_s', 0.1, 'IMU silent this long [s] = reported as an error', positive=True,
          maximum=60.0),
    Param('grf_timeout_s', 0.05, 'force sensor left out after this silence [s]', positive=True,
          maximum=60.0),
    Param('knee_timeout_s', 0.1, 'knee encoder left out after this silence [s]', positive=True,
          maximum=60.0),
    Param('emg_timeout_s', 0.1, 'EMG left out after this silence [s]', positive=True,
          maximum=60.0),
    Param('case_switch_s', 5.0, 'input_case auto: a sensor timed out this much longer than its '
          'timeout switches to a smaller case (it switches back once the sensor has delivered '
          'for 0.5 s) [s]; shorter outages are left to the richer case, whose LSTM carries them',
          positive=True, maximum=86400.0),
    Param('hold_sensors', '', "comma-separated sensors (grf, knee, emg) whose last value is reused "
          "until its timeout instead of once; '' = none"),
    Param('sync_tolerance_s', 0.0005, 'a stamped value up to this much newer than the IMU sample '
          'is fused with it [s]', minimum=0.0, maximum=1.0),
    Param('emg_tolerance_s', 0.0005, 'the same for EMG, which has no header: it is stamped '
          'by its arrival relative to the latest IMU sample [s]', minimum=0.0, maximum=1.0),
    Param('max_wait_s', 0.001, 'longest wait for sensors due at an IMU stamp before estimating '
          'without them [s]; 0 = never wait', minimum=0.0, maximum=1.0),
    Param('max_future_s', 0.5, 'stamps further ahead of the node clock plus the estimated clock '
          'offset of the IMU stamps are rejected [s]; '
          '0 = no check', minimum=0.0, maximum=86400.0),
    Param('time_jump_s', 0.1, 'a backward stamp step larger than this resets the estimator [s]',
          minimum=0.0, maximum=86400.0),
    Param('max_gap_s', 1.0, 'an IMU gap larger than this resets the estimator [s]', positive=True,
          maximum=86400.0),
    Param('imu_frame_id', 'imu', "required frame_id of /imu; '' = any"),
    Param('grf_frame_id', 'ankle', "required frame_id of /grf; '' = any"),
    Param('publish_uncertainty', True, 'publish ankle/estimate/std, grf/estimate/std and '
          'ankle/estimate/covariance beside the estimates (false: the two estimate topics only, '
          'less DDS work per sample where they are recorded; docs/performance.md)'),
    Param('publish_markers', True, 'publish the sagittal leg MarkerArray'),
    Param('marker_rate_hz', 30.0, 'MarkerArray rate [Hz]', minimum=0.1, maximum=1000.0),
    Param('marker_frame_id', 'ankle', 'frame of the markers (the shank/ankle frame)'),
    Param('body_height_m', 1.70, 'user height [m], sets the drawn segment lengths', minimum=0.5,
          maximum=2.5),
    Param('diagnostics_period_s', 1.0, '/diagnostics period [s]', minimum=0.01, maximum=3600.0),
    Param('executor', 'events', 'rclpy executor: events (EventsExecutor) or single '
          '(SingleThreadedExecutor)', choices=EXECUTORS),
)
DEFAULTS = {p.name: p.default for p in PARAMETERS}
#: What hybrid_node applies while it runs (``set_parameters``, ``ros2 param set``): how samples
#: are matched and validated. Every other parameter (the estimator, its model and ``filter.*``,
#: publishers, timers) is read at start-up only; changing it is refused with a reason.
RUNTIME_PARAMETERS = frozenset({
    'imu_timeout_s', 'grf_timeout_s', 'knee_timeout_s', 'emg_timeout_s', 'hold_sensors',
    'sync_tolerance_s', 'emg_tolerance_s', 'max_wait_s', 'max_future_s', 'time_jump_s',
    'max_gap_s', 'imu_frame_id', 'grf_frame_id'})
#: Parameters every rclpy node has; never reported as unknown.
ROS_PARAMETERS = ('use_sim_time', 'start_type_description_service')


class ConfigError(ValueError):
    """A parameter value that is not allowed; the message is one line naming it."""


@dataclass(frozen=True)
class NodeConfig:
    estimator: str
    backend: str
    input_case: str
    model_path: str           # '' = default
    calibration: str          # '' = none
    body_mass_kg: float       # 0 = online
    imu_timeout_s: float
    sync: SyncConfig
    max_wait_s: float
    publish_uncertainty: bool
    publish_markers: bool
    marker_rate_hz: float
    marker_frame_id: str
    body_height_m: float
    diagnostics_period_s: float
    executor: str
    estimator_params: Dict[str, Any]
    case_switch_s: float = 5.0     # input_case auto (see the parameter)

    def estimator_kwargs(self) -> Dict[str, Any]:
        """Arguments of :func:`ankle_estimator.core.factory.make_estimator` for this configuration."""
        return dict(name=self.estimator, backend=self.backend, input_case=self.input_case,
                    model_path=self.model_path or None, calibration=self.calibration or None,
                    body_mass_kg=self.body_mass_kg or None, **self.estimator_params)


def _check(p: Param, value):
    expected = type(p.default)
    if expected is float and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if not isinstance(value, expected):
        raise ConfigError(f"parameter '{p.name}': expected a {expected.__name__}, "
                          f'got {value!r} ({type(value).__name__})')
    if p.choices and value not in p.choices:
        raise ConfigError(f"parameter '{p.name}': {value!r} is not allowed; allowed: "
                          + ', '.join(p.choices))
    if expected is float and value != p.off:
        if not math.isfinite(value):
            raise ConfigError(f"parameter '{p.name}': must be finite, got {value!r}")
        if p.positive and not value > 0:
            raise ConfigError(f"parameter '{p.name}': must be > 0, got {value!r}")
        if p.minimum is not None and value < p.minimum:
            raise ConfigError(f"parameter '{p.name}': must be >= {p.minimum:g}{_or_off(p)}, "
                              f'got {value!r}')
        if p.maximum is not None and value > p.maximum:
            raise ConfigError(f"parameter '{p.name}': must be <= {p.maximum:g}{_or_off(p)}, "
                              f'got {value!r}')
    return value


def _or_off(p: Param) -> str:
    return '' if p.off is None else f' (or {p.off:g})'


def unknown_parameters(names) -> list:
    """Names that are neither node parameters, ``filter.*`` nor rclpy's own."""
    return sorted(n for n in names if n not in DEFAULTS and n not in ROS_PARAMETERS
                  and not n.startswith(ESTIMATOR_PREFIX) and not n.startswith('qos_overrides.'))


def load_node_config(values: Dict[str, Any]) -> NodeConfig:
    """Validate ``values`` (parameter name -> value; missing ones take their default)."""
    v = {p.name: _check(p, values.get(p.name, p.default)) for p in PARAMETERS}
    hold = tuple(s.strip() for s in v['hold_sensors'].split(',') if s.strip())
    bad = [s for s in hold if s not in SENSORS]
    if bad:
        raise ConfigError(f"parameter 'hold_sensors': unknown sensor(s) {', '.join(bad)}; "
                          f"allowed: {', '.join(SENSORS)}")
    sync = config_for_case(
        v['input_case'],
        timeouts={s: v[f'{s}_timeout_s'] for s in SENSORS},
        tolerance_s=v['sync_tolerance_s'], emg_tolerance_s=v['emg_tolerance_s'],
        hold=frozenset(hold), max_future_s=v['max_future_s'], time_jump_s=v['time_jump_s'],
        max_gap_s=v['max_gap_s'],
        frames={'imu': v['imu_frame_id'], 'grf': v['grf_frame_id']})
    estimator_params = {k[len(ESTIMATOR_PREFIX):]: val for k, val in values.items()
                        if k.startswith(ESTIMATOR_PREFIX)}
    clash = sorted(set(estimator_params) & set(FACTORY_ARGUMENTS))
    if clash:
        raise ConfigError(f"parameter '{ESTIMATOR_PREFIX}{clash[0]}': not an estimator parameter; "
                          f"set the node parameter '{FACTORY_ARGUMENTS[clash[0]]}' instead")
    return NodeConfig(
        estimator=v['estimator'], backend=v['backend'], input_case=v['input_case'], model_path=v['model_path'],
        calibration=v['calibration'], body_mass_kg=v['body_mass_kg'],
        imu_timeout_s=v['imu_timeout_s'], sync=sync, max_wait_s=v['max_wait_s'],
        publish_uncertainty=v['publish_uncertainty'], publish_markers=v['publish_markers'], marker_rate_hz=v['marker_rate_hz'],
        marker_frame_id=v['marker_frame_id'], body_height_m=v['body_height_m'],
        diagnostics_period_s=v['diagnostics_period_s'], executor=v['executor'],
        estimator_params=estimator_params,
        case_switch_s=v['case_switch_s'])


def parameter_table() -> str:
    """The parameters as a Markdown table (for --help and the README)."""
    rows = ['| parameter | default | meaning |', '|---|---|---|']
    for p in PARAMETERS:
        allowed = ' (' + ' \\| '.join(p.choices) + ')' if p.choices else _range(p)
        runtime = ' (settable at run time)' if p.name in RUNTIME_PARAMETERS else ''
        rows.append(f'| `{p.name}` | `{p.default!r}` | {p.help}{allowed}{runtime} |')
    rows.append(f'| `{ESTIMATOR_PREFIX}*` | – | passed to the estimator '
                '(e.g. `filter.alpha`, see FilterConfig) |')
    return '\n'.join(rows)


def _range(p: Param) -> str:
    """' (allowed: ...)' for a number with bounds, else ''."""
    if p.minimum is None and p.maximum is None and not p.positive:
        return ''
    lo = '(0' if p.positive and p.minimum is None else f'[{p.minimum:g}'
    hi = '' if p.maximum is None else f'{p.maximum:g}]'
    off = '' if p.off is None else f' or {p.off:g}'
    return f' (allowed: {lo}, {hi or "inf)"}{off})'
