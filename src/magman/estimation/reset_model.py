"""Periodically reset model (thesis §5.4.2, eq. 5.8).

Between camera frames the discretized model runs open loop, x(k) = Phi x(k-1) + Gamma u(k-1);
when a frame arrives the estimate is reset to the measured position and the velocity of a
prediction observer that runs in parallel (the thesis found the observer's velocity smoother
than differencing the measurements):

    x(k) = [x_m(k), vhat_x(k), y_m(k), vhat_y(k)]      at camera instants.
"""

from __future__ import annotations

from collections.abc import Sequence

from numpy.typing import ArrayLike

from .base import Estimator, as_force, valid_measurement
from .observer import THESIS_POLES, PredictionObserver


class ResetModelEstimator(Estimator):
    """Open-loop model between frames, reset at each frame (eq. 5.8).

    Parameters
    ----------
    platform : magman.config.Platform
        Masses and geometry.
    period : float, optional
        Control period T_s (s); default 1 / platform.rates.control.
    observer : PredictionObserver, optional
        The parallel observer that supplies the velocity at each reset; default a thesis
        observer with ``poles``, ``drag`` and ``rim_model`` as given here.
    poles : sequence of complex
        Poles of the default parallel observer.
    drag : float
        Viscous drag b (kg/s) of the open-loop model.
    rim_model : bool
        Include the surface's pull in the open-loop model (the thesis does not).
    ball_index : int
        Ball of the platform.
    """

    def __init__(
        self,
        platform,
        period: float | None = None,
        *,
        observer: PredictionObserver | None = None,
        poles: Sequence[complex] = THESIS_POLES,
        drag: float = 0.0,
        rim_model: bool = False,
        ball_index: int = 0,
    ):
        super().__init__(platform, period, drag=drag, bias=False, rim_model=rim_model, ball_index=ball_index)
        self.observer = observer or PredictionObserver(
            platform, self.period, poles, drag=drag, rim_model=rim_model, ball_index=ball_index
        )

    def reset(self, position=(0.0, 0.0), velocity=(0.0, 0.0), t: float = 0.0) -> None:
        super().reset(position, velocity, t)
        self.observer.reset(position, velocity, t)

    def correct(self, measured_position: ArrayLike, measurement_time: float | None = None) -> None:
        y = valid_measurement(measured_position)
        if y is None:
            return
        self.observer.correct(y, measurement_time)
        self._state[0] = y
        self._state[1] = self.observer.velocity

    def predict(self, force_applied: ArrayLike) -> None:
        force = as_force(force_applied)
        self._state = self._step(self._state, force)
        self.observer.predict(force)
        self.t += self.period
