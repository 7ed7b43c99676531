"""The accurate engine: scipy's adaptive DOP853 on the episode right-hand side, with terminal events.

:func:`integrate_accurate` integrates one episode (B balls) with ``solve_ivp`` (rtol 1e-10, atol
1e-12 by default) on :func:`.episode.episode_derivative`, the same compiled right-hand side as the
fast engine. The right-hand side is only C1 at the join, so every ball's formula branch is held
fixed over a segment and terminal events stop the integration at the join, at the rim edge or
wall and at ball-ball contact; the event is applied (branch switch, escape, bounce, impact) and
integration restarts, so the adaptive steps never straddle a discontinuity. With time-varying
weights the segments also end at every sample of the zero-order hold.

A sliding phase adds, per sliding ball, the angular velocity to the integrated state and a
terminal event where a ball's friction demand reaches mu_s (and where a sliding ball's contact
point comes to rest); the restart loop below takes them like the join.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from scipy.integrate import solve_ivp

from . import exact as ex
from .episode import Episode, Work, episode_derivative
from .exact import STATE_SIZE, branch_of, jit, surface_kernel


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
                       hold: float | None = None, rtol: float = 1e-10, atol: float = 1e-12):
    """Adaptive DOP853 with terminal events; returns states (N, B, STATE_SIZE), escaped flags, events, contact count,
    smallest centre distance.

    ``weights_at(t, states)`` gives the coil weights and ``env_for(weights)`` the environment; with
    ``hold`` the weights are sampled every ``hold`` seconds and held (zero-order hold), else sampled
    once at t = t_eval[0]. Events are tuples (t, kind, ball, other ball or -1, detail) with kind
    "join", "escaped", "wall" or "collision".
    """
    count = ball.shape[0]
    st = np.array(y0, dtype=float).reshape(count, STATE_SIZE)
    active = np.ones(count, dtype=np.bool_)
    t_eval = np.asarray(t_eval, dtype=float)
    states = np.empty((len(t_eval), count, STATE_SIZE))
    states[0] = st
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

    while t < t_end - 1e-14:
        branches = branches_of(st, ball, profiles)
        next_hold = hold_edges[hold_edges > t + 1e-12]
        segment_end = min(t_end, float(next_hold[0])) if len(next_hold) else t_end
        model = episode_fields(ball, profiles, bumps, env, coils, weights)
        segment_active = active.copy()  # the balls' activity is fixed within a segment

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
        for i in range(count):
            for j in range(i + 1, count):
                if not (active[i] and active[j]):
                    continue

                def contact(_t, y, i=i, j=j, branches=branches):
                    return _distance(y, i, j, ball, profiles, bumps, branches) - radius[i] - radius[j]

                contact.terminal = True
                contact.direction = -1
                handlers.append((contact, ("collision", i, j)))
        solution = solve_ivp(rhs, (t, segment_end), st.reshape(-1), method="DOP853", rtol=rtol, atol=atol,
                             dense_output=True, events=[h for h, _ in handlers] or None)
        t_stop = float(solution.t[-1])
        take = (t_eval > t + 1e-15) & (t_eval <= t_stop + 1e-15)
        index = np.nonzero(take)[0]
        index = index[index >= filled]
        if len(index):
            states[index] = solution.sol(t_eval[index]).T.reshape(len(index), count, STATE_SIZE)
            filled = index[-1] + 1
        st = solution.y[:, -1].reshape(count, STATE_SIZE).copy()
        if solution.status == 1:
            fired = [k for k, times in enumerate(solution.t_events) if len(times)]
            k = min(fired, key=lambda k: solution.t_events[k][0])
            t_stop = float(solution.t_events[k][0])
            st = solution.y_events[k][0].reshape(count, STATE_SIZE).copy()
            kind_name, b, other = handlers[k][1]
            if kind_name == "escaped":
                active[b] = False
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
        elif solution.status < 0:
            raise RuntimeError(f"accurate integration failed at t = {t_stop}: {solution.message}")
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
    return states, ~active, events, contacts, min_distance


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
