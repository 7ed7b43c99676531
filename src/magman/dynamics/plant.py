"""PlantSimulator: the simulated platform the closed loop drives (interface contract B).

The closed loop holds the coil weights constant over each control period and calls
``advance(duration, weights)``; the plant takes fixed internal steps of ``dt`` with the fast
RK4 kernel (the same one as ``simulate(engine="fast")``), keeps the balls' states, and reports
what happened as :class:`PlantEvent` objects: "escaped" (a ball left the rim; its state is frozen
from then on, never NaN), "collision" (two balls came into contact), "wall" (a bounce on the
bumper of a flat board) and "slip" (the friction the rolling constraint demands rose above
mu_s times the normal load; the model keeps rolling, the event only reports it).
"""

from __future__ import annotations

import numpy as np

from magman.errors import MagmanError

from . import exact as ex
from .integrate import run_fixed_step
from .simulate import PlantEvent, _events_from_buffer, _excitation_sum, centre_points, slip_events, validate_states
from .system import PackedSystem


class PlantSimulator:
    """B balls on the platform, advanced in fixed steps under held coil weights.

    Parameters
    ----------
    platform : magman.config.Platform (ball properties from ``platform.with_ball_count(B)``)
    initial_states : (B, 5) rows (x, y, vx, vy, s), SI
    model : "exact" or "simplified"
    plant : "realistic" (``platform.plant`` effects) or "ideal"
    dt : internal step (default 1 / platform.rates.plant)
    seed : seed of the unevenness; None (default) keeps ``platform.plant.seed`` (0 in the presets)
    """

    def __init__(self, platform, initial_states, *, model: str = "exact", plant: str = "realistic", dt: float | None = None,
                 seed: int | None = None):
        if model not in ("exact", "simplified"):
            raise MagmanError(f"model = {model!r}: the plant simulator runs 'exact' or 'simplified'")
        states = np.array(initial_states, dtype=float)
        count = 1 if states.ndim == 1 else states.shape[0]
        if seed is not None and seed != platform.plant.seed:
            platform = platform.model_copy(update={"plant": platform.plant.model_copy(update={"seed": int(seed)})})
        self.platform = platform
        self.system = PackedSystem.build(platform, count, plant=plant, model=model)
        states = validate_states(self.system, states)
        if model == "simplified":
            states[:, 4] = 0.0
        self.dt = 1.0 / platform.rates.plant if dt is None else float(dt)
        if not (np.isfinite(self.dt) and self.dt > 0):
            raise MagmanError(f"dt = {dt}: must be a positive number of seconds")
        self._states = states.reshape(1, count, 5).copy()
        self._ball = self.system.ball.reshape(1, count, ex.BALL_SIZE).copy()
        self._active = np.ones((1, count), dtype=np.bool_)
        self._touching = np.zeros((1, count, count), dtype=np.bool_)
        self._slipping = np.zeros(count, dtype=bool)
        self._coil_count = self.system.coils.shape[0]
        self.t = 0.0
        self.contacts = 0
        self.min_distance = float("inf")
        self.events: list[PlantEvent] = []
        self.last_slip_ratio = np.zeros(count)
        self.last_normal_load = np.zeros(count)

    @property
    def ball_count(self) -> int:
        return self._states.shape[1]

    @property
    def states(self) -> np.ndarray:
        return self._states[0].copy()

    @property
    def positions3(self) -> np.ndarray:
        return centre_points(self.system, self._states[0])

    @property
    def escaped(self) -> np.ndarray:
        return ~self._active[0].copy()

    def energy(self) -> np.ndarray:
        """Mechanical energy of each ball (J)."""
        from .integrate import episode_diagnostics

        p = self.system.profiles
        return episode_diagnostics(self._states[0], self._ball[0], p.kind, p.par, p.table, self.system.effects.bumps,
                                   self.system.env(), self.system.coils, np.zeros(self._coil_count), self._active[0])[0]

    def advance(self, duration: float, weights) -> list[PlantEvent]:
        """Hold coil weights ``weights`` (K,) for ``duration`` s; returns the events of this interval.

        The duration is rounded to whole internal steps (at least one). Non-finite weights are
        treated as coils off.
        """
        w = np.nan_to_num(np.asarray(weights, dtype=float).reshape(-1), nan=0.0, posinf=0.0, neginf=0.0)
        if w.shape != (self._coil_count,):
            raise MagmanError(f"weights has shape {np.shape(weights)}: must be ({self._coil_count},)")
        w = np.clip(w, 0.0, None)
        steps = max(1, int(round(float(duration) / self.dt)))
        env = self.system.env(_excitation_sum(self.system, w), w)
        out = run_fixed_step(self._states, self._active, self._touching, self.t, self.dt, steps, 1, self._ball,
                             self.system.profiles, self.system.effects.bumps, env, self.system.coils, w[None, :],
                             parallel=False)
        times = self.t + np.arange(steps + 1) * self.dt
        events = _events_from_buffer(out["events"], out["event_count"], lambda e, b: b)
        slip = out["slip"][1:, 0]
        events += slip_events(times[1:], slip, self._slipping)
        self._slipping = slip[-1] > 1.0
        self.last_slip_ratio = slip[-1].copy()
        self.last_normal_load = out["load"][-1, 0].copy()
        events.sort(key=lambda ev: ev.t)
        self.t = float(times[-1])
        self.contacts += int(out["contacts"][0])
        self.min_distance = min(self.min_distance, float(out["min_distance"][0]))
        self.events.extend(events)
        return events
