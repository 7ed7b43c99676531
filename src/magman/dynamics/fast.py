"""The fast engine: classical RK4 at a fixed step over a batch of episodes, numba-compiled, parallel.

A batch is E independent *episodes* of B balls (states (E, B, STATE_SIZE)): balls of one episode
interact (impacts, attraction), episodes never do. :func:`run_fixed_step` picks one of three
kernels:

* **episodes of several balls** (``run_fixed_step_serial`` / ``_parallel``, :func:`run_episode`
  per episode): every step is the general event-handling :func:`.episode.step_episode`, followed
  by the ball-ball impacts (:func:`.episode.collide`); parallel over episodes.
* **lone balls** (B = 1, ``run_lone_balls[general][parallel]``, :func:`general_lone_chunk` per
  chunk of ``LONE_CHUNK`` balls): time is the outer loop and the balls of the chunk the inner one,
  so consecutive RK4 steps are independent and overlap in the CPU (one ball's step is a long chain
  of dependent square roots and divisions). The step (:func:`_lone_step_kernel`) holds the ball in
  scalars and indexes the packed arrays directly: no array views and no inlined helper that takes
  arrays around the whole step, whose reference counts numba cannot prune (atomic updates of the
  *same* counters from every thread). The four RK4 stages are written out for the same reason. A
  step that ends across the join or beyond the rim is redone by :func:`.episode.step_episode`.
* **lean lone balls** (:func:`.column_step.lean_case`: the ideal plant's free motion, all balls
  alike; :func:`lean_lone_chunk` per chunk of ``LEAN_CHUNK``): the chunk is held as columns and
  stepped by the SIMD :func:`.column_step.uniform_step`; its saved diagnostics leave the code of the
  absent effects out (``general`` False, see :func:`exact.rolling_rhs`).

The lone-ball loops use fused multiply-adds (``fastmath={"contract"}``, nothing else): results
change in the last bits only (6e-15 m over 1000 steps) for ~15 % less time.

Kernel arguments are grouped: :class:`Schedule` (time and what to save), :class:`Batch` (the balls
and the world they roll in), :class:`Saved` (the per-sample outputs) and
:class:`.events.EventLog`. The batch entry points take the groups from Python as plain tuples and
rebuild the namedtuples (``Batch(*batch)``): numba types a plain tuple argument in C but a
namedtuple in Python (~2 us each, per call), which the callers that run one step per call (the
time-varying weights of ``simulate``) would pay on every step. Compiled callers (the plant's
advance) call :func:`general_lone_chunk` and friends with the namedtuples directly. Inside the
step loops, taking an array out of a namedtuple costs a pair of atomic reference-count updates, so
the loops unpack their groups once (see :func:`_lone_chunk_kernel` for what else their speed
depends on).

Sliding (:mod:`.sliding`, on when the environment's ``ENV_SLIDING`` is set): the batch carries a
row per ball (``Batch.slide``: phase, angular velocity, friction work). The lean column step never
sees it (:func:`.column_step.lean_case` is False for a sliding plant). The general lone step lists
a sliding ball, or one whose friction demand at the step's start exceeds mu_s, like a crossing,
and :func:`lone_slide_step` takes it out of the loop; so the rolling loop pays one compare per
ball-step. Episodes of several balls step their sliding balls apart (:func:`_episode_sliding_step`).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba as nb
import numpy as np

from . import exact as ex
from .column_step import LEAN_CHUNK, lean_ball, lean_case, load_ball, new_columns, store_ball, uniform_step
from .episode import Episode, collide, episode_derivative, new_work, slip_ratio, step_episode
from .events import EVENT_FIELDS, MAX_EVENTS, EventLog
from .sliding import SLIDE_PHASE, SLIDE_SIZE, SLIDE_WORK, SLIDE_WX, slide_advance, sliding_energy, start_sliding
from .exact import (
    STATE_SIZE,
    ball_energy,
    branch_at,
    branch_of,
    environment_scalars,
    point_derivative,
    point_energy,
    surface_point,
)

LONE_CHUNK = 32  # balls stepped in turn per time step: independent dependency chains for the out-of-order core


class Schedule(NamedTuple):
    """When to step and what to save."""

    t0: float  # time of the initial state (s)
    dt: float  # step (s)
    n_steps: int
    save_every: int  # save the initial state and every save_every-th step
    record_contact: bool  # save normal load and slip ratio too


class Batch(NamedTuple):
    """The balls of all episodes and what they roll in (weights (E, K): row e for episode e)."""

    ball: np.ndarray  # (E, B, BALL_SIZE)
    kind: np.ndarray
    par: np.ndarray
    table: np.ndarray
    bumps: np.ndarray
    env: np.ndarray
    coils: np.ndarray
    weights: np.ndarray  # (E, K)
    slide: np.ndarray  # (E, B, SLIDE_SIZE) sliding phase and angular velocity of each ball (sliding.py)


class Saved(NamedTuple):
    """Per-sample outputs, S samples: states (S, E, B, STATE_SIZE), the others (S, E, B)."""

    states: np.ndarray
    energy: np.ndarray
    slip: np.ndarray  # friction demand / mu_s (only with record_contact)
    load: np.ndarray  # normal load N.n (only with record_contact)
    slide: np.ndarray  # (S, E, B, SLIDE_SIZE) the sliding row of each ball (all zero on a plant that never slides)


@ex.inline_jit
def episode_of(batch, e):
    """The :class:`.episode.Episode` of episode e of ``batch``."""
    return Episode(batch.ball[e], batch.kind, batch.par, batch.table, batch.bumps, batch.env, batch.coils,
                   batch.weights, e)


def _variant(function, *names: str):
    """Name a kernel variant after ``names`` so that variants never share numba cache files.

    Variants built from one function or closure would otherwise share ``<qualname>-<line>.nbi``,
    and processes compiling different variants at the same time (parallel test runs) can map one
    variant's key to another's code; serial and parallel variants would even share a key (the
    index key does not include the parallel flag).
    """
    function.__name__ = "_".join((function.__name__, *names))
    function.__qualname__ = f"{function.__qualname__.split('.')[0]}.{function.__name__}"
    return function


def _kind(general: bool) -> str:
    return "general" if general else "lean"


def _lone_step_kernel(general: bool, sliding: bool):
    """The hot loop of :func:`general_lone_chunk`: one plain RK4 step of a chunk of lone balls.

    ``sliding`` (compile-time): the plant can slide, so the step checks the onset from its first
    stage; without it the friction demand of the first stage is dead code that the compiler drops,
    and a rolling-only plant steps as if sliding did not exist.
    """

    def lone_step(states, active, rho, crossing, first, last, dt, batch, environment):
        """One plain RK4 step of balls first..last-1; returns how many crossed (their indices in ``crossing``).

        ``rho`` (last - first,) carries each ball's |(x, y)| from step to step; a ball whose step
        would cross the join or the rim keeps its state and is listed in ``crossing``.
        """
        ball, kind, par, table, bumps, env, coils, weights, slide = batch
        # a sliding ball, or one whose friction demand exceeds mu_s at the step's start (the first
        # stage computes it), is listed like a crossing: the sliding stepper takes it
        mu_s = env[ex.ENV_MU_S]
        half = 0.5 * dt
        sixth = dt / 6.0
        crossings = 0
        for e in range(first, last):
            if not active[e, 0]:
                continue
            x, y, vx, vy, s = states[e, 0, 0], states[e, 0, 1], states[e, 0, 2], states[e, 0, 3], states[e, 0, 4]
            p = int(ball[e, 0, ex.BALL_PROFILE])
            m, rb, k = ball[e, 0, ex.BALL_MASS], ball[e, 0, ex.BALL_RADIUS], ball[e, 0, ex.BALL_K]
            scale = ball[e, 0, ex.BALL_COIL_SCALE]
            branch = branch_at(rho[e - first], x, y, vx, vy, kind, par, p)
            # classical RK4 (the same arithmetic as episode.rk4_step), stages written out
            a0, a1 = vx, vy
            a2, a3, a4, load, tangential, _ = point_derivative(x, y, vx, vy, s, kind, par, table, p, bumps, coils,
                                                               weights, e, m, rb, k, scale, environment, 0.0, 0.0,
                                                               0.0, branch, general)
            if sliding and (slide[e, 0, SLIDE_PHASE] > 0.5 or tangential > mu_s * load):
                crossing[crossings] = e
                crossings += 1
                continue
            b0, b1 = vx + half * a2, vy + half * a3
            b2, b3, b4, _, _, _ = point_derivative(x + half * a0, y + half * a1, b0, b1, s + half * a4, kind, par,
                                                   table, p, bumps, coils, weights, e, m, rb, k, scale,
                                                   environment, 0.0, 0.0, 0.0, branch, general)
            c0, c1 = vx + half * b2, vy + half * b3
            c2, c3, c4, _, _, _ = point_derivative(x + half * b0, y + half * b1, c0, c1, s + half * b4, kind, par,
                                                   table, p, bumps, coils, weights, e, m, rb, k, scale,
                                                   environment, 0.0, 0.0, 0.0, branch, general)
            d0, d1 = vx + dt * c2, vy + dt * c3
            d2, d3, d4, _, _, _ = point_derivative(x + dt * c0, y + dt * c1, d0, d1, s + dt * c4, kind, par,
                                                   table, p, bumps, coils, weights, e, m, rb, k, scale,
                                                   environment, 0.0, 0.0, 0.0, branch, general)
            x = x + sixth * (a0 + 2.0 * b0 + 2.0 * c0 + d0)
            y = y + sixth * (a1 + 2.0 * b1 + 2.0 * c1 + d1)
            vx = vx + sixth * (a2 + 2.0 * b2 + 2.0 * c2 + d2)
            vy = vy + sixth * (a3 + 2.0 * b3 + 2.0 * c3 + d3)
            s = s + sixth * (a4 + 2.0 * b4 + 2.0 * c4 + d4)
            rho1 = math.sqrt(x * x + y * y)
            if rho1 > par[p, ex.PROF_RHO_MAX] or (
                    kind[p] != ex.KIND_FLAT and (rho1 > par[p, ex.PROF_R]) != (branch == 1)):
                # redone below, out of this loop, so that the hot loop makes no calls
                crossing[crossings] = e
                crossings += 1
            else:
                states[e, 0, 0] = x
                states[e, 0, 1] = y
                states[e, 0, 2] = vx
                states[e, 0, 3] = vy
                states[e, 0, 4] = s
                rho[e - first] = rho1
        return crossings

    variant = _variant(lone_step, _kind(general), "sliding" if sliding else "rolling")
    return nb.njit(cache=True, error_model="numpy", fastmath={"contract"})(variant)


# the lean case has its own column step (uniform_step)
_lone_step_rolling = _lone_step_kernel(True, False)
_lone_step_sliding = _lone_step_kernel(True, True)


@nb.njit(cache=True, error_model="numpy")
def _redo_crossings(states, active, rho, crossing, crossings, first, t, dt, batch, log):
    """Redo the steps from t of the lone balls listed in ``crossing``: with the general step (they cross
    something), or with the sliding stepper (they slide, or start to)."""
    work = new_work(1)
    for i in range(crossings):
        e = crossing[i]
        model = episode_of(batch, e)
        if batch.env[ex.ENV_SLIDING] > 0.5:
            lone_slide_step(states[e], batch.slide[e], t, dt, model, active[e], work, log, e)
        else:
            step_episode(states[e], t, dt, model, active[e], work, log, e)
        rho[e - first] = math.sqrt(states[e, 0, 0] ** 2 + states[e, 0, 1] ** 2)


@nb.njit(cache=True, error_model="numpy")
def lone_slide_step(st, slide, t, dt, model, active, work, log, e):
    """One step of a lone ball (``st`` (1, STATE_SIZE)) on a sliding plant: it slides if it does or starts to
    (friction demand above mu_s at t), rolls otherwise; a grip hands the rest of the step to the rolling step."""
    if slide[0, SLIDE_PHASE] < 0.5:
        work.branches[0] = branch_of(st[0, 0], st[0, 1], st[0, 2], st[0, 3], model.kind, model.par,
                                     int(model.ball[0, ex.BALL_PROFILE]))
        episode_derivative(st, model, active, work, work.k1)
        ratio = slip_ratio(work.diag[0, ex.DIAG_NORMAL_LOAD], work.diag[0, ex.DIAG_TANGENTIAL], model.env[ex.ENV_MU_S])
        if active[0] and ratio > 1.0:
            start_sliding(st, slide, 0, model, t, log, e, ratio)
    if slide[0, SLIDE_PHASE] > 0.5 and active[0]:
        left = slide_advance(st, slide, 0, t, dt, model, active, log, e)
        if left > 0.0 and active[0]:
            step_episode(st, t + dt - left, left, model, active, work, log, e)
    else:
        step_episode(st, t, dt, model, active, work, log, e)


@nb.njit(cache=True, error_model="numpy")
def _redo_refused(columns, live, good, states, active, first, t, dt, batch, log):
    """Redo with the general step the steps from t that :func:`.column_step.uniform_step` refused (crossings)."""
    work = new_work(1)
    for i in range(live.shape[0]):
        if live[i] > good[i]:
            e = first + i
            store_ball(columns, i, states, e)
            step_episode(states[e], t, dt, episode_of(batch, e), active[e], work, log, e)
            load_ball(columns, i, states, e)
            live[i] = 1.0 if active[e, 0] else 0.0


@nb.njit(cache=True, error_model="numpy")
def _lone_sliding_energy(states, batch, e):
    """Mechanical energy of the sliding lone ball of episode e (its own function: see :func:`_lone_chunk_kernel`)."""
    return sliding_energy(states[e], batch.slide[e], 0, episode_of(batch, e))


def _lone_chunk_kernel(general: bool):
    """Lone balls first..last-1 over the whole schedule: one chunk of :func:`_lone_balls_kernel`.

    ``general`` is a compile-time constant. True: each step is the scalar :func:`_lone_step_kernel`
    and the balls that cross something are redone by :func:`_redo_crossings`. False (the lean
    variant, :func:`.column_step.lean_case`): the chunk is held as columns, stepped by
    :func:`.column_step.uniform_step`, the refused steps redone by :func:`_redo_refused`.

    How the step loop is written matters to its speed (measured on the plant's advance, one ball):
    the tuples ``batch`` and ``saved`` are unpacked once, outside the loop, and the loop passes no
    namedtuple it builds or unpacks to another function. An inlined helper that unpacks them per
    sample, or a call that hands the scratch namedtuples of the general step (built here) to
    another function, each cost ~0.1-0.25 us per step in reference counting and register traffic;
    the redo functions are therefore called with this function's own arguments and build the
    general step's namedtuples themselves (crossings are rare). The lean loop looks for a refused
    step itself and calls :func:`_redo_refused` only when there is one: a call every step, with its
    six arrays and three groups of arrays as arguments, doubled the time of a one-ball trajectory.
    The energy of a sliding ball needs the ball's :class:`.episode.Episode`, so it too is a function
    of its own called with this function's arguments (:func:`_lone_sliding_energy`).
    """

    def lone_chunk(states, active, schedule, batch, saved, log, first, last):
        t0, dt, n_steps, save_every, record_contact = schedule
        ball, kind, par, table, bumps, env, coils, weights, slide = batch
        states_out, energy_out, slip_out, load_out, slide_out = saved
        environment = environment_scalars(env)
        mu_s = env[ex.ENV_MU_S]
        sliding = env[ex.ENV_SLIDING] > 0.5
        n = last - first
        if general:
            rho = np.empty(n)  # |(x, y)| of each ball, carried from step to step
            for e in range(first, last):
                rho[e - first] = math.sqrt(states[e, 0, 0] ** 2 + states[e, 0, 1] ** 2)
            crossing = np.empty(n, dtype=np.int64)
        else:
            columns, live, good = new_columns(n)
            for i in range(n):
                load_ball(columns, i, states, first + i)
                live[i] = 1.0 if active[first + i, 0] else 0.0
            alike = lean_ball(ball[first, 0], kind, par)  # lean_case: every ball is this one
        slot = 0
        for step in range(n_steps + 1):
            if step > 0:
                if general:
                    if sliding:
                        crossings = _lone_step_sliding(states, active, rho, crossing, first, last, dt, batch,
                                                       environment)
                    else:
                        crossings = _lone_step_rolling(states, active, rho, crossing, first, last, dt, batch,
                                                       environment)
                    if crossings:
                        _redo_crossings(states, active, rho, crossing, crossings, first, t0 + (step - 1) * dt, dt,
                                        batch, log)
                else:
                    uniform_step(columns, live, good, dt, alike, environment)
                    for i in range(n):
                        if live[i] > good[i]:
                            _redo_refused(columns, live, good, states, active, first, t0 + (step - 1) * dt, dt,
                                          batch, log)
                            break
                    if step % save_every == 0 or step == n_steps:
                        for i in range(n):
                            store_ball(columns, i, states, first + i)
            if step % save_every == 0:
                for e in range(first, last):
                    x, y, vx, vy = states[e, 0, 0], states[e, 0, 1], states[e, 0, 2], states[e, 0, 3]
                    s = states[e, 0, 4]
                    p = int(ball[e, 0, ex.BALL_PROFILE])
                    m, rb, k = ball[e, 0, ex.BALL_MASS], ball[e, 0, ex.BALL_RADIUS], ball[e, 0, ex.BALL_K]
                    # rho afresh: the lean step carries none
                    branch = branch_at(math.sqrt(x * x + y * y), x, y, vx, vy, kind, par, p)
                    for c in range(STATE_SIZE):
                        states_out[slot, e, 0, c] = states[e, 0, c]
                    z, fx, fy, _, _, _ = surface_point(kind, par, table, p, bumps, x, y, branch, general)
                    if general and sliding and slide[e, 0, SLIDE_PHASE] > 0.5:
                        energy_out[slot, e, 0] = _lone_sliding_energy(states, batch, e)
                    else:
                        energy_out[slot, e, 0] = point_energy(x, y, vx, vy, s, z, fx, fy, m, rb, k, environment)
                    if general and sliding:  # the outputs start zeroed: a plant that never slides leaves them so
                        for c in range(SLIDE_SIZE):
                            slide_out[slot, e, 0, c] = slide[e, 0, c]
                    if record_contact:
                        if active[e, 0]:
                            _, _, _, load, tangential, _ = point_derivative(
                                x, y, vx, vy, s, kind, par, table, p, bumps, coils, weights, e, m, rb, k,
                                ball[e, 0, ex.BALL_COIL_SCALE], environment, 0.0, 0.0, 0.0, branch, general)
                            load_out[slot, e, 0] = load
                            slip_out[slot, e, 0] = slip_ratio(load, tangential, mu_s)
                        else:
                            load_out[slot, e, 0] = 0.0
                            slip_out[slot, e, 0] = 0.0
                slot += 1

    return nb.njit(cache=True, error_model="numpy")(_variant(lone_chunk, _kind(general)))


general_lone_chunk = _lone_chunk_kernel(True)
lean_lone_chunk = _lone_chunk_kernel(False)


def _lone_balls_kernel(general: bool, parallel: bool):
    """The fast engine for episodes of one ball each (E, 1, STATE_SIZE): no attraction, no contacts.

    The batch is cut into chunks (``LONE_CHUNK`` balls, ``LEAN_CHUNK`` for the lean variant) that
    :func:`general_lone_chunk` or :func:`lean_lone_chunk` runs over the whole schedule, in parallel
    over chunks. ``general`` is a compile-time constant: False builds the lean variant
    (:func:`.column_step.lean_case`). The parallel loop's body is that one call on purpose: numba's
    parfor pass rewrites the statements of a prange body (allocation hoisting, private variables),
    and with the chunk's namedtuples of arrays created in the body it produced wrong states; a
    called function is compiled as ordinary serial code (``tests/dynamics/test_batch.py``:
    parallel = serial). The episode kernels are built the same way.
    """
    chunk_kernel = general_lone_chunk if general else lean_lone_chunk

    def run_lone_balls(states, active, schedule, batch_fields, saved, log_fields):
        batch = Batch(*batch_fields)
        log = EventLog(*log_fields)
        episodes = states.shape[0]
        chunk_size = LONE_CHUNK if general else LEAN_CHUNK
        for chunk in nb.prange((episodes + chunk_size - 1) // chunk_size):
            first = chunk * chunk_size
            chunk_kernel(states, active, schedule, batch, saved, log, first, min(first + chunk_size, episodes))

    variant = _variant(run_lone_balls, _kind(general), "parallel" if parallel else "serial")
    return nb.njit(cache=True, parallel=parallel, error_model="numpy")(variant)


@nb.njit(cache=True, error_model="numpy")
def run_episode(states, active, touching, schedule, batch, saved, log, e):
    """Episode e of ``batch`` (states (E, B, STATE_SIZE), ``touching`` (E, B, B) contact flags) over the schedule.

    Each step is the general :func:`.episode.step_episode`, then the ball-ball impacts.
    """
    t0, dt, n_steps, save_every, record_contact = schedule
    _, kind, par, table, bumps, env, _, _, slides = batch
    states_out, energy_out, slip_out, load_out, slide_out = saved
    mu_s = env[ex.ENV_MU_S]
    sliding = env[ex.ENV_SLIDING] > 0.5
    count = states.shape[1]
    st = states[e]
    act = active[e]
    slide = slides[e]
    model = episode_of(batch, e)
    balls = model.ball
    work = new_work(count)
    branches, diag = work.branches, work.diag
    held = np.zeros(count, dtype=np.bool_)
    slot = 0
    for step in range(n_steps + 1):
        if step > 0:
            t = t0 + (step - 1) * dt
            if sliding:
                _episode_sliding_step(st, slide, held, t, dt, model, act, work, log, e)
            else:
                step_episode(st, t, dt, model, act, work, log, e)
            if count > 1:
                collide(st, model, act, touching[e], t0 + step * dt, branches, log, e)
        if step % save_every == 0:
            for b in range(count):
                p = int(balls[b, ex.BALL_PROFILE])
                branches[b] = branch_of(st[b, 0], st[b, 1], st[b, 2], st[b, 3], kind, par, p)
                for c in range(STATE_SIZE):
                    states_out[slot, e, b, c] = st[b, c]
                if slide[b, SLIDE_PHASE] > 0.5:
                    energy_out[slot, e, b] = sliding_energy(st, slide, b, model)
                else:
                    energy_out[slot, e, b] = ball_energy(st[b, 0], st[b, 1], st[b, 2], st[b, 3], st[b, 4], balls, b,
                                                         kind, par, table, bumps, env, branches[b])
                if sliding:
                    for c in range(SLIDE_SIZE):
                        slide_out[slot, e, b, c] = slide[b, c]
            if record_contact:
                episode_derivative(st, model, act, work, work.k1)
                for b in range(count):
                    load = diag[b, ex.DIAG_NORMAL_LOAD]
                    load_out[slot, e, b] = load
                    slip_out[slot, e, b] = slip_ratio(load, diag[b, ex.DIAG_TANGENTIAL], mu_s) if act[b] else 0.0
            slot += 1


@nb.njit(cache=True, error_model="numpy")
def _episode_sliding_step(st, slide, held, t, dt, model, act, work, log, e):
    """One step of an episode of several balls on a sliding plant.

    The rolling balls take the general step together while the sliding ones are held (inactive);
    each sliding ball is then advanced alone by the sliding stepper (the balls' mutual attraction
    is left out of that step), a grip handing the rest of its step to the rolling step of that
    ball alone. After the step a rolling ball whose friction demand exceeds mu_s (the last RK4
    stage's diagnostics) starts sliding.
    """
    count = st.shape[0]
    any_held = False
    for b in range(count):
        held[b] = act[b] and slide[b, SLIDE_PHASE] > 0.5
        if held[b]:
            act[b] = False
            any_held = True
    step_episode(st, t, dt, model, act, work, log, e)
    if any_held:
        for b in range(count):
            if held[b]:
                act[b] = True
        for b in range(count):
            if not held[b]:
                continue
            left = slide_advance(st, slide, b, t, dt, model, act, log, e)
            if left > 0.0 and act[b]:
                _roll_alone(st, b, t + dt - left, left, model, act, log, e)
    mu_s = model.env[ex.ENV_MU_S]
    for b in range(count):
        if act[b] and not held[b] and slide[b, SLIDE_PHASE] < 0.5:
            ratio = slip_ratio(work.diag[b, ex.DIAG_NORMAL_LOAD], work.diag[b, ex.DIAG_TANGENTIAL], mu_s)
            if ratio > 1.0:
                start_sliding(st, slide, b, model, t + dt, log, e, ratio)


@nb.njit(cache=True, error_model="numpy")
def _roll_alone(st, b, t, h, model, act, log, e):
    """Roll ball b of an episode alone for h (the rest of a step after its grip); its events keep its number."""
    alone = Episode(model.ball[b : b + 1], model.kind, model.par, model.table, model.bumps, model.env, model.coils,
                    model.weights, model.w_row)
    first = log.event_count[e]
    step_episode(st[b : b + 1], t, h, alone, act[b : b + 1], new_work(1), log, e)
    for n in range(first, min(log.event_count[e], log.events.shape[1])):
        log.events[e, n, 2] = b


def _episodes_kernel(parallel: bool):
    """The fast engine for episodes of several balls: :func:`run_episode` for each, in parallel over episodes."""

    def run_episodes(states, active, touching, schedule, batch_fields, saved, log_fields):
        batch = Batch(*batch_fields)
        log = EventLog(*log_fields)
        for e in nb.prange(states.shape[0]):
            run_episode(states, active, touching, schedule, batch, saved, log, e)

    variant = _variant(run_episodes, "parallel" if parallel else "serial")
    return nb.njit(cache=True, parallel=parallel, error_model="numpy")(variant)


run_fixed_step_serial = _episodes_kernel(False)
run_fixed_step_parallel = _episodes_kernel(True)
# the lone-ball kernels, indexed [general][parallel]; numba compiles each on first use
run_lone_balls = ((_lone_balls_kernel(False, False), _lone_balls_kernel(False, True)),
                  (_lone_balls_kernel(True, False), _lone_balls_kernel(True, True)))


def new_outputs(slots: int, episodes: int, count: int, record_contact: bool = True,
                sliding: bool = True) -> tuple[Saved, EventLog]:
    """Zeroed output buffers of a run saving ``slots`` samples of E episodes of B balls.

    Without ``record_contact`` the contact outputs, and without ``sliding`` (a plant that never
    slides) the sliding rows, are placeholders of one element that the kernels leave alone.
    """
    contact_shape = (slots, episodes, count) if record_contact else (1, 1, 1)
    slide_shape = (slots, episodes, count, SLIDE_SIZE) if sliding else (1, 1, 1, SLIDE_SIZE)
    saved = Saved(np.empty((slots, episodes, count, STATE_SIZE)), np.empty((slots, episodes, count)),
                  np.zeros(contact_shape), np.zeros(contact_shape), np.zeros(slide_shape))
    log = EventLog(np.zeros((episodes, MAX_EVENTS, EVENT_FIELDS)), np.zeros(episodes, dtype=np.int64),
                   np.zeros(episodes, dtype=np.int64), np.full(episodes, np.inf))
    return saved, log


def run_fixed_step(states, active, touching, t0, dt, n_steps, save_every, ball, profiles, bumps, env, coils, weights,
                   *, record_contact=True, parallel=None, slide=None):
    """Run the fast engine in place on ``states`` (E, B, STATE_SIZE); returns the saved arrays and events.

    ``active`` (E, B) bool (False: escaped), ``touching`` (E, B, B) bool; ``ball`` (E, B, BALL_SIZE);
    ``weights`` (E, K). Saves the initial state and every ``save_every``-th step. Returns a dict with
    states (S, E, B, STATE_SIZE), energy (S, E, B), slip (S, E, B) (friction demand / mu_s), load
    (S, E, B) (normal load N.n), events (E, M, EVENT_FIELDS), event_count (E,), contacts (E,),
    min_distance (E,), sliding (S, E, B) (1.0 while sliding), work (S, E, B) (friction work so far), omega
    (S, E, B, 3) (angular velocity of sliding balls, zero for rolling ones).
    ``slide`` (E, B, SLIDE_SIZE): the balls' sliding rows, carried from call to call (default: all rolling).
    """
    episodes, count = states.shape[:2]
    if slide is None:
        slide = np.zeros((episodes, count, SLIDE_SIZE))
    slots = n_steps // save_every + 1
    can_slide = bool(env[ex.ENV_SLIDING] > 0.5)
    saved, log = new_outputs(slots, episodes, count, record_contact, can_slide)
    schedule = (float(t0), float(dt), int(n_steps), int(save_every), bool(record_contact))
    batch = tuple(Batch(ball, profiles.kind, profiles.par, profiles.table, bumps, env, coils, weights, slide))
    use_parallel = episodes >= 64 if parallel is None else parallel
    if count == 1:
        kernel = run_lone_balls[not lean_case(profiles, bumps, env, ball)][bool(use_parallel)]
        # chunks handed out one at a time to whichever thread is free (not split evenly in advance):
        # on a shared machine a descheduled thread then does not hold up the whole batch
        previous = nb.set_parallel_chunksize(1) if use_parallel else 0
        try:
            kernel(states, active, schedule, batch, tuple(saved), tuple(log))
        finally:
            if use_parallel:
                nb.set_parallel_chunksize(previous)
    else:
        kernel = run_fixed_step_parallel if use_parallel else run_fixed_step_serial
        kernel(states, active, touching, schedule, batch, tuple(saved), tuple(log))
    if can_slide:
        rows = saved.slide
        sliding, work = rows[..., SLIDE_PHASE], rows[..., SLIDE_WORK]
        omega = np.where(sliding[..., None] > 0.5, rows[..., SLIDE_WX : SLIDE_WX + 3], 0.0)
    else:  # nothing slid: zeros (untouched pages, no cost until read)
        shape = (slots, episodes, count)
        sliding, work, omega = np.zeros(shape), np.zeros(shape), np.zeros(shape + (3,))
    return {"states": saved.states, "energy": saved.energy, "slip": saved.slip, "load": saved.load,
            "sliding": sliding, "work": work, "omega": omega, **log._asdict()}
