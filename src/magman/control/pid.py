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
import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from magman.errors import MagmanError
from magman.packing import PackedLayout

Array = NDArray[np.float64]
Method = Literal["backward", "tustin"]

#: What :func:`pid_step` reads: the gains, the period, the output limit (inf: none), N T, the
#: discretization (1 backward Euler, 0 Tustin) and the derivative filter's pole and gain.
PID_PARAMETERS = PackedLayout("PID parameters", kp=(), ki=(), kd=(), period=(), limit=(), nt=(), backward=(),
                              d_pole=(), d_gain=())
#: One element's state: 0 in ``ready`` means "start fresh at the next step" (a zeroed row is a reset
#: one), then the integrator, the filtered derivative, the last error and rate, and flags.
PID_STATE = PackedLayout("PID state", ready=(), integral=(), derivative=(), last_error=(), last_rate=(),
                         has_rate=(), saturated=())
_KP, _KI, _KD = map(PID_PARAMETERS.offset, ("kp", "ki", "kd"))
_PERIOD, _LIMIT, _NT = map(PID_PARAMETERS.offset, ("period", "limit", "nt"))
_BACKWARD = PID_PARAMETERS.offset("backward")
_D_POLE, _D_GAIN = PID_PARAMETERS.offset("d_pole"), PID_PARAMETERS.offset("d_gain")
_READY, _INTEGRAL, _DERIVATIVE = map(PID_STATE.offset, ("ready", "integral", "derivative"))
_LAST_ERROR, _LAST_RATE = PID_STATE.offset("last_error"), PID_STATE.offset("last_rate")
_HAS_RATE, _SATURATED = PID_STATE.offset("has_rate"), PID_STATE.offset("saturated")


@numba.njit(cache=True)
def pid_step(parameters, state, e, r, rated):
    """One step of one PID element: the output for error ``e`` (and its rate ``r`` when ``rated``).

    ``parameters`` is laid out by :data:`PID_PARAMETERS`, ``state`` by :data:`PID_STATE`; the state
    is updated in place, and a row that is not ready (all zeros) starts fresh from this step's error
    and rate. Compiled so that the tasks' compiled steps (:mod:`magman.control.oscillation_kernels`)
    and :class:`PID` share this one implementation.
    """
    kd = parameters[_KD]
    if state[_READY] == 0.0:
        state[_READY] = 1.0
        state[_INTEGRAL] = 0.0
        state[_DERIVATIVE] = r * kd if rated else 0.0
        state[_LAST_ERROR] = e
        state[_HAS_RATE] = 0.0
        state[_SATURATED] = 0.0
    kp, ki, period = parameters[_KP], parameters[_KI], parameters[_PERIOD]
    limit, nt = parameters[_LIMIT], parameters[_NT]
    backward = parameters[_BACKWARD] != 0.0
    last = state[_LAST_ERROR]
    increment = ki * period * e if backward else ki * period * 0.5 * (e + last)
    integral = state[_INTEGRAL] + increment
    derivative = state[_DERIVATIVE]
    if not rated:
        derivative = parameters[_D_POLE] * derivative + parameters[_D_GAIN] * (e - last)
    else:
        last_rate = state[_LAST_RATE] if state[_HAS_RATE] != 0.0 else r
        if backward:
            derivative = (derivative + nt * kd * r) / (1.0 + nt)
        else:
            derivative = parameters[_D_POLE] * derivative + nt * kd * (r + last_rate) / (2.0 + nt)
        state[_LAST_RATE] = r
        state[_HAS_RATE] = 1.0
    state[_DERIVATIVE] = derivative
    state[_LAST_ERROR] = e
    raw = kp * e + integral + derivative
    saturated = raw > limit or raw < -limit
    # Clamping: keep the old integrator where it would wind the output further out.
    if saturated and increment != 0.0 and (raw > 0) == (increment > 0):
        integral = state[_INTEGRAL]
    state[_INTEGRAL] = integral
    state[_SATURATED] = 1.0 if saturated else 0.0
    return min(max(kp * e + integral + derivative, -limit), limit)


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
        self.parameters, _ = PID_PARAMETERS.pack({
            "kp": self.kp, "ki": self.ki, "kd": self.kd, "period": self.period,
            "limit": np.inf if self.output_limit is None else self.output_limit, "nt": nt,
            "backward": 1.0 if method == "backward" else 0.0, "d_pole": self._d_pole, "d_gain": self._d_gain,
        })
        self._shape: tuple[int, ...] | None = None  # of the errors the state rows belong to
        self.state = np.zeros((0, PID_STATE.size))
        self._rows: list[Array] = []

    def reset(self) -> None:
        """Zero the integrator and the derivative filter; the next update starts fresh.

        The state rows are zeroed in place (a zero row is one that starts fresh), so a compiled
        step holding a row (:meth:`place_scalar`) keeps working after a reset.
        """
        self.state[:] = 0.0

    def place_scalar(self, parameters: Array, state: Array) -> None:
        """Keep the parameters and the scalar-error state in the given arrays from now on.

        ``parameters`` (``PID_PARAMETERS.size``,) and ``state`` (``PID_STATE.size``,) are typically
        views of a compiled task step's arena, whose kernel calls :func:`pid_step` on them: the
        parameters are copied there, the state starts fresh, and this object's methods and
        properties (:meth:`reset`, :meth:`update_scalar`, :attr:`integral`, ...) then work on the
        same memory as the kernel. Errors of another shape start rows of their own again.
        """
        parameters[:] = self.parameters
        state[:] = 0.0
        self.parameters = parameters
        self._shape = ()
        self.state = state[np.newaxis, :]  # a view: reset() zeroes the kernel's row
        self._rows = [state]

    def _scalar_row(self) -> Array:
        if self._shape != ():
            self._start(())
        return self._rows[0]

    def _start(self, shape: tuple[int, ...]) -> None:
        """Fresh state rows for errors of ``shape`` (one row per element, filled by the first step)."""
        self._shape = shape
        self.state = np.zeros((int(np.prod(shape, dtype=int)), PID_STATE.size))
        self._rows = list(self.state)

    def _view(self, column: int, dtype=float):
        if self._shape is None:
            return 0.0 if dtype is float else False
        array = self.state[:, column].astype(dtype).reshape(self._shape)
        return array if self._shape else array.item()

    @property
    def integral(self):
        """Integrator state (output units), shaped like the error."""
        return self._view(_INTEGRAL)

    @property
    def derivative(self):
        """Filtered derivative term (output units), shaped like the error."""
        return self._view(_DERIVATIVE)

    @property
    def saturated(self):
        """Whether the last output was clipped, shaped like the error."""
        return self._view(_SATURATED, bool)

    def transfer_function(self) -> control.TransferFunction:
        """The continuous PID K_P + K_I/s + K_D N s/(s + N) as a python-control transfer function."""
        s = control.tf("s")
        return self.kp + self.ki / s + self.kd * self.derivative_filter * s / (s + self.derivative_filter)

    def update(self, error: ArrayLike, error_rate: ArrayLike | None = None) -> Array | float:
        """One step: the (saturated) output for ``error`` (and optionally its known rate).

        Scalars give a float, arrays an array of the same shape (one PID per element).
        """
        e_array = np.asarray(error, dtype=float)
        shape = e_array.shape
        errors = e_array.ravel().tolist()
        rated = error_rate is not None
        if rated:
            rates = np.broadcast_to(np.asarray(error_rate, dtype=float), shape).ravel().tolist()
        else:
            rates = [0.0] * len(errors)
        if self._shape != shape:
            self._start(shape)
        parameters, rows = self.parameters, self._rows
        outputs = [pid_step(parameters, rows[i], e, rates[i], rated) for i, e in enumerate(errors)]
        if not shape:
            return outputs[0]
        return np.array(outputs).reshape(shape)

    def update_scalar(self, error: float, rate: float | None = None) -> float:
        """:meth:`update` for one float error (and its known rate), returning a float (no array made).

        Same state as ``update`` with a scalar error: the two calls may be mixed.
        """
        row = self._scalar_row()
        if rate is None:
            return pid_step(self.parameters, row, error, 0.0, False)
        return pid_step(self.parameters, row, error, rate, True)

    def update_pair(self, error_x: float, error_y: float, rate_x: float | None = None,
                    rate_y: float | None = None) -> tuple[float, float]:
        """:meth:`update` for a two-axis error given as floats, returning floats (no array made).

        Same state as ``update`` with a (2,) error: the two calls may be mixed.
        """
        if self._shape != (2,):
            self._start((2,))
        parameters, rows = self.parameters, self._rows
        if rate_x is None:
            return (pid_step(parameters, rows[0], error_x, 0.0, False),
                    pid_step(parameters, rows[1], error_y, 0.0, False))
        return (pid_step(parameters, rows[0], error_x, rate_x, True),
                pid_step(parameters, rows[1], error_y, rate_y, True))
