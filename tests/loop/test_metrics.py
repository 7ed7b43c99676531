"""Metrics on synthetic signals whose answers are known in closed form."""

import numpy as np
import pytest

from magman.loop import metrics as m

R = 0.053


def triangle_oscillation(speed, amplitude, duration, rate=270.0, cross=None, growth=None):
    """x(t) a triangle wave (constant |v| = speed between +-amplitude), optional growing speed."""
    t = np.arange(0.0, duration, 1.0 / rate)
    scale = np.ones_like(t) if growth is None else np.minimum(1.0, t / growth)
    period = 4 * amplitude / speed
    phase = np.mod(t / period, 1.0)
    x = amplitude * np.where(phase < 0.25, 4 * phase, np.where(phase < 0.75, 2 - 4 * phase, 4 * phase - 4))
    vx = speed * np.where((phase < 0.25) | (phase >= 0.75), 1.0, -1.0)
    x, vx = x * scale, vx * scale
    y = np.zeros_like(t) if cross is None else cross(t)
    return t, np.column_stack([x, y]), np.column_stack([vx, np.gradient(y, t)]), period


def test_steady_oscillation_metrics_are_exact_for_a_triangle_wave():
    t, p, v, period = triangle_oscillation(0.24, 0.08, 20.0, cross=lambda t: 0.001 * np.sin(7 * t))
    result = m.oscillation_metrics(t, p, v, flat_radius=R, target_speed=0.24)
    assert result["steady_time"] == pytest.approx(t[0] + 0.0, abs=period)
    assert result["speed_mean"] == pytest.approx(np.hypot(0.24, 0.0), rel=2e-3)
    assert result["speed_std"] < 0.01
    assert result["amplitude"] == pytest.approx(0.08, rel=1e-2)
    assert result["period"] == pytest.approx(period, rel=1e-2)
    assert result["cross_rms"] == pytest.approx(0.001 / np.sqrt(2), rel=0.05)
    assert result["passes"] == pytest.approx(2 * 20.0 / period, abs=2)


def test_steady_time_follows_the_growing_speed():
    # Speed grows linearly to 0.24 m/s over 5 s: within 5 % of it from t = 0.95 * 5 s on.
    t, p, v, period = triangle_oscillation(0.24, 0.08, 20.0, growth=5.0)
    result = m.oscillation_metrics(t, p, v, flat_radius=R, target_speed=0.24)
    assert 0.95 * 5.0 - period / 2 - 0.5 <= result["steady_time"] <= 5.0 + period / 2
    # Without a target the reference is the late median speed, the same here.
    free = m.oscillation_metrics(t, p, v, flat_radius=R)
    assert free["reference_speed"] == pytest.approx(0.24, rel=1e-3)
    # A target the run never reaches: no steady time.
    never = m.oscillation_metrics(t, p, v, flat_radius=R, target_speed=0.30)
    assert np.isnan(never["steady_time"])


def test_a_ball_at_rest_has_no_passes():
    t = np.linspace(0, 5, 500)
    p = np.zeros((500, 2))
    result = m.oscillation_metrics(t, p, np.zeros((500, 2)), flat_radius=R, target_speed=0.24)
    assert result["passes"] == 0 and np.isnan(result["steady_time"]) and np.isnan(result["period"])


def test_tracking_and_settling():
    t = np.linspace(0, 10, 1001)
    reference = np.column_stack([np.cos(t), np.sin(t)]) * 0.03
    error = 0.002 * np.exp(-t)[:, None] * np.array([1.0, 0.0]) + np.array([0.0, 0.0005])
    p = reference + error
    late = t >= 5
    expected = np.sqrt(np.mean(np.sum(error[late] ** 2, axis=1)))
    assert m.tracking_rms(t, p, reference, settle_time=5.0) == pytest.approx(expected)
    # |error| < 1 mm once 2 exp(-t) mm < sqrt(1 - 0.25) mm.
    settle = m.settling_time(t, np.linalg.norm(error, axis=1), 1e-3)
    assert settle == pytest.approx(np.log(2 / np.sqrt(0.75)), abs=0.011)
    assert np.isnan(m.settling_time(t, np.full_like(t, 1.0), 0.5))


def test_apex_heights_and_coil_metrics():
    t = np.linspace(0, 10, 10001)
    z = np.maximum(0.0, 0.006 * np.sin(2 * np.pi * t)) + 0.0005 * (t > 5) * np.maximum(0, np.sin(2 * np.pi * t))
    result = m.apex_metrics(t, z, 0.006, settle_time=1.0)
    assert result["apex_count"] == 9
    assert result["apex_error"] == pytest.approx(0.0005, rel=1e-3)
    assert result["apex_mean"] == pytest.approx(0.006 + 0.0005 * 5 / 9, rel=1e-3)
    u = np.array([[0.0, 0.5], [1.0, 0.5]])
    assert m.coil_metrics(u) == {"coil_mean": 0.5, "coil_max": 1.0}
