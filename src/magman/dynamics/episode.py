"""The general RK4 step of one episode: several balls, every event, shared by all the engines.

An *episode* is a group of balls that share the surface: they attract each other and collide,
while different episodes never interact. :func:`step_episode` advances one episode by dt with
classical RK4. The curvature of a profile jumps at the C1 join rho = R, which would cut RK4 to
first order on every crossing step, so each stage is evaluated with every ball on a fixed formula
*branch* (the smooth extension of the side it starts on, ``exact.branch_of``). When a ball ends a
step on the other side of the join, or beyond the rim, the crossing time is found by regula falsi
(Illinois) on RK4 sub-steps, the episode is advanced to it, the event is applied (branch switch,
escape, wall bounce) and the rest of the step is taken. Ball-ball impacts are applied at the end
of the step in which two balls touch (:func:`collide`).

Events: escaped (the ball is frozen at rho = rho_max, never NaN), wall bounce (radial velocity
reversed times the restitution, spin kept), collision (impulse along the horizontal line of
centres between the rolling inertances (1 + k) m, restitution e, spins kept).

Kernel arguments come in two groups: :class:`Episode`, what the right-hand side reads (the balls'
parameters, the surface, the environment, the coils), and :class:`Work`, the scratch arrays one
step writes (stages, branches, contact diagnostics). A new per-ball quantity is a new field of one
of them, not a new argument of every function. (The exception is the innermost helper
:func:`_derivatives`, inlined into the four RK4 stages: :func:`rk4_step` unpacks the groups once
and hands it the arrays, because every array taken out of a namedtuple costs a pair of atomic
reference-count updates.) In particular a sliding phase (the ball slipping once the friction
demand exceeds mu_s, its state then including the angular velocity) belongs here: the phase per
ball next to ``branches`` in :class:`Work`, the stage arrays sized by the state width instead of
``STATE_SIZE``, :func:`_derivatives` choosing the rolling or the sliding right-hand side per ball,
and the grip / slip transitions located like the join crossings in :func:`step_episode` (the slip
ratio is already computed: ``DIAG_TANGENTIAL`` / ``DIAG_NORMAL_LOAD``).

The fast engine (:mod:`.fast`) runs this step for multi-ball episodes and for the steps of lone
balls that cross something; the accurate engine (:mod:`.accurate`) uses :func:`episode_derivative`
as the right-hand side of scipy's integrator; :func:`episode_diagnostics` gives energy, normal load
and slip ratio of any state.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from . import exact as ex
from .events import EVENT_COLLISION, EVENT_ESCAPED, EVENT_WALL, record_event
from .exact import STATE_SIZE, ball_derivative, ball_energy, branch_of, inline_jit, jit, surface_kernel

LIFT_OFF_RATIO = 1e6  # slip ratio reported when the normal load is not positive
CROSSING_ITERATIONS = 40  # regula falsi iterations at most (it converges in a few)


class Episode(NamedTuple):
    """What the right-hand side of one episode reads; nothing in it changes during a step."""

    ball: np.ndarray  # (B, BALL_SIZE) rows of exact.BALL_*
    kind: np.ndarray  # (P,) profile kinds
    par: np.ndarray  # (P, 6) profile parameters
    table: np.ndarray  # (P, T, 3) tabulated rims
    bumps: np.ndarray  # (J, 4) unevenness
    env: np.ndarray  # (ENV_SIZE,) environment
    coils: np.ndarray  # (K, 2) coil positions
    weights: np.ndarray  # (rows, K) coil weights; this episode's are row w_row
    w_row: int


class Work(NamedTuple):
    """Scratch arrays of one episode's step (B balls), allocated once per episode by :func:`new_work`."""

    res: np.ndarray  # (B, STATE_SIZE) end of the step just taken
    k1: np.ndarray  # (B, STATE_SIZE) RK4 stages
    k2: np.ndarray
    k3: np.ndarray
    k4: np.ndarray
    tmp: np.ndarray  # (B, STATE_SIZE) the state a stage is evaluated at
    diag: np.ndarray  # (B, DIAG_SIZE) contact diagnostics of the last derivative
    ext: np.ndarray  # (B, 3) mutual attraction on each ball
    pos3: np.ndarray  # (B, 3) ball centres (for the attraction)
    branches: np.ndarray  # (B,) int64 formula branch of each ball during the step


@jit
def new_work(count):
    """:class:`Work` for an episode of ``count`` balls (four allocations: the stages share one, ext and pos3 one)."""
    stages = np.empty((6, count, STATE_SIZE))
    points = np.zeros((2, count, 3))
    return Work(stages[0], stages[1], stages[2], stages[3], stages[4], stages[5], np.zeros((count, ex.DIAG_SIZE)),
                points[0], points[1], np.zeros(count, dtype=np.int64))


@inline_jit
def slip_ratio(load, tangential, mu_s):
    """Friction demand over what static friction can give, |N_t| / (mu_s N.n); LIFT_OFF_RATIO without load."""
    return tangential / (load * mu_s) if load > 0.0 else LIFT_OFF_RATIO


@inline_jit
def _derivatives(st, ball, kind, par, table, bumps, env, coils, weights, w_row, active, branches, diag, ext, pos3, out):
    """:func:`episode_derivative` on the arrays themselves, for the RK4 stages.

    The one helper here that takes its arrays one by one: it is inlined four times per step, and
    every array taken out of a namedtuple costs a pair of atomic reference-count updates, so
    :func:`rk4_step` unpacks the groups once and hands the arrays to all four stages (with the
    groups unpacked per stage the two-ball episodes stepped ~17 % slower).
    """
    count = st.shape[0]
    attraction = env[ex.ENV_ATTRACTION]
    coupled = attraction > 0.0 and count > 1
    if coupled:
        for b in range(count):
            p = int(ball[b, ex.BALL_PROFILE])
            z = surface_kernel(kind, par, table, p, bumps, st[b, 0], st[b, 1], branches[b])[0]
            pos3[b, 0] = st[b, 0]
            pos3[b, 1] = st[b, 1]
            pos3[b, 2] = z
            ext[b, 0] = 0.0
            ext[b, 1] = 0.0
            ext[b, 2] = 0.0
        reach = env[ex.ENV_ATTRACTION_RANGE]
        for i in range(count):
            if not active[i]:
                continue
            for j in range(i + 1, count):
                if not active[j]:
                    continue
                dx = pos3[j, 0] - pos3[i, 0]
                dy = pos3[j, 1] - pos3[i, 1]
                dz = pos3[j, 2] - pos3[i, 2]
                dist = math.sqrt(dx * dx + dy * dy + dz * dz)
                gap = dist - ball[i, ex.BALL_RADIUS] - ball[j, ex.BALL_RADIUS]
                if gap < 20.0 * reach and dist > 1e-12:
                    f = attraction * math.exp(-max(gap, 0.0) / reach) / dist
                    ext[i, 0] += f * dx
                    ext[i, 1] += f * dy
                    ext[i, 2] += f * dz
                    ext[j, 0] -= f * dx
                    ext[j, 1] -= f * dy
                    ext[j, 2] -= f * dz
    for b in range(count):
        if not active[b]:
            for c in range(STATE_SIZE):
                out[b, c] = 0.0
            continue
        if coupled:
            fx, fy, fz = ext[b, 0], ext[b, 1], ext[b, 2]
        else:
            fx, fy, fz = 0.0, 0.0, 0.0
        d0, d1, d2, d3, d4, load, tangential, pull = ball_derivative(
            st[b, 0], st[b, 1], st[b, 2], st[b, 3], st[b, 4], ball, b, kind, par, table, bumps, env, coils, weights,
            w_row, fx, fy, fz, branches[b])
        out[b, 0] = d0
        out[b, 1] = d1
        out[b, 2] = d2
        out[b, 3] = d3
        out[b, 4] = d4
        diag[b, ex.DIAG_NORMAL_LOAD] = load
        diag[b, ex.DIAG_TANGENTIAL] = tangential
        diag[b, ex.DIAG_PULL] = pull


@jit
def episode_derivative(st, model, active, work, out):
    """Derivatives of all balls of one episode (B, STATE_SIZE) into ``out``; contact diagnostics into ``work.diag``.

    Balls of ``active`` False (escaped) get a zero derivative: they stay where they left. ``model``
    is read by position, so the plain tuple of an :class:`Episode`'s fields serves as well.
    """
    ball, kind, par, table, bumps, env, coils, weights, w_row = model
    _derivatives(st, ball, kind, par, table, bumps, env, coils, weights, w_row, active, work.branches, work.diag,
                 work.ext, work.pos3, out)


@jit
def rk4_step(st, h, model, active, work):
    """One RK4 step of size h from ``st`` into ``work.res`` (branches fixed: ``work.branches``)."""
    ball, kind, par, table, bumps, env, coils, weights, w_row = model
    res, k1, k2, k3, k4, tmp, diag, ext, pos3, branches = work
    count = st.shape[0]
    _derivatives(st, ball, kind, par, table, bumps, env, coils, weights, w_row, active, branches, diag, ext, pos3, k1)
    for b in range(count):
        for c in range(STATE_SIZE):
            tmp[b, c] = st[b, c] + 0.5 * h * k1[b, c]
    _derivatives(tmp, ball, kind, par, table, bumps, env, coils, weights, w_row, active, branches, diag, ext, pos3, k2)
    for b in range(count):
        for c in range(STATE_SIZE):
            tmp[b, c] = st[b, c] + 0.5 * h * k2[b, c]
    _derivatives(tmp, ball, kind, par, table, bumps, env, coils, weights, w_row, active, branches, diag, ext, pos3, k3)
    for b in range(count):
        for c in range(STATE_SIZE):
            tmp[b, c] = st[b, c] + h * k3[b, c]
    _derivatives(tmp, ball, kind, par, table, bumps, env, coils, weights, w_row, active, branches, diag, ext, pos3, k4)
    for b in range(count):
        for c in range(STATE_SIZE):
            res[b, c] = st[b, c] + h / 6.0 * (k1[b, c] + 2.0 * k2[b, c] + 2.0 * k3[b, c] + k4[b, c])


@jit
def _rho(st, b):
    return math.sqrt(st[b, 0] * st[b, 0] + st[b, 1] * st[b, 1])


@inline_jit
def falsi_point(a, ga, c, gc):
    """The regula falsi point of the bracket [a, c] (values ga, gc), the midpoint if it falls outside."""
    tau = (a * gc - c * ga) / (gc - ga)
    return tau if (tau > a and tau < c) else 0.5 * (a + c)


@inline_jit
def illinois_update(tau, g, a, ga, c, gc, side):
    """The bracket (a, ga, c, gc, side) after the point (tau, g), halving the stale end's value (Illinois)."""
    if g * gc > 0.0:
        if side == -1:
            ga *= 0.5
        return a, ga, tau, g, -1
    if side == 1:
        gc *= 0.5
    return tau, g, c, gc, 1


@jit
def crossing_time(st, b, target, h, model, active, work):
    """Time tau in (0, h] at which ball b reaches rho = target, by Illinois regula falsi on RK4 sub-steps.

    Leaves the episode advanced by tau in ``work.res``.
    """
    a = 0.0
    ga = _rho(st, b) - target
    c = h
    rk4_step(st, h, model, active, work)
    gc = _rho(work.res, b) - target
    if ga == 0.0 or ga * gc > 0.0:
        # the start sits on the target within rounding: nudge the bracket's sign
        ga = -gc * 1e-9
    side = 0
    tau = h
    for _ in range(CROSSING_ITERATIONS):
        tau = falsi_point(a, ga, c, gc)
        rk4_step(st, tau, model, active, work)
        g = _rho(work.res, b) - target
        if abs(g) < 1e-13 or c - a < 1e-13:
            break
        a, ga, c, gc, side = illinois_update(tau, g, a, ga, c, gc, side)
    return tau


@jit
def collide(st, model, active, touching, t, branches, log, e):
    """Impulsive ball-ball impacts at the end of a step; the closest approach goes to ``log.min_distance[e]``.

    ``touching`` (B, B) remembers which pairs are in contact, so that one contact is counted (and
    recorded as a collision event) once however many steps it lasts.
    """
    ball, kind, par, table, bumps = model.ball, model.kind, model.par, model.table, model.bumps
    count = st.shape[0]
    smallest = 1e300
    restitution = model.env[ex.ENV_RESTITUTION_BALL]
    for i in range(count):
        if not active[i]:
            continue
        zi = surface_kernel(kind, par, table, int(ball[i, ex.BALL_PROFILE]), bumps, st[i, 0], st[i, 1], branches[i])[0]
        for j in range(i + 1, count):
            if not active[j]:
                continue
            zj = surface_kernel(kind, par, table, int(ball[j, ex.BALL_PROFILE]), bumps, st[j, 0], st[j, 1],
                                branches[j])[0]
            dx = st[j, 0] - st[i, 0]
            dy = st[j, 1] - st[i, 1]
            dz = zj - zi
            dist = math.sqrt(dx * dx + dy * dy + dz * dz)
            smallest = min(smallest, dist)
            contact = ball[i, ex.BALL_RADIUS] + ball[j, ex.BALL_RADIUS]
            if dist >= contact:
                touching[i, j] = False
                continue
            horizontal = math.sqrt(dx * dx + dy * dy)
            if horizontal < 1e-12:
                continue
            ux = dx / horizontal
            uy = dy / horizontal
            closing = (st[j, 2] - st[i, 2]) * ux + (st[j, 3] - st[i, 3]) * uy
            if closing < 0.0:
                mi = (1.0 + ball[i, ex.BALL_K]) * ball[i, ex.BALL_MASS]
                mj = (1.0 + ball[j, ex.BALL_K]) * ball[j, ex.BALL_MASS]
                impulse = -(1.0 + restitution) * closing / (1.0 / mi + 1.0 / mj)
                st[i, 2] -= impulse / mi * ux
                st[i, 3] -= impulse / mi * uy
                st[j, 2] += impulse / mj * ux
                st[j, 3] += impulse / mj * uy
            if not touching[i, j]:
                touching[i, j] = True
                log.contacts[e] += 1
                record_event(log, e, t, EVENT_COLLISION, i, j, -closing)
    log.min_distance[e] = min(log.min_distance[e], smallest)


@inline_jit
def _take(st, res):
    for b in range(st.shape[0]):
        for c in range(STATE_SIZE):
            st[b, c] = res[b, c]


@jit
def step_episode(st, t, dt, model, active, work, log, e):
    """Advance one episode (B, STATE_SIZE) by dt in place, splitting the step at join crossings, the rim and the wall.

    Escapes and wall bounces are recorded in ``log`` as episode ``e``'s events; ``active`` (B,)
    turns False for a ball that escapes.
    """
    ball, kind, par, env = model.ball, model.kind, model.par, model.env
    branches, res = work.branches, work.res
    count = st.shape[0]
    remaining = dt
    now = t
    for _ in range(4 * count + 8):
        for b in range(count):
            branches[b] = branch_of(st[b, 0], st[b, 1], st[b, 2], st[b, 3], kind, par, int(ball[b, ex.BALL_PROFILE]))
        rk4_step(st, remaining, model, active, work)
        first = -1
        first_fraction = 2.0
        first_target = 0.0
        first_kind = 0
        for b in range(count):
            if not active[b]:
                continue
            p = int(ball[b, ex.BALL_PROFILE])
            rho0 = _rho(st, b)
            rho1 = _rho(res, b)
            rim = par[p, ex.PROF_RHO_MAX]
            if rho1 > rim and rho0 <= rim * (1.0 + 1e-12):
                fraction = (rim - rho0) / (rho1 - rho0) if rho1 > rho0 else 0.0
                if fraction < first_fraction:
                    first, first_fraction, first_target = b, fraction, rim
                    first_kind = 2 if par[p, ex.PROF_BOUNDARY] == ex.BOUNDARY_WALL else 1
            if kind[p] != ex.KIND_FLAT:
                join = par[p, ex.PROF_R]
                if (rho1 > join) != (branches[b] == 1):
                    fraction = (join - rho0) / (rho1 - rho0) if rho1 != rho0 else 0.0
                    if fraction < first_fraction:
                        first, first_fraction, first_target, first_kind = b, fraction, join, 0
        if first < 0:
            _take(st, res)
            return
        tau = crossing_time(st, first, first_target, remaining, model, active, work)
        _take(st, res)
        now += tau
        remaining -= tau
        if first_kind == 1:
            active[first] = False
            speed = math.sqrt(st[first, 2] ** 2 + st[first, 3] ** 2)
            record_event(log, e, now, EVENT_ESCAPED, first, -1, speed)
        elif first_kind == 2:
            rho = _rho(st, first)
            ux = st[first, 0] / rho
            uy = st[first, 1] / rho
            radial = st[first, 2] * ux + st[first, 3] * uy
            if radial > 0.0:
                kick = (1.0 + env[ex.ENV_RESTITUTION_WALL]) * radial
                st[first, 2] -= kick * ux
                st[first, 3] -= kick * uy
            record_event(log, e, now, EVENT_WALL, first, -1, radial)
        if remaining <= 1e-12 * dt:
            return
    # the step could not be completed event by event (pathological grazing): finish it plainly
    rk4_step(st, remaining, model, active, work)
    _take(st, res)


@jit
def episode_diagnostics(st, model, active):
    """Energy (B,), normal load (B,), slip ratio (B,) of an episode state (B, STATE_SIZE)."""
    ball, kind, par, env = model.ball, model.kind, model.par, model.env
    count = st.shape[0]
    work = new_work(count)
    branches = work.branches
    for b in range(count):
        branches[b] = branch_of(st[b, 0], st[b, 1], st[b, 2], st[b, 3], kind, par, int(ball[b, ex.BALL_PROFILE]))
    episode_derivative(st, model, active, work, work.k1)
    energy = np.empty(count)
    load = np.empty(count)
    slip = np.empty(count)
    for b in range(count):
        energy[b] = ball_energy(st[b, 0], st[b, 1], st[b, 2], st[b, 3], st[b, 4], ball, b, kind, par, model.table,
                                model.bumps, env, branches[b])
        load[b] = work.diag[b, ex.DIAG_NORMAL_LOAD]
        slip[b] = slip_ratio(load[b], work.diag[b, ex.DIAG_TANGENTIAL], env[ex.ENV_MU_S]) if active[b] else 0.0
    return energy, load, slip


@jit
def diagnostics_series(states, model, envs, weights, active):
    """Energy, normal load and slip ratio (N, B) for samples (N, B, STATE_SIZE).

    ``model``: the episode (its ``env`` and ``weights`` are replaced per sample by ``envs`` (N, ENV_SIZE)
    and ``weights`` (N, K)); ``active`` (N, B).
    """
    samples, count = states.shape[0], states.shape[1]
    energy = np.empty((samples, count))
    load = np.empty((samples, count))
    slip = np.empty((samples, count))
    for n in range(samples):
        sample = Episode(model.ball, model.kind, model.par, model.table, model.bumps, envs[n], model.coils,
                         weights[n : n + 1], 0)
        e, ld, sl = episode_diagnostics(states[n], sample, active[n])
        energy[n] = e
        load[n] = ld
        slip[n] = sl
    return energy, load, slip
