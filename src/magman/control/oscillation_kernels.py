"""Compiled steps of the oscillation tasks: one call per control step, state kept in arrays.

:mod:`magman.control.oscillation` describes the control laws; this module holds the one
implementation of their per-step arithmetic, so that the Python classes and the compiled
:func:`natural_step` run the same code. In plain Python the natural-oscillation step was about
26 us (dozens of float operations, a PID, the learner's ring and tables); compiled, the whole
step is one call of a few microseconds, most of it the call's own argument handling.

Array layouts (float64 unless noted):

* learner ``parameters`` (LEARNER_SIZE,): span, bin width, control period, K_P, K_D, smoothing,
  leak, and the ring's write slot (the only state in it);
* ``tables`` (2, nodes): the feed-forward per direction of travel; ``limits`` (nodes,);
* ``ring`` (size, 4): per recorded sample its direction, node, interpolation fraction and weight;
* ``leads`` (L, 2): per lead its delay in control steps and its gain;
* ``reach`` (REACH_SIZE,): the outermost coil along +e and -e, the start and step of the grid
  of inward ratios ``ratios``;
* task ``parameters`` (TASK_SIZE,) and ``state`` (STATE_SIZE,) of :func:`natural_step`.
"""

from __future__ import annotations

import math

import numba

from magman.control.pid import pid_step
from magman.estimation.kernels import SURFACE_NONE, meridian_slopes

_L_SPAN, _L_BIN, _L_PERIOD, _L_KP, _L_KD, _L_SMOOTHING, _L_LEAK, _L_SLOT = range(8)
LEARNER_SIZE = 8
_R_DIRECTION, _R_NODE, _R_FRACTION, _R_WEIGHT = range(4)
RING_COLUMNS = 4
_REACH_PLUS, _REACH_MINUS, _REACH_START, _REACH_STEP = range(4)
REACH_SIZE = 4

(_T_COS, _T_SIN, _T_FLAT_RADIUS, _T_INERTANCE, _T_WEIGHT, _T_FLAT_HEIGHT, _T_THESIS_MODE, _T_THESIS_FORCE,
 _T_MAX_SPEED, _T_START_SPEED, _T_ENERGY_GAIN, _T_INTEGRAL_GAIN, _T_MAX_FORCE, _T_PERIOD, _T_SPEED, _T_PASS_GAIN,
 _T_PASS_RADIUS, _T_FORCE_LIMIT, _T_REACHABLE, _T_LEARNING) = range(20)
TASK_SIZE = 20
_X_FEEDFORWARD, _X_SPEED_CORRECTION, _X_PASS_OPEN, _X_PASS_T0, _X_PASS_S0, _X_PASS_COUNT = range(6)
STATE_SIZE = 6


@numba.njit(cache=True)
def locate(parameters, nodes, s):
    """(node j, fraction f) of s on the learner's grid, clamped to its ends."""
    u = (s + parameters[_L_SPAN]) / parameters[_L_BIN]
    if u <= 0.0:
        return 0, 0.0
    last = nodes - 2
    j = int(u)
    if j > last:
        return last, 1.0
    return j, u - j


@numba.njit(cache=True)
def learner_feedforward(parameters, tables, s, v_s):
    """u(s, direction of v_s) (N), without learning."""
    j, f = locate(parameters, tables.shape[1], s)
    d = 0 if v_s >= 0.0 else 1
    return (1.0 - f) * tables[d, j] + f * tables[d, j + 1]


@numba.njit(cache=True)
def learner_step(parameters, tables, limits, ring, leads, s, v_s, error, error_rate):
    """Learn from the current error (m) and its rate (m/s), record this sample; the feed-forward here (N)."""
    nodes = tables.shape[1]
    size = ring.shape[0]
    slot = int(parameters[_L_SLOT])
    force = parameters[_L_KP] * error + parameters[_L_KD] * error_rate
    for i in range(leads.shape[0]):
        steps = int(leads[i, 0])
        past = slot - steps if slot >= steps else slot - steps + size  # the sample `steps` ago
        weight = ring[past, _R_WEIGHT]
        if weight > 0.0:
            correction = leads[i, 1] * weight * force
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
def inward_ratio(reach, ratios, s):
    """r(s): the least inward pull (N) per newton of cross force at s along the axis (0 inside the array)."""
    u = (s - reach[_REACH_START]) / reach[_REACH_STEP]
    j = min(max(int(u), 0), ratios.shape[0] - 2)
    f = min(max(u - j, 0.0), 1.0)
    return (1.0 - f) * ratios[j] + f * ratios[j + 1]


@numba.njit(cache=True)
def reachable_along(reach, ratios, s, along, across):
    """The along-axis request made compatible with what the coils can give at s."""
    if s > reach[_REACH_PLUS]:
        return min(along, -inward_ratio(reach, ratios, s) * abs(across))
    if s < reach[_REACH_MINUS]:
        return max(along, inward_ratio(reach, ratios, s) * abs(across))
    return along


@numba.njit(cache=True)
def axis_output(cos_angle, sin_angle, force_limit, reachable, reach, ratios, s, along, across):
    """F = along e + across n (N), the request shaped to the coils if ``reachable``, |F| <= force_limit."""
    if reachable:
        along = reachable_along(reach, ratios, s, along, across)
    fx = along * cos_angle - across * sin_angle
    fy = along * sin_angle + across * cos_angle
    norm = math.sqrt(fx * fx + fy * fy)
    scale = min(1.0, force_limit / max(norm, 1e-300))
    return fx * scale, fy * scale


@numba.njit(cache=True)
def cross_force(pid_parameters, pid_state, weight, learning, learner, tables, limits, ring, leads,
                s, c, v_s, v_c, rho, slope):
    """Cross PID + the cross part of the gravity feed-forward m g z'(rho) c / rho + the learned force."""
    force = pid_step(pid_parameters, pid_state, -c, -v_c, True)
    if rho > 1e-12 and slope != 0.0:
        force += weight * slope * c / rho
    if learning:
        force += learner_step(learner, tables, limits, ring, leads, s, v_s, -c, -v_c)
    return force


@numba.njit(cache=True)
def ball_energy(inertance, weight, x, y, vx, vy, rho, z, slope):
    """E = M |rdot|^2 / 2 + m g z (J), rdot the 3-D velocity (zdot = z'(rho) v . e_rho)."""
    vertical = slope * (vx * x + vy * y) / rho if rho > 1e-12 else 0.0
    return 0.5 * inertance * (vx * vx + vy * vy + vertical * vertical) + weight * z


@numba.njit(cache=True)
def _time_pass(task, state, t, s, v_s):
    """Time the crossings of |s| < pass_radius; the mean speed of a full crossing (m/s), or -1."""
    inside = abs(s) < task[_T_PASS_RADIUS]
    if inside and state[_X_PASS_OPEN] == 0.0 and abs(v_s) >= task[_T_START_SPEED]:
        state[_X_PASS_OPEN], state[_X_PASS_T0], state[_X_PASS_S0] = 1.0, t, s
    elif not inside and state[_X_PASS_OPEN] != 0.0:
        t0, s0 = state[_X_PASS_T0], state[_X_PASS_S0]
        state[_X_PASS_OPEN] = 0.0
        if (s - s0) * v_s > 0 and abs(s - s0) > task[_T_PASS_RADIUS] and t > t0:  # a full crossing
            measured = abs(s - s0) / (t - t0)
            state[_X_PASS_COUNT] += 1.0
            if task[_T_PASS_GAIN] > 0 and state[_X_PASS_COUNT] > 1.0:  # the first pass starts from rest
                factor = 1.0 + task[_T_PASS_GAIN] * (task[_T_SPEED] / measured - 1.0)
                state[_X_SPEED_CORRECTION] = min(max(state[_X_SPEED_CORRECTION] * factor, 0.8), 1.25)
            return measured
    return -1.0


@numba.njit(cache=True)
def natural_step(task, state, surface, surface_table, pid_parameters, pid_state, learner, tables, limits, ring,
                 leads, reach, ratios, t, x, y, vx, vy):
    """One step of :class:`~magman.control.oscillation.NaturalOscillation`: (F_x, F_y, timed pass speed or -1)."""
    cos_angle, sin_angle = task[_T_COS], task[_T_SIN]
    s, c = x * cos_angle + y * sin_angle, -x * sin_angle + y * cos_angle
    v_s, v_c = vx * cos_angle + vy * sin_angle, -vx * sin_angle + vy * cos_angle
    rho = math.hypot(x, y)
    on_flat = rho <= task[_T_FLAT_RADIUS]
    slope = 0.0
    if not on_flat and surface[0] != SURFACE_NONE:
        slope = meridian_slopes(surface, surface_table, rho)[0]
    speed = math.hypot(vx, vy)
    measured = _time_pass(task, state, t, s, v_s)
    max_force, start_speed = task[_T_MAX_FORCE], task[_T_START_SPEED]
    if task[_T_THESIS_MODE] != 0.0:
        direction = (v_s > 0) - (v_s < 0)
        along = direction * task[_T_THESIS_FORCE] if speed < task[_T_MAX_SPEED] else 0.0
    elif not on_flat:
        along = 0.0
    else:
        corrected = state[_X_SPEED_CORRECTION] * task[_T_SPEED]
        target = 0.5 * task[_T_INERTANCE] * corrected * corrected
        energy = ball_energy(task[_T_INERTANCE], task[_T_WEIGHT], x, y, vx, vy, rho, task[_T_FLAT_HEIGHT], 0.0)
        error = (target - energy) / target
        if abs(v_s) >= start_speed:
            feedforward = state[_X_FEEDFORWARD] + task[_T_INTEGRAL_GAIN] * error * task[_T_PERIOD]
            state[_X_FEEDFORWARD] = min(max(feedforward, 0.0), max_force)
        magnitude = min(max(state[_X_FEEDFORWARD] + task[_T_ENERGY_GAIN] * error, -max_force), max_force)
        if speed >= task[_T_MAX_SPEED]:
            magnitude = min(magnitude, 0.0)
        if abs(v_s) >= start_speed:
            direction = 1.0 if v_s > 0 else -1.0
        else:  # from rest on the flat: towards the centre
            direction = -1.0 if s > 0 else 1.0
        along = direction * magnitude
    across = cross_force(pid_parameters, pid_state, task[_T_WEIGHT], task[_T_LEARNING] != 0.0, learner, tables,
                         limits, ring, leads, s, c, v_s, v_c, rho, slope)
    fx, fy = axis_output(cos_angle, sin_angle, task[_T_FORCE_LIMIT], task[_T_REACHABLE] != 0.0, reach, ratios,
                         s, along, across)
    return fx, fy, measured
