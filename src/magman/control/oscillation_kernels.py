"""Compiled steps of the oscillation tasks: one call per control step, state kept in one arena.

:mod:`magman.control.oscillation` describes the control laws; this module holds the one
implementation of their per-step arithmetic, so that the Python classes and the compiled
:func:`natural_step` run the same code. The step is dozens of float operations, a PID, the
learner's ring and tables: compiled it is one call of a few microseconds, most of it the call's
own argument handling, which numba pays per array argument. So everything a task's step reads or
writes lives in one float arena, and a kernel takes the arena and its layout's table
(:class:`~magman.packing.PackedLayout`) and finds each field by its number.

The layouts nest: an axis task's begins with the fields of its learner (:func:`learner_layout`,
:func:`axis_layout`), and the natural oscillation's appends its pump to the axis task's
(:func:`natural_layout`). A layout that extends another keeps the other's fields in the same rows
of its table, so a kernel written for the shorter layout reads the longer arena unchanged:
:func:`learner_step` serves a :class:`~magman.control.oscillation.CrossForceLearner` on its own
arena and inside a task, :func:`cross_force` both oscillation tasks.

Fields (float64):

* ``learner`` (:data:`LEARNER`): the learner's grid, gains, Q filter and the ring's write slot;
  ``tables`` (2, nodes): the feed-forward per direction of travel; ``limits`` (nodes,); ``ring``
  (size, :data:`RING_SAMPLE`): the recorded samples; ``leads`` (L, :data:`LEAD`);
* ``axis`` (:data:`AXIS`): the axis and what the cross force and the output read;
  ``pid_parameters`` and ``pid_state``: the cross PID's (:mod:`magman.control.pid`), which keeps
  them there (:meth:`~magman.control.pid.PID.place_scalar`); ``surface`` and ``slopes``: the
  centre surface (:func:`magman.estimation.kernels.surface_parameters`); ``reach``
  (:data:`REACH`) and ``ratios``: where the coils can pull across the axis;
* ``pump`` (:data:`PUMP`) and ``pump_state`` (:data:`PUMP_STATE`): the natural oscillation's
  energy pump and its timing of the crossings of the flat.
"""

from __future__ import annotations

import math

import numba

from magman.control.pid import PID_PARAMETERS, PID_STATE, pid_step
from magman.estimation.kernels import SURFACE, SURFACE_NONE, meridian_slopes
from magman.packing import PackedLayout, concatenate_layouts, field1, field2

#: The learner's scalars: its grid (nodes from -span every bin width), the control period, the PD
#: gains of the force it learns, the Q filter's smoothing and leak, and the ring's write slot (the
#: only state in it).
LEARNER = PackedLayout("cross-force learner parameters", span=(), bin=(), period=(), kp=(), kd=(), smoothing=(),
                       leak=(), slot=())
#: One sample in the learner's ring: direction of travel (0 +, 1 -), node, fraction between the
#: node and the next, weight (the fraction of a bin crossed in that step).
RING_SAMPLE = PackedLayout("learner ring sample", direction=(), node=(), fraction=(), weight=())
#: One lead of the learner: its delay in control steps and its gain.
LEAD = PackedLayout("learner lead", steps=(), gain=())
#: The coils' reach along the axis: the outermost coil along +e and -e, and the start and step of
#: the grid of inward ratios r(s) (field ``ratios``).
REACH = PackedLayout("coil reach", plus=(), minus=(), start=(), step=())
#: What both tasks' cross-axis and output kernels read: the axis (cos, sin), the ball's weight
#: m g, the limit of |F| (inf: none) and two flags (1 or 0): requests shaped to what the coils can
#: give, a learner in use.
AXIS = PackedLayout("axis task parameters", cos=(), sin=(), weight=(), force_limit=(), reachable=(), learning=())
#: The natural oscillation's energy pump (see :class:`~magman.control.oscillation.NaturalOscillation`).
PUMP = PackedLayout(
    "natural oscillation parameters", flat_radius=(), inertance=(), flat_height=(), thesis_mode=(), thesis_force=(),
    max_speed=(), start_speed=(), energy_gain=(), integral_gain=(), max_force=(), period=(), speed=(), pass_gain=(),
    pass_radius=(),
)
#: The pump's state: F_0, the factor c on the speed, and the crossing being timed (open flag,
#: start time and place) with the count of the full crossings timed.
PUMP_STATE = PackedLayout("natural oscillation state", feedforward=(), speed_correction=(), pass_open=(), pass_t0=(),
                          pass_s0=(), pass_count=())

_L_SPAN, _L_BIN, _L_PERIOD, _L_KP = map(LEARNER.offset, ("span", "bin", "period", "kp"))
_L_KD, _L_SMOOTHING, _L_LEAK, _L_SLOT = map(LEARNER.offset, ("kd", "smoothing", "leak", "slot"))
_R_DIRECTION, _R_NODE, _R_FRACTION, _R_WEIGHT = map(RING_SAMPLE.offset, ("direction", "node", "fraction", "weight"))
_LEAD_STEPS, _LEAD_GAIN = LEAD.offset("steps"), LEAD.offset("gain")
_REACH_PLUS, _REACH_MINUS, _REACH_START, _REACH_STEP = map(REACH.offset, ("plus", "minus", "start", "step"))
_A_COS, _A_SIN, _A_WEIGHT = map(AXIS.offset, ("cos", "sin", "weight"))
_A_FORCE_LIMIT, _A_REACHABLE, _A_LEARNING = map(AXIS.offset, ("force_limit", "reachable", "learning"))
_P_FLAT_RADIUS, _P_INERTANCE, _P_FLAT_HEIGHT = map(PUMP.offset, ("flat_radius", "inertance", "flat_height"))
_P_THESIS_MODE, _P_THESIS_FORCE, _P_MAX_SPEED = map(PUMP.offset, ("thesis_mode", "thesis_force", "max_speed"))
_P_START_SPEED, _P_ENERGY_GAIN, _P_INTEGRAL_GAIN = map(PUMP.offset, ("start_speed", "energy_gain", "integral_gain"))
_P_MAX_FORCE, _P_PERIOD, _P_SPEED = map(PUMP.offset, ("max_force", "period", "speed"))
_P_PASS_GAIN, _P_PASS_RADIUS = PUMP.offset("pass_gain"), PUMP.offset("pass_radius")
_X_FEEDFORWARD, _X_SPEED_CORRECTION = PUMP_STATE.offset("feedforward"), PUMP_STATE.offset("speed_correction")
_X_PASS_OPEN, _X_PASS_T0, _X_PASS_S0 = map(PUMP_STATE.offset, ("pass_open", "pass_t0", "pass_s0"))
_X_PASS_COUNT = PUMP_STATE.offset("pass_count")
_SURFACE_KIND = SURFACE.offset("kind")


def learner_layout(nodes: int, ring_size: int, lead_count: int) -> PackedLayout:
    """The arena of a :class:`~magman.control.oscillation.CrossForceLearner`.

    Fields: its parameters, the tables, the limits, the ring and the leads (see the module doc).
    """
    return PackedLayout("cross-force learner", learner=LEARNER.size, tables=(2, nodes), limits=nodes,
                        ring=(ring_size, RING_SAMPLE.size), leads=(lead_count, LEAD.size))


def axis_layout(learner: PackedLayout, slope_rows: int, ratio_count: int) -> PackedLayout:
    """The arena of an axis task: its learner's fields first, then the axis, cross PID, surface and coil reach."""
    return concatenate_layouts("axis task", learner, PackedLayout(
        "axis task fields", axis=AXIS.size, pid_parameters=PID_PARAMETERS.size, pid_state=PID_STATE.size,
        surface=SURFACE.size, slopes=(slope_rows, 2), reach=REACH.size, ratios=ratio_count,
    ))


def natural_layout(axis: PackedLayout) -> PackedLayout:
    """The arena of a natural oscillation: an axis task's fields, then the pump's parameters and state."""
    return concatenate_layouts("natural oscillation", axis,
                               PackedLayout("pump fields", pump=PUMP.size, pump_state=PUMP_STATE.size))


# Field numbers (rows of a layout's table), the same in every arena whatever its sizes; a longer
# layout keeps the rows of the one it extends.
_NATURAL = natural_layout(axis_layout(learner_layout(2, 1, 1), 2, 2))
_F_LEARNER, _F_TABLES, _F_LIMITS, _F_RING, _F_LEADS = map(_NATURAL.index, ("learner", "tables", "limits", "ring",
                                                                           "leads"))
_F_AXIS, _F_PID_PARAMETERS, _F_PID_STATE = map(_NATURAL.index, ("axis", "pid_parameters", "pid_state"))
_F_SURFACE, _F_SLOPES, _F_REACH, _F_RATIOS = map(_NATURAL.index, ("surface", "slopes", "reach", "ratios"))
_F_PUMP, _F_PUMP_STATE = _NATURAL.index("pump"), _NATURAL.index("pump_state")


@numba.njit(cache=True)
def locate(learner, nodes, s):
    """(node j, fraction f) of s on the grid of the learner's parameters ``learner``, clamped to its ends."""
    u = (s + learner[_L_SPAN]) / learner[_L_BIN]
    if u <= 0.0:
        return 0, 0.0
    last = nodes - 2
    j = int(u)
    if j > last:
        return last, 1.0
    return j, u - j


@numba.njit(cache=True)
def learner_feedforward(arena, table, s, v_s):
    """u(s, direction of v_s) (N), without learning (``arena`` begins with a :func:`learner_layout`)."""
    learner, tables = field1(arena, table, _F_LEARNER), field2(arena, table, _F_TABLES)
    j, f = locate(learner, tables.shape[1], s)
    d = 0 if v_s >= 0.0 else 1
    return (1.0 - f) * tables[d, j] + f * tables[d, j + 1]


@numba.njit(cache=True)
def learner_step(arena, table, s, v_s, error, error_rate):
    """Learn from the current error (m) and its rate (m/s), record this sample; the feed-forward here (N)."""
    parameters, tables = field1(arena, table, _F_LEARNER), field2(arena, table, _F_TABLES)
    limits, ring, leads = field1(arena, table, _F_LIMITS), field2(arena, table, _F_RING), field2(arena, table, _F_LEADS)
    nodes = tables.shape[1]
    size = ring.shape[0]
    slot = int(parameters[_L_SLOT])
    force = parameters[_L_KP] * error + parameters[_L_KD] * error_rate
    for i in range(leads.shape[0]):
        steps = int(leads[i, _LEAD_STEPS])
        past = slot - steps if slot >= steps else slot - steps + size  # the sample `steps` ago
        weight = ring[past, _R_WEIGHT]
        if weight > 0.0:
            correction = leads[i, _LEAD_GAIN] * weight * force
            d = int(ring[past, _R_DIRECTION])
            j, f = int(ring[past, _R_NODE]), ring[past, _R_FRACTION]
            tables[d, j] = min(max(tables[d, j] + (1.0 - f) * correction, -limits[j]), limits[j])
            tables[d, j + 1] = min(max(tables[d, j + 1] + f * correction, -limits[j + 1]), limits[j + 1])
    j, f = locate(parameters, nodes, s)
    d = 0 if v_s >= 0.0 else 1
    weight = min(abs(v_s) * parameters[_L_PERIOD] / parameters[_L_BIN], 1.0)
    ring[slot, _R_DIRECTION], ring[slot, _R_NODE], ring[slot, _R_FRACTION] = d, j, f
    ring[slot, _R_WEIGHT] = weight
    parameters[_L_SLOT] = slot + 1 if slot + 1 < size else 0
    # Q filter at the node passed now (once per pass in total): diffusion towards the neighbours'
    # mean and a small leak, so the harmonics the learning cannot follow (above ~4 Hz the pass
    # factor exceeds 1) decay instead of growing over minutes.
    n = j + 1 if f > 0.5 else j
    if 0 < n < nodes - 1 and weight > 0.0:
        value = tables[d, n]
        value += parameters[_L_SMOOTHING] * weight * (0.5 * (tables[d, n - 1] + tables[d, n + 1]) - value)
        tables[d, n] = value * (1.0 - parameters[_L_LEAK] * weight)
    return (1.0 - f) * tables[d, j] + f * tables[d, j + 1]


@numba.njit(cache=True)
def inward_ratio(arena, table, s):
    """r(s): the least inward pull (N) per newton of cross force at s along the axis (0 inside the array)."""
    reach, ratios = field1(arena, table, _F_REACH), field1(arena, table, _F_RATIOS)
    u = (s - reach[_REACH_START]) / reach[_REACH_STEP]
    j = min(max(int(u), 0), ratios.shape[0] - 2)
    f = min(max(u - j, 0.0), 1.0)
    return (1.0 - f) * ratios[j] + f * ratios[j + 1]


@numba.njit(cache=True)
def reachable_along(arena, table, s, along, across):
    """The along-axis request made compatible with what the coils can give at s."""
    reach = field1(arena, table, _F_REACH)
    if s > reach[_REACH_PLUS]:
        return min(along, -inward_ratio(arena, table, s) * abs(across))
    if s < reach[_REACH_MINUS]:
        return max(along, inward_ratio(arena, table, s) * abs(across))
    return along


@numba.njit(cache=True)
def axis_output(arena, table, s, along, across):
    """F = along e + across n (N), the request shaped to the coils if the task asks so, |F| <= the force limit."""
    axis = field1(arena, table, _F_AXIS)
    if axis[_A_REACHABLE] != 0.0:
        along = reachable_along(arena, table, s, along, across)
    cos_angle, sin_angle = axis[_A_COS], axis[_A_SIN]
    fx = along * cos_angle - across * sin_angle
    fy = along * sin_angle + across * cos_angle
    norm = math.sqrt(fx * fx + fy * fy)
    scale = min(1.0, axis[_A_FORCE_LIMIT] / max(norm, 1e-300))
    return fx * scale, fy * scale


@numba.njit(cache=True)
def cross_force(arena, table, s, c, v_s, v_c, rho, slope):
    """Cross PID + the cross part of the gravity feed-forward m g z'(rho) c / rho + the learned force."""
    axis = field1(arena, table, _F_AXIS)
    force = pid_step(field1(arena, table, _F_PID_PARAMETERS), field1(arena, table, _F_PID_STATE), -c, -v_c, True)
    if rho > 1e-12 and slope != 0.0:
        force += axis[_A_WEIGHT] * slope * c / rho
    if axis[_A_LEARNING] != 0.0:
        force += learner_step(arena, table, s, v_s, -c, -v_c)
    return force


@numba.njit(cache=True)
def ball_energy(inertance, weight, x, y, vx, vy, z, slope):
    """E = M |rdot|^2 / 2 + m g z (J) at (x, y), rdot the 3-D velocity (zdot = z'(rho) v . e_rho)."""
    vertical = 0.0
    if slope != 0.0:
        rho = math.hypot(x, y)
        vertical = slope * (vx * x + vy * y) / rho if rho > 1e-12 else 0.0
    return 0.5 * inertance * (vx * vx + vy * vy + vertical * vertical) + weight * z


@numba.njit(cache=True)
def _time_pass(pump, state, t, s, v_s):
    """Time the crossings of |s| < pass_radius; the mean speed of a full crossing (m/s), or -1."""
    inside = abs(s) < pump[_P_PASS_RADIUS]
    if inside and state[_X_PASS_OPEN] == 0.0 and abs(v_s) >= pump[_P_START_SPEED]:
        state[_X_PASS_OPEN], state[_X_PASS_T0], state[_X_PASS_S0] = 1.0, t, s
    elif not inside and state[_X_PASS_OPEN] != 0.0:
        t0, s0 = state[_X_PASS_T0], state[_X_PASS_S0]
        state[_X_PASS_OPEN] = 0.0
        if (s - s0) * v_s > 0 and abs(s - s0) > pump[_P_PASS_RADIUS] and t > t0:  # a full crossing
            measured = abs(s - s0) / (t - t0)
            state[_X_PASS_COUNT] += 1.0
            if pump[_P_PASS_GAIN] > 0 and state[_X_PASS_COUNT] > 1.0:  # the first pass starts from rest
                factor = 1.0 + pump[_P_PASS_GAIN] * (pump[_P_SPEED] / measured - 1.0)
                state[_X_SPEED_CORRECTION] = min(max(state[_X_SPEED_CORRECTION] * factor, 0.8), 1.25)
            return measured
    return -1.0


@numba.njit(cache=True)
def natural_step(arena, table, t, x, y, vx, vy):
    """One step of :class:`~magman.control.oscillation.NaturalOscillation`: (F_x, F_y, timed pass speed or -1).

    ``arena`` is laid out by a :func:`natural_layout`, ``table`` is that layout's table.
    """
    axis, pump = field1(arena, table, _F_AXIS), field1(arena, table, _F_PUMP)
    state = field1(arena, table, _F_PUMP_STATE)
    cos_angle, sin_angle = axis[_A_COS], axis[_A_SIN]
    s, c = x * cos_angle + y * sin_angle, -x * sin_angle + y * cos_angle
    v_s, v_c = vx * cos_angle + vy * sin_angle, -vx * sin_angle + vy * cos_angle
    rho = math.hypot(x, y)
    on_flat = rho <= pump[_P_FLAT_RADIUS]
    slope = 0.0
    surface = field1(arena, table, _F_SURFACE)
    if not on_flat and surface[_SURFACE_KIND] != SURFACE_NONE:
        slope = meridian_slopes(surface, field2(arena, table, _F_SLOPES), rho)[0]
    speed = math.hypot(vx, vy)
    measured = _time_pass(pump, state, t, s, v_s)
    max_force, start_speed = pump[_P_MAX_FORCE], pump[_P_START_SPEED]
    if pump[_P_THESIS_MODE] != 0.0:
        direction = (v_s > 0) - (v_s < 0)
        along = direction * pump[_P_THESIS_FORCE] if speed < pump[_P_MAX_SPEED] else 0.0
    elif not on_flat:
        along = 0.0
    else:
        corrected = state[_X_SPEED_CORRECTION] * pump[_P_SPEED]
        target = 0.5 * pump[_P_INERTANCE] * corrected * corrected
        energy = ball_energy(pump[_P_INERTANCE], axis[_A_WEIGHT], x, y, vx, vy, pump[_P_FLAT_HEIGHT], 0.0)
        error = (target - energy) / target
        if abs(v_s) >= start_speed:
            feedforward = state[_X_FEEDFORWARD] + pump[_P_INTEGRAL_GAIN] * error * pump[_P_PERIOD]
            state[_X_FEEDFORWARD] = min(max(feedforward, 0.0), max_force)
        magnitude = min(max(state[_X_FEEDFORWARD] + pump[_P_ENERGY_GAIN] * error, -max_force), max_force)
        if speed >= pump[_P_MAX_SPEED]:
            magnitude = min(magnitude, 0.0)
        if abs(v_s) >= start_speed:
            direction = 1.0 if v_s > 0 else -1.0
        else:  # from rest on the flat: towards the centre
            direction = -1.0 if s > 0 else 1.0
        along = direction * magnitude
    across = cross_force(arena, table, s, c, v_s, v_c, rho, slope)
    fx, fy = axis_output(arena, table, s, along, across)
    return fx, fy, measured
