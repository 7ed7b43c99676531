"""PID: discretization against python-control, clamping anti-windup, limits, thesis gains."""

from __future__ import annotations

import control
import numpy as np
import pytest

from magman import config
from magman.control import PID, PIDGains
from magman.control.pid import PID_PARAMETERS, PID_STATE, pid_step
from magman.errors import MagmanError

T = 1 / 270
GAINS = {"kp": 2.6, "ki": 1.0, "kd": 0.6, "derivative_filter": 30.0}


def _python_control_response(pid: PID, method: str, signal: np.ndarray) -> np.ndarray:
    discrete = control.c2d(pid.transfer_function(), T, method=method)
    times = np.arange(len(signal)) * T
    return np.asarray(control.forced_response(discrete, times, signal).outputs, dtype=float).reshape(-1)


@pytest.mark.parametrize("method, c2d_method", [("backward", "backward_diff"), ("tustin", "tustin")])
@pytest.mark.parametrize("kind", ["step", "impulse", "noise"])
def test_unsaturated_pid_equals_c2d_of_the_continuous_pid(method, c2d_method, kind):
    pid = PID(period=T, output_limit=None, method=method, **GAINS)
    n = 400
    signal = np.zeros(n)
    if kind == "step":
        signal[1:] = 1.0
    elif kind == "impulse":
        signal[1] = 1.0
    else:
        signal[1:] = np.random.default_rng(3).standard_normal(n - 1)
    ours = np.array([pid.update(e) for e in signal])
    reference = _python_control_response(pid, c2d_method, signal)
    assert ours == pytest.approx(reference, abs=1e-9 * max(1.0, np.abs(reference).max()))


def test_pid_acts_elementwise_on_axes_like_two_scalar_pids():
    vector = PID(period=T, **GAINS)
    scalars = [PID(period=T, **GAINS), PID(period=T, **GAINS)]
    rng = np.random.default_rng(1)
    for _ in range(50):
        e = rng.normal(0, 0.05, 2)
        out = vector.update(e)
        assert out == pytest.approx([scalars[0].update(e[0]), scalars[1].update(e[1])])


@pytest.mark.parametrize("with_rate", [False, True])
def test_float_paths_follow_the_array_path_through_saturation(with_rate):
    # update_scalar / update_pair are the allocation-free hot paths of the controllers.
    array_scalar, fast_scalar = PID(period=T, **GAINS), PID(period=T, **GAINS)
    array_pair, fast_pair = PID(period=T, **GAINS), PID(period=T, **GAINS)
    rng = np.random.default_rng(2)
    saturated = 0
    for _ in range(200):
        e = rng.normal(0, 0.3, 2)  # large enough to hit the output limit often
        r = rng.normal(0, 1.0, 2) if with_rate else None
        expected = array_scalar.update(e[0], None if r is None else r[0])
        assert (fast_scalar.update_scalar(float(e[0]), None if r is None else float(r[0]))
                == pytest.approx(expected, abs=1e-15))
        pair = array_pair.update(e, r)
        got = fast_pair.update_pair(float(e[0]), float(e[1]), *(() if r is None else (float(r[0]), float(r[1]))))
        assert got == pytest.approx(tuple(pair), abs=1e-15)
        saturated += bool(array_scalar.saturated)
    assert saturated > 20
    assert fast_scalar.integral == pytest.approx(array_scalar.integral)


def test_error_rate_path_is_the_filtered_rate():
    # For e(t) = r t the derivative term settles at K_D r both ways.
    slope = 0.05
    from_error = PID(period=T, output_limit=None, **GAINS)
    from_rate = PID(period=T, output_limit=None, **GAINS)
    for k in range(300):
        from_error.update(slope * k * T)
        from_rate.update(slope * k * T, slope)
    assert from_error.derivative == pytest.approx(GAINS["kd"] * slope, rel=1e-6)
    assert from_rate.derivative == pytest.approx(GAINS["kd"] * slope, rel=1e-6)


def test_clamping_stops_the_integrator_while_saturated_and_recovers_at_once():
    pid = PID(period=T, output_limit=0.2, **GAINS)
    free = PID(period=T, output_limit=None, **GAINS)
    for _ in range(2000):  # 7.4 s of a large error: the output is pinned at the limit
        out = pid.update(0.5)
        free.update(0.5)
    assert out == pytest.approx(0.2)
    assert pid.integral < 0.2  # clamped: it stopped growing once the output saturated
    assert free.integral == pytest.approx(GAINS["ki"] * 2000 * T * 0.5, rel=1e-9)  # 3.7: wound up
    # When the error changes sign the clamped PID leaves saturation within a few steps.
    steps = 0
    while pid.update(-0.02) > 0:
        steps += 1
        assert steps < 20


def test_output_limit_and_reset():
    pid = PID(period=T, output_limit=0.05, **GAINS)
    assert abs(pid.update(-3.0)) == pytest.approx(0.05)
    pid.reset()
    assert pid.integral == 0.0 and pid.derivative == 0.0
    assert pid.update(0.0) == 0.0


def test_bad_arguments_are_rejected():
    with pytest.raises(MagmanError):
        PID(1, 0, 0, period=0.0)
    with pytest.raises(MagmanError):
        PID(1, 0, 0, period=T, derivative_filter=-1)
    with pytest.raises(MagmanError):
        PID(1, 0, 0, period=T, method="zoh")


def test_thesis_gains_in_si_and_mass_scaling():
    platform = config.load("filip2015")
    gains = PIDGains.thesis(platform)
    assert gains.kp * platform.coils.pitch == pytest.approx(0.065)
    assert gains.ki * platform.coils.pitch == pytest.approx(0.025)
    assert gains.kd * platform.coils.pitch == pytest.approx(0.015)
    assert gains.derivative_filter == 30.0 and gains.output_limit == pytest.approx(0.2)
    small = config.load("filip2015-small-ball")
    ratio = small.ball.mass / 0.110
    assert PIDGains.thesis(small).kp == pytest.approx(gains.kp * ratio)  # thesis eq. 5.10
    assert PIDGains.thesis(small).output_limit == pytest.approx(0.2 * ratio)


def test_bandwidth_gains_place_the_closed_loop_poles():
    m = 0.154
    gains = PIDGains.from_bandwidth(m, 6.0, damping=0.8, integral_ratio=0.0)
    # M s^2 + K_D s + K_P: natural frequency 6 rad/s, damping 0.8.
    poles = np.roots([m, gains.kd, gains.kp])
    assert np.abs(poles) == pytest.approx([6.0, 6.0])
    assert -poles[0].real / 6.0 == pytest.approx(0.8)


def test_placed_scalar_state_is_shared_with_the_given_arrays():
    # A compiled task step keeps the PID's parameters and scalar state in its own arena.
    placed, free = PID(period=T, **GAINS), PID(period=T, **GAINS)
    arena = np.zeros(PID_PARAMETERS.size + PID_STATE.size)
    parameters, state = arena[: PID_PARAMETERS.size], arena[PID_PARAMETERS.size :]
    placed.place_scalar(parameters, state)
    assert parameters[PID_PARAMETERS.offset("kd")] == GAINS["kd"]
    for e in (0.1, 0.05, -0.02):
        assert placed.update_scalar(e, 0.3) == free.update_scalar(e, 0.3)
    assert state[PID_STATE.offset("integral")] == placed.integral == free.integral
    assert pid_step(parameters, state, 0.01, 0.0, True) == free.update_scalar(0.01, 0.0)  # the kernel's step
    placed.reset()
    assert not state.any() and placed.integral == 0.0
