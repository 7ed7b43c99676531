"""Plant effects: what separates the realistic plant from the ideal one.

The *ideal* plant is the model the controller believes: level, perfectly smooth surface, no
dissipation, elastic impacts, no mutual attraction, and the planar coil law of the thesis at the
fixed height d (horizontal force only, exactly the G(p) that the allocation inverts).

The *realistic* plant switches on, with the values of ``platform.plant``:

- viscous drag ``F = -b v`` (b = ``viscous_drag``, kg/s), plus eddy-current damping
  ``b_eddy = eddy_damping * sum_k u_k`` (u the coil excitations, held constant over an advance);
- rolling resistance: a force opposing v of magnitude ``rolling_resistance * N.n`` plus
  ``pull_friction * P`` with P the coils' pull along -n (more friction when the coils pull the ball
  down); it fades linearly below 1 mm/s so that it stays Lipschitz for fixed-step integration;
- the 3-D coil law at the true centre height z = d + f(x, y), which also gives the pull P
  (an extension of the thesis model, physics.md §3);
- tilt: gravity turned by ``tilt_deg`` towards ``tilt_azimuth_deg`` (the downhill direction on the
  flat), g = g (sin t cos a, sin t sin a, -cos t);
- unevenness: a seeded sum of ``BUMP_COUNT`` plane sinusoids of the centre height,
  h(x, y) = sum_j a_j sin(k_j . p + phase_j), wavelengths ``unevenness_wavelength`` times a factor in
  [0.7, 1.3], random directions and phases, sum |a_j| = ``unevenness`` (so |h| <= unevenness);
  slopes and curvatures are the exact derivatives of h, so energy stays consistent;
- impacts with restitution ``restitution`` (wall bumper and ball-ball), and the short-range
  mutual attraction ``A exp(-gap / range)`` between balls (``attraction``, ``attraction_range``).

The slip check (friction demand |N_t| / N.n against ``static_friction``) is reported for both
plants. With ``sliding`` (the realistic plant's default, ``plant.sliding``; the ideal plant only
when asked) a ball whose demand exceeds mu_s slides under kinetic friction ``kinetic_friction``
until its contact point comes to rest (:mod:`.sliding`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from magman.errors import MagmanError

from . import exact as ex

GRAVITY = 9.81
BUMP_COUNT = 4
ROLLING_FADE_SPEED = 1e-3
PLANTS = ("ideal", "realistic")


@dataclass(frozen=True)
class PlantEffects:
    """The effect parameters of one plant, as the kernels consume them."""

    name: str
    gravity: np.ndarray  # (3,)
    viscous_drag: float
    eddy_damping: float
    rolling_resistance: float
    pull_friction: float
    coil_mode: int  # 1 planar law at d, 2 3-D law at the true height
    restitution_wall: float
    restitution_ball: float
    attraction: float
    attraction_range: float
    static_friction: float
    bumps: np.ndarray  # (J, 4)
    kinetic_friction: float = 0.0
    sliding: bool = False  # the ball slides when friction runs out (docs/physics.md §6a)

    @classmethod
    def from_platform(cls, platform, plant: str = "realistic", sliding: bool | None = None) -> PlantEffects:
        """The effects of ``plant``; ``sliding`` None: the realistic plant slides as ``plant.sliding`` says,
        the ideal one never; True / False switch it on or off for either."""
        if plant not in PLANTS:
            raise MagmanError(f"plant = {plant!r}: must be one of {', '.join(PLANTS)}")
        p = platform.plant
        if plant == "ideal":
            return cls(
                name="ideal",
                gravity=np.array([0.0, 0.0, -GRAVITY]),
                viscous_drag=0.0,
                eddy_damping=0.0,
                rolling_resistance=0.0,
                pull_friction=0.0,
                coil_mode=1,
                restitution_wall=1.0,
                restitution_ball=1.0,
                attraction=0.0,
                attraction_range=p.attraction_range,
                static_friction=p.static_friction,
                bumps=np.zeros((0, 4)),
                kinetic_friction=p.kinetic_friction,
                sliding=bool(sliding) if sliding is not None else False,
            )
        tilt = math.radians(p.tilt_deg)
        azimuth = math.radians(p.tilt_azimuth_deg)
        gravity = GRAVITY * np.array([math.sin(tilt) * math.cos(azimuth), math.sin(tilt) * math.sin(azimuth),
                                      -math.cos(tilt)])
        return cls(
            name="realistic",
            gravity=gravity,
            viscous_drag=p.viscous_drag,
            eddy_damping=p.eddy_damping,
            rolling_resistance=p.rolling_resistance,
            pull_friction=p.pull_friction,
            coil_mode=2,
            restitution_wall=p.restitution,
            restitution_ball=p.restitution,
            attraction=p.attraction,
            attraction_range=p.attraction_range,
            static_friction=p.static_friction,
            bumps=unevenness_bumps(p.unevenness, p.unevenness_wavelength, p.seed),
            kinetic_friction=p.kinetic_friction,
            sliding=p.sliding if sliding is None else bool(sliding),
        )

    def env(self, *, model: str = "exact", coil_height: float, excitation_sum: float = 0.0,
            coils_on: bool = True) -> np.ndarray:
        """The packed environment vector of :mod:`magman.dynamics.exact` (``coils_on=False`` skips the coil sum)."""
        env = np.zeros(ex.ENV_SIZE)
        env[ex.ENV_GX : ex.ENV_GZ + 1] = self.gravity
        env[ex.ENV_DRAG] = self.viscous_drag + self.eddy_damping * excitation_sum
        env[ex.ENV_ROLLING] = self.rolling_resistance
        env[ex.ENV_PULL] = self.pull_friction
        env[ex.ENV_COIL_MODE] = self.coil_mode if coils_on else 0
        env[ex.ENV_COIL_HEIGHT] = coil_height
        env[ex.ENV_RESTITUTION_WALL] = self.restitution_wall
        env[ex.ENV_RESTITUTION_BALL] = self.restitution_ball
        env[ex.ENV_ATTRACTION] = self.attraction
        env[ex.ENV_ATTRACTION_RANGE] = self.attraction_range
        env[ex.ENV_MODEL] = {"exact": 0.0, "simplified": 1.0}[model]
        env[ex.ENV_MU_S] = self.static_friction
        env[ex.ENV_ROLLING_SPEED] = ROLLING_FADE_SPEED
        env[ex.ENV_SLIDING] = 1.0 if self.sliding else 0.0
        env[ex.ENV_MU_K] = self.kinetic_friction
        return env


def unevenness_bumps(amplitude: float, wavelength: float, seed: int, count: int = BUMP_COUNT) -> np.ndarray:
    """Seeded smooth unevenness: rows (a, kx, ky, phase) of h = sum a sin(kx x + ky y + phase)."""
    if amplitude <= 0:
        return np.zeros((0, 4))
    rng = np.random.default_rng(seed)
    direction = rng.uniform(0, 2 * np.pi, count)
    wavenumber = 2 * np.pi / (wavelength * rng.uniform(0.7, 1.3, count))
    weight = rng.uniform(0.5, 1.0, count)
    a = amplitude * weight / weight.sum()
    return np.column_stack([a, wavenumber * np.cos(direction), wavenumber * np.sin(direction),
                            rng.uniform(0, 2 * np.pi, count)])
