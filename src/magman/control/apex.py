"""Send the ball up the rim to a commanded apex height (thesis: "velocity of a ball exiting the coils' area").

Energy: a ball leaving the flat at speed v climbs to h = (1 + k) v^2 / (2 g) (7 v^2 / (10 g)),
so the exit speed for an apex h is v = sqrt(2 g h / (1 + k)); the rim-side correction adds the
energy that drag b and rolling resistance take on the way up (:func:`exit_speed_for_apex`).

Phases (:attr:`ApexController.phase`):

1. ``"approach"`` - regulate to the launch point s0 e (s0 = -``launch_distance``) until the ball
   rests there (within 3 mm, 2 cm/s, for ``settle_time``);
2. ``"accelerate"`` - a velocity loop along the axis, F_s = M k_v (v_exit - v_s) + b v_s
   (saturated to ``max_force``), the cross axis held at zero;
3. ``"coast"`` - from s >= ``release_radius`` (default: the flat's edge) no force: the ball
   climbs, turns and rolls back; the highest estimated centre height is :attr:`observed_apex`;
4. ``"catch"`` - back on the flat, regulate to the centre. With ``shots > 1`` the controller
   goes back to 1 and corrects the exit speed by sqrt(h_cmd / h_observed) (clipped to +-25 %).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from magman.errors import MagmanError
from magman.estimation.base import control_period
from magman.estimation.model import SurfaceModel

from .energy import exit_speed_for_apex
from .gains import PIDGains
from .oscillation import AxisFrame
from .regulation import PositionRegulator, limit_norm

Array = NDArray[np.float64]


class ApexController:
    """Launch the ball along a radial axis so that it stops at ``apex_height`` on the rim.

    Parameters
    ----------
    platform : magman.config.Platform
        Ball, surface, nominal drag and rolling resistance, control rate.
    apex_height : float
        Wanted centre height of the turning point above the flat (m), below the rim top.
    angle : float
        Direction of the launch (rad from +x); the apex lies on that side.
    launch_distance : float
        Distance of the launch point behind the centre (m).
    velocity_gain : float
        k_v (1/s) of the acceleration phase.
    max_force : float
        Limit of the axial force while accelerating (N).
    release_radius : float, optional
        Axial position where the coils let go (m); default the flat's radius.
    drag, rolling_resistance : float, optional
        Losses assumed for the rim-side correction; default the platform's nominal plant values.
    settle_time : float
        Rest time at the launch point before the launch (s).
    shots : int
        Launches to make; each later one corrects the exit speed by the last observed apex.
    gains : PIDGains, optional
        Regulation and cross-axis gains; default the thesis's.
    period : float, optional
        Control period (s).
    force_limit : float, optional
        Limit of |F| (N).
    ball_index : int
        Ball of the platform.
    """

    def __init__(
        self,
        platform,
        apex_height: float,
        angle: float = 0.0,
        *,
        launch_distance: float = 0.035,
        velocity_gain: float = 15.0,
        max_force: float = 0.2,
        release_radius: float | None = None,
        drag: float | None = None,
        rolling_resistance: float | None = None,
        settle_time: float = 0.3,
        shots: int = 1,
        gains: PIDGains | None = None,
        period: float | None = None,
        force_limit: float | None = None,
        ball_index: int = 0,
    ):
        self.period = control_period(platform, period)
        self.surface = SurfaceModel.from_platform(platform, ball_index)
        self.frame = AxisFrame(angle)
        drag = platform.plant.viscous_drag if drag is None else float(drag)
        rolling = platform.plant.rolling_resistance if rolling_resistance is None else float(rolling_resistance)
        self.exit = exit_speed_for_apex(self.surface, float(apex_height), drag, rolling)
        self.apex_height = float(apex_height)
        if not (0 < launch_distance < self.surface.flat_radius):
            raise MagmanError(
                f"launch_distance = {launch_distance}: must lie inside the flat (0 .. {self.surface.flat_radius} m)"
            )
        self.launch_distance = float(launch_distance)
        self.velocity_gain = float(velocity_gain)
        self.max_force = float(max_force)
        self.release_radius = self.surface.flat_radius if release_radius is None else float(release_radius)
        self.drag = drag
        self.settle_time = float(settle_time)
        if shots < 1:
            raise MagmanError(f"shots = {shots}: must be >= 1")
        self.shots = int(shots)
        self.gains = gains or PIDGains.thesis(platform, ball_index)
        launch = -self.launch_distance * self.frame.along
        self.hold = PositionRegulator(platform, launch, gains=self.gains, period=self.period)
        self.cross = self.gains.make(self.period)
        self.force_limit = force_limit
        self.reset()

    @property
    def exit_speed(self) -> float:
        """Exit speed commanded for the current shot (m/s)."""
        return self._exit_speed

    def reset(self) -> None:
        self.phase = "approach"
        self.shot = 0
        self.observed_apex: float | None = None
        self.apexes: list[float] = []
        self._exit_speed = self.exit.with_losses
        self._settled_since: float | None = None
        self.hold.target = -self.launch_distance * self.frame.along
        self.hold.reset()
        self.cross.reset()

    def update(self, t: float, position: ArrayLike, velocity: ArrayLike) -> Array:
        p = np.asarray(position, dtype=float)
        v = np.asarray(velocity, dtype=float)
        s, c = self.frame.split(p)
        v_s, v_c = self.frame.split(v)
        if self.phase == "approach":
            near = np.linalg.norm(p - self.hold.target) < 3e-3 and np.linalg.norm(v) < 0.02
            self._settled_since = (self._settled_since if self._settled_since is not None else t) if near else None
            if self._settled_since is not None and t - self._settled_since >= self.settle_time:
                self.phase = "accelerate"
                self.cross.reset()
            else:
                return limit_norm(self.hold.update(t, p, v), self.force_limit)
        if self.phase == "accelerate":
            if s >= self.release_radius:
                self.phase = "coast"
                self.observed_apex = float(self.surface.height(p))
            else:
                along = self.surface.inertance * self.velocity_gain * (self._exit_speed - v_s) + self.drag * v_s
                along = float(np.clip(along, -self.max_force, self.max_force))
                across = float(self.cross.update(-c, -v_c)) + self.frame.split(self.surface.gravity_force(p))[1]
                return limit_norm(self.frame.join(along, across), self.force_limit)
        if self.phase == "coast":
            self.observed_apex = max(self.observed_apex or 0.0, float(self.surface.height(p)))
            if v_s < 0 and s < self.release_radius:
                self.apexes.append(self.observed_apex)
                self.shot += 1
                if self.shot < self.shots and self.observed_apex > 0:
                    ratio = np.sqrt(self.apex_height / self.observed_apex)
                    self._exit_speed *= float(np.clip(ratio, 0.75, 1.25))
                    self.phase = "approach"
                    self.hold.target = -self.launch_distance * self.frame.along
                else:
                    self.phase = "catch"
                    self.hold.target = np.zeros(2)
                self.hold.reset()
                self._settled_since = None
            else:
                return np.zeros(2)
        return limit_norm(self.hold.update(t, p, v), self.force_limit)
