"""The no-slip cap: keep the requested force inside what friction lets a rolling ball take (physics.md §6, §6a).

A ball rolls while the friction its rolling needs, |N_t|, stays below mu_s times the normal load.
Through its centre act the coils and gravity; with the rolling inertance the contact has to carry

    |N_t| = (k / (1 + k)) |F_t|,     F_t = F_coil,t + F_gravity,t

(the spin's gyroscopic term and the centripetal load are left out: on the flat they vanish, on the
bowl the centripetal term only adds load, so leaving it out is on the safe side). The normal load
is the weight's normal part plus the coils' downward pull P of the 3-D coil law at the ball's true
height (physics.md §3), which the allocation's own planar model does not contain:

    N = m g cos(alpha) + P(w),    P(w) = |c| sum_k w_k z / (|p - c_k|^2 + z^2)^3.

The cap asks that (k / (1 + k)) |F + G_t| <= margin mu_k N for the allocated force F (``margin`` a
fraction below 1 for model error): mu_k <= mu_s rather than mu_s, because a ball that slides all the
same (a disturbance, an estimate off by a millimetre near a coil) grips again only where kinetic
friction can carry what rolling needs (a fast figure eight on the realistic plant with mu_s = 0.03
slid 2.9 s of 8 with a cap at mu_s, 1.2 s with one at mu_k; without the effects the cap does not
model, drag, rolling resistance, bumps and tilt, none). The pull depends on the weights and the weights on the request,
so it is a fixed point: :class:`NoSlipCap` checks an allocation, and when a ball would slip the
allocator scales that ball's request by the largest factor s in [0, 1] with
(k / (1 + k)) |s F + G_t| = margin mu_k (m g cos(alpha) + s P) (the pull taken proportional to the
force, as it is for a fixed set of coils) and solves again, a few times at most
(:data:`CAP_ITERATIONS`); the result's status is then "slip-capped".
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from magman.geometry.profiles import centre_profile

GRAVITY = 9.81
CAP_ITERATIONS = 3


@nb.njit(cache=True, error_model="numpy")
def pull_and_force(positions, heights, w, coils, scale):
    """(B,) downward pull P and (B, 2) horizontal force of the 3-D coil law under weights ``w`` (K,).

    ``heights`` (B,) centre heights above the coil plane, ``scale`` (B,) c * force_scale per ball.
    """
    count = positions.shape[0]
    pull = np.zeros(count)
    force = np.zeros((count, 2))
    for b in range(count):
        z = heights[b]
        for j in range(coils.shape[0]):
            if w[j] == 0.0:
                continue
            rx = positions[b, 0] - coils[j, 0]
            ry = positions[b, 1] - coils[j, 1]
            q = rx * rx + ry * ry + z * z
            gain = scale[b] * w[j] / (q * q * q)
            force[b, 0] += gain * rx
            force[b, 1] += gain * ry
            pull[b] -= gain * z
    return pull, force


class NoSlipCap:
    """The rolling friction limit of each ball of an allocation (one Allocator's balls), with mu = min(mu_s, mu_k).

    ``platform``: the platform with its balls (mass, radius, inertia factor, coil force scale),
    ``plant.static_friction`` and the centre surfaces; ``margin`` the fraction of mu N allowed.
    """

    def __init__(self, platform, coils: np.ndarray, scale: np.ndarray, coil_height: float, margin: float):
        balls = platform.balls
        self.mass = np.array([b.mass for b in balls])
        self.share = np.array([b.inertia_factor / (1.0 + b.inertia_factor) for b in balls])
        # the kinetic coefficient (<= mu_s): a ball that slid all the same grips again only where
        # kinetic friction can carry what rolling needs
        self.mu = float(min(platform.plant.static_friction, platform.plant.kinetic_friction))
        self.margin = float(margin)
        self.profiles = [centre_profile(platform.surface, b.radius) for b in balls]
        self.coils = np.ascontiguousarray(coils, dtype=float)
        self.scale = np.ascontiguousarray(scale, dtype=float)
        self.coil_height = float(coil_height)

    def slopes(self, positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(B,) slope angle alpha and (B, 2) horizontal unit vector outward at each ball."""
        rho = np.hypot(positions[:, 0], positions[:, 1])
        slope = np.array([math.atan(float(p.slope(np.array(r)))) for p, r in zip(self.profiles, rho)])
        outward = np.zeros_like(positions)
        inside = rho > 1e-12
        outward[inside] = positions[inside] / rho[inside, None]
        return slope, outward

    def factors(self, positions, heights, w, applied) -> np.ndarray:
        """(B,) scale factors in [0, 1] for the requests (1 where the allocation ``w`` keeps the ball rolling).

        ``heights`` (B,) above the coil plane at which the plant feels the coils (the 3-D law),
        ``applied`` (B, 2) the allocation's horizontal force.
        """
        positions = np.ascontiguousarray(positions, dtype=float)
        alpha, outward = self.slopes(positions)
        true_heights = self.coil_height + np.array([float(p.height(np.array(r))) for p, r in
                                                    zip(self.profiles, np.hypot(positions[:, 0], positions[:, 1]))])
        if heights is not None:
            true_heights = np.asarray(heights, dtype=float)
        pull, _ = pull_and_force(positions, true_heights, np.ascontiguousarray(w, dtype=float), self.coils,
                                 self.scale)
        pull = np.maximum(pull, 0.0)
        # gravity's tangential part, horizontal projection, downhill (inward on the bowl)
        gravity_t = -(self.mass * GRAVITY * np.sin(alpha) * np.cos(alpha))[:, None] * outward
        limit0 = self.margin * self.mu * self.mass * GRAVITY * np.cos(alpha) / self.share
        limit1 = self.margin * self.mu * pull / self.share
        factors = np.ones(len(positions))
        for b in range(len(positions)):
            F, G = np.asarray(applied[b], dtype=float), gravity_t[b]
            if np.hypot(*(F + G)) <= limit0[b] + limit1[b]:
                continue
            # |s F + G| = limit0 + s limit1: (F.F - l1^2) s^2 + 2 (F.G - l0 l1) s + G.G - l0^2 = 0
            a = F @ F - limit1[b] ** 2
            half_b = F @ G - limit0[b] * limit1[b]
            c = G @ G - limit0[b] ** 2
            if c >= 0.0:  # gravity alone demands more than friction gives: no coil force helps
                factors[b] = 0.0
                continue
            if abs(a) < 1e-300:
                root = -c / (2.0 * half_b) if half_b > 0 else 1.0
            else:
                disc = max(half_b * half_b - a * c, 0.0)
                root = (-half_b + math.sqrt(disc)) / a if a > 0 else (-half_b - math.sqrt(disc)) / a
            factors[b] = min(max(root, 0.0), 1.0)
        return factors
