"""The estimator of a :class:`~ankle_estimator.nodes.params.NodeConfig`, as hybrid_node and
replay build it: :func:`~ankle_estimator.core.factory.make_estimator` for a pinned input case,
an :class:`~ankle_estimator.core.auto_case.AutoCaseEstimator` for ``input_case: auto``."""
import dataclasses
from typing import Callable, Iterable, Optional

from ankle_estimator.contract import CASE_SENSORS
from ankle_estimator.core.auto_case import AUTO, AutoCaseEstimator
from ankle_estimator.core.factory import make_estimator
from ankle_estimator.nodes.params import NodeConfig


def pin_model_case(config: NodeConfig) -> NodeConfig:
    """``config`` with ``input_case: auto`` and a ``model_path`` pinned to the model's input case
    (a model is made for one case); unchanged otherwise. A bad model file raises ValueError."""
    if config.input_case != AUTO or not config.model_path:
        return config
    from ankle_estimator.core.lstm.io import load_model
    try:
        case = load_model(config.model_path).case
    except OSError as err:
        raise ValueError(f'{config.model_path}: cannot read the model ({err})') from None
    return dataclasses.replace(config, input_case=case,
                               sync=dataclasses.replace(config.sync, enabled=CASE_SENSORS[case]))


def node_estimator(config: NodeConfig, calibration=None, sensors: Optional[Iterable[str]] = None,
                   on_switch: Optional[Callable[[str], None]] = None):
    """The estimator of ``config`` (``calibration``: a Calibration object instead of the
    configured file). ``input_case: auto``: ``sensors`` present from the start (replay: the
    bag's; None: those of the first second), ``on_switch`` gets one line per case switch."""
    kwargs = config.estimator_kwargs()
    if calibration is not None:
        kwargs['calibration'] = calibration
    if config.input_case != AUTO:
        return make_estimator(**kwargs)

    def make(case: str, body_mass_kg: Optional[float]):
        return make_estimator(**dict(kwargs, input_case=case,
                                     body_mass_kg=kwargs['body_mass_kg'] or body_mass_kg))
    return AutoCaseEstimator(make, config.sync.timeouts, config.case_switch_s, sensors, on_switch)
