"""The public simulation API: ``simulate(platform, initial_states, duration, ...)``.

One call integrates B balls from ``initial_states`` (B, 5) = (x, y, vx, vy, s) in SI for
``duration`` seconds and returns a :class:`SimulationResult` with the samples every ``dt``.
Balls of one call share the bowl (impacts, attraction) unless ``independent=True``, which treats
each row as its own episode (batches of Monte-Carlo runs, benchmarks).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from magman.errors import MagmanError

from . import exact as ex
from .integrate import (EVENT_COLLISION, EVENT_ESCAPED, EVENT_SLIP, EVENT_WALL, diagnostics_series, integrate_accurate,
                        run_fixed_step)
from .system import MODELS, PackedSystem

ENGINES = ("accurate", "fast")
Weights = None | np.ndarray | Callable[[float, np.ndarray], np.ndarray]


@dataclass(frozen=True)
class PlantEvent:
    """Something discrete that happened to a ball: kind "escaped", "collision", "wall" or "slip"."""

    t: float
    kind: str
    ball: int
    detail: dict = field(default_factory=dict)


@dataclass
class SimulationResult:
    """Samples of a simulation.

    t (N,) s; states (N, B, 5); energy (N, B) J (mechanical energy incl. tilt and unevenness);
    normal_load (N, B) N; slip_ratio (N, B) = friction demand |N_t| / (mu_s N.n), > 1 means the
    ball would slip (1e6 when the normal load is not positive: lift-off); escaped (B,) bool;
    escape_time (B,) (NaN if never); events (list of PlantEvent); contacts, min_distance (m).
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

    @property
    def positions3(self) -> np.ndarray:
        """Ball centres (N, B, 3) on the centre surface (with the unevenness of the plant)."""
        return centre_points(self.system, self.states)

    @property
    def max_slip_ratio(self) -> np.ndarray:
        return self.slip_ratio.max(axis=0)

    def quaternions(self, initial: np.ndarray | None = None) -> np.ndarray:
        """Orientation (N, B, 4) as unit quaternions (w, x, y, z), integrated from omega; drawing only."""
        from .orientation import integrate_orientation

        return integrate_orientation(self, initial)

    def summary(self) -> dict:
        final = self.states[-1]
        drift = (self.energy[-1] - self.energy[0]) / np.maximum(np.abs(self.energy[0]), 1e-12)
        return {
            "model": self.model,
            "plant": self.plant,
            "engine": self.engine,
            "duration": float(self.t[-1] - self.t[0]),
            "samples": int(len(self.t)),
            "balls": int(self.states.shape[1]),
            "final_states": final,
            "energy_initial": self.energy[0],
            "energy_final": self.energy[-1],
            "relative_energy_change": drift,
            "escaped": self.escaped,
            "escape_time": self.escape_time,
            "max_slip_ratio": self.max_slip_ratio,
            "contacts": self.contacts,
            "min_distance": self.min_distance,
            "events": [{"t": e.t, "kind": e.kind, "ball": e.ball, **e.detail} for e in self.events],
        }


def centre_points(system: PackedSystem, states: np.ndarray) -> np.ndarray:
    """(..., B, 3) centres for states (..., B, 5) of the balls of ``system``."""
    states = np.asarray(states, dtype=float)
    z = np.empty(states.shape[:-1])
    for b, profile in enumerate(system.ball_profiles):
        z[..., b] = profile.height_xy(states[..., b, :2])
    bumps = system.effects.bumps
    if len(bumps):
        phase = states[..., :2] @ bumps[:, 1:3].T + bumps[:, 3]
        z = z + np.sin(phase) @ bumps[:, 0]
    return np.concatenate([states[..., :2], z[..., None]], axis=-1)


def validate_states(system: PackedSystem, initial_states) -> np.ndarray:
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
        raise MagmanError(f"initial_states[{b}]: rho = {rho[b]:.4g} m lies beyond the surface (rho_max = {rim[b]:.4g} m)")
    return states


def _weights_function(system: PackedSystem, weights: Weights):
    count = system.coils.shape[0]
    if weights is None:
        zero = np.zeros(count)
        return (lambda t, s: zero), False
    if callable(weights):
        def checked(t, s):
            w = np.asarray(weights(t, s), dtype=float)
            if w.shape != (count,):
                raise MagmanError(f"weights(t, states) returned shape {w.shape}: must be ({count},)")
            return np.nan_to_num(w, nan=0.0, posinf=0.0, neginf=0.0)
        return checked, True
    w = np.asarray(weights, dtype=float)
    if w.shape != (count,):
        raise MagmanError(f"weights has shape {w.shape}: must be ({count},) (one per coil) or a callable")
    if not np.all(np.isfinite(w)):
        raise MagmanError("weights: all values must be finite")
    return (lambda t, s: w), False


def simulate(platform, initial_states, duration: float, *, model: str = "exact", plant: str = "ideal",
             engine: str = "accurate", dt: float | None = None, weights: Weights = None, independent: bool = False,
             save_every: int = 1, euler_orientation=None) -> SimulationResult:
    """Simulate balls rolling on the platform's surface.

    Parameters
    ----------
    platform : magman.config.Platform
    initial_states : (B, 5) array, rows (x, y, vx, vy, s) in m, m/s, rad/s (s = spin about the normal).
    duration : simulated time (s).
    model : "exact" (five-state rolling model), "simplified" (s = 0, inertance (1+k) m),
        "euler" (the thesis's ZXZ Euler-angle model, derived with sympy; one ball at a time).
    plant : "ideal" (no effects, planar coil law) or "realistic" (``platform.plant`` effects).
    engine : "accurate" (adaptive DOP853 with events) or "fast" (fixed-step RK4 numba kernel).
    dt : sample period, and the step of the fast engine (default 1 / platform.rates.plant).
    weights : coil weights w = f(i)^2: None (coils off), a fixed (K,) array, or a callable
        ``weights(t, states) -> (K,)`` sampled every dt and held (zero-order hold).
    independent : treat each row as its own episode (no impacts or attraction between rows).
    save_every : keep every n-th sample (fast engine; the accurate engine samples every dt).
    euler_orientation : initial ZXZ Euler angles (phi, theta, psi) for model="euler"
        (default the thesis's (pi/4, pi/4, pi/4)).
    """
    if model not in MODELS:
        raise MagmanError(f"model = {model!r}: must be one of {', '.join(MODELS)}")
    if engine not in ENGINES:
        raise MagmanError(f"engine = {engine!r}: must be one of {', '.join(ENGINES)}")
    if not (np.isfinite(duration) and duration > 0):
        raise MagmanError(f"duration = {duration}: must be a positive number of seconds")
    dt = 1.0 / platform.rates.plant if dt is None else float(dt)
    if not (np.isfinite(dt) and 0 < dt <= duration):
        raise MagmanError(f"dt = {dt}: must be positive and at most the duration {duration}")
    if save_every < 1:
        raise MagmanError(f"save_every = {save_every}: must be >= 1")
    states0 = np.array(initial_states, dtype=float)
    count = 1 if states0.ndim == 1 else states0.shape[0]
    system = PackedSystem.build(platform, count, plant=plant, model="exact" if model == "euler" else model)
    states0 = validate_states(system, states0)
    if model == "simplified":
        states0[:, 4] = 0.0
    n_steps = int(round(duration / dt))
    weights_at, varying = _weights_function(system, weights)
    if model == "euler":
        from .euler_sympy import simulate_euler

        return simulate_euler(system, states0, n_steps, dt, weights_at, varying, engine=engine, orientation=euler_orientation)
    if engine == "fast":
        return _simulate_fast(system, states0, n_steps, dt, weights_at, varying, independent, save_every)
    return _simulate_accurate(system, states0, n_steps, dt, weights_at, varying, independent)


def _excitation_sum(system: PackedSystem, w: np.ndarray) -> float:
    if system.effects.eddy_damping == 0:
        return 0.0
    return float(np.sum(system.coil_model.excitation_from_weights(w)))


def _events_from_buffer(buffer, counts, times_offset_ball) -> list[PlantEvent]:
    names = {EVENT_ESCAPED: "escaped", EVENT_COLLISION: "collision", EVENT_WALL: "wall", EVENT_SLIP: "slip"}
    events = []
    for e in range(buffer.shape[0]):
        for row in buffer[e, : min(int(counts[e]), buffer.shape[1])]:
            kind = names[float(row[1])]
            ball = times_offset_ball(e, int(row[2]))
            if kind == "collision":
                detail = {"other": times_offset_ball(e, int(row[3])), "closing_speed": float(row[4])}
            elif kind == "escaped":
                detail = {"speed": float(row[4])}
            elif kind == "slip":
                detail = {"ratio": float(row[4])}
            else:
                detail = {"radial_speed": float(row[4])}
            events.append(PlantEvent(float(row[0]), kind, ball, detail))
    events.sort(key=lambda ev: ev.t)
    return events


def slip_events(t, slip_ratio, start_slipping=None) -> list[PlantEvent]:
    """A "slip" event whenever a ball's friction demand rises above mu_s (ratio crosses 1)."""
    slipping = np.asarray(slip_ratio) > 1.0
    previous = np.zeros(slipping.shape[1], dtype=bool) if start_slipping is None else np.asarray(start_slipping, dtype=bool)
    rising = slipping & ~np.concatenate([previous[None], slipping[:-1]], axis=0)
    return [PlantEvent(float(t[n]), "slip", int(b), {"ratio": float(slip_ratio[n, b])}) for n, b in zip(*np.nonzero(rising))]


def _simulate_fast(system, states0, n_steps, dt, weights_at, varying, independent, save_every) -> SimulationResult:
    count = states0.shape[0]
    if independent:
        states = states0.reshape(count, 1, 5).copy()
        ball = system.ball.reshape(count, 1, ex.BALL_SIZE).copy()

        def ball_of(e, b):
            return e
    else:
        states = states0.reshape(1, count, 5).copy()
        ball = system.ball.reshape(1, count, ex.BALL_SIZE).copy()

        def ball_of(e, b):
            return b
    episodes = states.shape[0]
    active = np.ones(states.shape[:2], dtype=np.bool_)
    touching = np.zeros((episodes, states.shape[1], states.shape[1]), dtype=np.bool_)
    bumps = system.effects.bumps
    if not varying:
        w = weights_at(0.0, states0)
        env = system.env(_excitation_sum(system, w), w)
        out = run_fixed_step(states, active, touching, 0.0, dt, n_steps, save_every, ball, system.profiles, bumps, env,
                             system.coils, np.tile(w, (episodes, 1)))
        saved_states = out["states"]
        energy, slip, load = out["energy"], out["slip"], out["load"]
        events = _events_from_buffer(out["events"], out["event_count"], ball_of)
        contacts = int(out["contacts"].sum())
        min_distance = float(out["min_distance"].min())
    else:
        slots = n_steps // save_every + 1
        saved_states = np.empty((slots, episodes, states.shape[1], 5))
        energy = np.empty((slots, episodes, states.shape[1]))
        slip = np.zeros_like(energy)
        load = np.zeros_like(energy)
        events = []
        contacts = 0
        min_distance = np.inf
        slot = 0
        for step in range(n_steps):
            t = step * dt
            w = weights_at(t, states.reshape(-1, 5))
            env = system.env(_excitation_sum(system, w), w)
            out = run_fixed_step(states, active, touching, t, dt, 1, 1, ball, system.profiles, bumps, env, system.coils,
                                 np.tile(w, (episodes, 1)))
            if step == 0:
                saved_states[0], energy[0], slip[0], load[0] = out["states"][0], out["energy"][0], out["slip"][0], out["load"][0]
                slot = 1
            if (step + 1) % save_every == 0:
                saved_states[slot], energy[slot], slip[slot], load[slot] = out["states"][1], out["energy"][1], out["slip"][1], out["load"][1]
                slot += 1
            events += _events_from_buffer(out["events"], out["event_count"], ball_of)
            contacts += int(out["contacts"].sum())
            min_distance = min(min_distance, float(out["min_distance"].min()))
    t = np.arange(saved_states.shape[0]) * dt * save_every
    merged = _merge(saved_states)
    slip_ratio = _merge(slip)
    events = sorted(events + slip_events(t, slip_ratio), key=lambda ev: ev.t)
    escaped = (~active).reshape(-1)
    escape_time = np.full(count, np.nan)
    for ev in events:
        if ev.kind == "escaped":
            escape_time[ev.ball] = ev.t
    return SimulationResult(t, merged, _merge(energy), _merge(load), slip_ratio, escaped, escape_time, events, contacts,
                            min_distance, system.model, system.effects.name, "fast", system)


def _merge(array):
    """(S, E, B', ...) with E = 1 or B' = 1 -> (S, E*B', ...): ball order either way."""
    array = np.asarray(array)
    return array.reshape(array.shape[:1] + (array.shape[1] * array.shape[2],) + array.shape[3:])


def _simulate_accurate(system, states0, n_steps, dt, weights_at, varying, independent) -> SimulationResult:
    count = states0.shape[0]
    t_eval = np.arange(n_steps + 1) * dt
    groups = [[b] for b in range(count)] if independent else [list(range(count))]
    states = np.empty((n_steps + 1, count, 5))
    escaped = np.zeros(count, dtype=bool)
    events: list[PlantEvent] = []
    contacts = 0
    min_distance = np.inf
    bumps = system.effects.bumps
    w0 = weights_at(0.0, states0)

    def env_for(w):
        # the eddy damping depends on the excitation, so the environment follows the weights
        return system.env(_excitation_sum(system, w), w)

    for group in groups:
        ball = np.ascontiguousarray(system.ball[group])
        def group_weights(t, st, group=group):
            full = states0.copy()
            full[group] = st
            return weights_at(t, full)

        sub, esc, evs, n_contacts, dmin = integrate_accurate(
            ball, system.profiles, bumps, env_for, system.coils, states0[group], t_eval, group_weights,
            hold=dt if varying else None,
        )
        states[:, group] = sub
        escaped[group] = esc
        contacts += n_contacts
        min_distance = min(min_distance, dmin)
        for t, kind, b, other, detail in evs:
            if kind == "join":
                continue
            info = {"other": group[other], "closing_speed": detail} if kind == "collision" else (
                {"speed": detail} if kind == "escaped" else {"radial_speed": detail})
            events.append(PlantEvent(t, kind, group[b], info))
    energy = np.empty((n_steps + 1, count))
    load = np.empty_like(energy)
    slip = np.empty_like(energy)
    if varying:
        weights = np.array([weights_at(t, states[n]) for n, t in enumerate(t_eval)])
        envs = np.array([env_for(w) for w in weights])
    else:
        weights = np.tile(w0, (n_steps + 1, 1))
        envs = np.tile(env_for(w0), (n_steps + 1, 1))
    escape_at = {ev.ball: ev.t for ev in events if ev.kind == "escaped"}
    active = np.ones((n_steps + 1, count), dtype=bool)
    for b, t_escape in escape_at.items():
        active[t_eval >= t_escape, b] = False
    p = system.profiles
    for group in groups:
        e, ld, sl = diagnostics_series(np.ascontiguousarray(states[:, group]), np.ascontiguousarray(system.ball[group]),
                                       p.kind, p.par, p.table, bumps, envs, system.coils, weights,
                                       np.ascontiguousarray(active[:, group]))
        energy[:, group], load[:, group], slip[:, group] = e, ld, sl
    events = sorted(events + slip_events(t_eval, slip), key=lambda ev: ev.t)
    escape_time = np.full(count, np.nan)
    for ev in events:
        if ev.kind == "escaped":
            escape_time[ev.ball] = ev.t
    return SimulationResult(t_eval, states, energy, load, slip, escaped, escape_time, events, contacts, min_distance,
                            system.model, system.effects.name, "accurate", system)
