"""The public simulation API: ``simulate(platform, initial_states, duration, ...)``.

One call integrates B balls from ``initial_states`` (B, 5) = (x, y, vx, vy, s) in SI for
``duration`` seconds and returns a :class:`SimulationResult` with the samples every ``dt``.
Balls of one call share the bowl (impacts, attraction) unless ``independent=True``, which treats
each row as its own episode (batches of Monte-Carlo runs, benchmarks).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from magman.errors import MagmanError

from . import exact as ex
from .accurate import integrate_accurate
from .episode import Episode, diagnostics_series
from .euler_sympy import simulate_euler
from .events import PlantEvent, events_from_buffer, slip_events
from .fast import run_fixed_step
from .orientation import angular_velocity
from .results import SimulationResult, centre_points
from .sliding import SLIDE_PHASE, SLIDE_SIZE, SLIDE_WX, SLIDE_WZ
from .system import MODELS, PackedSystem, validate_states

__all__ = ["ENGINES", "PlantEvent", "SimulationResult", "centre_points", "simulate", "slip_events", "validate_states"]

ENGINES = ("accurate", "fast")
Weights = None | np.ndarray | Callable[[float, np.ndarray], np.ndarray]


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
             save_every: int = 1, euler_orientation=None, sliding: bool | None = None,
             omega=None) -> SimulationResult:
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
    sliding : None: the realistic plant slides as ``platform.plant.sliding`` says, the ideal one
        never; True / False switch sliding (physics.md §6a) on or off for either plant. The
        simplified and Euler models never slide (True is refused for them).
    omega : initial angular velocities (B, 3) rad/s, world frame (default: the rolling ones,
        (1/r_b) n x v + s n). One that makes the contact point move starts the ball sliding (needs
        a plant that slides); ``s`` is then replaced by omega . n.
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
    if model != "exact" and sliding:
        raise MagmanError(f"model = {model!r}: sliding (physics.md §6a) is simulated with the exact model only")
    system = PackedSystem.build(platform, count, plant=plant, model="exact" if model == "euler" else model,
                                sliding=sliding if model == "exact" else False)
    states0 = validate_states(system, states0)
    if model == "simplified":
        states0[:, 4] = 0.0
    slide0 = initial_slide(system, states0, omega)
    n_steps = round(duration / dt)
    weights_at, varying = _weights_function(system, weights)
    if model == "euler":
        return simulate_euler(system, states0, n_steps, dt, weights_at, varying, engine=engine,
                              orientation=euler_orientation)
    if engine == "fast":
        return _simulate_fast(system, states0, slide0, n_steps, dt, weights_at, varying, independent, save_every)
    return _simulate_accurate(system, states0, slide0, n_steps, dt, weights_at, varying, independent)


def initial_slide(system: PackedSystem, states0: np.ndarray, omega) -> np.ndarray:
    """(B, SLIDE_SIZE) sliding rows for initial angular velocities ``omega`` (B, 3) or None (all rolling).

    A ball whose contact point moves (|u| > 1e-9 m/s) starts sliding; ``states0[:, 4]`` becomes omega . n.
    """
    count = states0.shape[0]
    slide = np.zeros((count, SLIDE_SIZE))
    if omega is None:
        return slide
    omega = np.array(omega, dtype=float)
    if omega.ndim == 1:
        omega = omega[None, :]
    if omega.shape != (count, 3) or not np.all(np.isfinite(omega)):
        raise MagmanError(f"omega has shape {omega.shape}: must be ({count}, 3) finite rows wx, wy, wz (rad/s)")
    rolling = angular_velocity(system, states0)
    grad = np.stack([p.gradient_xy(states0[b, :2]) for b, p in enumerate(system.ball_profiles)])
    n = np.concatenate([-grad, np.ones((count, 1))], axis=1)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    radius = system.ball[:, ex.BALL_RADIUS]
    slip = np.linalg.norm(np.cross(omega - rolling, n) * radius[:, None], axis=1)
    states0[:, 4] = np.sum(omega * n, axis=1)
    for b in np.nonzero(slip > 1e-9)[0]:
        if not system.effects.sliding:
            raise MagmanError(f"omega of ball {b} makes its contact point slide at {slip[b]:.3g} m/s: the "
                              f"{system.effects.name} plant needs sliding on (--sliding) to start that way")
        slide[b, SLIDE_PHASE] = 1.0
        slide[b, SLIDE_WX : SLIDE_WZ + 1] = omega[b]
    return slide


def _simulate_fast(system, states0, slide0, n_steps, dt, weights_at, varying, independent,
                   save_every) -> SimulationResult:
    count = states0.shape[0]
    if independent:
        states = states0.reshape(count, 1, 5).copy()
        slide = slide0.reshape(count, 1, SLIDE_SIZE).copy()
        ball = system.ball.reshape(count, 1, ex.BALL_SIZE).copy()

        def ball_of(e, b):
            return e
    else:
        states = states0.reshape(1, count, 5).copy()
        slide = slide0.reshape(1, count, SLIDE_SIZE).copy()
        ball = system.ball.reshape(1, count, ex.BALL_SIZE).copy()

        def ball_of(e, b):
            return b
    episodes = states.shape[0]
    active = np.ones(states.shape[:2], dtype=np.bool_)
    touching = np.zeros((episodes, states.shape[1], states.shape[1]), dtype=np.bool_)
    bumps = system.effects.bumps
    if not varying:
        w = weights_at(0.0, states0)
        env = system.env(system.excitation_sum(w), w)
        out = run_fixed_step(states, active, touching, 0.0, dt, n_steps, save_every, ball, system.profiles, bumps, env,
                             system.coils, np.tile(w, (episodes, 1)), slide=slide)
        saved_states = out["states"]
        energy, slip, load = out["energy"], out["slip"], out["load"]
        sliding, work, omega = out["sliding"], out["work"], out["omega"]
        events = events_from_buffer(out["events"], out["event_count"], ball_of)
        contacts = int(out["contacts"].sum())
        min_distance = float(out["min_distance"].min())
    else:
        slots = n_steps // save_every + 1
        saved_states = np.empty((slots, episodes, states.shape[1], 5))
        energy = np.empty((slots, episodes, states.shape[1]))
        slip = np.zeros_like(energy)
        load = np.zeros_like(energy)
        sliding = np.zeros_like(energy)
        work = np.zeros_like(energy)
        omega = np.zeros(energy.shape + (3,))
        events = []
        contacts = 0
        min_distance = np.inf
        slot = 0
        for step in range(n_steps):
            t = step * dt
            w = weights_at(t, states.reshape(-1, 5))
            env = system.env(system.excitation_sum(w), w)
            out = run_fixed_step(states, active, touching, t, dt, 1, 1, ball, system.profiles, bumps, env, system.coils,
                                 np.tile(w, (episodes, 1)), slide=slide)
            stores = [(0, 0)] if step == 0 else []
            slot = max(slot, 1)
            if (step + 1) % save_every == 0:
                stores.append((slot, 1))
                slot += 1
            for row, sample in stores:
                for series, name in ((saved_states, "states"), (energy, "energy"), (slip, "slip"), (load, "load"),
                                     (sliding, "sliding"), (work, "work"), (omega, "omega")):
                    series[row] = out[name][sample]
            events += events_from_buffer(out["events"], out["event_count"], ball_of)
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
                            min_distance, system.model, system.effects.name, "fast", system,
                            sliding=_merge(sliding) > 0.5, friction_work=_merge(work), sliding_omega=_merge(omega))


def _merge(array):
    """(S, E, B', ...) with E = 1 or B' = 1 -> (S, E*B', ...): ball order either way."""
    array = np.asarray(array)
    return array.reshape(array.shape[:1] + (array.shape[1] * array.shape[2],) + array.shape[3:])


def _simulate_accurate(system, states0, slide0, n_steps, dt, weights_at, varying, independent) -> SimulationResult:
    count = states0.shape[0]
    t_eval = np.arange(n_steps + 1) * dt
    groups = [[b] for b in range(count)] if independent else [list(range(count))]
    states = np.empty((n_steps + 1, count, ex.STATE_SIZE))
    sliding = np.zeros((n_steps + 1, count), dtype=bool)
    omega = np.zeros((n_steps + 1, count, 3))
    work = np.zeros((n_steps + 1, count))
    escaped = np.zeros(count, dtype=bool)
    events: list[PlantEvent] = []
    contacts = 0
    min_distance = np.inf
    bumps = system.effects.bumps
    w0 = weights_at(0.0, states0)

    def env_for(w):
        # the eddy damping depends on the excitation, so the environment follows the weights
        return system.env(system.excitation_sum(w), w)

    for group in groups:
        ball = np.ascontiguousarray(system.ball[group])

        def group_weights(t, st, group=group):
            full = states0.copy()
            full[group] = st
            return weights_at(t, full)

        sub, esc, evs, n_contacts, dmin, sampled = integrate_accurate(
            ball, system.profiles, bumps, env_for, system.coils, states0[group], t_eval, group_weights,
            hold=dt if varying else None, slide=slide0[group],
        )
        states[:, group] = sub
        sliding[:, group], omega[:, group], work[:, group] = sampled["sliding"], sampled["omega"], sampled["work"]
        escaped[group] = esc
        contacts += n_contacts
        min_distance = min(min_distance, dmin)
        for t, kind, b, other, detail in evs:
            if kind == "join":
                continue
            info = {"other": group[other], "closing_speed": detail} if kind == "collision" else (
                {"speed": detail} if kind in ("escaped", "grip") else
                {"ratio": detail} if kind == "slide" else {"radial_speed": detail})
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
        model = Episode(np.ascontiguousarray(system.ball[group]), p.kind, p.par, p.table, bumps, envs[0], system.coils,
                        weights[:1], 0)
        e, ld, sl = diagnostics_series(np.ascontiguousarray(states[:, group]), model, envs, weights,
                                       np.ascontiguousarray(active[:, group]))
        energy[:, group], load[:, group], slip[:, group] = e, ld, sl
    if sliding.any():
        energy[sliding] = _sliding_energy(system, states, omega)[sliding]
    events = sorted(events + slip_events(t_eval, slip), key=lambda ev: ev.t)
    escape_time = np.full(count, np.nan)
    for ev in events:
        if ev.kind == "escaped":
            escape_time[ev.ball] = ev.t
    return SimulationResult(t_eval, states, energy, load, slip, escaped, escape_time, events, contacts, min_distance,
                            system.model, system.effects.name, "accurate", system, sliding=sliding,
                            friction_work=work, sliding_omega=omega)


def _sliding_energy(system: PackedSystem, states: np.ndarray, omega: np.ndarray) -> np.ndarray:
    """(N, B) m |v|^2 / 2 + J |omega|^2 / 2 - m g . r for states (N, B, 5) with angular velocities (N, B, 3)."""
    grad = np.empty(states.shape[:-1] + (2,))
    for b, profile in enumerate(system.ball_profiles):
        grad[:, b] = profile.gradient_xy(states[:, b, :2])
    bumps = system.effects.bumps
    if len(bumps):
        phase = states[..., :2] @ bumps[:, 1:3].T + bumps[:, 3]
        grad = grad + (np.cos(phase) * bumps[:, 0]) @ bumps[:, 1:3]
    v = states[..., 2:4]
    speed2 = np.sum(v**2, axis=-1) + np.sum(grad * v, axis=-1) ** 2
    m, rb, k = system.ball[:, ex.BALL_MASS], system.ball[:, ex.BALL_RADIUS], system.ball[:, ex.BALL_K]
    kinetic = 0.5 * m * speed2 + 0.5 * k * m * rb**2 * np.sum(omega**2, axis=-1)
    return kinetic - m * (centre_points(system, states) @ system.effects.gravity)
