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
start of the step), ``forces`` (H, 2) (the force held over it). All of a bank's arrays are fields
of one float arena laid out by :func:`bank_layout` (a :class:`~magman.packing.PackedLayout`), and a
kernel finds them through the layout's table: numba unboxes every array argument of every call
(a fraction of a microsecond each, more than the model steps of a frame), so a call passes the
arena, the table and its inputs.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from magman.geometry.profiles import ArcRimProfile, FlatProfile
from magman.packing import PackedLayout, field1, field2, field3, field4

#: Kinds of centre surface: flat (no rim term), arc rim (closed form), any other rim (a table).
SURFACE_NONE, SURFACE_ARC, SURFACE_TABLE = 0.0, 1.0, 2.0
#: The ``surface`` vector: the kind, the flat's radius squared (no rim term inside it), the arc's
#: flat radius and radius, the ball's weight m g and inertance M, and the start and step of the
#: (z', z'') table of a rim without a closed form.
SURFACE = PackedLayout("surface parameters", kind=(), join2=(), flat=(), arc=(), weight=(), inertance=(), rho0=(),
                       step=())
_S_KIND, _S_JOIN2, _S_FLAT, _S_ARC = map(SURFACE.offset, ("kind", "join2", "flat", "arc"))
_S_WEIGHT, _S_INERTANCE, _S_RHO0, _S_STEP = map(SURFACE.offset, ("weight", "inertance", "rho0", "step"))
TABLE_SAMPLES = 4097
"""Samples of (z', z'') over the rim for profiles without a closed form (cubic Hermite in z')."""

#: The ``model`` vector: the zero-order hold over one control period, the drag rate a = b / M, the
#: period, whether a bias state follows position and velocity, 1 / M, and the fusion gain per state.
MODEL = PackedLayout("estimator model", phi01=(), phi11=(), g0=(), g1=(), decay=(), period=(), bias=(),
                     inverse_inertance=(), gain=3)
_M_PHI01, _M_PHI11, _M_G0, _M_G1 = map(MODEL.offset, ("phi01", "phi11", "g0", "g1"))
_M_DECAY, _M_PERIOD, _M_BIAS = map(MODEL.offset, ("decay", "period", "bias"))
_M_INVERSE_INERTANCE, _M_GAIN = MODEL.offset("inverse_inertance"), MODEL.offset("gain")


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
def _step(src, dst, zoh, fx, fy, model, surface, table):
    """One model step of one (n, 2) state from ``src`` into ``dst`` (they may be the same array).

    ``zoh`` = (phi01, phi11, g0, g1) over the step (:func:`zoh_coefficients`), (fx, fy) the force held.
    """
    phi01, phi11, g0, g1 = zoh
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


#: A bank's scalars: the history ring's start and length and the winning member (small integers,
#: held as floats so that the whole bank is one float arena), the time of the last fused frame
#: (NaN: none yet) and the scores' memory (s).
BANK_SCALARS = PackedLayout("delay bank scalars", start=(), count=(), best=(), last_time=(), memory=())
_START, _COUNT, _BEST = map(BANK_SCALARS.offset, ("start", "count", "best"))
_LAST_TIME, _MEMORY = BANK_SCALARS.offset("last_time"), BANK_SCALARS.offset("memory")


def bank_layout(members: int, size: int, history: int, table_rows: int) -> PackedLayout:
    """The arena of a bank of ``members`` states of ``size`` rows, ``history`` stored steps and a surface table.

    Fields: the ``model`` and ``surface`` vectors and the surface's (z', z'') table ``slopes``
    (rows, 2; :func:`surface_parameters`); the members' ``states`` (K, n, 2); the history:
    ``stored`` (H, K, n, 2), ``times`` (H,), ``forces`` (H, 2); per member its last
    ``innovations``, ``scores`` and ``extra`` delay; a ``scratch`` state; the winner's position
    and velocity ``output`` (2, 2); the ``scalars`` (:data:`BANK_SCALARS`).
    """
    return PackedLayout(
        "delay bank", model=MODEL.size, surface=SURFACE.size, slopes=(table_rows, 2), states=(members, size, 2),
        stored=(history, members, size, 2), times=history, forces=(history, 2), innovations=members,
        scratch=(size, 2), scores=members, output=(2, 2), extra=members, scalars=BANK_SCALARS.size,
    )


# Field numbers (rows of a bank layout's table): the same in every bank, whatever its sizes.
_BANK = bank_layout(1, 2, 1, 2)
_F_MODEL, _F_SURFACE, _F_SLOPES, _F_STATES = map(_BANK.index, ("model", "surface", "slopes", "states"))
_F_STORED, _F_TIMES, _F_FORCES = map(_BANK.index, ("stored", "times", "forces"))
_F_INNOVATIONS, _F_SCRATCH, _F_SCORES = map(_BANK.index, ("innovations", "scratch", "scores"))
_F_OUTPUT, _F_EXTRA, _F_SCALARS = map(_BANK.index, ("output", "extra", "scalars"))


@numba.njit(cache=True, inline="always")
def _views(arena, table):
    """The fields every bank step works on: model, surface, slopes, states, stored, times, forces, scalars."""
    return (field1(arena, table, _F_MODEL), field1(arena, table, _F_SURFACE), field2(arena, table, _F_SLOPES),
            field3(arena, table, _F_STATES), field4(arena, table, _F_STORED), field1(arena, table, _F_TIMES),
            field2(arena, table, _F_FORCES), field1(arena, table, _F_SCALARS))


@numba.njit(cache=True, inline="always")
def _publish(arena, table, states, best):
    """Position and velocity of the winning member into the output block (rows p, v)."""
    output = field2(arena, table, _F_OUTPUT)
    output[0, 0] = states[best, 0, 0]
    output[0, 1] = states[best, 0, 1]
    output[1, 0] = states[best, 1, 0]
    output[1, 1] = states[best, 1, 1]


@numba.njit(cache=True)
def bank_predict(arena, table, t, force):
    """Store (t, states, F) as the newest history entry and advance every member one period.

    ``arena`` and ``table`` are a bank's arena and its layout's table (:func:`bank_layout`);
    ``force`` (2,) N is held over the step, NaN/inf components (a failed allocation) count as 0.
    """
    model, surface, slopes, states, stored, times, forces, scalars = _views(arena, table)
    fx = force[0] if math.isfinite(force[0]) else 0.0
    fy = force[1] if math.isfinite(force[1]) else 0.0
    capacity = times.shape[0]
    start, count = int(scalars[_START]), int(scalars[_COUNT])
    if count == capacity:  # drop the oldest entry
        start = (start + 1) % capacity
        count -= 1
    e = (start + count) % capacity
    times[e] = t
    forces[e, 0] = fx
    forces[e, 1] = fy
    zoh = (model[_M_PHI01], model[_M_PHI11], model[_M_G0], model[_M_G1])
    for i in range(states.shape[0]):
        _copy_state(states[i], stored[e, i])
        _step(states[i], states[i], zoh, fx, fy, model, surface, slopes)
    scalars[_START] = start
    scalars[_COUNT] = count + 1
    _publish(arena, table, states, int(scalars[_BEST]))


@numba.njit(cache=True)
def bank_correct(arena, table, t, measured, t_m, direct, default_frame):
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
    model, surface, slopes, states, stored, times, forces, scalars = _views(arena, table)
    innovations = field1(arena, table, _F_INNOVATIONS)
    scores = field1(arena, table, _F_SCORES)
    extra = field1(arena, table, _F_EXTRA)
    scratch = field2(arena, table, _F_SCRATCH)
    capacity = times.shape[0]
    start, count = int(scalars[_START]), int(scalars[_COUNT])
    period = model[_M_PERIOD]
    decay = model[_M_DECAY]
    zoh = (model[_M_PHI01], model[_M_PHI11], model[_M_G0], model[_M_G1])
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
        _step(stored[entry, i], scratch, zoh_coefficients(decay, offset), fx, fy, model, surface, slopes)
        innovations[i] = _fuse(scratch, model, yx, yy)
        _step(scratch, scratch, zoh_coefficients(decay, period - offset), fx, fy, model, surface, slopes)
        for later in range(j + 1, count):
            e = (start + later) % capacity
            _copy_state(scratch, stored[e, i])
            _step(scratch, scratch, zoh, forces[e, 0], forces[e, 1], model, surface, slopes)
        _copy_state(scratch, states[i])
    last = scalars[_LAST_TIME]
    dt = default_frame if math.isnan(last) else max(t_m - last, 0.0)
    scalars[_LAST_TIME] = t_m
    forget = math.exp(-dt / scalars[_MEMORY])
    best = 0
    for i in range(scores.shape[0]):
        scores[i] = forget * scores[i] + (1.0 - forget) * innovations[i]
        if scores[i] < scores[best]:
            best = i
    scalars[_BEST] = best
    _publish(arena, table, states, best)
    return innovations[best]


def model_parameters(model, period: float, gain) -> np.ndarray:
    """The ``model`` vector (:data:`MODEL`) for an :class:`AxisModel`, a control period and a gain (n,)."""
    phi01, phi11, g0, g1 = zoh_coefficients(model.decay, float(period))
    gains = np.zeros(MODEL.shape("gain"))
    gains[: model.size] = gain
    values, _ = MODEL.pack({
        "phi01": phi01, "phi11": phi11, "g0": g0, "g1": g1, "decay": model.decay, "period": float(period),
        "bias": 1.0 if model.bias else 0.0, "inverse_inertance": 1.0 / model.inertance, "gain": gains,
    })
    return values


def surface_parameters(surface) -> tuple[np.ndarray, np.ndarray]:
    """(``surface`` vector (:data:`SURFACE`), ``table`` (N, 2)) of the kernels for a :class:`SurfaceModel` or None.

    Arc rims use the closed form; other profiles (the offset of a parabolic rim, ...) a table of
    (z', z'') from the flat's edge to rho_max; flat profiles and None add nothing.
    """
    values = np.zeros(SURFACE.size)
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
