"""Estimators: thesis gains, discretization, convergence, reset model, delay compensation, bias."""

from __future__ import annotations

import control
import numpy as np
import pytest

from magman import config
from magman.errors import MagmanError
from magman.estimation import (
    THESIS_GAIN_PITCH,
    THESIS_POLES,
    AxisModel,
    DelayCompensatedEstimator,
    PredictionObserver,
    ResetModelEstimator,
    SurfaceModel,
    observer_gain,
)

PLATFORM = config.load("filip2015")
M = 1.4 * PLATFORM.ball.mass
T = 1 / 270
FRAME = 6  # control steps per camera frame


# -- thesis gains (eqs. 5.4-5.7) -------------------------------------------------------------------


def test_thesis_poles_give_the_thesis_first_gain_and_the_placed_eigenvalues():
    observer = PredictionObserver(PLATFORM)
    assert observer.period == pytest.approx(1 / 270)
    eig = np.sort_complex(np.linalg.eigvals(observer.error_matrix))
    assert np.allclose(eig, np.sort_complex(np.array(THESIS_POLES)), atol=1e-12)
    # Characteristic polynomial of Phi - L C with C = [1/d_c, 0] (thesis units):
    # z^2 - (2 - c l1) z + (1 - c l1 + c l2 T) = (z - p)(z - conj p).
    c = 1 / PLATFORM.coils.pitch
    pole = THESIS_POLES[0]
    l1 = (2 - 2 * pole.real) / c
    l2 = (abs(pole) ** 2 - 1 + c * l1) / (c * T)
    assert observer.gain_pitch[0] == pytest.approx(THESIS_GAIN_PITCH[0], abs=1e-12)  # 0.005, as printed
    assert observer.gain_pitch == pytest.approx([l1, l2], rel=1e-10)
    # The printed second entry (0.07) belongs to poles 0.9 +- 0.019i, not 0.9 +- 0.05i.
    printed = PredictionObserver(PLATFORM, gain=np.array(THESIS_GAIN_PITCH) / PLATFORM.coils.pitch)
    eig = np.linalg.eigvals(printed.error_matrix)
    assert np.allclose(eig.real, 0.9)
    assert abs(eig[0].imag) == pytest.approx(np.sqrt((1 - c * 0.005 + c * 0.07 * T) - 0.81), rel=1e-9)
    assert abs(eig[0].imag) < 0.02


def test_acker_and_place_agree_and_reject_bad_poles():
    model = AxisModel(M)
    placed = observer_gain(model, T, THESIS_POLES)
    acker = observer_gain(model, T, THESIS_POLES, method="acker")
    assert placed == pytest.approx(acker, rel=1e-9)
    with pytest.raises(MagmanError):
        observer_gain(model, T, (1.1, 0.5))
    with pytest.raises(MagmanError):
        observer_gain(model, T, (0.5,))


@pytest.mark.parametrize("drag, bias", [(0.0, False), (0.1, False), (0.3, True)])
def test_closed_form_discretization_matches_python_control_zoh(drag, bias):
    model = AxisModel(M, drag=drag, bias=bias)
    a, b = model.continuous()
    discrete = control.c2d(control.ss(a, b.reshape(-1, 1), model.output, 0), T, "zoh")
    phi, gamma = model.matrices(T)
    assert phi == pytest.approx(discrete.A, abs=1e-13)
    assert gamma == pytest.approx(discrete.B.ravel(), abs=1e-13)


# -- helpers: true motion given analytically ---------------------------------------------------------


def sinusoid(t, amplitude=0.03, omega=2 * np.pi * 0.8):
    """Ball on the flat moving as x = A sin(w t), y = A/2 cos(w t), driven by the known force."""
    p = np.stack([amplitude * np.sin(omega * t), 0.5 * amplitude * np.cos(omega * t)], axis=-1)
    v = np.stack([amplitude * omega * np.cos(omega * t), -0.5 * amplitude * omega * np.sin(omega * t)], axis=-1)
    f = -M * omega**2 * p
    return p, v, f


def run(estimator, motion, duration=3.0, latency_steps=0, frame=FRAME, noise=0.0, seed=0, force_offset=(0.0, 0.0)):
    """Drive an estimator with the force held at each control step's start (mean force over the step).

    Frames are taken every ``frame`` steps and delivered ``latency_steps`` later, stamped with
    their true time. Returns the position errors (N, 2) after each step.
    """
    rng = np.random.default_rng(seed)
    steps = round(duration / T)
    fine = 16
    p0, v0, _ = motion(np.array(0.0))
    estimator.reset(p0, v0, 0.0)
    queue = []
    errors = []
    for k in range(steps):
        t = k * T
        if k % frame == 0:
            p, _, _ = motion(np.array(t))
            queue.append((k + latency_steps, p + noise * rng.standard_normal(2), t))
        while queue and queue[0][0] <= k:
            _, y, t_m = queue.pop(0)
            estimator.correct(y, t_m)
        # The force the model sees: the mean over the step of the true force (ZOH equivalent).
        _, _, f = motion(t + (np.arange(fine) + 0.5) * T / fine)
        estimator.predict(f.mean(axis=0) - np.asarray(force_offset))
        p_true, _, _ = motion(np.array(t + T))
        errors.append(estimator.position - p_true)
    return np.array(errors)


def test_prediction_observer_error_decays_at_the_placed_rate():
    # Measured at every control step the error obeys e(k+1) = (Phi - L C) e(k) exactly.
    # Constant force, so the zero-order hold is exact: p = p0 + v0 t + F t^2 / (2 M).
    observer = PredictionObserver(PLATFORM)
    p0, v0, force = np.array([-0.02, 0.01]), np.array([0.1, -0.05]), np.array([0.004, 0.002])

    def truth(t):
        return p0 + v0 * t + 0.5 * force / M * t * t

    observer.reset(p0 + 0.01, v0 - 0.1, 0.0)
    errors = []
    for k in range(400):
        t = k * T
        observer.correct(truth(t), t)
        observer.predict(force)
        errors.append(np.linalg.norm(observer.position - truth(t + T)))
    radius = abs(THESIS_POLES[0])
    assert errors[0] > 5e-3
    assert errors[300] < 20 * errors[0] * radius**300
    assert observer.t == pytest.approx(400 * T)


def test_prediction_observer_with_held_frames_lags_but_stays_bounded():
    # The thesis's observer compares the held (stale) frame with the estimate now: it lags.
    errors = run(PredictionObserver(PLATFORM), sinusoid, 3.0)
    tail = np.linalg.norm(errors[len(errors) // 2 :], axis=1)
    assert 2e-4 < tail.max() < 3e-3


def test_reset_model_runs_open_loop_between_frames_and_resets_at_frames():
    estimator = ResetModelEstimator(PLATFORM)
    estimator.reset((0.0, 0.0), (0.1, 0.0))
    force = np.array([0.02, -0.01])
    estimator.predict(force)
    model = AxisModel(M)
    phi, gamma = model.matrices(T)
    expected = phi @ np.array([[0.0, 0.0], [0.1, 0.0]]) + np.outer(gamma, force / M)
    assert estimator.state == pytest.approx(expected, abs=1e-15)
    observer_velocity = estimator.observer.velocity
    estimator.correct((0.004, 0.001), estimator.t)
    assert estimator.position == pytest.approx([0.004, 0.001])
    assert estimator.velocity == pytest.approx(observer_velocity)
    estimator.correct((np.nan, 0.0), estimator.t)  # dropped: ignored
    assert estimator.position == pytest.approx([0.004, 0.001])


def test_reset_model_tracks_the_sinusoid_better_than_the_observer_between_frames():
    reset = run(ResetModelEstimator(PLATFORM), sinusoid)
    observer = run(PredictionObserver(PLATFORM), sinusoid)
    tail = slice(len(reset) // 2, None)
    assert np.sqrt(np.mean(reset[tail] ** 2)) < np.sqrt(np.mean(observer[tail] ** 2))


@pytest.mark.parametrize("kind", ["ramp", "sinusoid"])
def test_delay_compensation_removes_the_camera_lag(kind):
    latency_steps = 6  # one frame period, the thesis's model of the delay

    def ramp(t):
        t = np.asarray(t, dtype=float)
        p = np.stack([-0.04 + 0.24 * t, 0.01 + 0.0 * t], axis=-1)
        v = np.stack([0.24 + 0.0 * t, 0.0 * t], axis=-1)
        return p, v, np.zeros_like(p)

    motion = ramp if kind == "ramp" else sinusoid
    duration = 0.4 if kind == "ramp" else 3.0
    compensated = DelayCompensatedEstimator(PLATFORM, drag=0.0, rim_model=False, latency=latency_steps * T)
    lagging = DelayCompensatedEstimator(PLATFORM, drag=0.0, rim_model=False, compensate=False)
    errors_c = run(compensated, motion, duration, latency_steps)
    errors_l = run(lagging, motion, duration, latency_steps)
    errors_t = run(PredictionObserver(PLATFORM), motion, duration, latency_steps)
    tail = slice(len(errors_c) // 3, None)
    rms = {name: np.sqrt(np.mean(e[tail] ** 2)) for name, e in [("c", errors_c), ("l", errors_l), ("t", errors_t)]}
    assert rms["c"] < 0.1 * rms["l"]
    assert rms["c"] < 0.1 * rms["t"]
    assert rms["c"] < 2e-4


def test_delay_compensation_with_noise_and_unknown_constant_force_estimates_the_bias():
    offset = np.array([0.012, -0.006])  # the model is told a force that is this much too large
    estimator = DelayCompensatedEstimator(PLATFORM, drag=0.0, rim_model=False)
    errors = run(estimator, sinusoid, 6.0, latency_steps=6, noise=3e-4, force_offset=offset)
    assert estimator.bias_force == pytest.approx(offset, abs=2.5e-3)
    no_bias = DelayCompensatedEstimator(PLATFORM, drag=0.0, rim_model=False, bias=False)
    errors_nb = run(no_bias, sinusoid, 6.0, latency_steps=6, noise=3e-4, force_offset=offset)
    tail = slice(len(errors) // 2, None)
    # The unknown force makes a steady offset without the bias state; with it the mean error vanishes.
    offset_with = np.linalg.norm(errors[tail].mean(axis=0))
    offset_without = np.linalg.norm(errors_nb[tail].mean(axis=0))
    assert offset_with < 0.3 * offset_without
    assert np.sqrt(np.mean(errors[tail] ** 2)) < 5e-4


def test_delay_estimator_fuses_late_measurement_at_its_time_exactly_for_the_linear_model():
    # Fusing at t_m then propagating equals adding Phi(now - t_m) K innovation (linear model).
    estimator = DelayCompensatedEstimator(PLATFORM, drag=0.1, rim_model=False)
    estimator.reset((0.0, 0.0), (0.2, 0.0))
    forces = [np.array([0.01 * k, -0.005]) for k in range(8)]
    for f in forces:
        estimator.predict(f)
    before = estimator.state
    t_m = 2.5 * T
    # Prediction at t_m from the stored start: two full steps, then half a step.
    model = estimator.model
    phi, gamma = model.matrices(T)
    x = np.zeros((3, 2))
    x[1, 0] = 0.2
    for f in forces[:2]:
        x = phi @ x + np.outer(gamma, f / M)
    phi_h, gamma_h = model.matrices(0.5 * T)
    x_m = phi_h @ x + np.outer(gamma_h, forces[2] / M)
    y = x_m[0] + np.array([1e-3, -2e-3])
    estimator.correct(y, t_m)
    phi_rest, _ = model.matrices(8 * T - t_m)
    expected = before + phi_rest @ np.outer(estimator.gain, y - x_m[0])
    assert estimator.state == pytest.approx(expected, abs=1e-12)


def test_rim_model_follows_a_ball_rolling_on_the_rim():
    surface = SurfaceModel.from_platform(PLATFORM)

    # True motion: released at rest on the rim, rolling down radially (integrated finely here).
    def truth(duration, dt=1e-4):
        p, v = np.array([0.085, 0.0]), np.zeros(2)
        out = [(0.0, p.copy())]
        for k in range(int(duration / dt)):
            a1 = surface.acceleration(p, v, np.zeros(2))
            a2 = surface.acceleration(p + 0.5 * dt * v, v + 0.5 * dt * a1, np.zeros(2))
            p, v = p + dt * (v + 0.5 * dt * a1), v + dt * a2
            out.append(((k + 1) * dt, p.copy()))
        return out

    path = truth(0.4)
    times = np.array([t for t, _ in path])
    points = np.array([p for _, p in path])

    def position(t):
        return np.stack([np.interp(t, times, points[:, i]) for i in range(2)], axis=-1)

    results = {}
    for rim in (True, False):
        estimator = DelayCompensatedEstimator(PLATFORM, drag=0.0, rim_model=rim, bias=False)
        estimator.reset(points[0], (0.0, 0.0))
        errors = []
        for k in range(int(0.3 / T)):
            t = k * T
            if k % FRAME == 0 and k >= 6:
                estimator.correct(position(t - 6 * T), t - 6 * T)
            estimator.predict(np.zeros(2))
            errors.append(np.linalg.norm(estimator.position - position(t + T)))
        results[rim] = np.sqrt(np.mean(np.square(errors)))
    assert results[True] < 0.2 * results[False]
    assert results[True] < 2e-4


def test_estimators_reject_bad_shapes_and_ignore_nan_force():
    estimator = DelayCompensatedEstimator(PLATFORM)
    with pytest.raises(MagmanError):
        estimator.correct([1.0, 2.0, 3.0], 0.0)
    estimator.reset((0.01, 0.0), (0.0, 0.0))
    estimator.predict([np.nan, np.inf])
    assert np.all(np.isfinite(estimator.state))


@pytest.mark.parametrize("preset", ["filip2015", "flat", "filip2015-small-ball"])
def test_surface_model_point_fast_path_equals_the_vectorized_profile(preset):
    platform = config.load(preset)
    surface = SurfaceModel.from_platform(platform)
    rng = np.random.default_rng(2)
    points = rng.uniform(-0.065, 0.065, (40, 2))
    points[0] = 0.0
    velocities = rng.normal(0, 0.3, (40, 2))
    forces = rng.normal(0, 0.1, (40, 2))
    batch = {
        "acceleration": surface.acceleration(points, velocities, forces),
        "force_for": surface.force_for(points, velocities, forces / 0.154),
        "gravity": surface.gravity_force(points),
        "height": surface.height(points),
    }
    for i in range(len(points)):
        assert (surface.acceleration(points[i], velocities[i], forces[i])
                == pytest.approx(batch["acceleration"][i], abs=1e-12))
        assert (surface.force_for(points[i], velocities[i], forces[i] / 0.154)
                == pytest.approx(batch["force_for"][i], abs=1e-12))
        assert surface.gravity_force(points[i]) == pytest.approx(batch["gravity"][i], abs=1e-12)
        assert float(surface.height(points[i])) == pytest.approx(batch["height"][i], abs=1e-15)
    # force_for inverts acceleration.
    again = surface.acceleration(points, velocities, surface.force_for(points, velocities, forces))
    assert again == pytest.approx(forces, abs=1e-12)


def test_latency_bank_finds_an_extra_frame_of_delay():
    from magman.estimation import LatencyAdaptiveEstimator

    def run_late(estimator, extra_steps):
        # Frames stamped as if the delay were 6 steps, delivered 6 + extra_steps steps late.
        steps = round(4.0 / T)
        p0, v0, _ = sinusoid(np.array(0.0))
        estimator.reset(p0, v0, 0.0)
        queue, errors = [], []
        rng = np.random.default_rng(5)
        for k in range(steps):
            t = k * T
            if k % FRAME == 0:
                queue.append((k + 6 + extra_steps,
                              sinusoid(np.array(t - extra_steps * T))[0] + 1e-4 * rng.standard_normal(2), t))
            while queue and queue[0][0] <= k:
                _, y, stamp = queue.pop(0)
                estimator.correct(y, stamp)
            _, _, f = sinusoid(t + (np.arange(16) + 0.5) * T / 16)
            estimator.predict(f.mean(axis=0))
            errors.append(estimator.position - sinusoid(np.array(t + T))[0])
        return np.sqrt(np.mean(np.square(errors[len(errors) // 2 :])))

    options = {"drag": 0.0, "rim_model": False, "latency": 6 * T}
    bank = LatencyAdaptiveEstimator(PLATFORM, extra_latencies=(0.0, 3 * T, 6 * T, 9 * T), memory=1.0, **options)
    plain = DelayCompensatedEstimator(PLATFORM, **options)
    error_bank = run_late(bank, 6)
    error_plain = run_late(plain, 6)
    assert bank.best == 2 and bank.latency == pytest.approx(12 * T)
    assert error_bank < 0.3 * error_plain
    # Without extra delay the bank keeps the nominal member.
    bank.reset()
    run_late(bank, 0)
    assert bank.best == 0


def test_stacked_latency_bank_equals_separate_estimators():
    from magman.estimation import LatencyAdaptiveEstimator

    extra = (0.0, 3 * T, 7.5 * T)
    bank = LatencyAdaptiveEstimator(PLATFORM, extra_latencies=extra)
    singles = [DelayCompensatedEstimator(PLATFORM) for _ in extra]
    start = (0.05, 0.01)  # near the rim, so the rim model takes part
    bank.reset(start, (0.2, 0.0))
    for single in singles:
        single.reset(start, (0.2, 0.0))
    rng = np.random.default_rng(4)
    for k in range(120):
        if k % FRAME == 3:
            y, stamp = rng.normal(0.05, 0.01, 2), bank.t - 6 * T
            bank.correct(y, stamp)
            for single, delta in zip(singles, extra):
                single.correct(y, stamp - delta)
        force = rng.normal(0.0, 0.05, 2)
        bank.predict(force)
        for single in singles:
            single.predict(force)
    for i, single in enumerate(singles):
        assert bank._states[i] == pytest.approx(single.state, abs=1e-12)
