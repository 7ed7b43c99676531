"""The phase of a ball's oscillation along its axis: an action-angle map of the frictionless orbit.

Used by the cascade controller of synchronized oscillations (:mod:`magman.control.cascade`). The
phase phi (0 at the centre crossing in the +axis direction, pi/2 at the + apex, ...) is computed
from the ball's axial position and speed on the real meridian profile: the energy speed
V^2 = v^2 (1 + z'^2) + 2 g z / (1 + k), the time from the centre |s| / V on the flat and a tabulated
rim time, so the phase advances uniformly in time on a frictionless orbit and two balls on the
same orbit a quarter period apart stay exactly 90 deg apart all along the cycle.

:class:`OrbitPhase` keeps its scalars and tables in one float arena (:func:`orbit_layout`, a
:class:`~magman.packing.PackedLayout`); :func:`orbit_phase_kernel` reads any arena whose layout
starts with the orbit's fields (the cascade controller's does), through the layout's table.
"""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from magman.errors import ConfigError
from magman.geometry.profiles import FlatProfile, centre_profile
from magman.packing import PackedLayout, field1, field2

Array = NDArray[np.float64]

GRAVITY = 9.81
TWO_PI = 2.0 * np.pi


def wrap_angle(angle: ArrayLike) -> Array:
    """Angle wrapped to [-pi, pi)."""
    return (np.asarray(angle, dtype=float) + np.pi) % TWO_PI - np.pi


def phase_plane_angle(position: ArrayLike, velocity: ArrayLike, amplitude: ArrayLike, peak_speed: ArrayLike) -> Array:
    """Phase of an oscillation from its phase-plane angle, in [0, 2 pi).

    phi = atan2(s / A, v / V): exact for a harmonic oscillation s = A sin(phi), v = V cos(phi)
    (V = A omega). For the bowl's non-harmonic orbit it is exact only at the centre crossings and
    apexes; :class:`OrbitPhase` is uniform in time there too.
    """
    s = np.asarray(position, dtype=float) / np.asarray(amplitude, dtype=float)
    v = np.asarray(velocity, dtype=float) / np.asarray(peak_speed, dtype=float)
    return np.arctan2(s, v) % TWO_PI


@numba.njit(cache=True, inline="always")
def _uniform_interp(x, x0, step, table):
    """Linear interpolation in a table sampled at x0 + k step, clamped at both ends."""
    f = (x - x0) / step
    n = table.shape[0]
    if f <= 0.0:
        return table[0]
    if f >= n - 1:
        return table[n - 1]
    i = int(f)
    w = f - i
    return (1.0 - w) * table[i] + w * table[i + 1]

#: The orbit map's scalars: the steps of its z(rho) table (from rho = 0) and of its speed grid (from
#: ``speed0``), the flat's radius R and the energy gain 2 g / (1 + k).
ORBIT = PackedLayout("orbit phase scalars", rho_step=(), speed0=(), speed_step=(), flat_radius=(), energy_gain=())
_O_RHO_STEP, _O_SPEED0, _O_SPEED_STEP = map(ORBIT.offset, ("rho_step", "speed0", "speed_step"))
_O_FLAT_RADIUS, _O_ENERGY_GAIN = ORBIT.offset("flat_radius"), ORBIT.offset("energy_gain")


def orbit_layout(rho_samples: int, speeds: int, sigma_samples: int) -> PackedLayout:
    """The arena of an :class:`OrbitPhase`: its scalars, the z and z' tables over rho, and per speed
    the apex, the rim time from the flat's edge over the sigma grid, and the rim time to the apex."""
    return PackedLayout("orbit phase", orbit=ORBIT.size, z_table=rho_samples, zp_table=rho_samples, apex=speeds,
                        rim_time=(speeds, sigma_samples), rim_apex=speeds)


# Field numbers (rows of the table) of the orbit's fields, the same in every arena that starts with them.
_ORBIT = orbit_layout(2, 2, 2)
_F_ORBIT, _F_Z_TABLE, _F_ZP_TABLE = map(_ORBIT.index, ("orbit", "z_table", "zp_table"))
_F_APEX, _F_RIM_TIME, _F_RIM_APEX = map(_ORBIT.index, ("apex", "rim_time", "rim_apex"))


@numba.njit(cache=True)
def orbit_phase_kernel(arena, table, s, v, out):
    """Scalar loop of :meth:`OrbitPhase.estimate` (same math, no temporaries).

    ``arena`` begins with an :func:`orbit_layout` (an orbit's own arena or a cascade's); for the
    axial positions ``s`` and chart velocities ``v`` (n,) it writes the phase, the energy speed and
    the amplitude into the rows of ``out`` (3, n).
    """
    orbit = field1(arena, table, _F_ORBIT)
    rho_step, speed0, speed_step = orbit[_O_RHO_STEP], orbit[_O_SPEED0], orbit[_O_SPEED_STEP]
    flat_radius, energy_gain = orbit[_O_FLAT_RADIUS], orbit[_O_ENERGY_GAIN]
    z_table, zp_table = field1(arena, table, _F_Z_TABLE), field1(arena, table, _F_ZP_TABLE)
    apex, rim_apex = field1(arena, table, _F_APEX), field1(arena, table, _F_RIM_APEX)
    rim_time = field2(arena, table, _F_RIM_TIME)
    phase, speed, amplitude = out[0], out[1], out[2]
    n_speed = apex.shape[0]
    n_sigma = rim_time.shape[1]
    for b in range(s.shape[0]):
        rho = abs(s[b])
        zp = _uniform_interp(rho, 0.0, rho_step, zp_table)
        z = _uniform_interp(rho, 0.0, rho_step, z_table)
        V = np.sqrt(v[b] * v[b] * (1.0 + zp * zp) + energy_gain * z)
        speed[b] = V
        vc = min(max(V, speed0), speed0 + speed_step * (n_speed - 1))
        a = _uniform_interp(vc, speed0, speed_step, apex)
        amplitude[b] = a
        t_apex = _uniform_interp(vc, speed0, speed_step, rim_apex)
        quarter = flat_radius / vc + t_apex
        if rho <= flat_radius:
            tau = rho / vc
        else:
            sigma = np.sqrt(min(max((a - rho) / max(a - flat_radius, 1e-12), 0.0), 1.0))
            fi = (vc - speed0) / speed_step
            i0 = min(int(fi), n_speed - 2)
            wf = fi - i0
            sj = sigma * (n_sigma - 1)
            j0 = min(int(sj), n_sigma - 2)
            ws = sj - j0
            rim = (1.0 - wf) * ((1.0 - ws) * rim_time[i0, j0] + ws * rim_time[i0, j0 + 1]) + wf * (
                (1.0 - ws) * rim_time[i0 + 1, j0] + ws * rim_time[i0 + 1, j0 + 1])
            tau = flat_radius / vc + rim
        frac = min(max(tau / quarter, 0.0), 1.0) * (np.pi / 2)
        outward = s[b] * v[b] >= 0.0
        if s[b] >= 0.0:
            ph = frac if outward else np.pi - frac
        else:
            ph = np.pi + frac if outward else TWO_PI - frac
        phase[b] = ph % TWO_PI


class OrbitPhase:
    """Action-angle phase of radial oscillations on a surface of revolution (frictionless orbit).

    Along a radial axis (chart coordinate s, chart velocity v) the rolling ball's energy per unit
    inertance gives the *energy speed* V, the speed it has on the flat:

        V^2 = v^2 (1 + z'(|s|)^2) + (10 / 7) g z(|s|)       (k = 2/5; in general 2 g z / (1 + k))

    On the flat the ball moves at V, so the time from the centre is |s| / V; on the rim it is
    R / V + t_rim(|s|, V) with t_rim = int_R^|s| sqrt(1 + z'^2) / sqrt(V^2 - 2 g z / (1 + k)) drho,
    tabulated once over (V, sigma) with the substitution rho = rho_apex - (rho_apex - R) sigma^2
    that removes the turning-point singularity. The quarter period is Q(V) = R / V + t_rim(apex),
    and the phase is phi = (pi / 2) tau / Q in the first quadrant, mirrored into the others.

    Parameters
    ----------
    platform
        Surface and ball (``ball``-th ball of the platform) define the centre profile.
    ball
        Index of the ball whose radius / inertia factor is used.
    samples
        Points of the sigma grid of the rim-time table (the speed grid has 64 points from
        0.03 m/s to 97 % of the escape speed).
    """

    def __init__(self, platform, ball: int = 0, *, samples: int = 96):
        ball_cfg = platform.balls[min(ball, len(platform.balls) - 1)]
        profile = centre_profile(platform.surface, ball_cfg.radius)
        if isinstance(profile, FlatProfile) or profile.join_radius is None:
            raise ConfigError(f"surface.kind = {platform.surface.kind!r}: oscillation phase needs a rim "
                              "(bowl or parabolic)")
        self.profile = profile
        self.flat_radius = float(profile.join_radius)
        self.energy_gain = 2.0 * GRAVITY / (1.0 + ball_cfg.inertia_factor)
        rho = np.linspace(self.flat_radius, profile.rho_max, 2001)
        z = profile.height(rho)
        self._rho_grid, self._z_grid = rho, z
        escape = float(np.sqrt(self.energy_gain * z[-1]))
        grid = np.linspace(0.03, 0.97 * escape, 64)
        self.speeds = grid
        self.escape_speed = escape
        apex = np.interp(grid**2 / self.energy_gain, z, rho)  # z is increasing on the rim
        # sigma in [0, 1]: 1 at the flat edge, 0 at the apex; midpoint rule removes the 0/0 there.
        sigma = np.linspace(0.0, 1.0, samples + 1)
        mid = 0.5 * (sigma[1:] + sigma[:-1])
        span = (apex - self.flat_radius)[:, None]
        rho_mid = apex[:, None] - span * mid**2
        zp = profile.slope(rho_mid)
        kinetic = np.maximum(grid[:, None] ** 2 - self.energy_gain * profile.height(rho_mid), 0.0)
        # d rho = -2 span sigma d sigma; integrand sqrt(1+z'^2) / sqrt(kinetic) finite as sigma -> 0
        # because kinetic ~ sigma^2 near the apex.
        dt = 2.0 * span * mid * np.sqrt(1.0 + zp**2) / np.sqrt(np.maximum(kinetic, 1e-30)) * (sigma[1] - sigma[0])
        # time from the flat edge (sigma = 1) to sigma: cumulative from the top of the sigma grid
        from_edge = np.concatenate([np.cumsum(dt[:, ::-1], axis=1)[:, ::-1], np.zeros((grid.size, 1))], axis=1)
        self._sigma = sigma
        # Fine tables of z and z' for the hot path (np.interp is several times faster than the
        # profile's exact formulas with their clipping; the error is below 1e-8 m).
        self._rho_table = np.linspace(0.0, profile.rho_max, 4001)
        # The compiled map reads everything from one arena; the arrays below are its fields' views.
        self.layout = orbit_layout(self._rho_table.size, grid.size, from_edge.shape[1])
        """Fields of the orbit map's arena (:func:`orbit_layout`); its tables do not change after construction."""
        self.arena, views = self.layout.pack({
            "orbit": ORBIT.pack({
                "rho_step": float(self._rho_table[1] - self._rho_table[0]), "speed0": grid[0],
                "speed_step": grid[1] - grid[0], "flat_radius": self.flat_radius, "energy_gain": self.energy_gain,
            })[0],
            "z_table": profile.height(self._rho_table), "zp_table": profile.slope(self._rho_table), "apex": apex,
            "rim_time": from_edge, "rim_apex": from_edge[:, 0],
        })
        self._kernel_table = np.array(self.layout.table)  # writable: read-only arrays dispatch more slowly
        self.apex = views.apex
        self._rim_time = views.rim_time  # (V, sigma): time from the flat edge to the point sigma
        self.rim_time_to_apex = views.rim_apex
        self._z_table, self._zp_table = views.z_table, views.zp_table

    def quarter_period(self, speed: ArrayLike) -> Array:
        """Q(V): time from the centre crossing to the apex (s) for energy speed V."""
        v = np.clip(np.asarray(speed, dtype=float), self.speeds[0], self.speeds[-1])
        return self.flat_radius / v + np.interp(v, self.speeds, self.rim_time_to_apex)

    def period(self, speed: ArrayLike) -> Array:
        """Full oscillation period 4 Q(V) (s)."""
        return 4.0 * self.quarter_period(speed)

    def energy_speed(self, position: ArrayLike, velocity: ArrayLike) -> Array:
        """V from the axial position and chart velocity (m/s)."""
        rho = np.abs(np.asarray(position, dtype=float))
        v = np.asarray(velocity, dtype=float)
        zp = np.interp(rho, self._rho_table, self._zp_table)
        return np.sqrt(v * v * (1.0 + zp * zp) + self.energy_gain * np.interp(rho, self._rho_table, self._z_table))

    def amplitude(self, speed: ArrayLike) -> Array:
        """Apex radius rho_apex(V) of the frictionless orbit (m)."""
        return np.interp(np.asarray(speed, dtype=float), self.speeds, self.apex)

    def estimate(self, position: ArrayLike, velocity: ArrayLike) -> tuple[Array, Array, Array]:
        """(phase in [0, 2 pi), energy speed V, amplitude rho_apex) for axial (s, v), any shape."""
        s = np.asarray(position, dtype=float)
        v = np.broadcast_to(np.asarray(velocity, dtype=float), s.shape)
        flat_s = np.ascontiguousarray(s.reshape(-1))
        flat_v = np.ascontiguousarray(v.reshape(-1))
        out = np.empty((3, flat_s.size))
        orbit_phase_kernel(self.arena, self._kernel_table, flat_s, flat_v, out)
        phase, speed, amplitude = out
        return phase.reshape(s.shape), speed.reshape(s.shape), amplitude.reshape(s.shape)
