"""What the page can ask of the running task: a target, a drawn path, an oscillation, other gains.

Each request builds the controller it needs with the control layer's own classes
(:class:`~magman.control.regulation.PositionRegulator`,
:class:`~magman.control.trajectory.TrajectoryTracker` along a :class:`DrawnPath`,
:class:`~magman.control.oscillation.NaturalOscillation`) and hands it to the loop's controller block
between two ticks (the tap runs it in the loop thread). Every request names its ball (the first by
default); in a several-ball run the balls not asked about keep their controllers
(:class:`BallwiseController`). A request that cannot be met (a path the coils cannot drive, an
amplitude that does not reach the rim) raises :class:`~magman.errors.MagmanError` with one line, which
the page shows; the running controller is kept.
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


class BallwiseController:
    """Several balls, each under a one-ball controller of its own: what the page's requests build in a
    several-ball run (the ball asked about gets the new controller; the others keep theirs)."""

    def __init__(self, controllers: list):
        self.controllers = list(controllers)
        self.ball_count = len(self.controllers)
        self._force = np.zeros((self.ball_count, 2))

    def update(self, t: float, positions: Any, velocities: Any) -> np.ndarray:
        force = self._force
        for b, controller in enumerate(self.controllers):
            force[b] = controller.update(t, positions[b], velocities[b])
        return force

    def reset(self) -> None:
        for controller in self.controllers:
            controller.reset()


class Steering:
    """Builds the controllers of the page's requests on ``platform`` (the run's nominal one), for ball
    ``ball`` of the run.

    With one ball the request's controller drives the block. With several, the first request replaces
    the task's controller by a :class:`BallwiseController`: the ball asked about gets the new controller,
    every other ball a regulator holding it where it is at that tick (the allocator's pair barrier keeps
    them apart); later requests change one ball's controller each.

    Each request returns ``apply(t, board)``, which the tap runs in the loop thread between two ticks.
    """

    def __init__(self, platform: Any, controller_block: Any):
        self.platform = platform
        self.block = controller_block
        self.ball_count = int(controller_block.ball_count)
        self.paths: list[np.ndarray | None] = [None] * self.ball_count
        """Per ball: (N, 2) outline of its planned path for the page, or None."""

    def controller_of(self, ball: int) -> Any:
        """The controller driving ``ball`` alone (None while a several-ball controller drives them all)."""
        controller = self.block.controller
        if isinstance(controller, BallwiseController):
            return controller.controllers[ball]
        return controller if self.ball_count == 1 else None

    def _ball(self, ball: Any, what: str) -> int:
        b = int(ball)
        if not 0 <= b < self.ball_count:
            raise MagmanError(f"{what}: ball {b + 1} of {self.ball_count}: no such ball")
        return b

    def target(self, x: float, y: float, ball: int = 0) -> Any:
        """A regulator of ``ball`` to (x, y) m (a running one keeps its gains and integrator state)."""
        from magman.control.regulation import PositionRegulator

        b = self._ball(ball, "target")
        target = np.array([float(x), float(y)])
        self._check_inside(target, "target")
        controller = self.controller_of(b)
        if isinstance(controller, PositionRegulator):
            def retarget(t: float, board: Any) -> None:
                controller.target = target
                self.paths[b] = None

            return retarget
        regulator = PositionRegulator(self.platform, target, gains=getattr(controller, "gains", None), ball_index=b)
        return self._switch(b, regulator, path=None)

    def follow(self, points: Any, speed: float = PATH_SPEED, ball: int = 0) -> Any:
        """A tracker of ``ball`` along the drawn ``points`` (N, 2) m, starting when the loop applies it."""
        from magman.control.trajectory import TrajectoryTracker

        b = self._ball(ball, "path")
        path = DrawnPath.through(points, speed)
        for point in (path.outline(24)):
            self._check_inside(point, "path")
        TrajectoryTracker(self.platform, path, check=True, ball_index=b)  # refuses a path the coils cannot drive

        def apply(t: float, board: Any) -> None:
            tracker = TrajectoryTracker(self.platform, path, check=False, start_time=t, ball_index=b)
            self._use(b, tracker, board)
            self.paths[b] = path.outline()

        return apply

    def oscillate(self, speed: float | None = None, amplitude: float | None = None, angle_deg: float = 0.0,
                  ball: int = 0) -> Any:
        """A natural oscillation of ``ball`` along ``angle_deg`` at flat ``speed`` (m/s), or turning at
        ``amplitude`` (m)."""
        from magman.control.oscillation import NaturalOscillation
        from magman.loop.scenarios import cross_axis_gains

        b = self._ball(ball, "oscillation")
        if amplitude is not None:
            speed = oscillation_speed(self.platform, float(amplitude))
        if speed is None or not 0 < speed <= 1.0:
            raise MagmanError(f"oscillation speed = {speed}: must be in (0, 1] m/s")
        controller = NaturalOscillation(self.platform, float(speed), math.radians(float(angle_deg)),
                                        cross_gains=cross_axis_gains(self.platform), ball_index=b)
        reach = oscillation_amplitude(self.platform, float(speed))
        direction = np.array([math.cos(math.radians(angle_deg)), math.sin(math.radians(angle_deg))])
        end = min(reach, 0.2)
        return self._switch(b, controller, path=np.array([-end * direction, end * direction]))

    def gains(self, kp: float, ki: float, kd: float, ball: int = 0) -> Any:
        """New PID gains (N/m, N/(m s), N s/m) for the regulator or tracker driving ``ball``."""
        from dataclasses import replace

        b = self._ball(ball, "gains")
        for name, value in (("kp", kp), ("ki", ki), ("kd", kd)):
            if not (math.isfinite(value) and value >= 0):
                raise MagmanError(f"gain {name} = {value}: must be a finite number >= 0")
        controller = self.controller_of(b)
        if not hasattr(controller, "pid") or not hasattr(controller, "gains"):
            what = "the task's" if controller is None else f"the running controller ({type(controller).__name__})"
            raise MagmanError(f"gains: {what} has no PID to tune for ball {b + 1}: set a target or path first")
        gains = replace(controller.gains, kp=float(kp), ki=float(ki), kd=float(kd))

        def apply(t: float, board: Any) -> None:
            controller.gains = gains
            controller.pid = gains.make(controller.period)

        return apply

    def current_gains(self) -> list[dict[str, float] | None]:
        """Per ball: its controller's PID gains, or None."""
        found: list[dict[str, float] | None] = []
        for b in range(self.ball_count):
            gains = getattr(self.controller_of(b), "gains", None)
            found.append({"kp": float(gains.kp), "ki": float(gains.ki), "kd": float(gains.kd)}
                         if gains is not None and hasattr(gains, "kp") else None)
        return found

    def reference(self, t: float) -> np.ndarray | None:
        """Where the controllers want the balls at loop time ``t`` ((B, 2) m, NaN rows for none), or None."""
        rows = [_reference_of(self.controller_of(b), t) for b in range(self.ball_count)]
        if all(row is None for row in rows):
            return None
        if self.ball_count == 1:
            return rows[0].reshape(1, 2)
        return np.array([row if row is not None else (math.nan, math.nan) for row in rows], dtype=float)

    def _use(self, ball: int, controller: Any, board: Any) -> None:
        """Drive ``ball`` by ``controller`` from the next tick (in the loop thread, between ticks)."""
        if self.ball_count == 1:
            self.block.use_controller(controller)
            return
        running = self.block.controller
        if isinstance(running, BallwiseController):
            running.controllers[ball] = controller
            return
        from magman.control.regulation import PositionRegulator

        held = np.array(board["estimate"].positions, dtype=float)
        controllers = [controller if b == ball else PositionRegulator(self.platform, held[b], ball_index=b)
                       for b in range(self.ball_count)]
        self.block.use_controller(BallwiseController(controllers))
        self.paths = [None] * self.ball_count

    def _switch(self, ball: int, controller: Any, *, path: np.ndarray | None) -> Any:
        def apply(t: float, board: Any) -> None:
            self._use(ball, controller, board)
            self.paths[ball] = path

        return apply

    def _check_inside(self, point: np.ndarray, what: str) -> None:
        from magman.geometry import centre_profile

        reach = centre_profile(self.platform.surface, self.platform.ball.radius).rho_max
        rho = float(np.hypot(*point))
        if not rho < 0.95 * reach:
            raise MagmanError(f"{what} at {rho * 1e3:.1f} mm from the centre: the ball's reach is "
                              f"{0.95 * reach * 1e3:.1f} mm")


def _reference_of(controller: Any, t: float) -> np.ndarray | None:
    """Where a one-ball controller wants its ball at loop time ``t`` ((2,) m), or None."""
    target = getattr(controller, "target", None)
    if target is not None and np.shape(target) == (2,):
        return np.asarray(target, dtype=float)
    path = getattr(controller, "path", None)
    if path is not None and hasattr(path, "sample"):
        p, _, _ = path.sample(np.array(t - float(getattr(controller, "start_time", 0.0))))
        return np.asarray(p, dtype=float).reshape(2)
    return None
