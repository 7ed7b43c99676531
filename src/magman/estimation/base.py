"""What every one-ball estimator offers the loop.

An estimator runs at the control period T_s. Each control step the loop calls

    est.correct(measured_position, measurement_time)   # only when a new camera frame arrived
    position, velocity = est.position, est.velocity      # -> controller, allocator
    est.predict(force_applied)                           # the force held over the coming step

``predict`` advances the estimate by one period from ``est.t`` to ``est.t + T_s``, the
applied force (2,) N held constant (zero-order hold). ``correct`` takes a measured centre (2,) m
and the time the measurement describes (the middle of the exposure, s); rows of NaN (ball not
found, frame dropped) are ignored. All arrays are plain numpy, SI; estimators know nothing of the
scheduler. Estimates are per axis with the same model on x and y, kept as an (n, 2) array:
rows [position, velocity(, bias acceleration)], columns [x, y].
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod

import numpy as np
from numpy.typing import ArrayLike, NDArray

from magman.errors import MagmanError

from .model import AxisModel, SurfaceModel

Array = NDArray[np.float64]


def control_period(platform, period: float | None) -> float:
    """The estimator/controller period: ``period`` or 1 / platform.rates.control."""
    value = 1.0 / platform.rates.control if period is None else float(period)
    if not np.isfinite(value) or value <= 0:
        raise MagmanError(f"period = {period}: must be a positive number of seconds")
    return value


def valid_measurement(measured_position: ArrayLike) -> Array | None:
    """The measurement as a float (2,) array, or None if it holds NaN/inf (ignored)."""
    y = np.asarray(measured_position, dtype=float).reshape(-1)
    if y.shape != (2,):
        raise MagmanError(f"measured position of shape {np.shape(measured_position)}: expected (2,)")
    if not np.all(np.isfinite(y)):
        return None
    return y


class Estimator(ABC):
    """Common state handling of the one-ball estimators.

    Parameters
    ----------
    platform : magman.config.Platform
        Masses and geometry (ball ``ball_index``).
    period : float, optional
        Control period T_s (s); default 1 / platform.rates.control.
    drag : float
        Viscous drag b (kg/s) in the internal model.
    bias : bool
        Estimate a constant bias acceleration per axis (only estimators that fuse it use it).
    rim_model : bool
        Add the surface's pull (gravity and curvature on the rim, :class:`SurfaceModel`) to the
        flat double integrator, evaluated at the estimate and held over each step.
    ball_index : int
        Which ball of the platform the estimator describes.
    """

    def __init__(self, platform, period=None, *, drag=0.0, bias=False, rim_model=False, ball_index=0):
        ball = platform.balls[ball_index]
        self.platform = platform
        self.period = control_period(platform, period)
        self.model = AxisModel(inertance=(1.0 + ball.inertia_factor) * ball.mass, drag=float(drag), bias=bool(bias))
        self.surface = SurfaceModel.from_platform(platform, ball_index) if rim_model else None
        self.phi, self.gamma = self.model.matrices(self.period)
        self._state = np.zeros((self.model.size, 2))
        self.t = 0.0

    # -- state -------------------------------------------------------------------------------------

    def reset(self, position: ArrayLike = (0.0, 0.0), velocity: ArrayLike = (0.0, 0.0), t: float = 0.0) -> None:
        """Start from a known position (2,) m and velocity (2,) m/s at time ``t`` (bias zero)."""
        self._state = np.zeros((self.model.size, 2))
        self._state[0] = np.asarray(position, dtype=float)
        self._state[1] = np.asarray(velocity, dtype=float)
        self.t = float(t)

    @property
    def state(self) -> Array:
        """Copy of the (n, 2) estimate: rows position, velocity(, bias), columns x, y."""
        return self._state.copy()

    @property
    def position(self) -> Array:
        """Estimated centre now (2,) m."""
        return self._state[0].copy()

    @property
    def velocity(self) -> Array:
        """Estimated velocity now (2,) m/s."""
        return self._state[1].copy()

    def write_estimate(self, position: Array, velocity: Array) -> None:
        """Copy the estimate into ``position`` (2,) and ``velocity`` (2,) (no allocation)."""
        position[:] = self._state[0]
        velocity[:] = self._state[1]

    @property
    def bias_force(self) -> Array:
        """Estimated constant disturbance force (2,) N (zero without a bias state)."""
        if not self.model.bias:
            return np.zeros(2)
        return self._state[2] * self.model.inertance

    # -- model step ---------------------------------------------------------------------------------

    def _input(self, state: Array, force: Array) -> Array:
        """Acceleration input (2,) held over a step: F / M plus the rim correction if modelled."""
        u = force / self.model.inertance
        surface = self.surface
        # The rim correction is exactly zero on the flat: skip it there (the hot path).
        if surface is not None and math.hypot(state[0, 0], state[0, 1]) > surface.flat_radius:
            u = u + surface.rim_acceleration(state[0], state[1], force)
        return u

    def _step(self, state: Array, force: Array, phi: Array | None = None, gamma: Array | None = None) -> Array:
        """Open-loop model over one period (or the given Phi, Gamma): Phi x + Gamma u."""
        phi = self.phi if phi is None else phi
        gamma = self.gamma if gamma is None else gamma
        return phi @ state + gamma[:, None] * self._input(state, force)

    @abstractmethod
    def predict(self, force_applied: ArrayLike) -> None:
        """Advance the estimate by one period with ``force_applied`` (2,) N held."""

    @abstractmethod
    def correct(self, measured_position: ArrayLike, measurement_time: float | None = None) -> None:
        """Fuse a camera measurement (2,) m describing the ball at ``measurement_time`` (s)."""


def as_force(force_applied: ArrayLike) -> Array:
    """The applied force as (2,) float; NaN/inf (a failed allocation) counts as no force."""
    force = np.array(force_applied, dtype=float)  # a copy: the history must not alias the caller's array
    if force.shape != (2,):
        force = force.reshape(-1)
        if force.shape != (2,):
            raise MagmanError(f"force of shape {np.shape(force_applied)}: expected (2,)")
    x, y = float(force[0]), float(force[1])
    if math.isfinite(x) and math.isfinite(y):
        return force
    return np.array([x if math.isfinite(x) else 0.0, y if math.isfinite(y) else 0.0])
