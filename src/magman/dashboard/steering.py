"""What the page can ask of the running task: a target, a drawn path, an oscillation, other gains.

Each request builds the controller it needs with the control layer's own classes
(:class:`~magman.control.regulation.PositionRegulator`,
:class:`~magman.control.trajectory.TrajectoryTracker` along a :class:`DrawnPath`,
:class:`~magman.control.oscillation.NaturalOscillation`) and hands it to the loop's controller block
between two ticks (the tap runs it in the loop thread). A request that cannot be met (a path the coils
cannot drive, an amplitude that does not reach the rim) raises :class:`~magman.errors.MagmanError`
with one line, which the page shows; the running controller is kept.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.ndimage import gaussian_filter1d

from magman.control.trajectory import Path
from magman.errors import MagmanError

#: Spacing (m) the drawn polyline is resampled at, and the smoothing width along it.
PATH_STEP = 0.001
PATH_SMOOTHING = 0.004
#: Default speed (m/s) along a drawn path.
PATH_SPEED = 0.05


@dataclass(frozen=True)
class DrawnPath(Path):
    """A path through points drawn on the page: smoothed, at rest at both ends, peak ``speed`` between.

    The polyline is resampled every 1 mm and smoothed (Gaussian, 4 mm) so that it has a curvature the
    feed-forward can follow; the arc length s(t) follows a quintic smoothstep from rest to rest over
    T = 1.875 L / speed (its peak slope is 1.875), so velocity and acceleration are continuous.
    """

    spline: Any
    length: float
    duration: float

    @classmethod
    def through(cls, points: Any, speed: float = PATH_SPEED) -> DrawnPath:
        points = np.asarray(points, dtype=float).reshape(-1, 2)
        if not np.isfinite(points).all():
            raise MagmanError("path: points must be finite numbers")
        if not speed > 0:
            raise MagmanError(f"path speed = {speed}: must be > 0 m/s")
        steps = np.linalg.norm(np.diff(points, axis=0), axis=1)
        arc = np.concatenate([[0.0], np.cumsum(steps)])
        if len(points) < 2 or arc[-1] < 0.005:
            raise MagmanError(f"path: drawn path is {arc[-1] * 1e3:.1f} mm long: draw at least 5 mm")
        keep = np.concatenate([[True], steps > 1e-9])
        points, arc = points[keep], arc[keep]
        samples = np.linspace(0.0, arc[-1], max(4, int(arc[-1] / PATH_STEP) + 1))
        resampled = np.column_stack([np.interp(samples, arc, points[:, i]) for i in range(2)])
        sigma = PATH_SMOOTHING / (samples[1] - samples[0])
        smooth = gaussian_filter1d(resampled, sigma, axis=0, mode="nearest")
        smooth[0], smooth[-1] = resampled[0], resampled[-1]
        steps = np.linalg.norm(np.diff(smooth, axis=0), axis=1)
        arc = np.concatenate([[0.0], np.cumsum(steps)])
        keep = np.concatenate([[True], steps > 1e-12])
        spline = CubicSpline(arc[keep], smooth[keep], axis=0)
        length = float(arc[keep][-1])
        return cls(spline, length, 1.875 * length / float(speed))

    @property
    def horizon(self) -> float:
        return self.duration

    def sample(self, t):
        t = np.asarray(t, dtype=float)
        x = np.clip(t / self.duration, 0.0, 1.0)
        moving = (t > 0) & (t < self.duration)
        s = self.length * x**3 * (10 - 15 * x + 6 * x * x)
        ds = np.where(moving, self.length * 30 * x * x * (1 - x) ** 2 / self.duration, 0.0)
        dds = np.where(moving, self.length * 60 * x * (1 - x) * (1 - 2 * x) / self.duration**2, 0.0)
        p = self.spline(s)
        tangent = self.spline(s, 1)
        curvature = self.spline(s, 2)
        v = tangent * ds[..., None]
        a = curvature * (ds**2)[..., None] + tangent * dds[..., None]
        return p, v, a

    def outline(self, samples: int = 120) -> np.ndarray:
        """(samples, 2) points along the path, for drawing."""
        return self.spline(np.linspace(0.0, self.length, samples))


def oscillation_speed(platform: Any, amplitude: float) -> float:
    """Flat speed (m/s) whose natural oscillation turns at radius ``amplitude`` (m) on the rim.

    Rolling without slip, energy is conserved: (1 + k) m v^2 / 2 = m g z_c(A), with z_c the ball
    centre's height above the flat at radius A and k the inertia factor. On the flat (A <= R) there
    is no restoring force, so no turning point.
    """
    from magman.estimation.model import GRAVITY
    from magman.geometry import centre_profile

    profile = centre_profile(platform.surface, platform.ball.radius)
    flat = platform.surface.flat_radius
    if not flat < amplitude < profile.rho_max:
        raise MagmanError(f"amplitude = {amplitude * 1e3:.1f} mm: the turning point must lie on the rim, "
                          f"between {flat * 1e3:.1f} and {profile.rho_max * 1e3:.1f} mm")
    height = float(profile.height(amplitude)) - float(profile.height(0.0))
    return math.sqrt(2.0 * GRAVITY * height / (1.0 + platform.ball.inertia_factor))


def oscillation_amplitude(platform: Any, speed: float) -> float:
    """Radius (m) where the natural oscillation at flat ``speed`` turns (inverse of :func:`oscillation_speed`)."""
    from magman.estimation.model import GRAVITY
    from magman.geometry import centre_profile

    profile = centre_profile(platform.surface, platform.ball.radius)
    height = (1.0 + platform.ball.inertia_factor) * speed**2 / (2.0 * GRAVITY) + float(profile.height(0.0))
    rho = np.linspace(platform.surface.flat_radius, profile.rho_max, 2001)
    z = profile.height(rho)
    if height >= z[-1]:
        return math.inf
    return float(np.interp(height, z, rho))


class Steering:
    """Builds the controllers of the page's requests for one ball on ``platform`` (the run's nominal one)."""

    def __init__(self, platform: Any, controller_block: Any):
        self.platform = platform
        self.block = controller_block
        self.path: np.ndarray | None = None
        """(N, 2) outline of the planned path for the page, or None."""
        self.path_start = 0.0

    @property
    def controller(self) -> Any:
        return self.block.controller

    def _one_ball(self, what: str) -> None:
        if self.block.ball_count != 1:
            raise MagmanError(f"{what}: only for one ball (this task drives {self.block.ball_count})")

    def target(self, x: float, y: float) -> Any:
        """A regulator to (x, y) m (the running one keeps its gains and integrator state)."""
        from magman.control.regulation import PositionRegulator

        self._one_ball("target")
        target = np.array([float(x), float(y)])
        self._check_inside(target, "target")
        controller = self.controller
        if isinstance(controller, PositionRegulator):
            return lambda t: setattr(controller, "target", target)
        regulator = PositionRegulator(self.platform, target, gains=getattr(controller, "gains", None))
        return self._switch(regulator, path=None)

    def follow(self, points: Any, speed: float = PATH_SPEED) -> Any:
        """A tracker along the drawn ``points`` (N, 2) m, starting when the loop applies it."""
        from magman.control.trajectory import TrajectoryTracker

        self._one_ball("path")
        path = DrawnPath.through(points, speed)
        for point in (path.outline(24)):
            self._check_inside(point, "path")
        TrajectoryTracker(self.platform, path, check=True)  # refuses a path the coils cannot drive

        def apply(t: float) -> None:
            tracker = TrajectoryTracker(self.platform, path, check=False, start_time=t)
            self.block.use_controller(tracker)
            self.path, self.path_start = path.outline(), t

        return apply

    def oscillate(self, speed: float | None = None, amplitude: float | None = None, angle_deg: float = 0.0) -> Any:
        """A natural oscillation along ``angle_deg`` at flat ``speed`` (m/s), or turning at ``amplitude`` (m)."""
        from magman.control.oscillation import NaturalOscillation
        from magman.loop.scenarios import cross_axis_gains

        self._one_ball("oscillation")
        if amplitude is not None:
            speed = oscillation_speed(self.platform, float(amplitude))
        if speed is None or not 0 < speed <= 1.0:
            raise MagmanError(f"oscillation speed = {speed}: must be in (0, 1] m/s")
        controller = NaturalOscillation(self.platform, float(speed), math.radians(float(angle_deg)),
                                        cross_gains=cross_axis_gains(self.platform))
        reach = oscillation_amplitude(self.platform, float(speed))
        direction = np.array([math.cos(math.radians(angle_deg)), math.sin(math.radians(angle_deg))])
        end = min(reach, 0.2)
        return self._switch(controller, path=np.array([-end * direction, end * direction]))

    def gains(self, kp: float, ki: float, kd: float) -> Any:
        """New PID gains (N/m, N/(m s), N s/m) for the running regulator or tracker."""
        from dataclasses import replace

        for name, value in (("kp", kp), ("ki", ki), ("kd", kd)):
            if not (math.isfinite(value) and value >= 0):
                raise MagmanError(f"gain {name} = {value}: must be a finite number >= 0")
        controller = self.controller
        if not hasattr(controller, "pid") or not hasattr(controller, "gains"):
            raise MagmanError(f"gains: the running controller ({type(controller).__name__}) has no PID to tune")
        gains = replace(controller.gains, kp=float(kp), ki=float(ki), kd=float(kd))

        def apply(t: float) -> None:
            controller.gains = gains
            controller.pid = gains.make(controller.period)

        return apply

    def current_gains(self) -> dict[str, float] | None:
        gains = getattr(self.controller, "gains", None)
        if gains is None or not hasattr(gains, "kp"):
            return None
        return {"kp": float(gains.kp), "ki": float(gains.ki), "kd": float(gains.kd)}

    def reference(self, t: float) -> np.ndarray | None:
        """Where the controller wants the ball at loop time ``t`` ((1, 2) m), or None."""
        controller = self.controller
        target = getattr(controller, "target", None)
        if target is not None and np.shape(target) == (2,):
            return np.asarray(target, dtype=float).reshape(1, 2)
        path = getattr(controller, "path", None)
        if path is not None and hasattr(path, "sample"):
            p, _, _ = path.sample(np.array(t - float(getattr(controller, "start_time", 0.0))))
            return np.asarray(p, dtype=float).reshape(1, 2)
        return None

    def _switch(self, controller: Any, *, path: np.ndarray | None) -> Any:
        def apply(t: float) -> None:
            self.block.use_controller(controller)
            self.path = path

        return apply

    def _check_inside(self, point: np.ndarray, what: str) -> None:
        from magman.geometry import centre_profile

        reach = centre_profile(self.platform.surface, self.platform.ball.radius).rho_max
        rho = float(np.hypot(*point))
        if not rho < 0.95 * reach:
            raise MagmanError(f"{what} at {rho * 1e3:.1f} mm from the centre: the ball's reach is "
                              f"{0.95 * reach * 1e3:.1f} mm")
