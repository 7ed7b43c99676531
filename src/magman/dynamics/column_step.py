"""The lean SIMD step: many identical lone balls held as columns, stepped on the CPU's vector lanes.

The batch benchmark's workload, and the free motion of the ideal plant in general, is many
independent balls alike (one analytic profile, one ball row) with the coils off and nothing
dissipative (:func:`lean_case`). For it the fast engine (:mod:`.fast`) holds a chunk of
``LEAN_CHUNK`` balls as :class:`Columns` (structure of arrays) and steps them with
:func:`uniform_step`, whose loop LLVM compiles to packed instructions (``sqrtpd``/``divpd`` on
``xmm``/``ymm`` lanes; ``tests/dynamics/test_batch.py`` checks the assembly). What keeps it
vectorized:

* the derivative is :func:`exact.disc_arc_derivative`, the rolling model in the polar frame of a
  surface of revolution: two square roots and one division, no data-dependent branch;
* every condition is a select, and the per-ball flags ``live`` and ``good`` are float 0/1 columns
  (bool loads and short-circuit ``and`` keep the loop scalar);
* the branch test and the end-of-step checks compare squared radii (no square root);
* nothing is indexed in the loop but the columns; the ball and the profile are scalars
  (:class:`LeanBall`).

A step that would cross the join or the rim is refused (``good`` 0, the state kept) and redone
by the general event-handling step (:func:`.episode.step_episode`) through :func:`store_ball` /
:func:`load_ball`. A plant that can slide never takes the column step (:func:`lean_case`), so the
columns need no phase flag and no angular velocity.
"""

from __future__ import annotations

from typing import NamedTuple

import numba as nb
import numpy as np

from . import exact as ex
from .exact import disc_arc_derivative, inline_jit

LEAN_CHUNK = 256  # balls per chunk: its 7 columns of 2 kB stay in L1


class Columns(NamedTuple):
    """The state of n balls as columns (n,) each, one per state component."""

    x: np.ndarray
    y: np.ndarray
    vx: np.ndarray
    vy: np.ndarray
    s: np.ndarray


class LeanBall(NamedTuple):
    """The ball and profile every ball of the columns shares, as scalars."""

    flat: bool  # the profile is a flat disc (no join, no arc)
    join: float  # join radius R
    arc: float  # arc radius of the rim (0 on a flat profile)
    rim: float  # rho_max
    radius: float  # r_b
    k: float  # inertia factor


@nb.njit(cache=True)
def new_columns(n):
    """(:class:`Columns`, live, good) for n balls, uninitialized.

    Seven separate allocations (once per chunk), not the rows of one (7, n) array: those would lie
    exactly n * 8 bytes apart, every other pair of columns 4 kB apart at ``LEAN_CHUNK`` = 256, a
    layout that invites 4K-aliasing stalls between the step loop's loads and stores.
    """
    return Columns(np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n)), np.empty(n), np.empty(n)


@inline_jit
def load_ball(columns, i, states, e):
    """Column row i from lone ball e of ``states`` (E, 1, STATE_SIZE)."""
    columns.x[i], columns.y[i], columns.vx[i], columns.vy[i], columns.s[i] = (
        states[e, 0, 0], states[e, 0, 1], states[e, 0, 2], states[e, 0, 3], states[e, 0, 4])


@inline_jit
def store_ball(columns, i, states, e):
    """Column row i into lone ball e of ``states`` (E, 1, STATE_SIZE)."""
    states[e, 0, 0], states[e, 0, 1], states[e, 0, 2], states[e, 0, 3], states[e, 0, 4] = (
        columns.x[i], columns.y[i], columns.vx[i], columns.vy[i], columns.s[i])


@inline_jit
def lean_ball(ball, kind, par):
    """:class:`LeanBall` of one ball row (BALL_SIZE,) and the packed profiles."""
    p = int(ball[ex.BALL_PROFILE])
    return LeanBall(kind[p] == ex.KIND_FLAT, par[p, ex.PROF_R], par[p, ex.PROF_ARC], par[p, ex.PROF_RHO_MAX],
                    ball[ex.BALL_RADIUS], ball[ex.BALL_K])


def lean_case(profiles, bumps, env, ball) -> bool:
    """True when the lean column step applies: analytic profiles, no unevenness, coils off, no
    dissipation, no sliding, and all balls alike (every row of ``ball`` equal: one profile, one mass, ...)."""
    rows = ball.reshape(-1, ball.shape[-1])
    return (not np.any(profiles.kind == ex.KIND_TABLE) and len(bumps) == 0 and env[ex.ENV_COIL_MODE] == 0
            and env[ex.ENV_DRAG] == 0 and env[ex.ENV_ROLLING] == 0 and env[ex.ENV_PULL] == 0
            and env[ex.ENV_SLIDING] == 0
            and (len(rows) == 0 or bool(np.all(rows == rows[0]))))


# fused multiply-adds (the only fast-math licence taken, as in the other lone-ball steps)
@nb.njit(cache=True, error_model="numpy", fastmath={"contract"})
def uniform_step(columns, live, good, dt, ball, environment):
    """One plain RK4 step of n identical lone balls held as ``columns``, in place.

    ``live`` (n,) 1.0 for a ball still on the surface; ``good`` (n,) is set to 1.0 for a step taken
    and 0.0 for one refused (the step would cross the join or the rim, or the ball is not live):
    that ball keeps its state for the caller to redo the step. ``ball``: the :class:`LeanBall`;
    ``environment``: :func:`exact.environment_scalars`.
    """
    X, Y, VX, VY, S = columns
    flat, join, arc, rim, rb, k = ball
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
        b2, b3, b4 = disc_arc_derivative(x + half * vx, y + half * vy, b0, b1, s + half * a4, on_rim, join, arc,
                                         inv_arc,
                                         gx, gy, gz, beta, inv_rb, exact)
        c0, c1 = vx + half * b2, vy + half * b3
        c2, c3, c4 = disc_arc_derivative(x + half * b0, y + half * b1, c0, c1, s + half * b4, on_rim, join, arc,
                                         inv_arc,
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
