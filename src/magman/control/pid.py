"""Discrete PID in parallel form with a filtered derivative, clamping anti-windup and output limits.

Continuous law (thesis eq. 5.9):

    u = (K_P + K_I / s + K_D N s / (s + N)) e        (K_D N / (1 + N / s) = K_D N s / (s + N))

Discretized at T with either

* ``"backward"`` (backward Euler, s = (1 - z^-1) / T, default): stable for any N T, the
  derivative filter never rings;
* ``"tustin"`` (s = (2 / T)(1 - z^-1)/(1 + z^-1)): closest in frequency, but the filter pole
  (2 - N T)/(2 + N T) goes negative (ringing) once N T > 2.

Per step (backward Euler):  I_k = I_{k-1} + K_I T e_k,
D_k = (D_{k-1} + K_D N (e_k - e_{k-1})) / (1 + N T);  u_k = sat(K_P e_k + I_k + D_k).
Both match ``control.c2d`` of the continuous PID (``method="backward_diff"`` / ``"tustin"``)
sample for sample while unsaturated (tests/control/test_pid.py).

Anti-windup by clamping (as Simulink's PID block): the integrator keeps its previous value in a
step where the unsaturated output exceeds the limit and the error would drive it further out.

``update(error, error_rate=...)``: when the error rate is known (e.g. reference velocity minus
the estimated velocity) the derivative term is K_D times that rate through the same first-order
filter N / (s + N), which avoids differentiating a held, quantized position.

The controller works elementwise on scalars or arrays (one PID per element, e.g. per axis).
"""

from __future__ import annotations

from typing import Literal

import control
import numpy as np
from numpy.typing import ArrayLike, NDArray

from magman.errors import MagmanError

Array = NDArray[np.float64]
Method = Literal["backward", "tustin"]


class PID:
    """Parallel PID with filtered derivative, clamping anti-windup and symmetric output limits.

    Parameters
    ----------
    kp, ki, kd : float
        Proportional, integral (1/s) and derivative (s) gains: output units per error unit.
    period : float
        Sample time T (s).
    derivative_filter : float
        N (1/s), the derivative filter's corner frequency (thesis: 30).
    output_limit : float or None
        |u| <= output_limit per element (thesis: 0.2 N); None for no limit.
    method : {"backward", "tustin"}
        Discretization of the integrator and the derivative filter.
    """

    def __init__(
        self,
        kp: float,
        ki: float,
        kd: float,
        period: float,
        derivative_filter: float = 30.0,
        output_limit: float | None = 0.2,
        method: Method = "backward",
    ):
        if period <= 0 or not np.isfinite(period):
            raise MagmanError(f"period = {period}: must be > 0")
        if derivative_filter <= 0:
            raise MagmanError(f"derivative_filter = {derivative_filter}: N must be > 0")
        if output_limit is not None and output_limit <= 0:
            raise MagmanError(f"output_limit = {output_limit}: must be > 0 or None")
        if method not in ("backward", "tustin"):
            raise MagmanError(f"method = {method!r}: use 'backward' or 'tustin'")
        self.kp, self.ki, self.kd = float(kp), float(ki), float(kd)
        self.period = float(period)
        self.derivative_filter = float(derivative_filter)
        self.output_limit = None if output_limit is None else float(output_limit)
        self.method = method
        nt = self.derivative_filter * self.period
        if method == "backward":
            # D_k = pole D_{k-1} + gain (x_k - x_{k-1})
            self._d_pole = 1.0 / (1.0 + nt)
            self._d_gain = self.kd * self.derivative_filter / (1.0 + nt)
        else:
            self._d_pole = (2.0 - nt) / (2.0 + nt)
            self._d_gain = 2.0 * self.kd * self.derivative_filter / (2.0 + nt)
        self.reset()

    def reset(self) -> None:
        """Zero the integrator and the derivative filter; the next update starts fresh."""
        self.integral: Array | float = 0.0
        self.derivative: Array | float = 0.0
        self._last_error: Array | None = None
        self._last_rate: Array | None = None
        self.saturated: Array | bool = False

    def transfer_function(self) -> control.TransferFunction:
        """The continuous PID K_P + K_I/s + K_D N s/(s + N) as a python-control transfer function."""
        s = control.tf("s")
        return self.kp + self.ki / s + self.kd * self.derivative_filter * s / (s + self.derivative_filter)

    def update(self, error: ArrayLike, error_rate: ArrayLike | None = None) -> Array | float:
        """One step: the (saturated) output for ``error`` (and optionally its known rate)."""
        e = np.asarray(error, dtype=float)
        if self._last_error is None:
            self._last_error = e
        # Integrator candidate (before the anti-windup decision).
        if self.method == "backward":
            increment = self.ki * self.period * e
        else:
            increment = self.ki * self.period * 0.5 * (e + self._last_error)
        integral = self.integral + increment
        # Filtered derivative.
        if error_rate is None:
            self.derivative = self._d_pole * self.derivative + self._d_gain * (e - self._last_error)
        else:
            # D = K_D N/(s + N) r: the same filter applied to the rate, discretized alike.
            r = np.asarray(error_rate, dtype=float)
            if self._last_rate is None:
                self._last_rate = r
                self.derivative = self.kd * r
            elif self.method == "backward":
                nt = self.derivative_filter * self.period
                self.derivative = (self.derivative + nt * self.kd * r) / (1.0 + nt)
            else:
                nt = self.derivative_filter * self.period
                self.derivative = self._d_pole * self.derivative + nt * self.kd * (r + self._last_rate) / (2.0 + nt)
            self._last_rate = r
        self._last_error = e
        raw = self.kp * e + integral + self.derivative
        if self.output_limit is None:
            self.integral = integral
            self.saturated = np.zeros(np.shape(raw), dtype=bool)
            return raw
        limit = self.output_limit
        saturated = np.abs(raw) > limit
        winding = saturated & (np.sign(raw) == np.sign(increment)) & (increment != 0)
        # Clamping: keep the old integrator where it would wind up further.
        self.integral = np.where(winding, self.integral, integral)
        self.saturated = saturated
        output = np.clip(self.kp * e + self.integral + self.derivative, -limit, limit)
        return output if np.ndim(output) else float(output)
