"""Estimation: state of one ball from late, slow camera frames and the applied forces.

``PredictionObserver`` (thesis eq. 5.5), ``ResetModelEstimator`` (thesis eq. 5.8) and
``DelayCompensatedEstimator`` (fuses each frame at its exposure time, then predicts to now, with
an optional constant-disturbance state) share ``reset / predict / correct`` and ``position /
velocity``. ``AxisModel`` and ``SurfaceModel`` are the controller-side models of the ball.
"""

from .base import Estimator
from .delay import DelayCompensatedEstimator, LatencyAdaptiveEstimator, kalman_gain
from .model import GRAVITY, AxisModel, SurfaceModel
from .observer import THESIS_GAIN_PITCH, THESIS_POLES, PredictionObserver, observer_gain
from .reset_model import ResetModelEstimator

__all__ = [
    "GRAVITY",
    "THESIS_GAIN_PITCH",
    "THESIS_POLES",
    "AxisModel",
    "DelayCompensatedEstimator",
    "Estimator",
    "LatencyAdaptiveEstimator",
    "PredictionObserver",
    "ResetModelEstimator",
    "SurfaceModel",
    "kalman_gain",
    "observer_gain",
]
