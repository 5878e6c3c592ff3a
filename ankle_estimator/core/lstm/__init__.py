"""The LSTM estimator (torch for training, numpy for streaming inference; no rclpy).

Importing this package does not import torch: the torch model is in :mod:`.model`."""
from .features import CASE_GROUPS, CASES, FeatureMap, feature_names
from .infer import LSTMEstimator, LSTMPredictor, NumpyLSTM
from .io import LSTMModel, ModelError, default_model_path, load_model, save_model
from .spec import OUTPUTS

__all__ = ['CASES', 'CASE_GROUPS', 'FeatureMap', 'feature_names', 'LSTMEstimator', 'LSTMPredictor',
           'NumpyLSTM', 'LSTMModel', 'ModelError', 'default_model_path', 'load_model', 'save_model',
           'OUTPUTS']
