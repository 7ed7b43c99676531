"""A platform packed into the flat arrays the numba kernels take (built once per simulation).

Each ball rolls on the centre surface of its own radius (``geometry.centre_profile``): balls of
equal radius share one packed profile. Ball ``b`` beyond the configured balls takes the last
configured ball's properties (the rule of ``Platform.with_ball_count``), without building
thousands of pydantic copies for large independent batches.

Profiles: ``FlatProfile`` and ``ArcRimProfile`` are packed analytically (exact); any other profile
(the numerically offset parabola, ``OffsetProfile``) is tabulated on a uniform grid of
``TABLE_NODES`` nodes from the join R to rho_max, storing z, z' and z'' from the profile itself;
the kernel interpolates z' by a cubic Hermite (z'' its derivative) and z by a cubic Hermite of
(z, z'). With ~12 um spacing the interpolation error is far below 1e-9 m.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from magman.actuation.coils import CoilModel
from magman.errors import MagmanError
from magman.geometry.profiles import ArcRimProfile, FlatProfile, Profile, centre_profile

from . import exact as ex
from .effects import PlantEffects

TABLE_NODES = 4097
MODELS = ("exact", "simplified", "euler")


@dataclass(frozen=True)
class PackedProfiles:
    kind: np.ndarray  # (P,) int64
    par: np.ndarray  # (P, 6)
    table: np.ndarray  # (P, T, 3)
    profiles: tuple[Profile, ...]


def pack_profiles(profiles: list[Profile]) -> PackedProfiles:
    count = len(profiles)
    tabulated = any(not isinstance(p, (FlatProfile, ArcRimProfile)) for p in profiles)
    nodes = TABLE_NODES if tabulated else 1
    kind = np.zeros(count, dtype=np.int64)
    par = np.zeros((count, 6))
    table = np.zeros((count, nodes, 3))
    for i, profile in enumerate(profiles):
        par[i, ex.PROF_RHO_MAX] = profile.rho_max
        par[i, ex.PROF_BOUNDARY] = ex.BOUNDARY_WALL if profile.boundary == "wall" else ex.BOUNDARY_EDGE
        if isinstance(profile, FlatProfile):
            kind[i] = ex.KIND_FLAT
            par[i, ex.PROF_R] = profile.rho_max  # no join inside the surface
            par[i, ex.PROF_Z0] = profile.z0
        elif isinstance(profile, ArcRimProfile):
            kind[i] = ex.KIND_ARC
            par[i, ex.PROF_R] = profile.flat_radius
            par[i, ex.PROF_ARC] = profile.arc_radius
            par[i, ex.PROF_Z0] = profile.z0
        else:
            kind[i] = ex.KIND_TABLE
            join = profile.join_radius if profile.join_radius is not None else 0.0
            rho = np.linspace(join, profile.rho_max, nodes)
            par[i, ex.PROF_R] = join
            par[i, ex.PROF_Z0] = float(profile.height(np.array(join)))
            par[i, ex.PROF_STEP] = rho[1] - rho[0]
            table[i, :, 0] = profile.height(rho)
            table[i, :, 1] = profile.slope(rho)
            # one-sided (outer) curvature at the join, as the profiles define it
            table[i, :, 2] = profile.second(rho)
    return PackedProfiles(kind, par, table, tuple(profiles))


@dataclass(frozen=True)
class PackedSystem:
    """Everything a kernel needs, for B balls of one platform under one plant."""

    ball: np.ndarray  # (B, 6)
    profiles: PackedProfiles
    effects: PlantEffects
    coil_model: CoilModel
    coils: np.ndarray  # (K, 2)
    model: str
    ball_profiles: tuple[Profile, ...] = field(default=())

    @classmethod
    def build(cls, platform, ball_count: int, *, plant: str = "realistic", model: str = "exact",
              sliding: bool | None = None) -> PackedSystem:
        configured = platform.balls
        extra = {configured[-1].radius} if ball_count > len(configured) else set()
        radii = sorted({b.radius for b in configured[:ball_count]} | extra)
        profile_list = [centre_profile(platform.surface, r) for r in radii]
        index = {r: i for i, r in enumerate(radii)}
        ball = np.zeros((ball_count, ex.BALL_SIZE))
        for b in range(min(ball_count, len(configured))):
            ball[b] = _ball_row(configured[b], platform, index)
        if ball_count > len(configured):
            ball[len(configured) :] = _ball_row(configured[-1], platform, index)
        effects = PlantEffects.from_platform(platform, plant, sliding)
        coil_model = CoilModel.from_platform(platform)
        per_ball = tuple(profile_list[int(i)] for i in ball[:, ex.BALL_PROFILE])
        return cls(
            ball=ball,
            profiles=pack_profiles(profile_list),
            effects=effects,
            coil_model=coil_model,
            coils=np.ascontiguousarray(coil_model.positions, dtype=float),
            model=model,
            ball_profiles=per_ball,
        )

    @property
    def ball_count(self) -> int:
        return self.ball.shape[0]

    def env(self, excitation_sum: float = 0.0, weights: np.ndarray | None = None) -> np.ndarray:
        """Environment vector; with all ``weights`` zero the kernels skip the coil sum."""
        coils_on = weights is None or bool(np.any(np.asarray(weights) != 0))
        return self.effects.env(model=self.model, coil_height=self.coil_model.height, excitation_sum=excitation_sum,
                                coils_on=coils_on)

    def excitation_sum(self, weights: np.ndarray) -> float:
        """sum(u) of the coil excitations giving ``weights``, the input of the eddy damping (0 when that is off)."""
        if self.effects.eddy_damping == 0:
            return 0.0
        return float(np.sum(self.coil_model.excitation_from_weights(weights)))

    def arrays(self) -> dict[str, np.ndarray]:
        return {
            "mass": self.ball[:, ex.BALL_MASS],
            "radius": self.ball[:, ex.BALL_RADIUS],
            "k": self.ball[:, ex.BALL_K],
        }


def validate_states(system: PackedSystem, initial_states) -> np.ndarray:
    """``initial_states`` as a (B, STATE_SIZE) float array, checked: finite, every ball on its surface."""
    states = np.array(initial_states, dtype=float)
    if states.ndim == 1:
        states = states[None, :]
    if states.ndim != 2 or states.shape[1] != ex.STATE_SIZE:
        raise MagmanError(f"initial_states has shape {states.shape}: must be (B, 5) rows of x, y, vx, vy, s")
    if not np.all(np.isfinite(states)):
        raise MagmanError("initial_states: all values must be finite")
    rho = np.hypot(states[:, 0], states[:, 1])
    rim = np.array([p.rho_max for p in system.ball_profiles])
    outside = np.nonzero(rho > rim)[0]
    if len(outside):
        b = int(outside[0])
        raise MagmanError(
            f"initial_states[{b}]: rho = {rho[b]:.4g} m lies beyond the surface (rho_max = {rim[b]:.4g} m)")
    return states


def _ball_row(ball, platform, index) -> np.ndarray:
    row = np.zeros(ex.BALL_SIZE)
    row[ex.BALL_MASS] = ball.mass
    row[ex.BALL_RADIUS] = ball.radius
    row[ex.BALL_K] = ball.inertia_factor
    row[ex.BALL_COIL_SCALE] = platform.coils.force_constant * ball.force_scale
    row[ex.BALL_PROFILE] = index[ball.radius]
    return row
