"""The sliding phase: a ball whose contact point slips, under Coulomb friction (physics.md §6a).

While it rolls a ball is the five-state model of :mod:`.exact`; only while it slides does its
state grow to the full angular velocity omega (world frame). A sliding ball's extra numbers live
in a per-ball row of ``SLIDE_SIZE`` floats (the ``slide`` array next to the states):

    phase (1.0 sliding, 0.0 rolling), omega_x, omega_y, omega_z, friction work (J, <= 0), spare

and ``state[4]`` keeps s = omega . n, so the five-state arrays always hold the spin about the
normal. The friction work is accumulated over every sliding phase of the ball (it is what the
energy lost while sliding must equal).

Equations, with u = v - r_b omega x n the contact point's velocity (tangent to the surface),
N.n = -m v.ndot - F.n the normal load (the same normal balance as rolling), f = -mu_k N.n u / |u|:

    m vdot     = F_t + f - m (v . ndot) n
    J omegadot = (-r_b n) x f          i.e. omegadot = -(n x f) / (k m r_b)
    Wdot       = f . u                  (the friction's power, the energy's only loss here)

At the onset u = 0 and u / |u| is undefined: the friction then points against the slip that
develops, the tangential part of du/dt without friction (:func:`sliding_rhs`, ``U_TINY``), which is
where the rolling model's friction demand points.

Transitions, located as events by the integrators:

* *slip*: a rolling ball whose friction demand |N_t| exceeds mu_s N.n starts sliding with
  omega = (1/r_b) n x v + s n (:func:`start_sliding`). The fast engine tests the demand at every
  step's start (the first RK4 stage computes it anyway), so the onset lies on the step boundary
  after the demand crossed mu_s (within one step of the true onset); the accurate engine locates
  it with a terminal event.
* *grip*: the contact velocity reaches zero. :func:`slide_advance` locates it within the step by
  regula falsi on u . u_ref (u_ref the contact velocity at the step's start, which it crosses
  smoothly where |u| has a corner) and hands the rest of the step back to the rolling model.

Rolling resistance is a rolling effect and is not applied while sliding; drag, the coils and
gravity are.
"""

from __future__ import annotations

import math

import numpy as np

from . import exact as ex
from .episode import falsi_point, illinois_update
from .events import EVENT_ESCAPED, EVENT_GRIP, EVENT_SLIDE, EVENT_WALL, record_event
from .exact import branch_of, coil_force, inline_jit, jit, surface_point

SLIDE_PHASE, SLIDE_WX, SLIDE_WY, SLIDE_WZ, SLIDE_WORK = 0, 1, 2, 3, 4
SLIDE_SIZE = 6
SLIDE_STATE = 8  # integrated while sliding: x, y, vx, vy, omega (3), friction work
U_TINY = 1e-12  # m/s: below this the contact velocity counts as zero (the onset direction is used)
EVENT_ITERATIONS = 60


@inline_jit
def surface_normal(fx, fy, fxx, fxy, fyy, vx, vy):
    """Unit normal n, its rate ndot = (dn/dr) v and vz on z = f(x, y): (nx, ny, nz, ndx, ndy, ndz, vz)."""
    inv_w = 1.0 / math.sqrt(1.0 + fx * fx + fy * fy)
    nx, ny, nz = -fx * inv_w, -fy * inv_w, inv_w
    vz = fx * vx + fy * vy
    gx = -(fxx * vx + fxy * vy)
    gy = -(fxy * vx + fyy * vy)
    ng = nx * gx + ny * gy
    return nx, ny, nz, (gx - nx * ng) * inv_w, (gy - ny * ng) * inv_w, (-nz * ng) * inv_w, vz


@inline_jit
def sliding_rhs(vx, vy, wx, wy, wz, fx, fy, fxx, fxy, fyy, m, rb, k, Fx, Fy, Fz, drag, mu_k, rx, ry, rz):
    """The sliding ball at one point of the centre surface, in scalars.

    ``(Fx, Fy, Fz)``: gravity, the coils and any extra force through the centre; ``(rx, ry, rz)``
    the step's reference slip direction (zero: none). Returns (vxdot, vydot, omegadot (3), friction
    power f . u, normal load N.n, slip direction (3)), the unit vector friction opposes: u / |u|
    while u . r > 0; past the grip (u . r <= 0) the reference itself, the smooth extension of the
    motion before the grip that lets a step cross it and the grip be located (like the formula
    branches at the join); at |u| < U_TINY without a reference, the friction-free du/dt's
    tangential part (the onset).
    """
    nx, ny, nz, ndx, ndy, ndz, vz = surface_normal(fx, fy, fxx, fxy, fyy, vx, vy)
    if drag != 0.0:
        Fx -= drag * vx
        Fy -= drag * vy
        Fz -= drag * vz
    v_ndot = vx * ndx + vy * ndy + vz * ndz
    F_n = Fx * nx + Fy * ny + Fz * nz
    load = -m * v_ndot - F_n
    # contact velocity u = v - r_b omega x n
    ux = vx - rb * (wy * nz - wz * ny)
    uy = vy - rb * (wz * nx - wx * nz)
    uz = vz - rb * (wx * ny - wy * nx)
    speed = math.sqrt(ux * ux + uy * uy + uz * uz)
    Ftx = Fx - F_n * nx
    Fty = Fy - F_n * ny
    Ftz = Fz - F_n * nz
    along = ux * rx + uy * ry + uz * rz
    reference = math.sqrt(rx * rx + ry * ry + rz * rz)
    if speed > U_TINY and (along > 0.0 or reference == 0.0):
        dx, dy, dz = ux / speed, uy / speed, uz / speed
    elif reference > 0.0:
        dx, dy, dz = rx / reference, ry / reference, rz / reference
    else:
        # du/dt without friction: a - r_b omega x ndot with a = F_t / m - (v . ndot) n; its tangential part
        px = Ftx / m - v_ndot * nx - rb * (wy * ndz - wz * ndy)
        py = Fty / m - v_ndot * ny - rb * (wz * ndx - wx * ndz)
        pz = Ftz / m - v_ndot * nz - rb * (wx * ndy - wy * ndx)
        pn = px * nx + py * ny + pz * nz
        px, py, pz = px - pn * nx, py - pn * ny, pz - pn * nz
        size = math.sqrt(px * px + py * py + pz * pz)
        if size > 0.0:
            dx, dy, dz = px / size, py / size, pz / size
        else:
            dx, dy, dz = 0.0, 0.0, 0.0
    friction = mu_k * max(load, 0.0)
    frx, fry, frz = -friction * dx, -friction * dy, -friction * dz
    inv_m = 1.0 / m
    ax = -v_ndot * nx + (Ftx + frx) * inv_m
    ay = -v_ndot * ny + (Fty + fry) * inv_m
    gain = -1.0 / (k * m * rb)
    dwx = gain * (ny * frz - nz * fry)
    dwy = gain * (nz * frx - nx * frz)
    dwz = gain * (nx * fry - ny * frx)
    power = frx * ux + fry * uy + frz * uz
    return ax, ay, dwx, dwy, dwz, power, load, dx, dy, dz


@jit
def slide_rate(y, out, model, b, branch, rx, ry, rz):
    """d/dt of the sliding state ``y`` (SLIDE_STATE,) of ball b of ``model`` (an Episode) into ``out``
    (``r`` the step's reference slip direction, :func:`sliding_rhs`).

    Returns (normal load, slip direction (3)).
    """
    ball, kind, par, table, bumps, env, coils, weights, w_row = model
    p = int(ball[b, ex.BALL_PROFILE])
    m, rb, k = ball[b, ex.BALL_MASS], ball[b, ex.BALL_RADIUS], ball[b, ex.BALL_K]
    z, fx, fy, fxx, fxy, fyy = surface_point(kind, par, table, p, bumps, y[0], y[1], branch, True)
    cx, cy, cz = coil_force(coils, weights, w_row, y[0], y[1], z, env[ex.ENV_COIL_MODE], env[ex.ENV_COIL_HEIGHT],
                            ball[b, ex.BALL_COIL_SCALE])
    ax, ay, dwx, dwy, dwz, power, load, dx, dy, dz = sliding_rhs(
        y[2], y[3], y[4], y[5], y[6], fx, fy, fxx, fxy, fyy, m, rb, k, m * env[ex.ENV_GX] + cx,
        m * env[ex.ENV_GY] + cy, m * env[ex.ENV_GZ] + cz, env[ex.ENV_DRAG], env[ex.ENV_MU_K], rx, ry, rz)
    out[0] = y[2]
    out[1] = y[3]
    out[2] = ax
    out[3] = ay
    out[4] = dwx
    out[5] = dwy
    out[6] = dwz
    out[7] = power
    return load, dx, dy, dz


@jit
def contact_velocity(y, model, b, branch):
    """(ux, uy, uz, nx, ny, nz): the contact point's velocity and the normal for the sliding state ``y``."""
    ball, kind, par, table, bumps = model[0], model[1], model[2], model[3], model[4]
    p = int(ball[b, ex.BALL_PROFILE])
    rb = ball[b, ex.BALL_RADIUS]
    _, fx, fy, fxx, fxy, fyy = surface_point(kind, par, table, p, bumps, y[0], y[1], branch, True)
    nx, ny, nz, _, _, _, vz = surface_normal(fx, fy, fxx, fxy, fyy, y[2], y[3])
    wx, wy, wz = y[4], y[5], y[6]
    return (y[2] - rb * (wy * nz - wz * ny), y[3] - rb * (wz * nx - wx * nz), vz - rb * (wx * ny - wy * nx),
            nx, ny, nz)


@jit
def _rk4(y, h, model, b, branch, rx, ry, rz, k1, k2, k3, k4, tmp, res):
    """One RK4 step of size h of the sliding state ``y`` into ``res`` (``k1`` must hold the rate at y)."""
    for c in range(SLIDE_STATE):
        tmp[c] = y[c] + 0.5 * h * k1[c]
    slide_rate(tmp, k2, model, b, branch, rx, ry, rz)
    for c in range(SLIDE_STATE):
        tmp[c] = y[c] + 0.5 * h * k2[c]
    slide_rate(tmp, k3, model, b, branch, rx, ry, rz)
    for c in range(SLIDE_STATE):
        tmp[c] = y[c] + h * k3[c]
    slide_rate(tmp, k4, model, b, branch, rx, ry, rz)
    for c in range(SLIDE_STATE):
        res[c] = y[c] + h / 6.0 * (k1[c] + 2.0 * k2[c] + 2.0 * k3[c] + k4[c])


@jit
def _event_value(code, target, y, model, b, branch, rx, ry, rz):
    """Event functions of a sliding step: code 0 rho - target (join, rim), 1 u . u_ref (grip)."""
    if code == 0:
        return math.sqrt(y[0] * y[0] + y[1] * y[1]) - target
    ux, uy, uz, _, _, _ = contact_velocity(y, model, b, branch)
    return ux * rx + uy * ry + uz * rz


@jit
def _locate(y, h, code, target, model, b, branch, rx, ry, rz, scratch):
    """Time tau in (0, h] where the event ``code`` fires, by Illinois regula falsi on RK4 sub-steps of y.

    Leaves the state at tau in ``scratch[5]`` (``scratch[0]`` must hold the rate at y).
    """
    k1, k2, k3, k4, tmp, res = scratch[0], scratch[1], scratch[2], scratch[3], scratch[4], scratch[5]
    a = 0.0
    ga = _event_value(code, target, y, model, b, branch, rx, ry, rz)
    c = h
    _rk4(y, h, model, b, branch, rx, ry, rz, k1, k2, k3, k4, tmp, res)
    gc = _event_value(code, target, res, model, b, branch, rx, ry, rz)
    if ga == 0.0 or ga * gc > 0.0:
        ga = -gc * 1e-9
    side = 0
    tau = h
    for _ in range(EVENT_ITERATIONS):
        tau = falsi_point(a, ga, c, gc)
        _rk4(y, tau, model, b, branch, rx, ry, rz, k1, k2, k3, k4, tmp, res)
        g = _event_value(code, target, res, model, b, branch, rx, ry, rz)
        if abs(g) < 1e-15 or c - a < 1e-14:
            break
        a, ga, c, gc, side = illinois_update(tau, g, a, ga, c, gc, side)
    return tau


@jit
def start_sliding(st, slide, b, model, t, log, e, ratio):
    """Ball b (rolling, ``st`` (B, STATE_SIZE)) starts sliding: omega = (1/r_b) n x v + s n; a "slide" event."""
    ball, kind, par, table, bumps = model[0], model[1], model[2], model[3], model[4]
    p = int(ball[b, ex.BALL_PROFILE])
    rb = ball[b, ex.BALL_RADIUS]
    x, y, vx, vy, s = st[b, 0], st[b, 1], st[b, 2], st[b, 3], st[b, 4]
    branch = branch_of(x, y, vx, vy, kind, par, p)
    _, fx, fy, fxx, fxy, fyy = surface_point(kind, par, table, p, bumps, x, y, branch, True)
    nx, ny, nz, _, _, _, vz = surface_normal(fx, fy, fxx, fxy, fyy, vx, vy)
    slide[b, SLIDE_PHASE] = 1.0
    slide[b, SLIDE_WX] = (ny * vz - nz * vy) / rb + s * nx
    slide[b, SLIDE_WY] = (nz * vx - nx * vz) / rb + s * ny
    slide[b, SLIDE_WZ] = (nx * vy - ny * vx) / rb + s * nz
    record_event(log, e, t, EVENT_SLIDE, b, -1, ratio)


@jit
def slide_advance(st, slide, b, t, h, model, active, log, e):
    """Advance sliding ball b of an episode (``st`` (B, STATE_SIZE), ``slide`` (B, SLIDE_SIZE)) by h, alone.

    Steps are split at the join (branch switch), the rim (escape or wall bounce) and the grip. At
    the grip the ball rolls again (phase 0, a "grip" event) and the time left of h is returned for
    the caller to roll; otherwise 0.0.
    """
    ball, kind, par, env = model[0], model[1], model[2], model[5]
    p = int(ball[b, ex.BALL_PROFILE])
    scratch = np.empty((7, SLIDE_STATE))
    y = scratch[6]
    y[0], y[1], y[2], y[3] = st[b, 0], st[b, 1], st[b, 2], st[b, 3]
    y[4], y[5], y[6], y[7] = slide[b, SLIDE_WX], slide[b, SLIDE_WY], slide[b, SLIDE_WZ], slide[b, SLIDE_WORK]
    k1, res = scratch[0], scratch[5]
    remaining = h
    now = t
    left = 0.0
    rim = par[p, ex.PROF_RHO_MAX]
    for _ in range(16):
        branch = branch_of(y[0], y[1], y[2], y[3], kind, par, p)
        # the step's reference slip direction: u at its start, at the onset (u = 0) where the slip develops
        rx, ry, rz, _, _, _ = contact_velocity(y, model, b, branch)
        if math.sqrt(rx * rx + ry * ry + rz * rz) <= U_TINY:
            _, rx, ry, rz = slide_rate(y, k1, model, b, branch, 0.0, 0.0, 0.0)
        slide_rate(y, k1, model, b, branch, rx, ry, rz)
        _rk4(y, remaining, model, b, branch, rx, ry, rz, k1, scratch[1], scratch[2], scratch[3], scratch[4], res)
        rho0 = math.sqrt(y[0] * y[0] + y[1] * y[1])
        rho1 = math.sqrt(res[0] * res[0] + res[1] * res[1])
        # the events this step would cross: 0 join, 1 rim, 2 grip
        crossed = (kind[p] != ex.KIND_FLAT and (rho1 > par[p, ex.PROF_R]) != (branch == 1),
                   rho1 > rim and rho0 <= rim * (1.0 + 1e-12),
                   _event_value(1, 0.0, res, model, b, branch, rx, ry, rz) <= 0.0)
        best = -1
        best_tau = 2.0 * remaining
        for which in range(3):
            if not crossed[which]:
                continue
            code = 1 if which == 2 else 0
            target = par[p, ex.PROF_R] if which == 0 else (rim if which == 1 else 0.0)
            slide_rate(y, k1, model, b, branch, rx, ry, rz)
            tau = _locate(y, remaining, code, target, model, b, branch, rx, ry, rz, scratch)
            if tau < best_tau:
                best, best_tau = which, tau
        if best < 0:
            for c in range(SLIDE_STATE):
                y[c] = res[c]
            break
        slide_rate(y, k1, model, b, branch, rx, ry, rz)
        _rk4(y, best_tau, model, b, branch, rx, ry, rz, k1, scratch[1], scratch[2], scratch[3], scratch[4], res)
        for c in range(SLIDE_STATE):
            y[c] = res[c]
        now += best_tau
        remaining -= best_tau
        if best == 1:
            if par[p, ex.PROF_BOUNDARY] == ex.BOUNDARY_WALL:
                rho = math.sqrt(y[0] * y[0] + y[1] * y[1])
                radial = (y[2] * y[0] + y[3] * y[1]) / rho
                if radial > 0.0:
                    kick = (1.0 + env[ex.ENV_RESTITUTION_WALL]) * radial
                    y[2] -= kick * y[0] / rho
                    y[3] -= kick * y[1] / rho
                record_event(log, e, now, EVENT_WALL, b, -1, radial)
            else:
                active[b] = False
                record_event(log, e, now, EVENT_ESCAPED, b, -1, math.sqrt(y[2] * y[2] + y[3] * y[3]))
                break
        elif best == 2:
            slide[b, SLIDE_PHASE] = 0.0
            record_event(log, e, now, EVENT_GRIP, b, -1, math.sqrt(y[2] * y[2] + y[3] * y[3]))
            left = remaining
            break
        if remaining <= 1e-12 * h:
            break
    st[b, 0], st[b, 1], st[b, 2], st[b, 3] = y[0], y[1], y[2], y[3]
    slide[b, SLIDE_WX], slide[b, SLIDE_WY], slide[b, SLIDE_WZ], slide[b, SLIDE_WORK] = y[4], y[5], y[6], y[7]
    branch = branch_of(y[0], y[1], y[2], y[3], kind, par, p)
    _, _, _, nx, ny, nz = contact_velocity(y, model, b, branch)
    st[b, 4] = y[4] * nx + y[5] * ny + y[6] * nz
    if not active[b]:
        slide[b, SLIDE_PHASE] = 0.0
    return left


@jit
def sliding_energy(st, slide, b, model):
    """E = m |v|^2 / 2 + J |omega|^2 / 2 - m g . r of sliding ball b (the rolling formula's spin term is s only)."""
    ball, kind, par, table, bumps, env = model[0], model[1], model[2], model[3], model[4], model[5]
    p = int(ball[b, ex.BALL_PROFILE])
    m, rb, k = ball[b, ex.BALL_MASS], ball[b, ex.BALL_RADIUS], ball[b, ex.BALL_K]
    x, y, vx, vy = st[b, 0], st[b, 1], st[b, 2], st[b, 3]
    branch = branch_of(x, y, vx, vy, kind, par, p)
    z, fx, fy, _, _, _ = surface_point(kind, par, table, p, bumps, x, y, branch, True)
    vz = fx * vx + fy * vy
    wx, wy, wz = slide[b, SLIDE_WX], slide[b, SLIDE_WY], slide[b, SLIDE_WZ]
    return (0.5 * m * (vx * vx + vy * vy + vz * vz) + 0.5 * k * m * rb * rb * (wx * wx + wy * wy + wz * wz)
            - m * (env[ex.ENV_GX] * x + env[ex.ENV_GY] * y + env[ex.ENV_GZ] * z))
