"""The controller's internal model of one ball: a per-axis linear model plus the surface's pull.

Per axis the thesis designs on the simplified model (physics.md §8): a double integrator of
inertance M = (1 + k) m (7/5 m for a homogeneous ball), here with optional viscous drag
b (kg/s, a = b / M) and an optional constant *bias acceleration* d (an unknown constant force
per inertance: tilt, force-constant error, unmodelled pulls), which makes the state

    x = [position, velocity]            (n = 2)      or      [position, velocity, bias]   (n = 3)
    pdot = v,  vdot = -a v + u + d,  ddot = 0,       u = applied force / M.

With a zero-order hold on u over dt the exact discretization is x+ = Phi(dt) x + Gamma(dt) u:

    Phi = [[1, phi1 dt, phi2 dt^2], [0, e^(-a dt), phi1 dt], [0, 0, 1]],  Gamma = [phi2 dt^2, phi1 dt]

with phi1 = (1 - e^(-a dt)) / (a dt) and phi2 = (a dt - 1 + e^(-a dt)) / (a dt)^2 (-> 1 and 1/2
for a -> 0: Phi = [[1, dt], [0, 1]], Gamma = [dt^2 / 2, dt], the thesis's eq. 5.4 per axis).

On the rim the simplified model is no longer a double integrator: :class:`SurfaceModel` gives
the horizontal acceleration of a point of inertance M on the centre surface z = f(x, y) (spin
s = 0, physics.md §6 chart form) and its inverse, the horizontal force that produces a wanted
acceleration. The estimators add its difference to the flat model as an extra input held over
each step; the controllers use it for gravity feed-forward.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from magman.geometry.profiles import ArcRimProfile, FlatProfile, ParabolicRimProfile, centre_profile

from .kernels import zoh_coefficients  # one ZOH formula for the Python and the compiled estimators

Array = NDArray[np.float64]

#: Standard gravity (m/s^2).
GRAVITY = 9.81


@dataclass(frozen=True)
class AxisModel:
    """Per-axis linear model of one ball, identical on x and y.

    Parameters
    ----------
    inertance : float
        M = (1 + k) m (kg): force per acceleration of the rolling ball.
    drag : float
        Viscous drag b (kg/s) assumed by the model (0 = the thesis's pure double integrator).
    bias : bool
        Add a constant bias-acceleration state (third state), estimated from the measurements.
    """

    inertance: float
    drag: float = 0.0
    bias: bool = False

    @property
    def size(self) -> int:
        """Number of states per axis (2, or 3 with the bias state)."""
        return 3 if self.bias else 2

    @property
    def decay(self) -> float:
        """a = b / M (1/s)."""
        return self.drag / self.inertance

    def matrices(self, dt: float) -> tuple[Array, Array]:
        """(Phi (n, n), Gamma (n,)) of the exact zero-order-hold discretization over ``dt``.

        Gamma multiplies the held acceleration input u = F / M.
        """
        phi01, phi11, g0, g1 = zoh_coefficients(self.decay, float(dt))
        n = self.size
        phi = np.eye(n)
        phi[0, 1] = phi01
        phi[1, 1] = phi11
        gamma = np.zeros(n)
        gamma[0] = g0
        gamma[1] = g1
        if self.bias:
            phi[0, 2] = gamma[0]
            phi[1, 2] = gamma[1]
        return phi, gamma

    def continuous(self) -> tuple[Array, Array]:
        """(A (n, n), B (n,)) of the continuous model, B for the acceleration input."""
        n = self.size
        a_matrix = np.zeros((n, n))
        a_matrix[0, 1] = 1.0
        a_matrix[1, 1] = -self.decay
        if self.bias:
            a_matrix[1, 2] = 1.0
        b_vector = np.zeros(n)
        b_vector[1] = 1.0
        return a_matrix, b_vector

    @property
    def output(self) -> Array:
        """C (1, n): the position is measured."""
        c = np.zeros((1, self.size))
        c[0, 0] = 1.0
        return c


@dataclass(frozen=True)
class SurfaceModel:
    """Simplified (spin-free) model of one ball on the centre surface, in horizontal coordinates.

    With z = f(q), q = (x, y), g = grad f, H = hess f and Q = qdot^T H qdot, a point of
    inertance M = (1 + k) m pulled by gravity m g_0 and a horizontal force F obeys
    (physics.md §6, s = 0)

        (I + g g^T) qddot = (F - m g_0 g) / M - g Q.

    On the flat (g = 0, H = 0) this is qddot = F / M. :meth:`force_for` inverts it.

    Parameters
    ----------
    mass, inertance : float
        m and M = (1 + k) m (kg).
    profile : Profile
        Centre-surface meridian profile (``magman.geometry.centre_profile``).
    gravity : float
        g_0 (m/s^2).
    """

    mass: float
    inertance: float
    profile: object
    gravity: float = GRAVITY
    flat_radius: float = field(default=0.0)

    @classmethod
    def from_platform(cls, platform, ball_index: int = 0) -> SurfaceModel:
        ball = platform.balls[ball_index]
        profile = centre_profile(platform.surface, ball.radius)
        flat = profile.join_radius if profile.join_radius is not None else profile.rho_max
        return cls(
            mass=ball.mass,
            inertance=(1.0 + ball.inertia_factor) * ball.mass,
            profile=profile,
            flat_radius=float(flat),
        )

    # -- one point, plain floats: the controllers' hot path --------------------------------------------

    def radial(self, rho: float) -> tuple[float, float, float]:
        """(z, z', z'') of the meridian at one radius, closed form for the standard profiles."""
        profile = self.profile
        if isinstance(profile, ArcRimProfile):
            u = rho - profile.flat_radius
            if u <= 0.0:
                return profile.z0, 0.0, 0.0
            r2 = profile.arc_radius * profile.arc_radius
            w2 = max(r2 - u * u, 1e-300)
            w = math.sqrt(w2)
            return profile.z0 + profile.arc_radius - w, u / w, r2 / (w2 * w)
        if isinstance(profile, FlatProfile):
            return profile.z0, 0.0, 0.0
        if isinstance(profile, ParabolicRimProfile):
            u = rho - profile.flat_radius
            if u <= 0.0:
                return profile.z0, 0.0, 0.0
            return profile.z0 + profile.coefficient * u * u, 2.0 * profile.coefficient * u, 2.0 * profile.coefficient
        z, zp, zpp = (float(f(np.array(rho))) for f in (profile.height, profile.slope, profile.second))
        return z, zp, zpp

    def _point(self, x: float, y: float, vx: float, vy: float):
        """Gradient (gx, gy) and curvature term Q = v^T H v at one point."""
        rho = math.hypot(x, y)
        _, zp, zpp = self.radial(rho)
        if rho < 1e-12:
            return 0.0, 0.0, zpp * (vx * vx + vy * vy)
        ex, ey = x / rho, y / rho
        radial_speed = vx * ex + vy * ey
        curvature = zpp * radial_speed * radial_speed + zp / rho * (vx * vx + vy * vy - radial_speed * radial_speed)
        return zp * ex, zp * ey, curvature

    @staticmethod
    def _is_point(*arrays) -> bool:
        for a in arrays:
            shape = a.shape if isinstance(a, np.ndarray) else np.shape(a)
            if shape != (2,):
                return False
        return True

    # -- any shape --------------------------------------------------------------------------------------

    def height(self, position: ArrayLike) -> Array:
        """Centre height z = f(q) (m, world frame: 0 on the flat)."""
        if self._is_point(position):
            return np.float64(self.radial(math.hypot(float(position[0]), float(position[1])))[0])
        return self.profile.height_xy(position)

    def gravity_force(self, position: ArrayLike) -> Array:
        """m g_0 grad f: the horizontal force that holds the ball at rest at ``position`` (..., 2).

        Along the meridian it is m g_0 tan(alpha): its tangential part F cos(alpha) balances the
        slope force m g_0 sin(alpha). Zero on the flat.
        """
        if self._is_point(position):
            return np.array(self.gravity_force_floats(float(position[0]), float(position[1])))
        return self.mass * self.gravity * self.profile.gradient_xy(position)

    def gravity_force_floats(self, x: float, y: float) -> tuple[float, float]:
        """:meth:`gravity_force` at one point (x, y) as two floats (the controllers' hot path)."""
        gx, gy, _ = self._point(x, y, 0.0, 0.0)
        weight = self.mass * self.gravity
        return weight * gx, weight * gy

    def acceleration(self, position: ArrayLike, velocity: ArrayLike, force: ArrayLike) -> Array:
        """Horizontal acceleration qddot (..., 2) under the horizontal force ``force`` (N)."""
        if self._is_point(position, velocity, force):
            vx, vy = float(velocity[0]), float(velocity[1])
            gx, gy, curvature = self._point(float(position[0]), float(position[1]), vx, vy)
            weight = self.mass * self.gravity
            rx = (float(force[0]) - weight * gx) / self.inertance - gx * curvature
            ry = (float(force[1]) - weight * gy) / self.inertance - gy * curvature
            k = (gx * rx + gy * ry) / (1.0 + gx * gx + gy * gy)
            return np.array([rx - gx * k, ry - gy * k])
        q = np.asarray(position, dtype=float)
        v = np.asarray(velocity, dtype=float)
        g = self.profile.gradient_xy(q)
        h = self.profile.hessian_xy(q)
        curvature = np.einsum("...i,...ij,...j->...", v, h, v)
        rhs = (np.asarray(force, dtype=float) - self.mass * self.gravity * g) / self.inertance
        rhs = rhs - g * curvature[..., None]
        # (I + g g^T)^-1 = I - g g^T / (1 + |g|^2)
        gg = np.einsum("...i,...i->...", g, g)
        return rhs - g * (np.einsum("...i,...i->...", g, rhs) / (1.0 + gg))[..., None]

    def force_for(self, position: ArrayLike, velocity: ArrayLike, acceleration: ArrayLike) -> Array:
        """Horizontal force (..., 2) that gives the horizontal acceleration ``acceleration``.

        F = M ((I + g g^T) qddot + g Q) + m g_0 g.
        """
        if self._is_point(position, velocity, acceleration):
            ax, ay = float(acceleration[0]), float(acceleration[1])
            gx, gy, curvature = self._point(float(position[0]), float(position[1]),
                                            float(velocity[0]), float(velocity[1]))
            k = gx * ax + gy * ay + curvature
            weight = self.mass * self.gravity
            return np.array([self.inertance * (ax + gx * k) + weight * gx,
                             self.inertance * (ay + gy * k) + weight * gy])
        q = np.asarray(position, dtype=float)
        v = np.asarray(velocity, dtype=float)
        a = np.asarray(acceleration, dtype=float)
        g = self.profile.gradient_xy(q)
        h = self.profile.hessian_xy(q)
        curvature = np.einsum("...i,...ij,...j->...", v, h, v)
        ga = np.einsum("...i,...i->...", g, a)
        return self.inertance * (a + g * (ga + curvature)[..., None]) + self.mass * self.gravity * g

    def rim_acceleration(self, position: ArrayLike, velocity: ArrayLike, force: ArrayLike) -> Array:
        """What the surface adds to the flat model's F / M (zero on the flat), (..., 2)."""
        return self.acceleration(position, velocity, force) - np.asarray(force, dtype=float) / self.inertance

    def on_flat(self, position: ArrayLike) -> NDArray[np.bool_]:
        """True where the ball is on the flat region (rho <= flat radius)."""
        if self._is_point(position):
            return math.hypot(float(position[0]), float(position[1])) <= self.flat_radius
        q = np.asarray(position, dtype=float)
        return np.hypot(q[..., 0], q[..., 1]) <= self.flat_radius
