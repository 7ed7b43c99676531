"""Collision avoidance of several balls: an exponential control-barrier constraint per pair.

For balls i, j with centres p_i, p_j (horizontal chart) define the barrier

    h_ij = |p_i - p_j|^2 - d_min^2            (h >= 0: the pair keeps its distance)
    hdot = 2 dp . dv
    hddot = 2 |dv|^2 + 2 dp . (a_i - a_j)

with dp = p_i - p_j, dv = v_i - v_j. The acceleration of a rolling ball on the flat is
a_i = alpha_i (F_i + D_i) with alpha_i = 1 / ((1 + k) m_i) = 5 / (7 m_i), F_i the coil force and
D_i the forces the controller knows of but does not choose (viscous drag -b v_i, gravity along
the rim, the mutual attraction of close balls). Requiring the second-order (exponential) CBF
condition

    hddot + 2 lam hdot + lam^2 h >= 0

makes h(t) >= 0 forward invariant whenever it holds (the error dynamics of h are those of a
critically damped (s + lam)^2 system). It is linear in the coil forces:

    2 dp . (alpha_i F_i - alpha_j F_j)
        >= -2 |dv|^2 - 2 dp . (alpha_i D_i - alpha_j D_j) - 2 lam hdot - lam^2 h

which is one row of contract A's ``LinearForceConstraints`` on the stacked forces
[F0x, F0y, F1x, F1y, ...]. The allocation QP takes the rows as *soft* constraints with a large
slack weight: it never becomes infeasible, and it gives up the nominal task (the desired forces)
long before it gives up distance, so a nominal controller cannot talk it out of keeping apart.

The camera delay and the finite control rate make the estimate late by a few milliseconds, so
``d_min`` should carry a margin over the contact distance r_i + r_j (default: 6 mm).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from magman.geometry.profiles import centre_profile

Array = NDArray[np.float64]

GRAVITY = 9.81


def pair_indices(ball_count: int) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """Indices (i, j), i < j, of every pair of ``ball_count`` balls, in row-major order."""
    i, j = np.triu_indices(ball_count, k=1)
    return i.astype(np.intp), j.astype(np.intp)


class PairBarrier:
    """Builds the exponential-CBF rows for every pair of balls, vectorized over pairs.

    Parameters
    ----------
    platform
        The controller's (nominal) platform; ball count, masses, radii, inertia factors and the
        plant's drag / attraction model come from it.
    ball_count
        Number of balls B (>= 2).
    margin
        Extra distance over contact (m): d_min = r_i + r_j + margin.
    rate
        lam of the critically damped barrier dynamics (1/s). Larger allows closer, faster
        approaches; smaller reacts earlier and needs less force.
    slack_weight
        Weight of the slack of the soft constraint in the allocation QP (see contract A).
    drag
        Viscous drag b (kg/s) the controller assumes; default ``platform.plant.viscous_drag``.
    include_gravity
        Add the tangential gravity of the rim to the known accelerations.
    """

    def __init__(
        self,
        platform,
        ball_count: int,
        *,
        margin: float = 0.006,
        rate: float = 5.0,
        slack_weight: float = 1e3,
        drag: float | None = None,
        include_gravity: bool = True,
    ) -> None:
        if ball_count < 2:
            raise ValueError(f"ball_count = {ball_count}: a pair barrier needs at least 2 balls")
        platform = platform.with_ball_count(ball_count)
        balls = platform.balls
        self.ball_count = ball_count
        self.rate = float(rate)
        self.slack_weight = float(slack_weight)
        self.drag = platform.plant.viscous_drag if drag is None else float(drag)
        self.attraction = platform.plant.attraction
        self.attraction_range = platform.plant.attraction_range
        self.mass = np.array([b.mass for b in balls])
        self.radius = np.array([b.radius for b in balls])
        self.alpha = 1.0 / ((1.0 + np.array([b.inertia_factor for b in balls])) * self.mass)
        self.first, self.second = pair_indices(ball_count)
        self.contact_distance = self.radius[self.first] + self.radius[self.second]
        self.d_min = self.contact_distance + margin
        self.profiles = (
            [centre_profile(platform.surface, float(r)) for r in self.radius] if include_gravity else None
        )

    @property
    def pair_count(self) -> int:
        return self.first.shape[0]

    def known_forces(self, positions: ArrayLike, velocities: ArrayLike) -> Array:
        """D_i (B, 2): drag, rim gravity and pair attraction that act besides the coil force.

        Gravity along the rim is -m g grad z / (1 + |grad z|^2) (the chart's tangential part);
        the attraction pulls each ball of a pair toward the other with a force that decays
        exponentially with the gap, peak ``platform.plant.attraction`` at contact.
        """
        p = np.asarray(positions, dtype=float)
        v = np.asarray(velocities, dtype=float)
        forces = -self.drag * v
        if self.profiles is not None:
            grads = np.stack([prof.gradient_xy(p[b]) for b, prof in enumerate(self.profiles)])
            forces = forces - (self.mass * GRAVITY / (1.0 + np.sum(grads**2, axis=-1)))[:, None] * grads
        dp = p[self.first] - p[self.second]
        dist = np.sqrt(np.sum(dp**2, axis=-1))
        gap = np.maximum(dist - self.contact_distance, 0.0)
        magnitude = self.attraction * np.exp(-gap / self.attraction_range)
        unit = dp / np.maximum(dist, 1e-9)[:, None]
        pull = magnitude[:, None] * unit  # on j toward i, and minus that on i
        np.add.at(forces, self.first, -pull)
        np.add.at(forces, self.second, pull)
        return forces

    def rows(self, positions: ArrayLike, velocities: ArrayLike) -> tuple[Array, Array, Array]:
        """(matrix (P, 2B), lower (P,), h (P,)): matrix @ F_stacked >= lower, one row per pair."""
        p = np.asarray(positions, dtype=float)
        v = np.asarray(velocities, dtype=float)
        i, j = self.first, self.second
        dp = p[i] - p[j]
        dv = v[i] - v[j]
        h = np.sum(dp**2, axis=-1) - self.d_min**2
        hdot = 2.0 * np.sum(dp * dv, axis=-1)
        known = self.alpha[:, None] * self.known_forces(p, v)
        known_rel = np.sum(dp * (known[i] - known[j]), axis=-1)
        lam = self.rate
        lower = -2.0 * np.sum(dv**2, axis=-1) - 2.0 * known_rel - 2.0 * lam * hdot - lam**2 * h
        matrix = np.zeros((self.pair_count, 2 * self.ball_count))
        rows = np.arange(self.pair_count)
        for axis in range(2):
            matrix[rows, 2 * i + axis] = 2.0 * self.alpha[i] * dp[:, axis]
            matrix[rows, 2 * j + axis] = -2.0 * self.alpha[j] * dp[:, axis]
        return matrix, lower, h

    def constraints(self, positions: ArrayLike, velocities: ArrayLike):
        """Contract A's ``LinearForceConstraints`` (soft) for the current estimates."""
        from magman.actuation import LinearForceConstraints

        matrix, lower, _ = self.rows(positions, velocities)
        return LinearForceConstraints(matrix=matrix, lower=lower, soft=True, slack_weight=self.slack_weight)

    def distances(self, positions: ArrayLike) -> Array:
        """Centre distance of every pair (P,)."""
        p = np.asarray(positions, dtype=float)
        return np.sqrt(np.sum((p[self.first] - p[self.second]) ** 2, axis=-1))
