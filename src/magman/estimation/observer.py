"""The thesis's prediction observer (thesis §5.4.1, eqs. 5.4-5.7), one per axis.

    xhat(k+1) = Phi xhat(k) + Gamma tau(k) / M + L (y(k) - C xhat(k))          (eq. 5.5)

Phi, Gamma: zero-order-hold discretization of the double integrator at T_s (eq. 5.4; the
transcription's -T_s in the y block is a typo, it is +T_s). y(k) is the newest camera
measurement, held between frames (the observer injects it at every control step, as in the
thesis). The error dynamics are Phi - L C (eq. 5.6); L places their eigenvalues.

Units of the gain. The thesis measures y in coil pitches, C = [1/d_c, 0], so its L has units
m/pitch; here everything is SI (C = [1, 0]) and ``gain`` is L_SI = L_thesis / d_c.
``gain_pitch`` gives the thesis's numbers back. Placing 0.9 +- 0.05i at 270 Hz gives
L_thesis = [0.005, 0.0844]: the first entry is the thesis's 0.005 exactly; the thesis prints
0.07 for the second, which is not what its stated poles give for any drag-free model
(with L = [0.005, 0.07] the poles are 0.9 +- 0.019i); see docs/estimation_control.md.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import control
import numpy as np
from numpy.typing import ArrayLike, NDArray

from magman.errors import MagmanError

from .base import Estimator, as_force, valid_measurement
from .model import AxisModel

Array = NDArray[np.float64]

#: Observer poles of the thesis (eq. 5.7), at 270 Hz.
THESIS_POLES = (0.9 + 0.05j, 0.9 - 0.05j)
#: The thesis's printed gain per axis, y in coil pitches (eq. 5.7).
THESIS_GAIN_PITCH = (0.005, 0.07)


def observer_gain(
    model: AxisModel,
    period: float,
    poles: Sequence[complex],
    *,
    form: Literal["prediction", "current"] = "prediction",
    method: Literal["place", "acker"] = "place",
) -> Array:
    """Output-injection gain L (n,) of a per-axis observer, by pole placement with python-control.

    ``form="prediction"``: xhat(k+1) = Phi xhat + Gamma u + L (y - C xhat), error matrix Phi - L C.
    ``form="current"``: xhat+ = xbar + L (y - C xbar) at the measurement, xbar(k+1) = Phi xhat+ +
    Gamma u; error matrix Phi - L C Phi (so the poles hold between successive measurements).

    Parameters
    ----------
    model : AxisModel
        Per-axis model (position is the output, SI).
    period : float
        Sample time of the model used for the design (s).
    poles : sequence of complex
        Wanted eigenvalues of the error matrix (z-plane), n of them, conjugate pairs.
    form, method : str
        Observer form, and ``control.place`` or ``control.acker``.
    """
    phi, _ = model.matrices(period)
    c = model.output
    poles = np.asarray(poles, dtype=complex)
    if poles.shape != (model.size,):
        raise MagmanError(f"poles = {poles.tolist()}: need {model.size} for a {model.size}-state axis model")
    if np.any(np.abs(poles) >= 1.0):
        raise MagmanError(f"poles = {poles.tolist()}: observer poles must lie inside the unit circle")
    sensed = c if form == "prediction" else c @ phi
    place = control.place if method == "place" else control.acker
    gain = np.asarray(place(phi.T, sensed.T, poles), dtype=float).reshape(-1)
    return gain


class PredictionObserver(Estimator):
    """Thesis prediction observer (eq. 5.5), both axes, SI.

    Parameters
    ----------
    platform : magman.config.Platform
        Ball mass and inertia factor (inertance M = (1 + k) m), geometry for ``rim_model``.
    period : float, optional
        Control period T_s (s); default 1 / platform.rates.control (1/270 s).
    poles : sequence of complex
        Error-dynamics eigenvalues (z-plane at T_s); default the thesis's 0.9 +- 0.05i.
    gain : array_like (2,), optional
        Use this SI gain L instead of placing poles (``THESIS_GAIN_PITCH`` / d_c is the thesis's).
    drag : float
        Viscous drag b (kg/s) assumed by the model (thesis: 0).
    rim_model : bool
        Include the surface's pull on the rim (thesis: no).
    method : str
        ``"place"`` or ``"acker"`` for the pole placement.
    ball_index : int
        Ball of the platform.

    Notes
    -----
    The correction uses the held measurement at every step; the measurement time is recorded but
    not used (the thesis ignores the camera delay). Before the first measurement the observer runs
    open loop.
    """

    def __init__(
        self,
        platform,
        period: float | None = None,
        poles: Sequence[complex] = THESIS_POLES,
        *,
        gain: ArrayLike | None = None,
        drag: float = 0.0,
        rim_model: bool = False,
        method: Literal["place", "acker"] = "place",
        ball_index: int = 0,
    ):
        super().__init__(platform, period, drag=drag, bias=False, rim_model=rim_model, ball_index=ball_index)
        if gain is None:
            self.gain = observer_gain(self.model, self.period, poles, method=method)
        else:
            self.gain = np.asarray(gain, dtype=float).reshape(-1)
            if self.gain.shape != (2,):
                raise MagmanError(f"gain = {gain}: expected two entries [L_position, L_velocity]")
        self.pitch = platform.coils.pitch
        self._held: Array | None = None
        self.measurement_time: float | None = None

    @property
    def gain_pitch(self) -> Array:
        """The gain in the thesis's units (y in coil pitches): L_SI * d_c."""
        return self.gain * self.pitch

    @property
    def error_matrix(self) -> Array:
        """Phi - L C (n, n), the estimation-error dynamics per axis (eq. 5.6)."""
        return self.phi - np.outer(self.gain, self.model.output[0])

    def reset(self, position=(0.0, 0.0), velocity=(0.0, 0.0), t: float = 0.0) -> None:
        super().reset(position, velocity, t)
        self._held = None
        self.measurement_time = None

    def correct(self, measured_position: ArrayLike, measurement_time: float | None = None) -> None:
        """Hold the new measurement; it is injected at every following :meth:`predict`."""
        y = valid_measurement(measured_position)
        if y is None:
            return
        self._held = y
        self.measurement_time = None if measurement_time is None else float(measurement_time)

    def predict(self, force_applied: ArrayLike) -> None:
        force = as_force(force_applied)
        innovation = None if self._held is None else self._held - self._state[0]
        state = self._step(self._state, force)
        if innovation is not None:
            state += self.gain[:, None] * innovation
        self._state = state
        self.t += self.period
