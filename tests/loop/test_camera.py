"""Camera in the loop: exposure average, latency, frame-rate hold, noise, dropped frames."""

import math

import numpy as np
import pytest

from magman import config
from magman.loop.blocks import FunctionBlock, period_from_rate
from magman.loop.camera import CameraBlock, hermite_integral
from magman.loop.scheduler import Scheduler

PLATFORM = config.load("filip2015")


def trajectory_block(position, velocity, rate=270.0):
    """A fake plant publishing an analytic trajectory at the end of each of its periods."""
    period = period_from_rate(rate)

    def state(t):
        return np.array([[*position(t), *velocity(t), 0.0]])

    def step(t, board):
        return {"plant_state": state(t + float(period))}

    return FunctionBlock("plant", period, step, outputs=("plant_state",), initial={"plant_state": state(0.0)})


def run_camera(camera, position, velocity, duration, rate=270.0):
    seen = []
    sched = Scheduler([camera, trajectory_block(position, velocity, rate)])
    sched.add_recorder("camera", lambda t, block, out: seen.append((t, out["measurement"])) if out else None)
    sched.run(duration)
    return seen


def cubic(t):
    return np.array([0.01 + 0.2 * t - 0.5 * t**2 + 3.0 * t**3, -0.02 + 0.1 * t**2])


def cubic_velocity(t):
    return np.array([0.2 - 1.0 * t + 9.0 * t**2, 0.2 * t])


def cubic_mean(a, b):
    """Exact average of `cubic` over [a, b]."""
    def antiderivative(t):
        return np.array([0.01 * t + 0.1 * t**2 - 0.5 * t**3 / 3 + 0.75 * t**4, -0.02 * t + 0.1 * t**3 / 3])

    return (antiderivative(b) - antiderivative(a)) / (b - a)


def test_hermite_integral_is_exact_for_cubics():
    t0, t1 = 0.3, 0.31
    value = hermite_integral(t0, cubic(t0), cubic_velocity(t0), t1, cubic(t1), cubic_velocity(t1), 0.302, 0.309)
    np.testing.assert_allclose(value, cubic_mean(0.302, 0.309) * 0.007, rtol=1e-12)


def test_exposure_average_latency_and_hold():
    camera = CameraBlock(PLATFORM)
    seen = run_camera(camera, cubic, cubic_velocity, 0.5)
    frame = 1 / 45
    exposure, latency = PLATFORM.camera.exposure, PLATFORM.camera.latency
    assert camera.steps_per_frame == 6
    assert [m.sequence for _, m in seen] == list(range(len(seen)))
    for arrival_step, measurement in seen:
        start = measurement.sequence * frame
        # Available at the first control step at or after the exposure start + latency.
        expected_arrival = math.ceil((start + latency) * 270 - 1e-9) / 270
        assert arrival_step == pytest.approx(expected_arrival, abs=1e-12)
        assert measurement.arrival == pytest.approx(start + latency)
        assert measurement.time == pytest.approx(start + exposure / 2)
        np.testing.assert_allclose(measurement.position, cubic_mean(start, start + exposure), rtol=0, atol=1e-12)
    # 0.5 s: frames starting up to 0.5 - latency are delivered.
    assert len(seen) == math.floor((0.5 - latency) * 45) + 1


def test_measurement_is_a_zero_order_hold_between_frames():
    camera = CameraBlock(PLATFORM)
    held = []
    sched = Scheduler([camera, trajectory_block(cubic, cubic_velocity)])
    control = FunctionBlock("control", 1 / 270, lambda t, b: held.append(b["measurement"].sequence) or {},
                            inputs=("measurement",))
    sched = Scheduler([camera, control, trajectory_block(cubic, cubic_velocity)])
    sched.run(0.3)
    held = np.array(held)
    assert held[0] == -1  # nothing before the first frame arrives
    changes = np.flatnonzero(np.diff(held))
    assert np.all(np.diff(held)[changes] == 1)
    assert np.all(np.diff(changes) == 6)  # a new frame every 6 control steps


def test_assumed_latency_stamps_and_true_latency_delays():
    late = CameraBlock(PLATFORM, latency=PLATFORM.camera.latency + 1 / 45)
    seen = run_camera(late, cubic, cubic_velocity, 0.4)
    for _, measurement in seen:
        start = measurement.sequence / 45
        assert measurement.arrival == pytest.approx(start + PLATFORM.camera.latency + 1 / 45)
        # The controller believes the nominal latency: its time stamp is one frame too late.
        assert measurement.time == pytest.approx(start + 1 / 45 + PLATFORM.camera.exposure / 2)


def test_noise_and_drops_are_seeded_with_the_right_statistics():
    def still(t):
        return np.array([0.01, -0.02])

    def zero(t):
        return np.zeros(2)

    camera = CameraBlock(PLATFORM, noise=3e-4, drop_probability=0.2, seed=7)
    seen = run_camera(camera, still, zero, 60.0)
    errors = np.array([m.position - still(0) for _, m in seen])
    assert camera.frames_taken == 2700
    assert abs(camera.frames_dropped / camera.frames_taken - 0.2) < 0.03
    assert len(seen) == camera.frames_delivered == camera.frames_taken - camera.frames_dropped - 1
    np.testing.assert_allclose(errors.std(axis=0), 3e-4, rtol=0.08)
    assert np.all(np.abs(errors.mean(axis=0)) < 3e-5)
    again = CameraBlock(PLATFORM, noise=3e-4, drop_probability=0.2, seed=7)
    repeat = run_camera(again, still, zero, 1.0)
    np.testing.assert_array_equal([m.position for _, m in repeat], [m.position for _, m in seen[: len(repeat)]])


def test_bad_camera_settings_are_refused():
    with pytest.raises(ValueError, match="integer multiple"):
        CameraBlock(PLATFORM, period=1 / 100)
    with pytest.raises(ValueError, match="latency"):
        CameraBlock(PLATFORM, latency=0.001)
    with pytest.raises(ValueError, match="drop_probability"):
        CameraBlock(PLATFORM, drop_probability=1.0)


@pytest.mark.slow
def test_rendering_and_the_real_detector_in_the_loop():
    from magman.loop.runner import PlantMismatch
    from magman.loop.scenarios import run_scenario

    result = run_scenario("oscillate-natural", PLATFORM, duration=2.0, seed=1, vision=True,
                          mismatch=PlantMismatch(noise=0.0))
    camera, plant = result.record.channels["camera"], result.record.channels["plant"]
    true_x = np.interp(camera["time"], plant["t"], plant["x"])
    true_y = np.interp(camera["time"], plant["t"], plant["y"])
    error = np.hypot(camera["x"] - true_x, camera["y"] - true_y)
    assert result.metrics["frames_delivered"] >= 80
    assert np.nanmedian(error) < 0.5e-3


def test_noise_drawn_in_blocks_is_the_per_frame_sequence_of_the_seed():
    # Without drops the camera draws the noise of many frames at once (NOISE_BLOCK): the frames must
    # still carry the seed's draws in frame order, one (B, 2) draw per frame, across block boundaries.
    def still(t):
        return np.array([0.01, -0.02])

    def zero(t):
        return np.zeros(2)

    noisy = run_camera(CameraBlock(PLATFORM, noise=3e-4, seed=11), still, zero, 14.0)
    clean = run_camera(CameraBlock(PLATFORM, noise=0.0, seed=11), still, zero, 14.0)
    assert len(noisy) == len(clean) > 600  # past the first block of 512 frames
    errors = np.array([n.position - c.position for (_, n), (_, c) in zip(noisy, clean)])
    rng = np.random.default_rng(11)
    expected = np.array([rng.normal(0.0, 3e-4, (1, 2))[0] for _ in range(len(errors))])
    np.testing.assert_allclose(errors, expected, rtol=0, atol=1e-15)


def test_escaped_balls_are_not_measured():
    camera = CameraBlock(PLATFORM, noise=3e-4, seed=2, ball_count=2)
    state = np.array([[0.01, 0.0, 0.0, 0.0, 0.0], [0.02, 0.0, 0.0, 0.0, 0.0]])
    escaped = np.array([False, True])
    seen = []
    for k in range(40):
        out = camera.step(k / 270, {"plant_state": state, "escaped": escaped})
        if out:
            seen.append(out["measurement"].positions)
    assert seen
    for positions in seen:
        assert np.all(np.isfinite(positions[0])) and np.all(np.isnan(positions[1]))
    everyone = CameraBlock(PLATFORM, ball_count=2)
    for k in range(40):
        assert not everyone.step(k / 270, {"plant_state": state, "escaped": np.array([True, True])})
    assert everyone.frames_dropped == everyone.frames_taken > 0
