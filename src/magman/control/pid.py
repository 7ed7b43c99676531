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
        self._shape: tuple[int, ...] | None = None
        self._integral: list[float] = []
        self._derivative: list[float] = []
        self._last_error: list[float] = []
        self._last_rate: list[float] | None = None
        self._saturated: list[bool] = []

    def _view(self, values: list, dtype=float):
        if self._shape is None:
            return 0.0 if dtype is float else False
        array = np.array(values, dtype=dtype).reshape(self._shape)
        return array if self._shape else array.item()

    @property
    def integral(self):
        """Integrator state (output units), shaped like the error."""
        return self._view(self._integral)

    @property
    def derivative(self):
        """Filtered derivative term (output units), shaped like the error."""
        return self._view(self._derivative)

    @property
    def saturated(self):
        """Whether the last output was clipped, shaped like the error."""
        return self._view(self._saturated, bool)

    def transfer_function(self) -> control.TransferFunction:
        """The continuous PID K_P + K_I/s + K_D N s/(s + N) as a python-control transfer function."""
        s = control.tf("s")
        return self.kp + self.ki / s + self.kd * self.derivative_filter * s / (s + self.derivative_filter)

    def update(self, error: ArrayLike, error_rate: ArrayLike | None = None) -> Array | float:
        """One step: the (saturated) output for ``error`` (and optionally its known rate).

        Scalars give a float, arrays an array of the same shape (one PID per element). Plain
        float arithmetic per element: for one or two axes it is several times faster than numpy.
        """
        e_array = np.asarray(error, dtype=float)
        shape = e_array.shape
        errors = e_array.ravel().tolist()
        if error_rate is None:
            rates = None
        else:
            rate_array = np.asarray(error_rate, dtype=float)
            if rate_array.shape != shape:
                rate_array = np.broadcast_to(rate_array, shape)
            rates = rate_array.ravel().tolist()
        if self._shape != shape:
            self._shape = shape
            self._integral = [0.0] * len(errors)
            self._derivative = [kd_r * self.kd for kd_r in rates] if rates is not None else [0.0] * len(errors)
            self._last_error = list(errors)
            self._last_rate = None if rates is None else list(rates)
            self._saturated = [False] * len(errors)
        outputs = [self._element(i, e, None if rates is None else rates[i]) for i, e in enumerate(errors)]
        if rates is not None:
            self._last_rate = rates
        if not shape:
            return outputs[0]
        return np.array(outputs).reshape(shape)

    def update_scalar(self, error: float, rate: float | None = None) -> float:
        """:meth:`update` for one float error (and its known rate), returning a float (no array made).

        Same state as ``update`` with a scalar error: the two calls may be mixed.
        """
        rated = rate is not None
        if self._shape != ():
            self._shape = ()
            self._integral = [0.0]
            self._derivative = [rate * self.kd] if rated else [0.0]
            self._last_error = [error]
            self._last_rate = [rate] if rated else None
            self._saturated = [False]
        output = self._element(0, error, rate)
        if rated:
            if self._last_rate is None:
                self._last_rate = [rate]
            else:
                self._last_rate[0] = rate
        return output

    def update_pair(self, error_x: float, error_y: float, rate_x: float | None = None,
                    rate_y: float | None = None) -> tuple[float, float]:
        """:meth:`update` for a two-axis error given as floats, returning floats (no array made).

        Same state as ``update`` with a (2,) error: the two calls may be mixed.
        """
        rated = rate_x is not None
        if self._shape != (2,):
            self._shape = (2,)
            self._integral = [0.0, 0.0]
            self._derivative = [rate_x * self.kd, rate_y * self.kd] if rated else [0.0, 0.0]
            self._last_error = [error_x, error_y]
            self._last_rate = [rate_x, rate_y] if rated else None
            self._saturated = [False, False]
        fx = self._element(0, error_x, rate_x)
        fy = self._element(1, error_y, rate_y)
        if rated:
            last = self._last_rate
            if last is None:
                self._last_rate = [rate_x, rate_y]
            else:
                last[0], last[1] = rate_x, rate_y
        return fx, fy

    def _element(self, i: int, e: float, r: float | None) -> float:
        """Element i of one step (error e, known rate r or None); updates the element's state."""
        kp, ki, period = self.kp, self.ki, self.period
        limit = self.output_limit
        nt = self.derivative_filter * period
        backward = self.method == "backward"
        last = self._last_error[i]
        increment = ki * period * e if backward else ki * period * 0.5 * (e + last)
        integral = self._integral[i] + increment
        derivative = self._derivative[i]
        if r is None:
            derivative = self._d_pole * derivative + self._d_gain * (e - last)
        else:
            last_rate = r if self._last_rate is None else self._last_rate[i]
            if backward:
                derivative = (derivative + nt * self.kd * r) / (1.0 + nt)
            else:
                derivative = self._d_pole * derivative + nt * self.kd * (r + last_rate) / (2.0 + nt)
        self._derivative[i] = derivative
        self._last_error[i] = e
        raw = kp * e + integral + derivative
        if limit is None:
            self._integral[i] = integral
            self._saturated[i] = False
            return raw
        saturated = raw > limit or raw < -limit
        # Clamping: keep the old integrator where it would wind the output further out.
        if saturated and increment != 0.0 and (raw > 0) == (increment > 0):
            integral = self._integral[i]
        self._integral[i] = integral
        self._saturated[i] = saturated
        return min(max(kp * e + integral + derivative, -limit), limit)
