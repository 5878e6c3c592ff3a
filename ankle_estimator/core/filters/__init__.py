"""Model-based estimators of the ankle state (numpy, no rclpy): KF, EKF and UKF.

``make_estimator('kf' | 'ekf' | 'ukf', config)`` gives an object implementing
:class:`ankle_estimator.interface.Estimator`; :class:`FilterConfig` holds every parameter;
:mod:`.ukf` has the UKF cores (FastUKF, FilterpyUKF) that the hybrid LSTM-UKF builds on.
"""
from .estimators import (ESTIMATORS, ExtendedKalmanFilterEstimator, FilterEstimator,
                         KalmanFilterEstimator, UnscentedKalmanFilterEstimator, make_estimator,
                         measurements_from_trial, run_estimator)
from .model import MEASUREMENTS, N_STATE, STATE_NAMES, FilterConfig, MeasurementFunction, ProcessModel
from .ukf import FastUKF, FilterpyUKF, NumericalFailure

__all__ = ['ESTIMATORS', 'ExtendedKalmanFilterEstimator', 'FilterEstimator',
           'KalmanFilterEstimator', 'UnscentedKalmanFilterEstimator', 'make_estimator',
           'measurements_from_trial', 'run_estimator', 'MEASUREMENTS', 'N_STATE', 'STATE_NAMES',
           'FilterConfig', 'MeasurementFunction', 'ProcessModel', 'FastUKF', 'FilterpyUKF',
           'NumericalFailure']
