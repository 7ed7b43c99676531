"""Where a design makes the ball slide: the rim angle and the coil force of the slide onset (physics.md §6a).

Both come from the rolling model's own friction demand (:func:`.episode.episode_diagnostics`,
the slip ratio |N_t| / (mu_s N.n) the plant uses to start a slide), evaluated for a ball at rest:

* on the rim, along the meridian, under gravity alone: the first radius where the ratio exceeds 1
  (for a ball at rest, tan(alpha) > (1 + k) / k mu_s; the model gives the radius and the height);
* on the flat under one fully excited coil, the 3-D coil law at the true height (its pull raises
  the normal load): the largest ratio over the ball's distance from the coil, and the horizontal
  force at which the ball would start to slide there (the coil force divided by that ratio).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import exact as ex
from .episode import Episode, episode_diagnostics
from .system import PackedSystem


@dataclass(frozen=True)
class SlideOnset:
    """The slide onset of one design (SI)."""

    static_friction: float
    rim_rho: float | None  # centre radius where a ball at rest starts to slide (None: nowhere on the rim)
    rim_angle: float | None  # slope there (rad)
    rim_height: float | None  # centre height there above the flat (m)
    limit_angle: float  # atan(mu_s (1 + k) / k) (rad)
    coil_ratio: float  # largest friction demand / mu_s of one fully excited coil on the flat
    coil_distance: float  # distance from the coil's axis where it is largest (m)
    coil_force: float  # horizontal force of the coil there (N)
    slide_force: float  # horizontal force at which the ball would start to slide there (N)


def rest_slip_ratio(system, states, weights, coil_mode=2.0):
    """Friction demand / mu_s (N,) of balls at ``states`` (N, 5) under ``weights`` (K,), ideal effects,
    ``coil_mode`` 2 the 3-D coil law (1 planar), one ball at a time (:func:`.episode.episode_diagnostics`)."""
    p = system.profiles
    env = system.env(0.0, weights)
    env[ex.ENV_COIL_MODE] = coil_mode if np.any(weights) else 0.0
    count = states.shape[0]
    ratios = np.empty(count)
    for n in range(count):
        model = Episode(system.ball[:1], p.kind, p.par, p.table, np.zeros((0, 4)), env, system.coils,
                        weights.reshape(1, -1), 0)
        ratios[n] = episode_diagnostics(states[n : n + 1], model, np.ones(1, dtype=np.bool_))[2][0]
    return ratios


def slide_onset(platform, samples: int = 400) -> SlideOnset:
    """The slide onset of ``platform``'s first ball on its surface under its coils (ideal effects, 3-D coil law)."""
    system = PackedSystem.build(platform, 1, plant="ideal")
    profile = system.ball_profiles[0]
    ball = platform.balls[0]
    mu_s = platform.plant.static_friction
    k = ball.inertia_factor
    join = platform.surface.flat_radius
    rho = np.linspace(min(join, profile.rho_max), profile.rho_max, samples)
    states = np.zeros((samples, 5))
    states[:, 0] = rho
    ratios = rest_slip_ratio(system, states, np.zeros(system.coils.shape[0]), 0.0)
    sliding = np.nonzero((ratios > 1.0) & (rho > join))[0]
    rim_rho = rim_angle = rim_height = None
    if len(sliding):
        i = int(sliding[0])
        if i > 0:  # refine between the last rolling and the first sliding sample (the ratio is monotonic there)
            rho_i = float(np.interp(1.0, ratios[i - 1 : i + 1], rho[i - 1 : i + 1]))
        else:
            rho_i = float(rho[0])
        rim_rho = rho_i
        rim_angle = float(math.atan(float(profile.slope(np.array(rho_i)))))
        rim_height = float(profile.height(np.array(rho_i)))
    # one coil, fully on, the ball at rest on the flat along a line from its axis
    coil = int(np.argmin(np.hypot(*system.coils.T)))
    weights = np.zeros(system.coils.shape[0])
    weights[coil] = system.coil_model.w_max
    distance = np.linspace(1e-4, 3 * platform.coils.pitch, samples)
    states = np.zeros((samples, 5))
    states[:, 0] = system.coils[coil, 0] + distance
    states[:, 1] = system.coils[coil, 1]
    on_flat = np.hypot(states[:, 0], states[:, 1]) <= join
    ratios = np.where(on_flat, rest_slip_ratio(system, states, weights, 2.0), 0.0)
    j = int(np.argmax(ratios))
    matrix = system.coil_model.force_matrix_3d(states[j : j + 1, :2], np.array([system.coil_model.height]))[0]
    force = float(np.hypot(*(matrix[:2] @ weights)))
    return SlideOnset(mu_s, rim_rho, rim_angle, rim_height, math.atan(mu_s * (1 + k) / k), float(ratios[j]),
                      float(distance[j]), force, force / float(ratios[j]) if ratios[j] > 0 else math.inf)
