"""The accurate engine: scipy's adaptive DOP853 on the episode right-hand side, with terminal events.

:func:`integrate_accurate` integrates one episode (B balls) with ``solve_ivp`` (rtol 1e-10, atol
1e-12 by default) on :func:`.episode.episode_derivative`, the same compiled right-hand side as the
fast engine. The right-hand side is only C1 at the join, so every ball's formula branch is held
fixed over a segment and terminal events stop the integration at the join, at the rim edge or
wall and at ball-ball contact; the event is applied (branch switch, escape, bounce, impact) and
integration restarts, so the adaptive steps never straddle a discontinuity. With time-varying
weights the segments also end at every sample of the zero-order hold.

Sliding (physics.md §6a, :mod:`.sliding`): a sliding ball adds its angular velocity and friction
work to the integrated vector (4 numbers after the B * STATE_SIZE of the episode), its first five
entries then follow :func:`.sliding.slide_rate`. Two more terminal events: *slip* where a rolling
ball's friction demand reaches mu_s N.n, *grip* where a sliding ball's contact velocity u crosses
zero along the segment's reference direction (u at the segment's start; past it the friction is
continued smoothly, :func:`.sliding.sliding_rhs`). A grip event whose |u| is not small (u turned
away from the reference without stopping) only restarts the segment with a new reference.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from scipy.integrate import solve_ivp

from . import exact as ex
from .episode import Episode, Work, episode_derivative, episode_diagnostics
from .exact import STATE_SIZE, branch_of, jit, surface_kernel
from .sliding import (SLIDE_PHASE, SLIDE_SIZE, SLIDE_STATE, SLIDE_WORK, SLIDE_WX, SLIDE_WZ, U_TINY,
                      contact_velocity, slide_rate)

EXTRA = 4  # integrated per sliding ball after the episode's states: omega (3), friction work
GRIP_FRACTION = 1e-6  # a grip event is a grip when |u| has fallen below this fraction of the reference


@jit
def episode_derivative_flat(y, model, branches, active):
    """d/dt of the flattened episode state (B * STATE_SIZE,), for scipy.

    ``model``: the fields of an :class:`.episode.Episode` as a plain tuple (:func:`episode_fields`):
    numba types a plain tuple argument in C, a namedtuple in Python, and this runs once per
    right-hand side. :func:`.episode.episode_derivative` reads it by position.
    """
    count = model[0].shape[0]
    st = y.reshape((count, STATE_SIZE))
    out = np.empty((count, STATE_SIZE))
    work = Work(out, out, out, out, out, out, np.zeros((count, ex.DIAG_SIZE)), np.zeros((count, 3)),
                np.zeros((count, 3)), branches)
    episode_derivative(st, model, active, work, out)
    return out.reshape(count * STATE_SIZE)


@jit
def friction_margin(y, model, branches, active):
    """(B,) mu_s N.n - |N_t| of the rolling model at the first B * STATE_SIZE entries of ``y`` (< 0: slips)."""
    count = model[0].shape[0]
    st = y[: count * STATE_SIZE].reshape((count, STATE_SIZE))
    out = np.empty((count, STATE_SIZE))
    diag = np.zeros((count, ex.DIAG_SIZE))
    work = Work(out, out, out, out, out, out, diag, np.zeros((count, 3)), np.zeros((count, 3)), branches)
    episode_derivative(st, model, active, work, out)
    mu_s = model[5][ex.ENV_MU_S]
    margin = np.empty(count)
    for b in range(count):
        margin[b] = mu_s * diag[b, ex.DIAG_NORMAL_LOAD] - diag[b, ex.DIAG_TANGENTIAL]
    return margin


@jit
def sliding_derivative(y, model, branches, active, sliders, reference):
    """d/dt of the extended vector of a segment with sliding balls ``sliders`` (S,) (reference directions (S, 3))."""
    count = model[0].shape[0]
    size = count * STATE_SIZE
    out = np.empty(y.shape[0])
    out[:size] = episode_derivative_flat(y[:size], model, branches, active)
    state = np.empty(SLIDE_STATE)
    rate = np.empty(SLIDE_STATE)
    for i in range(sliders.shape[0]):
        b = sliders[i]
        base = b * STATE_SIZE
        extra = size + EXTRA * i
        for c in range(4):
            state[c] = y[base + c]
            state[4 + c] = y[extra + c]
        slide_rate(state, rate, model, b, branches[b], reference[i, 0], reference[i, 1], reference[i, 2])
        for c in range(4):
            out[base + c] = rate[c] if active[b] else 0.0
            out[extra + c] = rate[4 + c] if active[b] else 0.0
        out[base + 4] = 0.0  # s = omega . n is set from omega where the state is read
    return out


def _slider_state(y, b, i, count):
    size = count * STATE_SIZE
    return np.concatenate([y[b * STATE_SIZE : b * STATE_SIZE + 4], y[size + EXTRA * i : size + EXTRA * (i + 1)]])


def episode_fields(ball, profiles, bumps, env, coils, weights) -> tuple:
    """The :class:`.episode.Episode` of one episode under coil weights (K,), as the plain tuple the kernels take."""
    return tuple(Episode(ball, profiles.kind, profiles.par, profiles.table, bumps, env, coils,
                         np.asarray(weights, dtype=float).reshape(1, -1), 0))


def branches_of(st, ball, profiles) -> np.ndarray:
    """(B,) int64: the formula branch of every ball of state ``st`` (B, STATE_SIZE) (``exact.branch_of``)."""
    out = np.zeros(st.shape[0], dtype=np.int64)
    for b in range(st.shape[0]):
        out[b] = branch_of(st[b, 0], st[b, 1], st[b, 2], st[b, 3], profiles.kind, profiles.par,
                           int(ball[b, ex.BALL_PROFILE]))
    return out


def integrate_accurate(ball, profiles, bumps, env_for: Callable[[np.ndarray], np.ndarray], coils, y0, t_eval,
                       weights_at: Callable[[float, np.ndarray], np.ndarray],
                       hold: float | None = None, rtol: float = 1e-10, atol: float = 1e-12, slide=None):
    """Adaptive DOP853 with terminal events; returns states (N, B, STATE_SIZE), escaped flags, events, contact count,
    smallest centre distance and the sliding samples.

    ``weights_at(t, states)`` gives the coil weights and ``env_for(weights)`` the environment; with
    ``hold`` the weights are sampled every ``hold`` seconds and held (zero-order hold), else sampled
    once at t = t_eval[0]. ``slide`` (B, SLIDE_SIZE): the balls' sliding rows at the start (default
    all rolling; used when the environment lets balls slide). Events are tuples (t, kind, ball,
    other ball or -1, detail) with kind "join", "escaped", "wall", "collision", "slide" or "grip".
    The sliding samples: a dict of ``sliding`` (N, B) bool, ``omega`` (N, B, 3) (sliding samples
    only, else 0) and ``work`` (N, B) friction work so far.
    """
    count = ball.shape[0]
    st = np.array(y0, dtype=float).reshape(count, STATE_SIZE)
    slide = np.zeros((count, SLIDE_SIZE)) if slide is None else np.array(slide, dtype=float)
    active = np.ones(count, dtype=np.bool_)
    t_eval = np.asarray(t_eval, dtype=float)
    states = np.empty((len(t_eval), count, STATE_SIZE))
    states[0] = st
    sliding_samples = np.zeros((len(t_eval), count), dtype=bool)
    sliding_samples[0] = slide[:, SLIDE_PHASE] > 0.5
    omega_samples = np.zeros((len(t_eval), count, 3))
    omega_samples[0] = slide[:, SLIDE_WX : SLIDE_WZ + 1]
    work_samples = np.zeros((len(t_eval), count))
    filled = 1
    t = float(t_eval[0])
    t_end = float(t_eval[-1])
    events: list[tuple[float, str, int, int, float]] = []
    touching = np.zeros((count, count), dtype=bool)
    contacts = 0
    min_distance = np.inf
    hold_edges = np.arange(t, t_end, hold)[1:] if hold else np.array([])
    weights = np.asarray(weights_at(t, st.copy()), dtype=float)
    env = env_for(weights)
    par = profiles.par
    radius = ball[:, ex.BALL_RADIUS]
    gripped = np.zeros(count, dtype=bool)  # gripped at this instant: no new onset before time moves on
    size = count * STATE_SIZE

    while t < t_end - 1e-14:
        branches = branches_of(st, ball, profiles)
        next_hold = hold_edges[hold_edges > t + 1e-12]
        segment_end = min(t_end, float(next_hold[0])) if len(next_hold) else t_end
        model = episode_fields(ball, profiles, bumps, env, coils, weights)
        segment_active = active.copy()  # the balls' activity is fixed within a segment
        can_slide = env[ex.ENV_SLIDING] > 0.5
        if can_slide:
            margin = friction_margin(st.reshape(-1), model, branches, segment_active)
            for b in range(count):
                if active[b] and slide[b, SLIDE_PHASE] < 0.5 and margin[b] < 0.0 and not gripped[b]:
                    _start_sliding(st, slide, b, model, branches, t, events)
        sliders = np.array([b for b in range(count) if active[b] and slide[b, SLIDE_PHASE] > 0.5], dtype=np.int64)
        reference = np.zeros((len(sliders), 3))
        for i, b in enumerate(sliders):
            reference[i] = _reference(st, slide, b, model, branches)
        y_start = np.concatenate([st.reshape(-1), *(np.r_[slide[b, SLIDE_WX : SLIDE_WZ + 1], slide[b, SLIDE_WORK]]
                                                    for b in sliders)])

        if len(sliders):
            def rhs(_t, y, model=model, branches=branches, segment_active=segment_active, sliders=sliders,
                    reference=reference):
                return sliding_derivative(y, model, branches, segment_active, sliders, reference)
        else:
            def rhs(_t, y, model=model, branches=branches, segment_active=segment_active):
                return episode_derivative_flat(y, model, branches, segment_active)

        handlers = []
        for b in range(count):
            if not active[b]:
                continue
            p = int(ball[b, ex.BALL_PROFILE])
            rim = par[p, ex.PROF_RHO_MAX]

            def edge(_t, y, b=b, rim=rim):
                return math.hypot(y[STATE_SIZE * b], y[STATE_SIZE * b + 1]) - rim

            edge.terminal = True
            edge.direction = 1
            handlers.append((edge, ("wall" if par[p, ex.PROF_BOUNDARY] == ex.BOUNDARY_WALL else "escaped", b, -1)))
            if profiles.kind[p] != ex.KIND_FLAT:
                join = par[p, ex.PROF_R]

                def joint(_t, y, b=b, join=join):
                    return math.hypot(y[STATE_SIZE * b], y[STATE_SIZE * b + 1]) - join

                joint.terminal = True
                joint.direction = -1 if branches[b] == 1 else 1
                handlers.append((joint, ("join", b, -1)))
            if can_slide and b not in sliders:
                def onset(_t, y, b=b, model=model, branches=branches, segment_active=segment_active):
                    return friction_margin(y, model, branches, segment_active)[b]

                onset.terminal = True
                onset.direction = -1
                handlers.append((onset, ("slip", b, -1)))
        for i, b in enumerate(sliders):
            def grip(_t, y, b=b, i=i, model=model, branches=branches, ref=reference[i]):
                u = contact_velocity(_slider_state(y, b, i, count), model, b, branches[b])
                return u[0] * ref[0] + u[1] * ref[1] + u[2] * ref[2]

            grip.terminal = True
            grip.direction = -1
            handlers.append((grip, ("grip", b, i)))
        for i in range(count):
            for j in range(i + 1, count):
                if not (active[i] and active[j]):
                    continue

                def contact(_t, y, i=i, j=j, branches=branches):
                    return _distance(y, i, j, ball, profiles, bumps, branches) - radius[i] - radius[j]

                contact.terminal = True
                contact.direction = -1
                handlers.append((contact, ("collision", i, j)))
        solution = solve_ivp(rhs, (t, segment_end), y_start, method="DOP853", rtol=rtol, atol=atol,
                             dense_output=True, events=[h for h, _ in handlers] or None)
        t_stop = float(solution.t[-1])
        y_stop = solution.y[:, -1]
        if solution.status == 1:
            fired = [k for k, times in enumerate(solution.t_events) if len(times)]
            k = min(fired, key=lambda k: solution.t_events[k][0])
            t_stop = float(solution.t_events[k][0])
            y_stop = solution.y_events[k][0]
        elif solution.status < 0:
            raise RuntimeError(f"accurate integration failed at t = {t_stop}: {solution.message}")
        take = (t_eval > t + 1e-15) & (t_eval <= t_stop + 1e-15)
        index = np.nonzero(take)[0]
        index = index[index >= filled]
        if len(index):
            samples = solution.sol(t_eval[index]).T
            states[index] = samples[:, :size].reshape(len(index), count, STATE_SIZE)
            work_samples[index] = slide[:, SLIDE_WORK]
            for i, b in enumerate(sliders):
                extra = samples[:, size + EXTRA * i : size + EXTRA * (i + 1)]
                omega_samples[index, b] = extra[:, :3]
                work_samples[index, b] = extra[:, 3]
                sliding_samples[index, b] = True
                for row, n in enumerate(index):
                    normal = contact_velocity(_slider_state(samples[row], b, i, count), model, b, branches[b])[3:]
                    states[n, b, 4] = float(np.dot(extra[row, :3], normal))
            filled = index[-1] + 1
        st = y_stop[:size].reshape(count, STATE_SIZE).copy()
        for i, b in enumerate(sliders):
            extra = y_stop[size + EXTRA * i : size + EXTRA * (i + 1)]
            slide[b, SLIDE_WX : SLIDE_WZ + 1] = extra[:3]
            slide[b, SLIDE_WORK] = extra[3]
            normal = contact_velocity(_slider_state(y_stop, b, i, count), model, b, branches[b])[3:]
            st[b, 4] = float(np.dot(extra[:3], normal))
        gripped[:] = gripped & (t_stop <= t + 1e-15)
        if solution.status == 1:
            kind_name, b, other = handlers[k][1]
            if kind_name == "escaped":
                active[b] = False
                slide[b, SLIDE_PHASE] = 0.0
                events.append((t_stop, "escaped", b, -1, float(np.hypot(st[b, 2], st[b, 3]))))
            elif kind_name == "wall":
                rho = math.hypot(st[b, 0], st[b, 1])
                u = st[b, :2] / rho
                radial = float(st[b, 2:4] @ u)
                if radial > 0:
                    st[b, 2:4] -= (1 + env[ex.ENV_RESTITUTION_WALL]) * radial * u
                events.append((t_stop, "wall", b, -1, radial))
            elif kind_name == "collision":
                closing = _impulse(st, b, other, ball, env[ex.ENV_RESTITUTION_BALL])
                if not touching[b, other]:
                    contacts += 1
                    touching[b, other] = True
                events.append((t_stop, "collision", b, other, closing))
            elif kind_name == "slip":
                _start_sliding(st, slide, b, model, branches_of(st, ball, profiles), t_stop, events)
            elif kind_name == "grip":
                u = np.array(contact_velocity(_slider_state(y_stop, b, other, count), model, b, branches[b])[:3])
                if np.linalg.norm(u) <= GRIP_FRACTION * np.linalg.norm(reference[other]):
                    slide[b, SLIDE_PHASE] = 0.0
                    gripped[b] = True
                    events.append((t_stop, "grip", b, -1, float(np.hypot(st[b, 2], st[b, 3]))))
                # else u turned away from the segment's reference without stopping: a new segment, a new reference
        t = t_stop
        if hold and t >= segment_end - 1e-14:
            weights = np.asarray(weights_at(t, st.copy()), dtype=float)
            env = env_for(weights)
        for i in range(count):
            for j in range(i + 1, count):
                d = _distance(st.reshape(-1), i, j, ball, profiles, bumps, branches_of(st, ball, profiles))
                min_distance = min(min_distance, d)
                if d > radius[i] + radius[j] + 1e-9:
                    touching[i, j] = False
    if filled < len(t_eval):
        states[filled:] = st
        sliding_samples[filled:] = slide[:, SLIDE_PHASE] > 0.5
        work_samples[filled:] = slide[:, SLIDE_WORK]
    sampled = {"sliding": sliding_samples, "omega": omega_samples, "work": work_samples}
    return states, ~active, events, contacts, min_distance, sampled


def _start_sliding(st, slide, b, model, branches, t, events):
    """Ball b starts sliding at t with its rolling angular velocity; a "slide" event (detail: the demand ratio)."""
    y = st[b]
    state = np.array([y[0], y[1], y[2], y[3], 0.0, 0.0, 0.0, 0.0])
    normal = np.array(contact_velocity(state, model, b, branches[b])[3:])
    rb = model[0][b, ex.BALL_RADIUS]
    _, fx, fy, _, _, _ = surface_kernel(model[1], model[2], model[3], int(model[0][b, ex.BALL_PROFILE]), model[4],
                                        y[0], y[1], branches[b])
    v = np.array([y[2], y[3], fx * y[2] + fy * y[3]])
    omega = np.cross(normal, v) / rb + y[4] * normal
    ratio = episode_diagnostics(st, Episode(*model), np.ones(st.shape[0], dtype=np.bool_))[2][b]
    slide[b, SLIDE_PHASE] = 1.0
    slide[b, SLIDE_WX : SLIDE_WZ + 1] = omega
    events.append((t, "slide", b, -1, float(ratio)))


def _reference(st, slide, b, model, branches) -> np.ndarray:
    """The reference slip direction of sliding ball b at a segment's start (u, or where u develops at the onset)."""
    state = np.r_[st[b, :4], slide[b, SLIDE_WX : SLIDE_WZ + 1], slide[b, SLIDE_WORK]]
    u = np.array(contact_velocity(state, model, b, branches[b])[:3])
    if np.linalg.norm(u) > U_TINY:
        return u
    return np.array(slide_rate(state, np.empty(SLIDE_STATE), model, b, branches[b], 0.0, 0.0, 0.0)[1:4])


def _distance(y, i, j, ball, profiles, bumps, branches):
    """Centre distance of balls i and j in the flattened state y."""
    k, par, table = profiles.kind, profiles.par, profiles.table
    xi, yi = y[STATE_SIZE * i], y[STATE_SIZE * i + 1]
    xj, yj = y[STATE_SIZE * j], y[STATE_SIZE * j + 1]
    zi = surface_kernel(k, par, table, int(ball[i, ex.BALL_PROFILE]), bumps, xi, yi, branches[i])[0]
    zj = surface_kernel(k, par, table, int(ball[j, ex.BALL_PROFILE]), bumps, xj, yj, branches[j])[0]
    return math.sqrt((xj - xi) ** 2 + (yj - yi) ** 2 + (zj - zi) ** 2)


def _impulse(st, i, j, ball, restitution):
    """Apply the impact impulse between balls i and j of ``st`` (B, STATE_SIZE); returns the closing speed."""
    d = st[j, :2] - st[i, :2]
    u = d / np.linalg.norm(d)
    closing = float((st[j, 2:4] - st[i, 2:4]) @ u)
    if closing < 0:
        mi = (1 + ball[i, ex.BALL_K]) * ball[i, ex.BALL_MASS]
        mj = (1 + ball[j, ex.BALL_K]) * ball[j, ex.BALL_MASS]
        impulse = -(1 + restitution) * closing / (1 / mi + 1 / mj)
        st[i, 2:4] -= impulse / mi * u
        st[j, 2:4] += impulse / mj * u
    return -closing
