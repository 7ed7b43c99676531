"""Energy relations of radial motion on the bowl (simplified model, spin-free rolling).

A ball rolling radially keeps E = (1 + k) m |v|^2 / 2 + m g z (7/10 m v^2 + m g z for k = 2/5):

* a ball leaving the flat at speed v climbs to h = (1 + k) v^2 / (2 g) (7 v^2 / (10 g));
* the frictionless radial oscillation at flat speed v has the period
  P = 4 R / v + 4 t_rim, t_rim = int_R^rho_turn drho / rhodot, rhodot = sqrt((v^2 - 2 g z/(1+k)) / (1 + z'^2));
* with viscous drag b and rolling resistance mu_r the climb loses energy,
  dK/dsigma = -m g sin(alpha) - b sigmadot - mu_r m g cos(alpha) along the meridian arc sigma, so the
  exit speed for a wanted apex comes from integrating that backwards from the apex (K = 0) to
  the flat's edge (:func:`exit_speed_for_apex`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.integrate
import scipy.optimize

from magman.errors import MagmanError
from magman.estimation.model import SurfaceModel


def climb_height(speed: float, inertia_factor: float = 0.4, gravity: float = 9.81) -> float:
    """h = (1 + k) v^2 / (2 g): how high a ball of flat ``speed`` v climbs without losses (m).

    ``inertia_factor`` is k (2/5 for a homogeneous ball), ``gravity`` g (m/s^2).
    """
    return (1.0 + inertia_factor) * speed**2 / (2.0 * gravity)


def speed_for_height(height: float, inertia_factor: float = 0.4, gravity: float = 9.81) -> float:
    """v = sqrt(2 g h / (1 + k)): flat speed that climbs exactly to ``height`` h without losses (m/s).

    ``inertia_factor`` is k, ``gravity`` g (m/s^2).
    """
    return float(np.sqrt(2.0 * gravity * max(height, 0.0) / (1.0 + inertia_factor)))


def _k(surface: SurfaceModel) -> float:
    return surface.inertance / surface.mass - 1.0


def turning_radius(surface: SurfaceModel, speed: float) -> float:
    """Radius where a frictionless ball of flat speed ``speed`` turns on the rim (m).

    Raises MagmanError if it would pass the surface's edge (the ball escapes).
    """
    h = climb_height(speed, _k(surface), surface.gravity)
    profile = surface.profile
    top = float(profile.height(profile.rho_max))
    if h >= top:
        raise MagmanError(
            f"speed = {speed:.3g} m/s: the ball would climb {1e3 * h:.1f} mm, above the rim's "
            f"{1e3 * top:.1f} mm, and leave the surface"
        )
    if h <= 0:
        return surface.flat_radius
    return float(scipy.optimize.brentq(lambda r: float(profile.height(r)) - h, surface.flat_radius, profile.rho_max))


def rim_time(surface: SurfaceModel, speed: float) -> float:
    """Time from the flat's edge up to the turning point, frictionless (s)."""
    rho_turn = turning_radius(surface, speed)
    span = rho_turn - surface.flat_radius
    if span <= 0:
        return 0.0
    profile = surface.profile
    k = _k(surface)

    # rho = rho_turn - u^2 removes the 1/sqrt singularity at the turning point.
    def integrand(u):
        rho = rho_turn - u * u
        energy = speed**2 - 2.0 * surface.gravity * float(profile.height(rho)) / (1.0 + k)
        slope = float(profile.slope(rho))
        rate = np.sqrt(max(energy, 1e-300) / (1.0 + slope * slope))
        return 2.0 * u / rate

    value, _ = scipy.integrate.quad(integrand, 0.0, np.sqrt(span), limit=200)
    return float(value)


def radial_period(surface: SurfaceModel, speed: float) -> float:
    """Period of the frictionless radial oscillation through the centre at flat ``speed`` v (s).

    ``surface`` is the ball's :class:`SurfaceModel` (profile, masses, gravity).
    """
    if speed <= 0:
        raise MagmanError(f"speed = {speed}: must be > 0")
    return 4.0 * surface.flat_radius / speed + 4.0 * rim_time(surface, speed)


@dataclass(frozen=True)
class ExitSpeed:
    """Flat-exit speed for a commanded apex height, with and without the rim-side losses."""

    apex_height: float
    apex_radius: float
    lossless: float
    with_losses: float


def exit_speed_for_apex(
    surface: SurfaceModel,
    apex_height: float,
    drag: float = 0.0,
    rolling_resistance: float = 0.0,
) -> ExitSpeed:
    """Speed at the flat's edge (rho = R) that brings the ball to rest at ``apex_height`` (m).

    Integrates the kinetic energy K(rho) backwards from the apex (K = 0) to rho = R:
    dK/drho = -(m g z' + (b sqrt(2 K / M) + mu_r m g / w) w), w = sqrt(1 + z'^2)
    (dsigma = w drho, cos(alpha) = 1/w).

    Parameters
    ----------
    surface : SurfaceModel
        The ball on the centre surface.
    apex_height : float
        Wanted centre height at the turning point (m above the flat).
    drag : float
        Viscous drag b (kg/s) on the climb.
    rolling_resistance : float
        Rolling-resistance coefficient mu_r (force mu_r times the normal load).
    """
    profile = surface.profile
    top = float(profile.height(profile.rho_max))
    if not (0.0 < apex_height < top):
        raise MagmanError(
            f"apex height = {1e3 * apex_height:.2f} mm: must lie between 0 and the rim top "
            f"{1e3 * top:.2f} mm (centre height above the flat)"
        )
    rho_apex = float(scipy.optimize.brentq(lambda r: float(profile.height(r)) - apex_height, surface.flat_radius,
                                           profile.rho_max))
    m, big_m, g = surface.mass, surface.inertance, surface.gravity

    def rate(rho, state):
        kinetic = max(state[0], 0.0)
        slope = float(profile.slope(rho))
        w = np.sqrt(1.0 + slope * slope)
        loss = drag * np.sqrt(2.0 * kinetic / big_m) * w + rolling_resistance * m * g
        return [-(m * g * slope + loss)]

    solution = scipy.integrate.solve_ivp(rate, (rho_apex, surface.flat_radius), [0.0], rtol=1e-9, atol=1e-14)
    kinetic = float(solution.y[0, -1])
    return ExitSpeed(
        apex_height=apex_height,
        apex_radius=rho_apex,
        lossless=speed_for_height(apex_height, _k(surface), g),
        with_losses=float(np.sqrt(2.0 * max(kinetic, 0.0) / big_m)),
    )
