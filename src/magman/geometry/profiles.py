"""Meridian profiles z(rho) of surfaces of revolution, for the printed support and for the ball centre.

Every profile is vectorized over ``rho`` (any array shape) and gives the height, the slope
dz/drho and the second derivative d2z/drho2 on ``0 <= rho <= rho_max``. Lines and circles
offset into lines and circles, so the thesis bowl has an exact closed-form centre surface;
any other support profile gets its centre surface from :class:`OffsetProfile`, which offsets
it exactly along the normal (no sampling) and refuses profiles whose offset forms a cusp.

Frames: a *support* profile has z = 0 on the printed flat; a *centre* profile is in the world
frame, z = 0 at the height of the ball centre when the ball lies on the flat (physics.md §1).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from magman.errors import ConfigError

Array = NDArray[np.float64]
Boundary = Literal["edge", "wall"]


class Profile(ABC):
    """A C1 meridian curve z(rho) on [0, rho_max].

    ``boundary`` says what lies beyond ``rho_max``: ``"edge"`` (the ball leaves the surface,
    it escapes) or ``"wall"`` (a vertical bumper stops it).
    """

    rho_max: float
    boundary: Boundary = "edge"
    join_radius: float | None = None
    """Radius where the profile is only C1 (curvature jumps), if any: integrators stop there."""

    @abstractmethod
    def height(self, rho: ArrayLike) -> Array: ...

    @abstractmethod
    def slope(self, rho: ArrayLike) -> Array:
        """dz/drho."""

    @abstractmethod
    def second(self, rho: ArrayLike) -> Array:
        """d2z/drho2; exactly at a C1 join it is the inner (flat-side) value."""

    def slope_angle(self, rho: ArrayLike) -> Array:
        """Angle of the surface against the horizontal (rad)."""
        return np.arctan(self.slope(rho))

    def meridian_curvature(self, rho: ArrayLike) -> Array:
        """Principal curvature along the meridian, z'' / (1 + z'^2)^(3/2) (1/m, > 0 for a bowl)."""
        zp = self.slope(rho)
        return self.second(rho) / (1.0 + zp**2) ** 1.5

    def parallel_curvature(self, rho: ArrayLike) -> Array:
        """Principal curvature along the parallel circle, z' / (rho sqrt(1 + z'^2)); its limit at the axis."""
        rho = np.asarray(rho, dtype=float)
        zp = self.slope(rho)
        with np.errstate(invalid="ignore", divide="ignore"):
            k = zp / (rho * np.sqrt(1.0 + zp**2))
        # On the axis the surface is umbilic: both curvatures equal z''(0).
        return np.where(rho > 1e-12, k, self.second(np.zeros_like(rho)))

    def contains(self, rho: ArrayLike) -> NDArray[np.bool_]:
        return np.asarray(rho) <= self.rho_max

    # -- the surface in 3-D, for points given as (..., 2) horizontal coordinates ------------------

    def height_xy(self, xy: ArrayLike) -> Array:
        xy = np.asarray(xy, dtype=float)
        return self.height(np.hypot(xy[..., 0], xy[..., 1]))

    def gradient_xy(self, xy: ArrayLike) -> Array:
        """(dz/dx, dz/dy), shape (..., 2)."""
        xy = np.asarray(xy, dtype=float)
        rho = np.hypot(xy[..., 0], xy[..., 1])
        with np.errstate(invalid="ignore", divide="ignore"):
            factor = np.where(rho > 1e-12, self.slope(rho) / rho, 0.0)
        return xy * factor[..., None]

    def hessian_xy(self, xy: ArrayLike) -> Array:
        """Second derivatives, shape (..., 2, 2)."""
        xy = np.asarray(xy, dtype=float)
        rho = np.hypot(xy[..., 0], xy[..., 1])
        safe = np.where(rho > 1e-12, rho, 1.0)
        e = xy / safe[..., None]
        zpp = self.second(rho)
        with np.errstate(invalid="ignore", divide="ignore"):
            zp_over_rho = np.where(rho > 1e-12, self.slope(rho) / safe, zpp)
        outer = e[..., :, None] * e[..., None, :]
        eye = np.eye(2)
        hessian = zpp[..., None, None] * outer + zp_over_rho[..., None, None] * (eye - outer)
        # On the axis e is undefined and the Hessian is z''(0) I.
        return np.where((rho > 1e-12)[..., None, None], hessian, zpp[..., None, None] * eye)

    def normal_xy(self, xy: ArrayLike) -> Array:
        """Unit normal pointing away from the support (up on the flat), shape (..., 3)."""
        grad = self.gradient_xy(xy)
        n = np.concatenate([-grad, np.ones(grad.shape[:-1] + (1,))], axis=-1)
        return n / np.linalg.norm(n, axis=-1, keepdims=True)

    def point_xy(self, xy: ArrayLike) -> Array:
        """The 3-D point (x, y, z(x, y)), shape (..., 3)."""
        xy = np.asarray(xy, dtype=float)
        return np.concatenate([xy, self.height_xy(xy)[..., None]], axis=-1)


@dataclass(frozen=True)
class FlatProfile(Profile):
    """z = z0 up to ``rho_max``; beyond it an edge or a vertical wall."""

    rho_max: float
    z0: float = 0.0
    boundary: Boundary = "wall"

    def height(self, rho):
        return np.full_like(np.asarray(rho, dtype=float), self.z0)

    def slope(self, rho):
        return np.zeros_like(np.asarray(rho, dtype=float))

    def second(self, rho):
        return np.zeros_like(np.asarray(rho, dtype=float))


class FlatJoinedRim(Profile):
    """A flat disc of radius ``flat_radius`` joined (C1) to a rim given in u = rho - R."""

    flat_radius: float

    @property
    def join_radius(self) -> float:  # type: ignore[override]
        return self.flat_radius

    def _u(self, rho):
        """Distance past the join, zero on the flat."""
        return np.clip(np.asarray(rho, dtype=float) - self.flat_radius, 0.0, None)


@dataclass(frozen=True)
class ArcRimProfile(FlatJoinedRim):
    """Flat disc of radius ``flat_radius`` joined (C1) to a circular arc of radius ``arc_radius``.

    z = z0 on [0, R]; z0 + r - sqrt(r^2 - (rho - R)^2) on (R, rho_max]. The thesis bowl
    (support) and its exact centre surface (r -> r - r_b) are both of this form.
    """

    flat_radius: float
    arc_radius: float
    rho_max: float
    z0: float = 0.0
    boundary: Boundary = "edge"

    def __post_init__(self):
        if self.rho_max - self.flat_radius >= self.arc_radius:
            raise ConfigError(
                f"rho_max = {self.rho_max}: the arc of radius {self.arc_radius} turns vertical at "
                f"{self.flat_radius + self.arc_radius} m"
            )

    def height(self, rho):
        u = self._u(rho)
        r = self.arc_radius
        return self.z0 + r - np.sqrt(np.maximum(r * r - u * u, 0.0))

    def slope(self, rho):
        u = self._u(rho)
        r = self.arc_radius
        return u / np.sqrt(np.maximum(r * r - u * u, 1e-300))

    def second(self, rho):
        rho = np.asarray(rho, dtype=float)
        u = self._u(rho)
        r = self.arc_radius
        value = r * r / np.maximum(r * r - u * u, 1e-300) ** 1.5
        return np.where(rho > self.flat_radius, value, 0.0)

    @property
    def max_slope_angle(self) -> float:
        return float(np.arcsin((self.rho_max - self.flat_radius) / self.arc_radius))


@dataclass(frozen=True)
class ParabolicRimProfile(FlatJoinedRim):
    """Flat disc joined (C1) to z = a (rho - R)^2."""

    flat_radius: float
    coefficient: float
    rho_max: float
    z0: float = 0.0
    boundary: Boundary = "edge"

    def height(self, rho):
        return self.z0 + self.coefficient * self._u(rho) ** 2

    def slope(self, rho):
        return 2 * self.coefficient * self._u(rho)

    def second(self, rho):
        rho = np.asarray(rho, dtype=float)
        return np.where(rho > self.flat_radius, 2 * self.coefficient, 0.0)


class OffsetProfile(Profile):
    """The exact offset of a support profile by ``distance`` along its normal, shifted by ``z_shift``.

    A support point (s, z(s)) with normal (-z', 1)/w, w = sqrt(1 + z'^2), moves to
    rho = s - d z'/w, z = z(s) + d/w. The offset shares the tangent direction (so its slope at
    rho is z'(s)) and its second derivative is z''(s) / (1 - d kappa(s)), kappa the support's
    meridian curvature. Where 1 - d kappa <= 0 the offset folds back: a cusp, refused here.
    Each evaluation inverts rho(s) by safeguarded Newton iterations on a bracket.
    """

    def __init__(self, support: Profile, distance: float, z_shift: float = 0.0, samples: int = 4097):
        self.support = support
        self.distance = float(distance)
        self.z_shift = float(z_shift)
        s = np.linspace(0.0, support.rho_max, samples)
        stretch = 1.0 - self.distance * support.meridian_curvature(s)
        if np.any(stretch <= 0):
            where = float(s[np.argmax(stretch <= 0)])
            radius = 1.0 / float(np.max(support.meridian_curvature(s)))
            raise ConfigError(
                f"ball radius = {distance}: the centre surface forms a cusp at rho = {where:.4g} m "
                f"(smallest curvature radius of the support is {radius:.4g} m)"
            )
        self._s = s
        self._rho = self._map(s)
        self.rho_max = float(self._rho[-1])
        self.boundary = support.boundary
        self.join_radius = None if support.join_radius is None else float(self._map(np.array(support.join_radius)))

    def _map(self, s):
        zp = self.support.slope(s)
        return s - self.distance * zp / np.sqrt(1.0 + zp**2)

    def support_parameter(self, rho: ArrayLike) -> Array:
        """The support radius s whose offset lies at ``rho``."""
        rho = np.asarray(rho, dtype=float)
        s = np.interp(rho, self._rho, self._s)
        for _ in range(6):
            zp = self.support.slope(s)
            w = np.sqrt(1.0 + zp**2)
            derivative = 1.0 - self.distance * self.support.second(s) / w**3
            s = s - (s - self.distance * zp / w - rho) / derivative
        return s

    def height(self, rho):
        s = self.support_parameter(rho)
        zp = self.support.slope(s)
        return self.support.height(s) + self.distance / np.sqrt(1.0 + zp**2) + self.z_shift

    def slope(self, rho):
        return self.support.slope(self.support_parameter(rho))

    def second(self, rho):
        s = self.support_parameter(rho)
        zp = self.support.slope(s)
        zpp = self.support.second(s)
        w = np.sqrt(1.0 + zp**2)
        return zpp / (1.0 - self.distance * zpp / w**3)


def support_profile(surface) -> Profile:
    """The printed surface of a :class:`magman.config.Surface`, z = 0 on the flat."""
    if surface.kind == "bowl":
        return ArcRimProfile(surface.flat_radius, surface.rim_radius_design, surface.build_radius)
    if surface.kind == "parabolic":
        return ParabolicRimProfile(surface.flat_radius, surface.parabola_coefficient, surface.build_radius)
    if surface.kind == "flat":
        return FlatProfile(surface.build_radius, boundary="wall")
    raise ConfigError(f"surface.kind = {surface.kind!r}: unknown")


def centre_profile(surface, ball_radius: float) -> Profile:
    """The surface traced by the centre of a ball of ``ball_radius`` (world frame, z = 0 on the flat)."""
    support = support_profile(surface)
    if isinstance(support, ArcRimProfile):
        r_e = support.arc_radius - ball_radius
        reach = (support.rho_max - support.flat_radius) * r_e / support.arc_radius
        return ArcRimProfile(support.flat_radius, r_e, support.flat_radius + reach)
    if isinstance(support, FlatProfile):
        return FlatProfile(support.rho_max - ball_radius, boundary=support.boundary)
    return OffsetProfile(support, ball_radius, z_shift=-ball_radius)
