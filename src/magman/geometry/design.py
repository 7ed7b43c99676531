"""Design relations of the bowl surface (thesis section 2.3, eqs. 2.4-2.10), vectorized and SI.

The bowl is a flat disc of radius R joined (C1) to a circular arc of radius r_s that is cut
at the printer's largest radius r_build. With u = r_build - R (the horizontal reach of the
rim) the arc's geometry is

    sin(alpha_max) = u / r_s                                   (eq. 2.7)
    h_rim = r_s - sqrt(r_s^2 - u^2) = r_s (1 - cos alpha_max)  (support height at r_build)

Energy. A ball rolling without slip has kinetic energy (1 + k) m v^2 / 2 with J = k m r_b^2
(k = 2/5 for a homogeneous ball: the thesis's "generalized inertance" 7/5 m). Converting it
all into potential energy of the *ball centre* gives the climb height

    h = (1 + k) v^2 / (2 g)          (= 7 v^2 / (10 g) for k = 2/5, eq. 2.5)

Which height limits the speed? Two rises of the ball centre matter:

* ``contained_rise`` = (r_s - r_b)(1 - cos alpha_max): the rise of the centre when the
  *contact point* reaches the rim edge r_build. A slower ball never leaves the designed
  surface (the centre surface is the arc of radius r_s - r_b, physics.md §5).
* ``h_max`` = h_rim = r_s (1 - cos alpha_max): a ball that passes the edge pivots about the
  (sharp) rim edge; its centre moves on a circle of radius r_b about the edge and is highest,
  h_rim above its height on the flat, when it stands right above the edge. Below this the
  ball rolls back in; above it, it falls out. It is the escape threshold.

The thesis's v_max = sqrt(10 g h / 7) (eq. 2.10) uses the support height h_rim, i.e. the
escape threshold: 42.2 cm/s for r_s = 104.5 mm. The stricter "stays on the designed surface"
speed is ``v_contained`` (39.1 cm/s for the 15 mm ball). Both are ball-centre rises; they
differ by r_b (1 - cos alpha_max).

Rolling without slip on a slope alpha needs tan(alpha) <= mu_s (1 + k) / k (= 7/2 mu_s for
k = 2/5): the slip-limit angle. (The thesis saw the first bowl lose rolling contact above
about 30 deg, lower than Coulomb friction alone predicts.)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from magman.errors import MagmanError

from .profiles import ArcRimProfile, centre_profile, support_profile

Array = NDArray[np.float64]

STANDARD_GRAVITY = 9.80665
"""g (m/s^2), the standard value (exact by definition; scipy.constants.g, without importing scipy)."""

SOLID_BALL_INERTIA_FACTOR = 0.4
"""k in J = k m r^2 for a homogeneous ball (2/5)."""

FIRST_DESIGN_RIM_RADIUS = 0.050
"""r_s of the rejected first bowl (thesis section 2.3): its slope reached 90 deg at the edge."""

THESIS_OBSERVED_SLIP_ANGLE_DEG = 30.0
"""The thesis saw the ball lose rolling contact above about this slope on the first bowl."""


def _positive(name: str, value: ArrayLike) -> Array:
    value = np.asarray(value, dtype=float)
    if not np.all(np.isfinite(value)) or np.any(value <= 0):
        raise MagmanError(f"{name} = {value.tolist()}: must be a positive finite length or speed")
    return value


def _reach(build_radius: ArrayLike, flat_radius: ArrayLike) -> Array:
    """u = r_build - R, the horizontal reach of the rim (> 0)."""
    build_radius = _positive("build_radius", build_radius)
    flat_radius = _positive("flat_radius", flat_radius)
    reach = build_radius - flat_radius
    if np.any(reach <= 0):
        raise MagmanError(
            f"build_radius = {build_radius.tolist()}: must be larger than flat_radius = {flat_radius.tolist()}"
        )
    return reach


def _check_arc_reaches(rim_radius: Array, reach: Array) -> None:
    # A relative tolerance lets r_s = r_build - R (a rim that ends vertical) pass despite rounding.
    if np.any(rim_radius < reach * (1.0 - 1e-12)):
        raise MagmanError(
            f"rim_radius = {rim_radius.tolist()}: must be >= build_radius - flat_radius = {reach.tolist()} "
            "(a smaller arc turns vertical before r_build)"
        )


def rim_radius_from_angle(alpha_max: ArrayLike, build_radius: ArrayLike, flat_radius: ArrayLike) -> Array:
    """Arc radius whose slope at r_build is ``alpha_max`` (rad): r_s = (r_build - R) / sin(alpha_max) (eq. 2.7)."""
    alpha_max = np.asarray(alpha_max, dtype=float)
    if not np.all(np.isfinite(alpha_max)) or np.any(alpha_max <= 0) or np.any(alpha_max > np.pi / 2):
        raise MagmanError(f"alpha_max = {np.degrees(alpha_max).tolist()} deg: must be in (0, 90] deg")
    return _reach(build_radius, flat_radius) / np.sin(alpha_max)


def angle_from_rim_radius(rim_radius: ArrayLike, build_radius: ArrayLike, flat_radius: ArrayLike) -> Array:
    """Slope angle at r_build of an arc of radius r_s: alpha_max = asin((r_build - R) / r_s) (rad)."""
    rim_radius = _positive("rim_radius", rim_radius)
    reach = _reach(build_radius, flat_radius)
    _check_arc_reaches(rim_radius, reach)
    return np.arcsin(np.minimum(reach / rim_radius, 1.0))


def rim_height(rim_radius: ArrayLike, build_radius: ArrayLike, flat_radius: ArrayLike) -> Array:
    """Support height at r_build: r_s - sqrt(r_s^2 - (r_build - R)^2) (m)."""
    rim_radius = _positive("rim_radius", rim_radius)
    reach = _reach(build_radius, flat_radius)
    _check_arc_reaches(rim_radius, reach)
    reach = np.minimum(reach, rim_radius)
    # u^2 / (r + sqrt(r^2 - u^2)) is the same number without cancellation for large r_s.
    return reach**2 / (rim_radius + np.sqrt(rim_radius**2 - reach**2))


def climb_height(speed: ArrayLike, inertia_factor: float = SOLID_BALL_INERTIA_FACTOR,
                 gravity: float = STANDARD_GRAVITY) -> Array:
    """Height the centre of a ball rolling at ``speed`` climbs: h = (1 + k) v^2 / (2 g) (eq. 2.5)."""
    speed = np.asarray(speed, dtype=float)
    return (1.0 + inertia_factor) * speed**2 / (2.0 * gravity)


def speed_for_height(height: ArrayLike, inertia_factor: float = SOLID_BALL_INERTIA_FACTOR,
                     gravity: float = STANDARD_GRAVITY) -> Array:
    """Rolling speed that lifts the ball centre by ``height``: v = sqrt(2 g h / (1 + k)); inverse of
    :func:`climb_height`."""
    height = np.asarray(height, dtype=float)
    if np.any(height < 0):
        raise MagmanError(f"height = {height.tolist()}: must be >= 0")
    return np.sqrt(2.0 * gravity * height / (1.0 + inertia_factor))


def max_flat_speed(rim_radius: ArrayLike, build_radius: ArrayLike, flat_radius: ArrayLike,
                   inertia_factor: float = SOLID_BALL_INERTIA_FACTOR, gravity: float = STANDARD_GRAVITY) -> Array:
    """v_max: the largest speed on the flat with which a ball does not escape over the rim edge (eq. 2.10).

    Uses h_max = the support height at r_build (the ball-centre rise needed to pass over a
    sharp edge; see the module docstring): v_max = sqrt(2 g h_max / (1 + k)).
    """
    return speed_for_height(rim_height(rim_radius, build_radius, flat_radius), inertia_factor, gravity)


def rim_radius_from_speed(max_speed: ArrayLike, build_radius: ArrayLike, flat_radius: ArrayLike,
                          inertia_factor: float = SOLID_BALL_INERTIA_FACTOR,
                          gravity: float = STANDARD_GRAVITY) -> Array:
    """Arc radius whose rim keeps a ball of speed ``max_speed`` in (eqs. 2.8-2.9).

    With h = (1 + k) v^2 / (2 g) and u = r_build - R the arc through (u, h) has
    r_s = (u^2 + h^2) / (2 h). The rim must stay on the lower quarter of the circle (h <= u),
    so speeds above sqrt(2 g u / (1 + k)) cannot be held by any bowl of this reach.
    """
    max_speed = _positive("max_speed", max_speed)
    reach = _reach(build_radius, flat_radius)
    height = climb_height(max_speed, inertia_factor, gravity)
    if np.any(height > reach):
        limit = speed_for_height(reach, inertia_factor, gravity)
        raise MagmanError(
            f"max_speed = {max_speed.tolist()} m/s: must be <= {np.round(limit, 4).tolist()} m/s, the speed a "
            "vertical rim of this reach holds"
        )
    return (reach**2 + height**2) / (2.0 * height)


def slip_limit_angle(static_friction: ArrayLike, inertia_factor: float = SOLID_BALL_INERTIA_FACTOR) -> Array:
    """Steepest slope a ball rolls on without slipping: atan(mu_s (1 + k) / k) (= atan(7/2 mu_s)), rad."""
    static_friction = np.asarray(static_friction, dtype=float)
    return np.arctan(static_friction * (1.0 + inertia_factor) / inertia_factor)


def smallest_curvature_radius(profile, flat_radius: float, samples: int = 2049) -> float:
    """Smallest meridian curvature radius of a rim on (R, rho_max] (m); inf for a rim without curvature.

    Sampled just outside the C1 join, where profiles report the rim's one-sided curvature.
    """
    start = np.nextafter(float(flat_radius), np.inf)
    curvature = np.max(profile.meridian_curvature(np.linspace(start, float(profile.rho_max), samples)))
    return math.inf if curvature <= 0 else float(1.0 / curvature)


@dataclass(frozen=True)
class Design:
    """All design figures of one platform's surface, SI (angles in rad, ``*_deg`` in degrees).

    Build with :meth:`from_platform`. ``kind`` is the config surface kind; for the ``flat``
    board (vertical bumper) the rim figures describe the bumper and ``v_max`` is infinite
    (the wall, not gravity, stops the ball).
    """

    kind: str
    flat_radius: float
    build_radius: float
    rim_radius: float
    """r_s (bowl); the smallest curvature radius of the rim (parabolic); inf (flat)."""
    alpha_max: float
    h_max: float
    """Support height at r_build = ball-centre rise to pass over the rim edge (m)."""
    centre_reach: float
    """Radius where the ball centre is when its contact point reaches r_build (m)."""
    contained_rise: float
    """Ball-centre rise at ``centre_reach`` (m)."""
    ball_radius: float
    inertia_factor: float
    static_friction: float
    gravity: float = STANDARD_GRAVITY

    @classmethod
    def from_platform(cls, platform, ball_index: int = 0) -> Design:
        surface = platform.surface
        ball = platform.balls[ball_index]
        support = support_profile(surface)
        centre = centre_profile(surface, ball.radius)
        r_build = float(surface.build_radius)
        if surface.kind == "flat":
            rim_radius, alpha_max, h_max = math.inf, 0.0, float(surface.wall_height)
            centre_reach, contained_rise = float(centre.rho_max), 0.0
        else:
            alpha_max = float(support.slope_angle(r_build))
            h_max = float(support.height(r_build))
            if isinstance(support, ArcRimProfile):
                rim_radius = float(support.arc_radius)
            else:
                rim_radius = smallest_curvature_radius(support, surface.flat_radius)
            centre_reach = float(centre.rho_max)
            contained_rise = float(centre.height(centre.rho_max))
        return cls(
            kind=surface.kind,
            flat_radius=float(surface.flat_radius),
            build_radius=r_build,
            rim_radius=rim_radius,
            alpha_max=alpha_max,
            h_max=h_max,
            centre_reach=centre_reach,
            contained_rise=contained_rise,
            ball_radius=float(ball.radius),
            inertia_factor=float(ball.inertia_factor),
            static_friction=float(platform.plant.static_friction),
        )

    @classmethod
    def arc(cls, flat_radius: float, rim_radius: float, build_radius: float, ball_radius: float = 0.015,
            inertia_factor: float = SOLID_BALL_INERTIA_FACTOR, static_friction: float = 0.3) -> Design:
        """A bowl (flat disc + arc) from its three lengths, closed form; r_s = r_build - R allowed (90 deg rim)."""
        alpha = float(angle_from_rim_radius(rim_radius, build_radius, flat_radius))
        r_e = rim_radius - ball_radius
        if r_e <= 0:
            raise MagmanError(f"ball_radius = {ball_radius}: must be smaller than rim_radius = {rim_radius}")
        return cls(
            kind="bowl",
            flat_radius=float(flat_radius),
            build_radius=float(build_radius),
            rim_radius=float(rim_radius),
            alpha_max=alpha,
            h_max=float(rim_height(rim_radius, build_radius, flat_radius)),
            centre_reach=float(flat_radius + r_e * math.sin(alpha)),
            contained_rise=float(r_e * (1.0 - math.cos(alpha))),
            ball_radius=float(ball_radius),
            inertia_factor=float(inertia_factor),
            static_friction=float(static_friction),
        )

    def first_design(self) -> Design:
        """The rejected first bowl (r_s = 50 mm) with this design's flat radius and ball."""
        return Design.arc(self.flat_radius, FIRST_DESIGN_RIM_RADIUS, self.flat_radius + FIRST_DESIGN_RIM_RADIUS,
                          self.ball_radius, self.inertia_factor, self.static_friction)

    # -- derived figures -------------------------------------------------------------------------

    @property
    def alpha_max_deg(self) -> float:
        return math.degrees(self.alpha_max)

    @property
    def v_max(self) -> float:
        """Largest speed on the flat that does not escape over the rim edge (thesis eq. 2.10), m/s."""
        if self.kind == "flat":
            return math.inf
        return float(speed_for_height(self.h_max, self.inertia_factor, self.gravity))

    @property
    def v_contained(self) -> float:
        """Largest speed on the flat that keeps the contact point inside r_build, m/s."""
        if self.kind == "flat":
            return math.inf
        return float(speed_for_height(self.contained_rise, self.inertia_factor, self.gravity))

    @property
    def slip_limit(self) -> float:
        """Steepest slope rolled on without slipping, atan(mu_s (1 + k) / k), rad."""
        return float(slip_limit_angle(self.static_friction, self.inertia_factor))

    @property
    def slip_margin(self) -> float:
        """slip_limit - alpha_max (rad); negative: the ball slides on the outer rim."""
        return self.slip_limit - self.alpha_max

    def radius_at_angle(self, alpha: float) -> float:
        """Radius where an arc rim reaches slope ``alpha`` (rad): R + r_s sin(alpha); nan beyond the rim."""
        if self.kind != "bowl" or alpha > self.alpha_max + 1e-12:
            return math.nan
        return self.flat_radius + self.rim_radius * math.sin(alpha)

    def height_at_angle(self, alpha: float) -> float:
        """Support height where an arc rim reaches slope ``alpha``: r_s (1 - cos(alpha)); nan beyond the rim."""
        if self.kind != "bowl" or alpha > self.alpha_max + 1e-12:
            return math.nan
        return self.rim_radius * (1.0 - math.cos(alpha))

    def summary(self) -> dict[str, float | str]:
        """The figures as a flat SI dictionary (the JSON of ``magman surface design``)."""
        first = self.first_design()
        return {
            "kind": self.kind,
            "R": self.flat_radius,
            "r_s": self.rim_radius,
            "r_build": self.build_radius,
            "alpha_max_deg": self.alpha_max_deg,
            "v_max": self.v_max,
            "h_max": self.h_max,
            "v_contained": self.v_contained,
            "contained_rise": self.contained_rise,
            "centre_reach": self.centre_reach,
            "centre_radius": self.rim_radius - self.ball_radius,
            "ball_radius": self.ball_radius,
            "slip_limit_deg": math.degrees(self.slip_limit),
            "slip_margin_deg": math.degrees(self.slip_margin),
            "first_design_r_s": first.rim_radius,
            "first_design_h_max_centre": first.contained_rise,
            "first_design_radius_at_alpha_max": first.radius_at_angle(self.alpha_max),
            "first_design_height_at_alpha_max": first.height_at_angle(self.alpha_max),
        }


def design_table(alpha_max_deg: ArrayLike, flat_radius: float, build_radius: float,
                 inertia_factor: float = SOLID_BALL_INERTIA_FACTOR) -> list[dict[str, float]]:
    """Rows like thesis Table 2.1 for several alpha_max: alpha_max_deg, R, r_s, h_max, v_max (SI)."""
    alpha_deg = np.atleast_1d(np.asarray(alpha_max_deg, dtype=float))
    r_s = rim_radius_from_angle(np.radians(alpha_deg), build_radius, flat_radius)
    h = rim_height(r_s, build_radius, flat_radius)
    v = speed_for_height(h, inertia_factor)
    return [
        {"alpha_max_deg": float(a), "R": float(flat_radius), "r_s": float(r), "h_max": float(hh), "v_max": float(vv)}
        for a, r, hh, vv in zip(alpha_deg, r_s, h, v)
    ]
