"""Compiled kernels of the delay-compensated estimators: one ball, K members, no allocation per call.

The delay-compensated estimator (:mod:`magman.estimation.delay`) advances its per-axis model
x+ = Phi x + Gamma (F / M + a_rim + d) every control period and, at each camera frame, re-runs
the model from the frame's time to now with the stored forces. In Python with numpy that is
dozens of tiny array operations per stored step (and per member of the latency bank); here it
is one call that works on preallocated arrays in place.

Model, per axis (see :class:`magman.estimation.model.AxisModel`): states (position, velocity
[, bias acceleration]) and the exact zero-order hold over dt, with a = b / M,

    p+ = p + phi01 v + g0 (u + d),   v+ = phi11 v + g1 (u + d),   d+ = d,
    phi01 = g1 = phi1 dt,  phi11 = e^(-a dt),  g0 = phi2 dt^2      (:func:`zoh_coefficients`).

u is the acceleration held over the step: F / M plus, off the flat, what the surface adds to it
(:func:`rim_acceleration`, the point form of :meth:`SurfaceModel.rim_acceleration`), evaluated at
the state at the start of the step.

The history is a ring buffer: ``times`` (H,), ``stored`` (H, K, n, 2) (each member's state at the
start of the step), ``forces`` (H, 2) (the force held over it). A bank's arrays are views of one
float buffer described by an int ``layout`` (:func:`bank_layout`), so a call passes two arrays.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from magman.geometry.profiles import ArcRimProfile, FlatProfile

# Layout of the ``surface`` parameter vector.
SURFACE_NONE, SURFACE_ARC, SURFACE_TABLE = 0.0, 1.0, 2.0
_S_KIND, _S_JOIN2, _S_FLAT, _S_ARC, _S_WEIGHT, _S_INERTANCE, _S_RHO0, _S_STEP = range(8)
SURFACE_SIZE = 8
TABLE_SAMPLES = 4097
"""Samples of (z', z'') over the rim for profiles without a closed form (cubic Hermite in z')."""

# Layout of the ``model`` parameter vector.
_M_PHI01, _M_PHI11, _M_G0, _M_G1, _M_DECAY, _M_PERIOD, _M_BIAS, _M_INVERSE_INERTANCE, _M_GAIN = range(9)
MODEL_SIZE = _M_GAIN + 3


@numba.njit(cache=True)
def zoh_coefficients(decay: float, dt: float):
    """(phi01, phi11, g0, g1) of the exact zero-order hold of v' = -a v + u over ``dt``.

    phi1 = (1 - e^(-x)) / x and phi2 = (x - 1 + e^(-x)) / x^2 with x = a dt (series below 1e-4).
    """
    x = decay * dt
    if abs(x) < 1e-4:
        phi1 = 1.0 - x / 2 + x * x / 6
        phi2 = 0.5 - x / 6 + x * x / 24
    else:
        em1 = math.expm1(-x)
        phi1 = -em1 / x
        phi2 = (x + em1) / (x * x)
    return phi1 * dt, math.exp(-x), phi2 * dt * dt, phi1 * dt


@numba.njit(cache=True)
def meridian_slopes(surface, table, rho):
    """(z', z'') of the centre meridian at ``rho`` (closed form for the arc rim, else the table)."""
    if surface[_S_KIND] == SURFACE_ARC:
        u = rho - surface[_S_FLAT]
        if u <= 0.0:
            return 0.0, 0.0
        r2 = surface[_S_ARC] * surface[_S_ARC]
        w2 = max(r2 - u * u, 1e-300)
        w = math.sqrt(w2)
        return u / w, r2 / (w2 * w)
    h = surface[_S_STEP]
    s = (rho - surface[_S_RHO0]) / h
    last = table.shape[0] - 1
    if s <= 0.0:
        return table[0, 0], table[0, 1]
    if s >= last:
        return table[last, 0], table[last, 1]
    i = int(s)
    f = s - i
    # Cubic Hermite in z' with z'' as its derivative; z'' linear.
    p0, p1 = table[i, 0], table[i + 1, 0]
    d0, d1 = table[i, 1] * h, table[i + 1, 1] * h
    f2 = f * f
    f3 = f2 * f
    slope = (2 * f3 - 3 * f2 + 1) * p0 + (f3 - 2 * f2 + f) * d0 + (-2 * f3 + 3 * f2) * p1 + (f3 - f2) * d1
    return slope, (1.0 - f) * table[i, 1] + f * table[i + 1, 1]


@numba.njit(cache=True)
def rim_acceleration(surface, table, x, y, vx, vy, fx, fy):
    """What the surface adds to F / M at one point (0 on the flat): (I + g g')^-1 (...) - F / M.

    With g = grad f, Q = v' H v: qddot = (I + g g')^-1 ((F - m g0 g) / M - g Q) (physics.md §6, s = 0).
    """
    if surface[_S_KIND] == SURFACE_NONE or x * x + y * y <= surface[_S_JOIN2]:
        return 0.0, 0.0
    rho = math.hypot(x, y)
    zp, zpp = meridian_slopes(surface, table, rho)
    speed2 = vx * vx + vy * vy
    if rho < 1e-12:
        gx, gy, curvature = 0.0, 0.0, zpp * speed2
    else:
        ex, ey = x / rho, y / rho
        radial = vx * ex + vy * ey
        curvature = zpp * radial * radial + zp / rho * (speed2 - radial * radial)
        gx, gy = zp * ex, zp * ey
    inertance = surface[_S_INERTANCE]
    weight = surface[_S_WEIGHT]
    rx = (fx - weight * gx) / inertance - gx * curvature
    ry = (fy - weight * gy) / inertance - gy * curvature
    k = (gx * rx + gy * ry) / (1.0 + gx * gx + gy * gy)
    return (rx - gx * k) - fx / inertance, (ry - gy * k) - fy / inertance


@numba.njit(cache=True)
def _step(src, dst, phi01, phi11, g0, g1, model, fx, fy, surface, table):
    """One model step of one (n, 2) state from ``src`` into ``dst`` (they may be the same array)."""
    inverse = model[_M_INVERSE_INERTANCE]
    ax, ay = rim_acceleration(surface, table, src[0, 0], src[0, 1], src[1, 0], src[1, 1], fx, fy)
    ux = fx * inverse + ax
    uy = fy * inverse + ay
    if model[_M_BIAS] > 0.0:
        ux += src[2, 0]
        uy += src[2, 1]
        dst[2, 0] = src[2, 0]
        dst[2, 1] = src[2, 1]
    px, py, vx, vy = src[0, 0], src[0, 1], src[1, 0], src[1, 1]
    dst[0, 0] = px + phi01 * vx + g0 * ux
    dst[0, 1] = py + phi01 * vy + g0 * uy
    dst[1, 0] = phi11 * vx + g1 * ux
    dst[1, 1] = phi11 * vy + g1 * uy


@numba.njit(cache=True)
def _copy_state(src, dst):
    for r in range(src.shape[0]):
        dst[r, 0] = src[r, 0]
        dst[r, 1] = src[r, 1]


@numba.njit(cache=True)
def _fuse(state, model, yx, yy):
    """Current-form update x += K (y - C x) in place; returns |nu|^2."""
    nx = yx - state[0, 0]
    ny = yy - state[0, 1]
    for r in range(state.shape[0]):
        state[r, 0] += model[_M_GAIN + r] * nx
        state[r, 1] += model[_M_GAIN + r] * ny
    return nx * nx + ny * ny


# Layout of a bank's ``layout`` vector (int64): sizes, the ring buffer, the winner, then the offsets of
# the arrays in its one float ``buffer`` (one array argument per call: numba's dispatch costs ~0.3 us
# per argument, more than the model steps of a frame).
(L_MEMBERS, L_SIZE, L_HISTORY, L_START, L_COUNT, L_BEST, L_MODEL, L_SURFACE, L_TABLE, L_TABLE_ROWS, L_STATES,
 L_STORED, L_TIMES, L_FORCES, L_INNOVATIONS, L_SCRATCH, L_SCORES, L_OUTPUT, L_EXTRA, L_SCALARS) = range(20)
LAYOUT_SIZE = 20
_LAST_TIME, _MEMORY = 0, 1  # scalars: time of the last fused frame (NaN: none yet), score memory (s)
SCALARS = 2


def bank_layout(members: int, size: int, history: int, table_rows: int) -> tuple[np.ndarray, int]:
    """(layout (LAYOUT_SIZE,) int64, buffer length) of a bank of ``members`` (n = ``size``) states."""
    layout = np.zeros(LAYOUT_SIZE, dtype=np.int64)
    layout[[L_MEMBERS, L_SIZE, L_HISTORY, L_TABLE_ROWS]] = members, size, history, table_rows
    lengths = [
        (L_MODEL, MODEL_SIZE), (L_SURFACE, SURFACE_SIZE), (L_TABLE, 2 * table_rows), (L_STATES, members * size * 2),
        (L_STORED, history * members * size * 2), (L_TIMES, history), (L_FORCES, 2 * history),
        (L_INNOVATIONS, members), (L_SCRATCH, size * 2), (L_SCORES, members), (L_OUTPUT, 4), (L_EXTRA, members),
        (L_SCALARS, SCALARS),
    ]
    offset = 0
    for slot, length in lengths:
        layout[slot] = offset
        offset += length
    return layout, offset


@numba.njit(cache=True)
def _views(buffer, layout):
    k, n, h = layout[L_MEMBERS], layout[L_SIZE], layout[L_HISTORY]
    o = layout
    model = buffer[o[L_MODEL] : o[L_MODEL] + MODEL_SIZE]
    surface = buffer[o[L_SURFACE] : o[L_SURFACE] + SURFACE_SIZE]
    table = buffer[o[L_TABLE] : o[L_TABLE] + 2 * o[L_TABLE_ROWS]].reshape((o[L_TABLE_ROWS], 2))
    states = buffer[o[L_STATES] : o[L_STATES] + k * n * 2].reshape((k, n, 2))
    stored = buffer[o[L_STORED] : o[L_STORED] + h * k * n * 2].reshape((h, k, n, 2))
    times = buffer[o[L_TIMES] : o[L_TIMES] + h]
    forces = buffer[o[L_FORCES] : o[L_FORCES] + 2 * h].reshape((h, 2))
    return model, surface, table, states, stored, times, forces


@numba.njit(cache=True)
def _publish(buffer, layout, states):
    """Position and velocity of the winning member into the output block (rows p, v)."""
    best = layout[L_BEST]
    out = layout[L_OUTPUT]
    buffer[out] = states[best, 0, 0]
    buffer[out + 1] = states[best, 0, 1]
    buffer[out + 2] = states[best, 1, 0]
    buffer[out + 3] = states[best, 1, 1]


@numba.njit(cache=True)
def bank_predict(buffer, layout, t, force):
    """Store (t, states, F) as the newest history entry and advance every member one period.

    ``force`` (2,) N is held over the step; NaN/inf components (a failed allocation) count as 0.
    """
    model, surface, table, states, stored, times, forces = _views(buffer, layout)
    fx = force[0] if math.isfinite(force[0]) else 0.0
    fy = force[1] if math.isfinite(force[1]) else 0.0
    capacity = times.shape[0]
    start, count = layout[L_START], layout[L_COUNT]
    if count == capacity:  # drop the oldest entry
        start = (start + 1) % capacity
        count -= 1
    e = (start + count) % capacity
    times[e] = t
    forces[e, 0] = fx
    forces[e, 1] = fy
    phi01, phi11, g0, g1 = model[_M_PHI01], model[_M_PHI11], model[_M_G0], model[_M_G1]
    for i in range(states.shape[0]):
        _copy_state(states[i], stored[e, i])
        _step(states[i], states[i], phi01, phi11, g0, g1, model, fx, fy, surface, table)
    layout[L_START] = start
    layout[L_COUNT] = count + 1
    _publish(buffer, layout, states)


@numba.njit(cache=True)
def bank_correct(buffer, layout, t, measured, t_m, direct, default_frame):
    """Fuse a frame describing ``t_m`` in every member (member i at t_m - extra[i]) and re-run to now.

    Member i: the last stored step j with t_j <= its fusion time (the oldest if none), the stored
    state there propagated over the fraction of the step, fused, propagated over the rest of the
    step, then the model re-run with the stored forces to now, overwriting the member's stored
    states after j (so a later frame fuses with the corrected past). ``direct`` (or an empty
    history): fuse with the state now. Then the scores, an exponentially weighted mean of |nu_i|^2
    with the memory of the bank (the weight from the time since the previous frame,
    ``default_frame`` for the first), and the winner. Returns the winner's |nu|^2, NaN (nothing
    done) for a measurement with NaN/inf.
    """
    yx, yy = measured[0], measured[1]
    if not (math.isfinite(yx) and math.isfinite(yy)):
        return math.nan
    model, surface, table, states, stored, times, forces = _views(buffer, layout)
    innovations = buffer[layout[L_INNOVATIONS] : layout[L_INNOVATIONS] + states.shape[0]]
    scores = buffer[layout[L_SCORES] : layout[L_SCORES] + states.shape[0]]
    extra = buffer[layout[L_EXTRA] : layout[L_EXTRA] + states.shape[0]]
    scratch = buffer[layout[L_SCRATCH] : layout[L_SCRATCH] + 2 * states.shape[1]].reshape((states.shape[1], 2))
    scalars = layout[L_SCALARS]
    capacity = times.shape[0]
    start, count = layout[L_START], layout[L_COUNT]
    period = model[_M_PERIOD]
    decay = model[_M_DECAY]
    phi01, phi11, g0, g1 = model[_M_PHI01], model[_M_PHI11], model[_M_G0], model[_M_G1]
    for i in range(states.shape[0]):
        if direct or count == 0:
            innovations[i] = _fuse(states[i], model, yx, yy)
            continue
        fusion_time = min(t_m - extra[i], t)
        j = count - 1
        while j > 0 and times[(start + j) % capacity] > fusion_time:
            j -= 1
        entry = (start + j) % capacity
        offset = min(max(fusion_time - times[entry], 0.0), period)
        fx, fy = forces[entry, 0], forces[entry, 1]
        a01, a11, a0, a1 = zoh_coefficients(decay, offset)
        _step(stored[entry, i], scratch, a01, a11, a0, a1, model, fx, fy, surface, table)
        innovations[i] = _fuse(scratch, model, yx, yy)
        a01, a11, a0, a1 = zoh_coefficients(decay, period - offset)
        _step(scratch, scratch, a01, a11, a0, a1, model, fx, fy, surface, table)
        for later in range(j + 1, count):
            e = (start + later) % capacity
            _copy_state(scratch, stored[e, i])
            _step(scratch, scratch, phi01, phi11, g0, g1, model, forces[e, 0], forces[e, 1], surface, table)
        _copy_state(scratch, states[i])
    last = buffer[scalars + _LAST_TIME]
    dt = default_frame if math.isnan(last) else max(t_m - last, 0.0)
    buffer[scalars + _LAST_TIME] = t_m
    forget = math.exp(-dt / buffer[scalars + _MEMORY])
    best = 0
    for i in range(scores.shape[0]):
        scores[i] = forget * scores[i] + (1.0 - forget) * innovations[i]
        if scores[i] < scores[best]:
            best = i
    layout[L_BEST] = best
    _publish(buffer, layout, states)
    return innovations[best]


def model_parameters(model, period: float, gain) -> np.ndarray:
    """The ``model`` vector of the kernels for an :class:`AxisModel`, a control period and a gain (n,)."""
    phi01, phi11, g0, g1 = zoh_coefficients(model.decay, float(period))
    values = np.zeros(MODEL_SIZE)
    values[[_M_PHI01, _M_PHI11, _M_G0, _M_G1]] = phi01, phi11, g0, g1
    values[_M_DECAY] = model.decay
    values[_M_PERIOD] = float(period)
    values[_M_BIAS] = 1.0 if model.bias else 0.0
    values[_M_INVERSE_INERTANCE] = 1.0 / model.inertance
    values[_M_GAIN : _M_GAIN + model.size] = gain
    return values


def surface_parameters(surface) -> tuple[np.ndarray, np.ndarray]:
    """(``surface`` vector, ``table`` (N, 2)) of the kernels for a :class:`SurfaceModel` or None.

    Arc rims use the closed form; other profiles (the offset of a parabolic rim, ...) a table of
    (z', z'') from the flat's edge to rho_max; flat profiles and None add nothing.
    """
    values = np.zeros(SURFACE_SIZE)
    table = np.zeros((2, 2))
    if surface is None or isinstance(surface.profile, FlatProfile):
        values[_S_KIND] = SURFACE_NONE
        return values, table
    profile = surface.profile
    values[_S_JOIN2] = surface.flat_radius**2
    values[_S_WEIGHT] = surface.mass * surface.gravity
    values[_S_INERTANCE] = surface.inertance
    if isinstance(profile, ArcRimProfile):
        values[_S_KIND] = SURFACE_ARC
        values[_S_FLAT] = profile.flat_radius
        values[_S_ARC] = profile.arc_radius
        return values, table
    values[_S_KIND] = SURFACE_TABLE
    rho = np.linspace(surface.flat_radius, profile.rho_max, TABLE_SAMPLES)
    table = np.ascontiguousarray(np.column_stack([profile.slope(rho), profile.second(rho)]), dtype=float)
    values[_S_RHO0] = rho[0]
    values[_S_STEP] = rho[1] - rho[0]
    return values, table
