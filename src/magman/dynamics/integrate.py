"""Integrators of the rolling model: a fast fixed-step batched kernel and an accurate adaptive engine.

**Fast engine** (:func:`run_fixed_step`): classical RK4 at a fixed step over E independent
*episodes* of B balls each (balls of one episode interact through impacts and attraction, episodes
never do), numba-compiled, parallel over episodes. The curvature of the profile jumps at the C1
join rho = R, which would cut RK4 to first order on every crossing step; each step is therefore
taken with every ball on a fixed formula branch (the smooth extension of the side it starts on),
and when a ball ends on the other side of the join, or beyond the rim, the crossing time is found
by regula falsi (Illinois) on RK4 sub-steps, the episode is advanced to it, the event is applied
(branch switch, escape, wall bounce) and the rest of the step is taken. Ball-ball impacts are
applied at the end of the step in which two balls touch.

**Accurate engine** (:func:`integrate_accurate`): scipy's DOP853 (rtol 1e-10, atol 1e-12) on the
same right-hand side with terminal events at the join, at the rim edge / wall and at ball-ball
contact, restarting after each, so the adaptive steps never straddle a discontinuity.

Events: escaped (ball frozen at rho = rho_max, never NaN), wall bounce (radial velocity reversed
times the restitution, spin kept), collision (impulse along the horizontal line of centres between
the rolling inertances (1+k) m, restitution e; spins kept).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numba as nb
import numpy as np
from scipy.integrate import solve_ivp

from . import exact as ex
from .exact import (ball_derivative, ball_energy, branch_at, branch_of, environment_scalars, inline_jit, jit, join_branch,
                    point_derivative, point_energy, surface_kernel, surface_point, disc_arc_derivative)

EVENT_ESCAPED, EVENT_COLLISION, EVENT_WALL, EVENT_SLIP = 1.0, 2.0, 3.0, 4.0
EVENT_FIELDS = 5  # t, kind, ball, other ball (or -1), detail (impact / escape speed)
MAX_EVENTS = 256
LIFT_OFF_RATIO = 1e6  # slip ratio reported when the normal load is not positive


@inline_jit
def _episode_derivative(st, ball, kind, par, table, bumps, env, coils, weights, w_row, branches, active, out, diag, ext, pos3):
    """Derivatives of all balls of one episode (B, 5) into ``out``; contact diagnostics into ``diag``."""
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
            for c in range(5):
                out[b, c] = 0.0
            continue
        if coupled:
            fx, fy, fz = ext[b, 0], ext[b, 1], ext[b, 2]
        else:
            fx, fy, fz = 0.0, 0.0, 0.0
        d0, d1, d2, d3, d4, load, tangential, pull = ball_derivative(
            st[b, 0], st[b, 1], st[b, 2], st[b, 3], st[b, 4], ball, b, kind, par, table, bumps, env, coils, weights, w_row,
            fx, fy, fz, branches[b])
        out[b, 0] = d0
        out[b, 1] = d1
        out[b, 2] = d2
        out[b, 3] = d3
        out[b, 4] = d4
        diag[b, ex.DIAG_NORMAL_LOAD] = load
        diag[b, ex.DIAG_TANGENTIAL] = tangential
        diag[b, ex.DIAG_PULL] = pull


@jit
def _rk4(st, h, ball, kind, par, table, bumps, env, coils, weights, w_row, branches, active, res, k1, k2, k3, k4, tmp, diag, ext, pos3):
    """One RK4 step of size h from ``st`` into ``res`` (branches fixed)."""
    count = st.shape[0]
    _episode_derivative(st, ball, kind, par, table, bumps, env, coils, weights, w_row, branches, active, k1, diag, ext, pos3)
    for b in range(count):
        for c in range(5):
            tmp[b, c] = st[b, c] + 0.5 * h * k1[b, c]
    _episode_derivative(tmp, ball, kind, par, table, bumps, env, coils, weights, w_row, branches, active, k2, diag, ext, pos3)
    for b in range(count):
        for c in range(5):
            tmp[b, c] = st[b, c] + 0.5 * h * k2[b, c]
    _episode_derivative(tmp, ball, kind, par, table, bumps, env, coils, weights, w_row, branches, active, k3, diag, ext, pos3)
    for b in range(count):
        for c in range(5):
            tmp[b, c] = st[b, c] + h * k3[b, c]
    _episode_derivative(tmp, ball, kind, par, table, bumps, env, coils, weights, w_row, branches, active, k4, diag, ext, pos3)
    for b in range(count):
        for c in range(5):
            res[b, c] = st[b, c] + h / 6.0 * (k1[b, c] + 2.0 * k2[b, c] + 2.0 * k3[b, c] + k4[b, c])


@jit
def _rho(st, b):
    return math.sqrt(st[b, 0] * st[b, 0] + st[b, 1] * st[b, 1])


@jit
def _crossing(st, b, target, h, ball, kind, par, table, bumps, env, coils, weights, w_row, branches, active, res, k1, k2, k3, k4, tmp, diag, ext, pos3):
    """Time tau in (0, h] at which ball b reaches rho = target, by Illinois regula falsi on RK4 sub-steps."""
    a = 0.0
    ga = _rho(st, b) - target
    c = h
    _rk4(st, h, ball, kind, par, table, bumps, env, coils, weights, w_row, branches, active, res, k1, k2, k3, k4, tmp, diag, ext, pos3)
    gc = _rho(res, b) - target
    if ga == 0.0 or ga * gc > 0.0:
        # the start sits on the target within rounding: nudge the bracket's sign
        ga = -gc * 1e-9
    side = 0
    tau = h
    for _ in range(40):
        tau = (a * gc - c * ga) / (gc - ga)
        if not (tau > a and tau < c):
            tau = 0.5 * (a + c)
        _rk4(st, tau, ball, kind, par, table, bumps, env, coils, weights, w_row, branches, active, res, k1, k2, k3, k4, tmp, diag, ext, pos3)
        g = _rho(res, b) - target
        if abs(g) < 1e-13 or c - a < 1e-13:
            break
        if g * gc > 0.0:
            c = tau
            gc = g
            if side == -1:
                ga *= 0.5
            side = -1
        else:
            a = tau
            ga = g
            if side == 1:
                gc *= 0.5
            side = 1
    return tau


@jit
def _collide(st, ball, kind, par, table, bumps, branches, active, touching, env, t, events, event_count, e_index, contact_count):
    """Impulsive ball-ball impacts at the end of a step; returns the smallest centre distance."""
    count = st.shape[0]
    smallest = 1e300
    restitution = env[ex.ENV_RESTITUTION_BALL]
    for i in range(count):
        if not active[i]:
            continue
        zi = surface_kernel(kind, par, table, int(ball[i, ex.BALL_PROFILE]), bumps, st[i, 0], st[i, 1], branches[i])[0]
        for j in range(i + 1, count):
            if not active[j]:
                continue
            zj = surface_kernel(kind, par, table, int(ball[j, ex.BALL_PROFILE]), bumps, st[j, 0], st[j, 1], branches[j])[0]
            dx = st[j, 0] - st[i, 0]
            dy = st[j, 1] - st[i, 1]
            dz = zj - zi
            dist = math.sqrt(dx * dx + dy * dy + dz * dz)
            if dist < smallest:
                smallest = dist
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
                contact_count[e_index] += 1
                _record(events, event_count, e_index, t, EVENT_COLLISION, i, j, -closing)
    return smallest


@jit
def _record(events, event_count, e, t, kind_code, b, other, detail):
    """Append an event row (t, kind, ball, other, detail) to episode e's buffer (counted even when full)."""
    n = event_count[e]
    if n < events.shape[1]:
        events[e, n, 0] = t
        events[e, n, 1] = kind_code
        events[e, n, 2] = b
        events[e, n, 3] = other
        events[e, n, 4] = detail
    event_count[e] = n + 1


@jit
def _step_episode(st, t, dt, ball, kind, par, table, bumps, env, coils, weights, w_row, branches, active, res, k1, k2, k3, k4, tmp, diag, ext, pos3, events, event_count, e):
    """Advance one episode by dt, splitting the step at join crossings, the rim edge and the wall."""
    count = st.shape[0]
    remaining = dt
    now = t
    for _ in range(4 * count + 8):
        for b in range(count):
            branches[b] = branch_of(st[b, 0], st[b, 1], st[b, 2], st[b, 3], kind, par, int(ball[b, ex.BALL_PROFILE]))
        _rk4(st, remaining, ball, kind, par, table, bumps, env, coils, weights, w_row, branches, active, res, k1, k2, k3, k4, tmp, diag, ext, pos3)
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
            for b in range(count):
                for c in range(5):
                    st[b, c] = res[b, c]
            return
        tau = _crossing(st, first, first_target, remaining, ball, kind, par, table, bumps, env, coils, weights, w_row, branches, active, res, k1, k2, k3, k4, tmp, diag, ext, pos3)
        for b in range(count):
            for c in range(5):
                st[b, c] = res[b, c]
        now += tau
        remaining -= tau
        if first_kind == 1:
            active[first] = False
            speed = math.sqrt(st[first, 2] ** 2 + st[first, 3] ** 2)
            _record(events, event_count, e, now, EVENT_ESCAPED, first, -1, speed)
        elif first_kind == 2:
            rho = _rho(st, first)
            ux = st[first, 0] / rho
            uy = st[first, 1] / rho
            radial = st[first, 2] * ux + st[first, 3] * uy
            if radial > 0.0:
                kick = (1.0 + env[ex.ENV_RESTITUTION_WALL]) * radial
                st[first, 2] -= kick * ux
                st[first, 3] -= kick * uy
            _record(events, event_count, e, now, EVENT_WALL, first, -1, radial)
        if remaining <= 1e-12 * dt:
            return
    # the step could not be completed event by event (pathological grazing): finish it plainly
    _rk4(st, remaining, ball, kind, par, table, bumps, env, coils, weights, w_row, branches, active, res, k1, k2, k3, k4, tmp, diag, ext, pos3)
    for b in range(count):
        for c in range(5):
            st[b, c] = res[b, c]


LONE_CHUNK = 32  # balls stepped in turn per time step: independent dependency chains for the out-of-order core
LEAN_CHUNK = 256  # balls per chunk of the lean (column, SIMD) step: its 7 columns of 2 kB stay in L1


def _own_cache(function, general: bool, parallel: bool = False):
    """Give a kernel variant its own numba cache files (name) so variants never share an index file.

    Variants built from one closure would otherwise share ``<qualname>-<line>.nbi``, and processes
    compiling different variants at the same time (parallel test runs) can map one variant's key to
    another's code; serial and parallel variants would even share a key.
    """
    variant = ("general" if general else "lean") + ("_parallel" if parallel else "")
    function.__name__ = f"{function.__name__}_{variant}"
    function.__qualname__ = f"{function.__qualname__.split('.')[0]}.{function.__name__}"
    return function


def _lone_step_kernel(general: bool):
    """The hot loop of :func:`_lone_balls_kernel`: one plain RK4 step of a chunk of lone balls."""

    def lone_step(states, active, rho, crossing, first, last, dt, ball, kind, par, table, bumps, coils, weights,
                  environment):
        """One plain RK4 step of balls first..last-1; returns how many crossed (their indices in ``crossing``)."""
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
            # classical RK4 (the same arithmetic as _rk4), stages written out
            a0, a1 = vx, vy
            a2, a3, a4, _, _, _ = point_derivative(x, y, vx, vy, s, kind, par, table, p, bumps, coils, weights, e,
                                                   m, rb, k, scale, environment, 0.0, 0.0, 0.0, branch, general)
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
            if rho1 > par[p, ex.PROF_RHO_MAX] or (kind[p] != ex.KIND_FLAT and (rho1 > par[p, ex.PROF_R]) != (branch == 1)):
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

    # fused multiply-adds (the only fast-math licence taken): ~15 % less time, results change in the
    # last bits only (6e-15 m over 1000 steps)
    return nb.njit(cache=True, error_model="numpy", fastmath={"contract"})(_own_cache(lone_step, general))


_lone_step_general = _lone_step_kernel(True)  # the lean case has its own column step (_uniform_step)


@nb.njit(cache=True, error_model="numpy", fastmath={"contract"})
def _uniform_step(X, Y, VX, VY, S, live, good, dt, flat, join, arc, rim, rb, k, environment):
    """One plain RK4 step of n identical lone balls held as columns (structure of arrays), in place.

    The lean free motion with every ball alike (one analytic profile, one ball row), by
    :func:`exact.disc_arc_derivative`: nothing in the loop is indexed but the columns and every
    condition is a select, so LLVM runs it on SIMD lanes (``live`` and ``good`` are float 0/1
    columns because bool loads and short-circuit ``and`` keep the loop scalar). The branch test and
    the end-of-step checks compare squared radii (no square root). A ball whose step would cross the
    join or the rim keeps its state and gets ``good`` 0: the caller redoes that step with
    :func:`_step_episode`.
    """
    half = 0.5 * dt
    sixth = dt / 6.0
    inv_inertance = 1.0 / (1.0 + k)
    gx, gy, gz = environment[0] * inv_inertance, environment[1] * inv_inertance, environment[2] * inv_inertance
    beta = k * rb * inv_inertance
    inv_rb = 1.0 / rb
    inv_arc = 0.0 if flat else 1.0 / arc  # a flat profile has no arc (0): sin = 0 * inf would be NaN
    exact = 0.0 if environment[9] > 0.5 else 1.0
    join2 = join * join
    rim2 = rim * rim
    # join_branch's band |rho - join| <= 1e-9 join, in squares
    band = 2e-9 * join2
    for i in range(X.shape[0]):
        x, y, vx, vy, s = X[i], Y[i], VX[i], VY[i], S[i]
        rho2 = x * x + y * y
        outside = (rho2 > join2) if (abs(rho2 - join2) > band) else (x * vx + y * vy > 0.0)
        on_rim = (not flat) & outside
        a2, a3, a4 = disc_arc_derivative(x, y, vx, vy, s, on_rim, join, arc, inv_arc, gx, gy, gz, beta, inv_rb, exact)
        b0, b1 = vx + half * a2, vy + half * a3
        b2, b3, b4 = disc_arc_derivative(x + half * vx, y + half * vy, b0, b1, s + half * a4, on_rim, join, arc, inv_arc,
                                         gx, gy, gz, beta, inv_rb, exact)
        c0, c1 = vx + half * b2, vy + half * b3
        c2, c3, c4 = disc_arc_derivative(x + half * b0, y + half * b1, c0, c1, s + half * b4, on_rim, join, arc, inv_arc,
                                         gx, gy, gz, beta, inv_rb, exact)
        d0, d1 = vx + dt * c2, vy + dt * c3
        d2, d3, d4 = disc_arc_derivative(x + dt * c0, y + dt * c1, d0, d1, s + dt * c4, on_rim, join, arc, inv_arc,
                                         gx, gy, gz, beta, inv_rb, exact)
        x1 = x + sixth * (vx + 2.0 * b0 + 2.0 * c0 + d0)
        y1 = y + sixth * (vy + 2.0 * b1 + 2.0 * c1 + d1)
        rho2_end = x1 * x1 + y1 * y1
        ok = (live[i] > 0.5) & (rho2_end <= rim2) & (flat | ((rho2_end > join2) == on_rim))
        good[i] = 1.0 if ok else 0.0
        X[i] = x1 if ok else x
        Y[i] = y1 if ok else y
        VX[i] = vx + sixth * (a2 + 2.0 * b2 + 2.0 * c2 + d2) if ok else vx
        VY[i] = vy + sixth * (a3 + 2.0 * b3 + 2.0 * c3 + d3) if ok else vy
        S[i] = s + sixth * (a4 + 2.0 * b4 + 2.0 * c4 + d4) if ok else s


def _lone_balls_kernel(general: bool, parallel: bool):
    """The fast engine for episodes of one ball each (E, 1, 5): no attraction, no contacts.

    Time is the outer loop and the balls of a chunk the inner one, so consecutive RK4 steps are
    independent and overlap in the CPU (one ball's step is a long chain of dependent square roots
    and divisions). The inner loop holds the ball in scalars and indexes the packed arrays directly:
    no array views and no inlined helper that takes arrays around the whole step, whose reference
    counts numba cannot prune (atomic updates of the SAME counters from every thread). The four
    RK4 stages are written out for the same reason. A step that ends across the join or beyond the
    rim is redone by the general event-handling :func:`_step_episode` after the chunk's loop.

    ``general`` is a compile-time constant: False builds the lean variant for analytic profiles,
    no unevenness, coils off, no drag and no rolling resistance (the ideal plant's free motion) and
    alike balls (:func:`lean_case`): it steps the chunk as columns with :func:`_uniform_step`, and
    its saved diagnostics leave the code of those effects out (see :func:`exact.rolling_rhs`).
    """

    def run_lone_balls(states, active, t0, dt, n_steps, save_every, ball, kind, par, table, bumps, env, coils, weights,
                       states_out, energy_out, slip_out, load_out, record_contact, events, event_count):
        episodes = states.shape[0]
        environment = environment_scalars(env)
        mu_s = env[ex.ENV_MU_S]
        chunk_size = LONE_CHUNK if general else LEAN_CHUNK
        chunks = (episodes + chunk_size - 1) // chunk_size
        for chunk in nb.prange(chunks):
            first = chunk * chunk_size
            last = min(first + chunk_size, episodes)
            rho = np.empty(last - first)
            for e in range(first, last):
                rho[e - first] = math.sqrt(states[e, 0, 0] ** 2 + states[e, 0, 1] ** 2)
            branches = np.zeros(1, dtype=np.int64)
            res = np.empty((1, 5))
            k1 = np.empty((1, 5))
            k2 = np.empty((1, 5))
            k3 = np.empty((1, 5))
            k4 = np.empty((1, 5))
            tmp = np.empty((1, 5))
            diag = np.zeros((1, ex.DIAG_SIZE))
            ext = np.zeros((1, 3))
            pos3 = np.zeros((1, 3))
            crossing = np.empty(last - first, dtype=np.int64)
            n = last - first
            # lean: the chunk as columns, the (identical) ball and profile as scalars
            X = np.empty(n)
            Y = np.empty(n)
            VX = np.empty(n)
            VY = np.empty(n)
            S = np.empty(n)
            live = np.empty(n)
            good = np.empty(n)
            for i in range(n):
                e = first + i
                X[i], Y[i], VX[i], VY[i], S[i] = states[e, 0, 0], states[e, 0, 1], states[e, 0, 2], states[e, 0, 3], states[e, 0, 4]
                live[i] = 1.0 if active[e, 0] else 0.0
            p0 = int(ball[first, 0, ex.BALL_PROFILE])
            rb0, k0 = ball[first, 0, ex.BALL_RADIUS], ball[first, 0, ex.BALL_K]
            flat = kind[p0] == ex.KIND_FLAT
            join, arc, rim = par[p0, ex.PROF_R], par[p0, ex.PROF_ARC], par[p0, ex.PROF_RHO_MAX]
            slot = 0
            for step in range(n_steps + 1):
                if step > 0 and not general:
                    # lean: identical balls (lean_case), columns on SIMD lanes; crossings by the general step
                    _uniform_step(X, Y, VX, VY, S, live, good, dt, flat, join, arc, rim, rb0, k0, environment)
                    for i in range(n):
                        if live[i] > good[i]:
                            e = first + i
                            states[e, 0, 0], states[e, 0, 1], states[e, 0, 2], states[e, 0, 3], states[e, 0, 4] = (
                                X[i], Y[i], VX[i], VY[i], S[i])
                            _step_episode(states[e], t0 + (step - 1) * dt, dt, ball[e], kind, par, table, bumps, env,
                                          coils, weights, e, branches, active[e], res, k1, k2, k3, k4, tmp, diag, ext,
                                          pos3, events, event_count, e)
                            X[i], Y[i], VX[i], VY[i], S[i] = (states[e, 0, 0], states[e, 0, 1], states[e, 0, 2],
                                                              states[e, 0, 3], states[e, 0, 4])
                            live[i] = 1.0 if active[e, 0] else 0.0
                    if step % save_every == 0 or step == n_steps:
                        for i in range(n):
                            e = first + i
                            states[e, 0, 0], states[e, 0, 1], states[e, 0, 2], states[e, 0, 3], states[e, 0, 4] = (
                                X[i], Y[i], VX[i], VY[i], S[i])
                elif step > 0:
                    crossings = _lone_step_general(states, active, rho, crossing, first, last, dt, ball, kind, par, table,
                                                   bumps, coils, weights, environment)
                    for i in range(crossings):
                        e = crossing[i]
                        _step_episode(states[e], t0 + (step - 1) * dt, dt, ball[e], kind, par, table, bumps, env, coils, weights, e,
                                      branches, active[e], res, k1, k2, k3, k4, tmp, diag, ext, pos3, events, event_count, e)
                        rho[e - first] = math.sqrt(states[e, 0, 0] ** 2 + states[e, 0, 1] ** 2)
                if step % save_every == 0:
                    for e in range(first, last):
                        x, y, vx, vy, s = states[e, 0, 0], states[e, 0, 1], states[e, 0, 2], states[e, 0, 3], states[e, 0, 4]
                        p = int(ball[e, 0, ex.BALL_PROFILE])
                        m, rb, k = ball[e, 0, ex.BALL_MASS], ball[e, 0, ex.BALL_RADIUS], ball[e, 0, ex.BALL_K]
                        # rho afresh: the lean step carries none
                        branch = branch_at(math.sqrt(x * x + y * y), x, y, vx, vy, kind, par, p)
                        for c in range(5):
                            states_out[slot, e, 0, c] = states[e, 0, c]
                        z, fx, fy, _, _, _ = surface_point(kind, par, table, p, bumps, x, y, branch, general)
                        energy_out[slot, e, 0] = point_energy(x, y, vx, vy, s, z, fx, fy, m, rb, k, environment)
                        if record_contact:
                            if active[e, 0]:
                                _, _, _, load, tangential, _ = point_derivative(
                                    x, y, vx, vy, s, kind, par, table, p, bumps, coils, weights, e, m, rb, k,
                                    ball[e, 0, ex.BALL_COIL_SCALE], environment, 0.0, 0.0, 0.0, branch, general)
                                load_out[slot, e, 0] = load
                                slip_out[slot, e, 0] = tangential / (load * mu_s) if load > 0.0 else LIFT_OFF_RATIO
                            else:
                                load_out[slot, e, 0] = 0.0
                                slip_out[slot, e, 0] = 0.0
                    slot += 1

    return nb.njit(cache=True, parallel=parallel, error_model="numpy")(_own_cache(run_lone_balls, general, parallel))


def _run_fixed_step(states, active, touching, t0, dt, n_steps, save_every, ball, kind, par, table, bumps, env, coils, weights,
                    states_out, energy_out, slip_out, load_out, record_contact, events, event_count, contact_count, min_distance):
    episodes = states.shape[0]
    count = states.shape[1]
    for e in nb.prange(episodes):
        st = states[e]
        act = active[e]
        branches = np.zeros(count, dtype=np.int64)
        res = np.empty((count, 5))
        k1 = np.empty((count, 5))
        k2 = np.empty((count, 5))
        k3 = np.empty((count, 5))
        k4 = np.empty((count, 5))
        tmp = np.empty((count, 5))
        diag = np.zeros((count, ex.DIAG_SIZE))
        ext = np.zeros((count, 3))
        pos3 = np.zeros((count, 3))
        slot = 0
        for step in range(n_steps + 1):
            if step > 0:
                _step_episode(st, t0 + (step - 1) * dt, dt, ball[e], kind, par, table, bumps, env, coils, weights, e,
                              branches, act, res, k1, k2, k3, k4, tmp, diag, ext, pos3, events, event_count, e)
                if count > 1:
                    d = _collide(st, ball[e], kind, par, table, bumps, branches, act, touching[e], env, t0 + step * dt,
                                 events, event_count, e, contact_count)
                    if d < min_distance[e]:
                        min_distance[e] = d
            if step % save_every == 0:
                balls = ball[e]
                for b in range(count):
                    branches[b] = branch_of(st[b, 0], st[b, 1], st[b, 2], st[b, 3], kind, par, int(balls[b, ex.BALL_PROFILE]))
                    for c in range(5):
                        states_out[slot, e, b, c] = st[b, c]
                    energy_out[slot, e, b] = ball_energy(st[b, 0], st[b, 1], st[b, 2], st[b, 3], st[b, 4], balls, b, kind, par,
                                                         table, bumps, env, branches[b])
                if record_contact:
                    _episode_derivative(st, balls, kind, par, table, bumps, env, coils, weights, e, branches, act, k1, diag, ext, pos3)
                    for b in range(count):
                        load = diag[b, ex.DIAG_NORMAL_LOAD]
                        load_out[slot, e, b] = load
                        if not act[b]:
                            slip_out[slot, e, b] = 0.0
                        elif load > 0.0:
                            slip_out[slot, e, b] = diag[b, ex.DIAG_TANGENTIAL] / (load * env[ex.ENV_MU_S])
                        else:
                            slip_out[slot, e, b] = LIFT_OFF_RATIO
                slot += 1


run_fixed_step_serial = nb.njit(cache=True, error_model="numpy")(_run_fixed_step)
run_fixed_step_parallel = nb.njit(cache=True, parallel=True, error_model="numpy")(_run_fixed_step)
# the lone-ball kernels, indexed [general][parallel]; numba compiles each on first use
run_lone_balls = ((_lone_balls_kernel(False, False), _lone_balls_kernel(False, True)),
                  (_lone_balls_kernel(True, False), _lone_balls_kernel(True, True)))


def lean_case(profiles, bumps, env, ball) -> bool:
    """True when the lean lone-ball kernel applies: analytic profiles, no unevenness, coils off, no
    dissipation, and all balls alike (every row of ``ball`` equal: one profile, one mass, ...)."""
    rows = ball.reshape(-1, ball.shape[-1])
    return (not np.any(profiles.kind == ex.KIND_TABLE) and len(bumps) == 0 and env[ex.ENV_COIL_MODE] == 0
            and env[ex.ENV_DRAG] == 0 and env[ex.ENV_ROLLING] == 0 and env[ex.ENV_PULL] == 0
            and (len(rows) == 0 or bool(np.all(rows == rows[0]))))


def run_fixed_step(states, active, touching, t0, dt, n_steps, save_every, ball, profiles, bumps, env, coils, weights,
                   *, record_contact=True, parallel=None):
    """Run the fast engine in place on ``states`` (E, B, 5); returns the saved arrays and events.

    ``ball`` (E, B, 6); ``weights`` (E, K). Saves the initial state and every ``save_every``-th
    step. Returns dict with states (S, E, B, 5), energy (S, E, B), slip (S, E, B) (friction demand
    / mu_s), load (S, E, B) (normal load N.n), events (E, M, 5), event_count (E,),
    contacts (E,), min_distance (E,).
    """
    episodes, count = states.shape[:2]
    slots = n_steps // save_every + 1
    out = {
        "states": np.empty((slots, episodes, count, 5)),
        "energy": np.empty((slots, episodes, count)),
        "slip": np.zeros((slots, episodes, count)) if record_contact else np.zeros((1, 1, 1)),
        "load": np.zeros((slots, episodes, count)) if record_contact else np.zeros((1, 1, 1)),
        "events": np.zeros((episodes, MAX_EVENTS, EVENT_FIELDS)),
        "event_count": np.zeros(episodes, dtype=np.int64),
        "contacts": np.zeros(episodes, dtype=np.int64),
        "min_distance": np.full(episodes, np.inf),
    }
    use_parallel = episodes >= 64 if parallel is None else parallel
    if count == 1:
        kernel = run_lone_balls[not lean_case(profiles, bumps, env, ball)][bool(use_parallel)]
        # chunks handed out one at a time to whichever thread is free (not split evenly in advance):
        # on a shared machine a descheduled thread then does not hold up the whole batch
        previous = nb.set_parallel_chunksize(1) if use_parallel else 0
        try:
            kernel(states, active, float(t0), float(dt), int(n_steps), int(save_every), ball, profiles.kind, profiles.par,
                   profiles.table, bumps, env, coils, weights, out["states"], out["energy"], out["slip"], out["load"],
                   bool(record_contact), out["events"], out["event_count"])
        finally:
            if use_parallel:
                nb.set_parallel_chunksize(previous)
        return out
    kernel = run_fixed_step_parallel if use_parallel else run_fixed_step_serial
    kernel(states, active, touching, float(t0), float(dt), int(n_steps), int(save_every), ball, profiles.kind, profiles.par,
           profiles.table, bumps, env, coils, weights, out["states"], out["energy"], out["slip"], out["load"],
           bool(record_contact), out["events"], out["event_count"], out["contacts"], out["min_distance"])
    return out


_lone_general_serial = run_lone_balls[1][0]


@jit
def advance_plant(weights, w_buffer, env_coils_on, env_coils_off, eddy_drag, states, active, touching, t0, dt, n_steps, ball,
                  kind, par, table, bumps, coils, states_out, energy_out, slip_out, load_out, events, event_count,
                  contacts, min_distance, slipping):
    """One ``PlantSimulator.advance`` in one compiled call: the fast engine over n_steps under held weights.

    ``weights`` (K,) as given (non-finite entries and negative ones count as coils off) are copied
    into ``w_buffer`` (1, K); the environment is ``env_coils_on`` (its drag raised by ``eddy_drag``)
    if any weight is non-zero, else ``env_coils_off``. States (1, B, 5) advance in place; every step
    is saved (the slip check needs each step). A "slip" event (EVENT_SLIP, detail = ratio) is added
    whenever a ball's friction demand rises above mu_s; ``slipping`` (B,) carries the flags from call
    to call. Buffers are the caller's, reused: event_count, contacts and min_distance are reset here.
    Returns (event count, contacts, min distance), the same numbers as those buffers hold.
    """
    coils_on = False
    for j in range(weights.shape[0]):
        w = weights[j]
        if not (w > 0.0 and w < math.inf):
            w = 0.0
        w_buffer[0, j] = w
        coils_on = coils_on or w != 0.0
    event_count[0] = 0
    contacts[0] = 0
    min_distance[0] = math.inf
    env = env_coils_on if coils_on else env_coils_off
    base_drag = env[ex.ENV_DRAG]
    if coils_on:
        env[ex.ENV_DRAG] = base_drag + eddy_drag
    count = states.shape[1]
    if count == 1:
        _lone_general_serial(states, active, t0, dt, n_steps, 1, ball, kind, par, table, bumps, env, coils, w_buffer,
                             states_out, energy_out, slip_out, load_out, True, events, event_count)
    else:
        run_fixed_step_serial(states, active, touching, t0, dt, n_steps, 1, ball, kind, par, table, bumps, env, coils,
                              w_buffer, states_out, energy_out, slip_out, load_out, True, events, event_count, contacts,
                              min_distance)
    env[ex.ENV_DRAG] = base_drag
    for n in range(1, n_steps + 1):
        for b in range(count):
            now = slip_out[n, 0, b] > 1.0
            if now and not slipping[b]:
                _record(events, event_count, 0, t0 + n * dt, EVENT_SLIP, b, -1, slip_out[n, 0, b])
            slipping[b] = now
    return event_count[0], contacts[0], min_distance[0]


# PlantSimulator's buffers packed into one flat arena per dtype, so that an advance is a compiled
# call of a few arguments: numba unboxes every array argument on each call (~0.15-0.3 us apiece),
# which for advance_plant's 22 arrays cost more than the four RK4 steps of one ball it runs.
# ``layout`` holds, per field in the order below, its offset in its arena and up to 4 dimensions.
PLANT_FLOAT_FIELDS = ("w", "env_coils_on", "env_coils_off", "states", "min_distance", "events", "ball", "par", "table",
                      "bumps", "coils", "states_out", "energy_out", "slip_out", "load_out")
PLANT_INT_FIELDS = ("event_count", "contacts", "kind")
PLANT_FLAG_FIELDS = ("active", "touching", "slipping")
(_P_W, _P_ENV_ON, _P_ENV_OFF, _P_STATES, _P_MIN_DISTANCE, _P_EVENTS, _P_BALL, _P_PAR, _P_TABLE, _P_BUMPS, _P_COILS,
 _P_STATES_OUT, _P_ENERGY_OUT, _P_SLIP_OUT, _P_LOAD_OUT, _P_EVENT_COUNT, _P_CONTACTS, _P_KIND, _P_ACTIVE, _P_TOUCHING,
 _P_SLIPPING) = range(len(PLANT_FLOAT_FIELDS) + len(PLANT_INT_FIELDS) + len(PLANT_FLAG_FIELDS))
PLANT_LAYOUT_WIDTH = 5  # offset, then 4 dimensions (1 where unused)


@inline_jit
def _field1(arena, layout, f):
    o = layout[PLANT_LAYOUT_WIDTH * f]
    return arena[o : o + layout[PLANT_LAYOUT_WIDTH * f + 1]]


@inline_jit
def _field2(arena, layout, f):
    o = PLANT_LAYOUT_WIDTH * f
    d0, d1 = layout[o + 1], layout[o + 2]
    return arena[layout[o] : layout[o] + d0 * d1].reshape((d0, d1))


@inline_jit
def _field3(arena, layout, f):
    o = PLANT_LAYOUT_WIDTH * f
    d0, d1, d2 = layout[o + 1], layout[o + 2], layout[o + 3]
    return arena[layout[o] : layout[o] + d0 * d1 * d2].reshape((d0, d1, d2))


@inline_jit
def _field4(arena, layout, f):
    o = PLANT_LAYOUT_WIDTH * f
    d0, d1, d2, d3 = layout[o + 1], layout[o + 2], layout[o + 3], layout[o + 4]
    return arena[layout[o] : layout[o] + d0 * d1 * d2 * d3].reshape((d0, d1, d2, d3))


@jit
def advance_plant_packed(weights, floats, ints, flags, layout, eddy_drag, t0, dt, n_steps):
    """:func:`advance_plant` on the packed buffers of a PlantSimulator (fields ``PLANT_*_FIELDS``)."""
    return advance_plant(
        weights, _field2(floats, layout, _P_W), _field1(floats, layout, _P_ENV_ON), _field1(floats, layout, _P_ENV_OFF),
        eddy_drag, _field3(floats, layout, _P_STATES), _field2(flags, layout, _P_ACTIVE),
        _field3(flags, layout, _P_TOUCHING), t0, dt, n_steps, _field3(floats, layout, _P_BALL),
        _field1(ints, layout, _P_KIND), _field2(floats, layout, _P_PAR), _field3(floats, layout, _P_TABLE),
        _field2(floats, layout, _P_BUMPS), _field2(floats, layout, _P_COILS), _field4(floats, layout, _P_STATES_OUT),
        _field3(floats, layout, _P_ENERGY_OUT), _field3(floats, layout, _P_SLIP_OUT), _field3(floats, layout, _P_LOAD_OUT),
        _field3(floats, layout, _P_EVENTS), _field1(ints, layout, _P_EVENT_COUNT), _field1(ints, layout, _P_CONTACTS),
        _field1(floats, layout, _P_MIN_DISTANCE), _field1(flags, layout, _P_SLIPPING))


# ----------------------------------------------------------------------------------------------
# accurate engine


@jit
def episode_derivative_flat(y, ball, kind, par, table, bumps, env, coils, weights, branches, active):
    """d/dt of the flattened episode state (B*5,), for scipy (the same kernel as the fast engine)."""
    count = ball.shape[0]
    st = y.reshape((count, 5))
    out = np.empty((count, 5))
    diag = np.zeros((count, ex.DIAG_SIZE))
    ext = np.zeros((count, 3))
    pos3 = np.zeros((count, 3))
    _episode_derivative(st, ball, kind, par, table, bumps, env, coils, weights.reshape((1, -1)), 0, branches, active, out, diag,
                        ext, pos3)
    return out.reshape(count * 5)


@jit
def episode_diagnostics(st, ball, kind, par, table, bumps, env, coils, weights, active):
    """Energy (B,), normal load (B,), slip ratio (B,) of an episode state (B, 5)."""
    count = st.shape[0]
    branches = np.zeros(count, dtype=np.int64)
    for b in range(count):
        branches[b] = branch_of(st[b, 0], st[b, 1], st[b, 2], st[b, 3], kind, par, int(ball[b, ex.BALL_PROFILE]))
    out = np.empty((count, 5))
    diag = np.zeros((count, ex.DIAG_SIZE))
    ext = np.zeros((count, 3))
    pos3 = np.zeros((count, 3))
    _episode_derivative(st, ball, kind, par, table, bumps, env, coils, weights.reshape((1, -1)), 0, branches, active, out, diag,
                        ext, pos3)
    energy = np.empty(count)
    load = np.empty(count)
    slip = np.empty(count)
    for b in range(count):
        energy[b] = ball_energy(st[b, 0], st[b, 1], st[b, 2], st[b, 3], st[b, 4], ball, b, kind, par, table, bumps, env, branches[b])
        load[b] = diag[b, ex.DIAG_NORMAL_LOAD]
        if not active[b]:
            slip[b] = 0.0
        elif load[b] > 0.0:
            slip[b] = diag[b, ex.DIAG_TANGENTIAL] / (load[b] * env[ex.ENV_MU_S])
        else:
            slip[b] = LIFT_OFF_RATIO
    return energy, load, slip


@jit
def diagnostics_series(states, ball, kind, par, table, bumps, envs, coils, weights, active):
    """Energy, normal load and slip ratio (N, B) for samples (N, B, 5); envs (N, E), weights (N, K), active (N, B)."""
    samples, count = states.shape[0], states.shape[1]
    energy = np.empty((samples, count))
    load = np.empty((samples, count))
    slip = np.empty((samples, count))
    for n in range(samples):
        e, ld, sl = episode_diagnostics(states[n], ball, kind, par, table, bumps, envs[n], coils, weights[n], active[n])
        energy[n] = e
        load[n] = ld
        slip[n] = sl
    return energy, load, slip


def _branches(st, ball, profiles):
    out = np.zeros(st.shape[0], dtype=np.int64)
    for b in range(st.shape[0]):
        out[b] = branch_of(st[b, 0], st[b, 1], st[b, 2], st[b, 3], profiles.kind, profiles.par, int(ball[b, ex.BALL_PROFILE]))
    return out


def integrate_accurate(ball, profiles, bumps, env_for: Callable[[np.ndarray], np.ndarray], coils, y0, t_eval,
                       weights_at: Callable[[float, np.ndarray], np.ndarray],
                       hold: float | None = None, rtol: float = 1e-10, atol: float = 1e-12):
    """Adaptive DOP853 with terminal events; returns states (N, B, 5), escaped flags, events, contact count.

    ``weights_at(t, states)`` gives the coil weights; with ``hold`` they are sampled every ``hold``
    seconds and held (zero-order hold), else sampled once at t = t_eval[0].
    """
    count = ball.shape[0]
    st = np.array(y0, dtype=float).reshape(count, 5)
    active = np.ones(count, dtype=np.bool_)
    t_eval = np.asarray(t_eval, dtype=float)
    states = np.empty((len(t_eval), count, 5))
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
        branches = _branches(st, ball, profiles)
        next_hold = hold_edges[hold_edges > t + 1e-12]
        segment_end = min(t_end, float(next_hold[0])) if len(next_hold) else t_end

        def rhs(_t, y, branches=branches, active=active.copy(), weights=weights, env=env):
            return episode_derivative_flat(y, ball, profiles.kind, par, profiles.table, bumps, env, coils, weights, branches, active)

        handlers = []
        for b in range(count):
            if not active[b]:
                continue
            p = int(ball[b, ex.BALL_PROFILE])
            rim = par[p, ex.PROF_RHO_MAX]

            def edge(_t, y, b=b, rim=rim):
                return math.hypot(y[5 * b], y[5 * b + 1]) - rim

            edge.terminal = True
            edge.direction = 1
            handlers.append((edge, ("wall" if par[p, ex.PROF_BOUNDARY] == ex.BOUNDARY_WALL else "escaped", b, -1)))
            if profiles.kind[p] != ex.KIND_FLAT:
                join = par[p, ex.PROF_R]

                def joint(_t, y, b=b, join=join):
                    return math.hypot(y[5 * b], y[5 * b + 1]) - join

                joint.terminal = True
                joint.direction = -1 if branches[b] == 1 else 1
                handlers.append((joint, ("join", b, -1)))
        for i in range(count):
            for j in range(i + 1, count):
                if not (active[i] and active[j]):
                    continue

                def contact(_t, y, i=i, j=j):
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
            states[index] = solution.sol(t_eval[index]).T.reshape(len(index), count, 5)
            filled = index[-1] + 1
        st = solution.y[:, -1].reshape(count, 5).copy()
        if solution.status == 1:
            fired = [k for k, times in enumerate(solution.t_events) if len(times)]
            k = min(fired, key=lambda k: solution.t_events[k][0])
            t_stop = float(solution.t_events[k][0])
            st = solution.y_events[k][0].reshape(count, 5).copy()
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
                d = _distance(st.reshape(-1), i, j, ball, profiles, bumps, _branches(st, ball, profiles))
                min_distance = min(min_distance, d)
                if d > radius[i] + radius[j] + 1e-9:
                    touching[i, j] = False
    if filled < len(t_eval):
        states[filled:] = st
    return states, ~active, events, contacts, min_distance


def _distance(y, i, j, ball, profiles, bumps, branches):
    k, par, table = profiles.kind, profiles.par, profiles.table
    zi = surface_kernel(k, par, table, int(ball[i, ex.BALL_PROFILE]), bumps, y[5 * i], y[5 * i + 1], branches[i])[0]
    zj = surface_kernel(k, par, table, int(ball[j, ex.BALL_PROFILE]), bumps, y[5 * j], y[5 * j + 1], branches[j])[0]
    return math.sqrt((y[5 * j] - y[5 * i]) ** 2 + (y[5 * j + 1] - y[5 * i + 1]) ** 2 + (zj - zi) ** 2)


def _impulse(st, i, j, ball, restitution):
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
