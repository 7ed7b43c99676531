"""What a simulation returns: :class:`SimulationResult`, and the ball centres of states.

Every model produces this one type (the five-state engines in :mod:`.simulate` and the thesis's
Euler-angle model in :mod:`.euler_sympy`), so it lives below both of them.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .events import PlantEvent
from .orientation import angular_velocity, integrate_orientation
from .system import PackedSystem


def centre_points(system: PackedSystem, states: np.ndarray) -> np.ndarray:
    """(..., B, 3) centres for states (..., B, 5) of the balls of ``system`` (unevenness included)."""
    states = np.asarray(states, dtype=float)
    z = np.empty(states.shape[:-1])
    for b, profile in enumerate(system.ball_profiles):
        z[..., b] = profile.height_xy(states[..., b, :2])
    bumps = system.effects.bumps
    if len(bumps):
        phase = states[..., :2] @ bumps[:, 1:3].T + bumps[:, 3]
        z = z + np.sin(phase) @ bumps[:, 0]
    return np.concatenate([states[..., :2], z[..., None]], axis=-1)


@dataclass
class SimulationResult:
    """Samples of a simulation.

    t (N,) s; states (N, B, 5); energy (N, B) J (mechanical energy incl. tilt and unevenness);
    normal_load (N, B) N; slip_ratio (N, B) = friction demand |N_t| / (mu_s N.n), > 1 means the
    ball would slip (1e6 when the normal load is not positive: lift-off); escaped (B,) bool;
    escape_time (B,) (NaN if never); events (list of PlantEvent); contacts, min_distance (m);
    sliding (N, B) bool (the ball slides at that sample; all False on a plant that does not slide);
    friction_work (N, B) J, the kinetic friction's work over the sliding phases so far (<= 0);
    sliding_omega (N, B, 3) the integrated angular velocity of sliding samples (zero elsewhere; see
    :attr:`omega` for every sample).
    The Euler-angle model also gives euler_angles (N, 3) (ZXZ phi, theta, psi) and euler_info
    (evaluations, success, message, min_abs_sin_theta).
    """

    t: np.ndarray
    states: np.ndarray
    energy: np.ndarray
    normal_load: np.ndarray
    slip_ratio: np.ndarray
    escaped: np.ndarray
    escape_time: np.ndarray
    events: list[PlantEvent]
    contacts: int
    min_distance: float
    model: str
    plant: str
    engine: str
    system: PackedSystem = field(repr=False)
    euler_angles: np.ndarray | None = field(default=None, repr=False)
    euler_info: dict | None = None
    sliding: np.ndarray | None = field(default=None, repr=False)
    friction_work: np.ndarray | None = field(default=None, repr=False)
    sliding_omega: np.ndarray | None = field(default=None, repr=False)

    def __post_init__(self):
        if self.sliding is None:
            self.sliding = np.zeros(self.energy.shape, dtype=bool)
        if self.friction_work is None:
            self.friction_work = np.zeros(self.energy.shape)

    @property
    def positions3(self) -> np.ndarray:
        """Ball centres (N, B, 3) on the centre surface (with the unevenness of the plant)."""
        return centre_points(self.system, self.states)

    @property
    def omega(self) -> np.ndarray:
        """Angular velocity (N, B, 3), rad/s, world frame: the rolling one, or the integrated one while sliding."""
        omega = angular_velocity(self.system, self.states)
        if self.sliding_omega is not None and self.sliding.any():
            omega[self.sliding] = self.sliding_omega[self.sliding]
        return omega

    @property
    def max_slip_ratio(self) -> np.ndarray:
        return self.slip_ratio.max(axis=0)

    def quaternions(self, initial: np.ndarray | None = None) -> np.ndarray:
        """Orientation (N, B, 4) as unit quaternions (w, x, y, z), scalar first, integrated from omega.

        Each rotates body coordinates into world coordinates; ``initial`` (B, 4) in the same order
        (default the identity). For drawing only: see :func:`.orientation.integrate_orientation`.
        """
        return integrate_orientation(self.system, self.t, self.states, initial, self.omega)

    def summary(self) -> dict:
        final = self.states[-1]
        drift = (self.energy[-1] - self.energy[0]) / np.maximum(np.abs(self.energy[0]), 1e-12)
        return {
            "model": self.model,
            "plant": self.plant,
            "engine": self.engine,
            "duration": float(self.t[-1] - self.t[0]),
            "samples": len(self.t),
            "balls": int(self.states.shape[1]),
            "final_states": final,
            "energy_initial": self.energy[0],
            "energy_final": self.energy[-1],
            "relative_energy_change": drift,
            "escaped": self.escaped,
            "escape_time": self.escape_time,
            "max_slip_ratio": self.max_slip_ratio,
            "sliding_time": self.sliding.sum(axis=0) * (float(self.t[1] - self.t[0]) if len(self.t) > 1 else 0.0),
            "friction_work": self.friction_work[-1],
            "contacts": self.contacts,
            "min_distance": self.min_distance,
            "events": [{"t": e.t, "kind": e.kind, "ball": e.ball, **e.detail} for e in self.events],
        }
