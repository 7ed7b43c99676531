"""Position regulation of one ball: a PID per axis on the estimated state plus gravity feed-forward.

    F = PID(p_ref - p, -v) + m g grad f(p)

The PID acts on the position error with the derivative taken from the estimated velocity
(see :class:`magman.control.pid.PID`). On the rim gravity pulls the ball down the slope with
m g sin(alpha) along the meridian; the horizontal force m g tan(alpha) (= m g grad f) cancels
it, so the PID only sees the residual. The total is limited in norm to ``force_limit``.

Task controllers share one call: ``update(t, position (2,), velocity (2,)) -> force (2,) N`` and
``reset()``; they know nothing of the scheduler.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from magman.errors import MagmanError
from magman.estimation.base import control_period
from magman.estimation.model import SurfaceModel

from .gains import PIDGains

Array = NDArray[np.float64]


def limit_norm(force: ArrayLike, limit: float | None) -> Array:
    """Scale ``force`` (..., 2) down to |force| <= limit, keeping its direction (None: no limit)."""
    force = np.asarray(force, dtype=float)
    if limit is None:
        return force
    norm = np.linalg.norm(force, axis=-1, keepdims=True)
    return force * np.minimum(1.0, limit / np.maximum(norm, 1e-300))


def as_vector(value: ArrayLike, name: str) -> Array:
    vector = np.asarray(value, dtype=float).reshape(-1)
    if vector.shape != (2,) or not np.all(np.isfinite(vector)):
        raise MagmanError(f"{name} = {value}: expected two finite numbers")
    return vector


class PositionRegulator:
    """Hold one ball at ``target`` (2,) m.

    Parameters
    ----------
    platform : magman.config.Platform
        Ball mass and surface (gravity feed-forward), control rate.
    target : array_like (2,)
        Wanted centre position (m); may be changed later through :attr:`target`.
    gains : PIDGains, optional
        Per-axis gains in SI; default the thesis's Tab. 5.1 (scaled by the ball mass).
    period : float, optional
        Control period (s); default 1 / platform.rates.control.
    gravity_feedforward : bool
        Add m g grad f(p), which cancels the slope force on the rim.
    force_limit : float, optional
        Limit of |F| after the feed-forward (N); default None (the allocator saturates).
    ball_index : int
        Ball of the platform.
    """

    def __init__(
        self,
        platform,
        target: ArrayLike = (0.0, 0.0),
        *,
        gains: PIDGains | None = None,
        period: float | None = None,
        gravity_feedforward: bool = True,
        force_limit: float | None = None,
        ball_index: int = 0,
    ):
        self.period = control_period(platform, period)
        self.gains = gains or PIDGains.thesis(platform, ball_index)
        self.pid = self.gains.make(self.period)
        self.surface = SurfaceModel.from_platform(platform, ball_index)
        self.gravity_feedforward = bool(gravity_feedforward)
        self.force_limit = force_limit
        self.target = as_vector(target, "target")

    def reset(self) -> None:
        self.pid.reset()

    def update(self, t: float, position: ArrayLike, velocity: ArrayLike) -> Array:
        return self.update_into(t, position, velocity, np.empty(2))

    def update_into(self, t: float, position: ArrayLike, velocity: ArrayLike, out: Array) -> Array:
        """:meth:`update` written into ``out`` (2,) in plain floats (no array made); returns ``out``."""
        px, py = float(position[0]), float(position[1])
        fx, fy = self.pid.update_pair(float(self.target[0]) - px, float(self.target[1]) - py,
                                      -float(velocity[0]), -float(velocity[1]))
        if self.gravity_feedforward:
            gravity_x, gravity_y = self.surface.gravity_force_floats(px, py)
            fx, fy = fx + gravity_x, fy + gravity_y
        limit = self.force_limit
        if limit is not None:
            norm = math.hypot(fx, fy)
            scale = min(1.0, limit / max(norm, 1e-300))
            fx, fy = fx * scale, fy * scale
        out[0], out[1] = fx, fy
        return out
