"""Force of the coil array on the balls (physics.md §3).

    F_k = f(i_k)^2 c (p - c_k) / (|p - c_k|^2 + z^2)^3

With the weight w_k = f(i_k)^2 the force is linear in w: F = G(p) w. On the flat the height
z is the configured d; the optional 3-D extension (not in the thesis) uses the true height
z = d + h(rho) of the ball centre and adds the vertical component derived from the potential
U_k = (c f^2 / 4) / (|p - c_k|^2 + z^2)^2, which pulls the ball onto the surface.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]


def field_weight(current: ArrayLike, coefficients: tuple[float, float] = (11.1, 13.6)) -> Array:
    """w = f(i)^2 = a i^2 - b |i|^3 (i in A)."""
    i = np.abs(np.asarray(current, dtype=float))
    a, b = coefficients
    return a * i * i - b * i**3


def field(current: ArrayLike, coefficients: tuple[float, float] = (11.1, 13.6)) -> Array:
    """f(i) = sgn(i) sqrt(a i^2 - b |i|^3)."""
    current = np.asarray(current, dtype=float)
    return np.sign(current) * np.sqrt(np.maximum(field_weight(current, coefficients), 0.0))


def current_for_weight(weight: ArrayLike, coefficients: tuple[float, float] = (11.1, 13.6)) -> Array:
    """The non-negative current i with f(i)^2 = w, on the increasing branch i < 2a/(3b).

    Newton's method from i0 = sqrt(w / a), which is below the root, so the iteration is
    monotone; weights <= 0 give 0 A.
    """
    w = np.maximum(np.asarray(weight, dtype=float), 0.0)
    a, b = coefficients
    i = np.sqrt(w / a)
    for _ in range(8):
        residual = a * i * i - b * i**3 - w
        derivative = 2 * a * i - 3 * b * i * i
        step = np.divide(residual, derivative, out=np.zeros_like(i), where=derivative > 0)
        i = i - step
    return np.where(w > 0, i, 0.0)


@dataclass(frozen=True)
class CoilModel:
    """What the force law needs of a platform, as arrays: built once, used every step.

    ``scale[b]`` is c times the force scale of ball b; ``w_max`` = f(i_max)^2.
    """

    positions: Array  # (K, 2)
    height: float
    scale: Array  # (B,)
    coefficients: tuple[float, float]
    i_max: float

    @classmethod
    def from_platform(cls, platform, ball_count: int | None = None) -> CoilModel:
        balls = platform.balls if ball_count is None else platform.with_ball_count(ball_count).balls
        scale = np.array([platform.coils.force_constant * ball.force_scale for ball in balls])
        return cls(
            positions=np.asarray(platform.coil_positions, dtype=float),
            height=platform.coils.height,
            scale=scale,
            coefficients=tuple(platform.coils.field_coefficients),
            i_max=platform.coils.i_max,
        )

    @property
    def coil_count(self) -> int:
        return self.positions.shape[0]

    @property
    def w_max(self) -> float:
        return float(field_weight(self.i_max, self.coefficients))

    def force_matrix(self, positions: ArrayLike, heights: ArrayLike | None = None) -> Array:
        """G(p): horizontal force per unit weight, shape (..., B, 2, K) for positions (..., B, 2).

        ``heights`` (..., B) are the ball-centre heights above the coil plane; default d.
        Balls beyond the configured ones use the last ball's force scale.
        """
        p = np.asarray(positions, dtype=float)
        rel = p[..., :, None, :] - self.positions  # (..., B, K, 2)
        z = self.height if heights is None else np.asarray(heights, dtype=float)[..., None]
        denominator = (np.einsum("...i,...i->...", rel, rel) + np.square(z)) ** 3  # (..., B, K)
        scale = self._scale(p.shape[-2])
        gain = scale[:, None] / denominator  # (..., B, K)
        return np.swapaxes(rel * gain[..., None], -1, -2)

    def force_matrix_3d(self, positions: ArrayLike, heights: ArrayLike) -> Array:
        """The 3-D extension: (..., B, 3, K), the third row the vertical force (negative = down)."""
        p = np.asarray(positions, dtype=float)
        z = np.asarray(heights, dtype=float)
        rel = p[..., :, None, :] - self.positions
        denominator = (np.einsum("...i,...i->...", rel, rel) + z[..., None] ** 2) ** 3
        gain = self._scale(p.shape[-2])[:, None] / denominator
        vertical = np.broadcast_to(z[..., None], gain.shape)
        components = np.concatenate([rel, vertical[..., None]], axis=-1)
        return np.swapaxes(components * gain[..., None], -1, -2)

    def force(self, positions: ArrayLike, weights: ArrayLike, heights: ArrayLike | None = None) -> Array:
        """Horizontal force on each ball, (..., B, 2), for weights w (..., K)."""
        g = self.force_matrix(positions, heights)
        return np.einsum("...bik,...k->...bi", g, np.asarray(weights, dtype=float))

    def weights_from_excitation(self, u: ArrayLike) -> Array:
        """w = f(u i_max)^2 for excitations u in [0, 1]."""
        return field_weight(np.clip(np.asarray(u, dtype=float), 0.0, 1.0) * self.i_max, self.coefficients)

    def excitation_from_weights(self, w: ArrayLike) -> Array:
        """u = f^-1(sqrt(w)) / i_max, clipped to [0, 1]."""
        return np.clip(current_for_weight(w, self.coefficients) / self.i_max, 0.0, 1.0)

    def _scale(self, ball_count: int) -> Array:
        if ball_count <= self.scale.shape[0]:
            return self.scale[:ball_count]
        return np.concatenate([self.scale, np.full(ball_count - self.scale.shape[0], self.scale[-1])])
