"""Short seeded closed-loop runs of the multi-ball scenarios and the metric definitions."""

import json

import numpy as np
import pytest

import magman.config as config
from magman.control.cascade import wrap_angle
from magman.loop.multiball_metrics import centre_crossings, phase_error_samples, run_view, sync_time
from magman.loop.scenarios import SCENARIOS, build_task, multiball_platform, random_start, run_scenario


@pytest.fixture(scope="module")
def small():
    return config.load("filip2015-small-ball")


def test_multiball_platform_rates_and_exclusion(small):
    platform = multiball_platform(small, 3)
    assert len(platform.balls) == 3
    assert platform.camera.rate == 35.0 and platform.frames_per_control == 6
    assert platform.plant_steps_per_control == 5
    from magman.actuation import Allocator

    assert Allocator(platform, ball_count=3).exclusion_radius == pytest.approx(platform.coils.radius / 5)


def test_random_start_is_on_flat_and_apart(small):
    rng = np.random.default_rng(0)
    for _ in range(20):
        p = random_start(small.with_ball_count(3), 3, rng)
        assert np.all(np.linalg.norm(p, axis=1) <= small.surface.flat_radius)
        d = np.linalg.norm(p[:, None] - p[None], axis=-1)[np.triu_indices(3, 1)]
        assert np.all(d >= 0.03)
    # the 30 mm-diameter balls start out of contact, with room
    big = config.load("filip2015").with_ball_count(2)
    for _ in range(20):
        p = random_start(big, 2, rng)
        assert np.linalg.norm(p[0] - p[1]) >= 0.032


def test_phase_metric_on_synthetic_quarter_shift():
    t = np.arange(0, 20, 1 / 210)
    omega = 2 * np.pi / 1.6
    axial = np.column_stack([np.sin(omega * t), np.sin(omega * t - np.pi / 2 - np.radians(4.0))])
    times, errors = phase_error_samples(t, axial, np.array([0.0, np.pi / 2]))
    assert times.size > 20
    np.testing.assert_allclose(np.degrees(errors), 4.0, atol=0.2)
    # only relative lags count: the same pattern with ball 0 in a slot of lag 30 deg
    _, shifted = phase_error_samples(t, axial, np.array([0.0, np.pi / 2]) + np.radians(30.0))
    np.testing.assert_allclose(shifted, errors, atol=1e-12)
    ct, cd = centre_crossings(t, axial[:, 0])
    np.testing.assert_allclose(np.diff(ct), 0.8, atol=1e-4)
    assert set(cd.tolist()) == {1, -1}
    # an error that decays below the tolerance at t = 5 s
    errs = np.where(times < 5, 0.5, 0.05)
    assert sync_time(times, errs, np.radians(10)) == pytest.approx(times[times >= 5][0])
    assert np.isnan(sync_time(times, np.full(times.size, 0.5), np.radians(10)))


def test_sync2_short_run_synchronizes_without_contact(small):
    result = run_scenario("sync2", small, seed=0, duration=9.0)
    m = result.metrics
    run = run_view("sync2", 0, multiball_platform(small, 2), result.task, result.record)
    assert m["collisions"] == 0
    assert m["min_distance"] > 0.021
    assert not m["escaped"]
    assert np.isfinite(m["sync_time"]) and m["sync_time"] < 6.0
    assert m["phase_error_deg"] < 10.0
    assert all(0.06 < a < 0.09 for a in m["amplitude_m"])
    assert 0.0 < m["coil_mean"] < 0.5
    # the commanded quarter period holds at the end (independent check on the true states)
    axial = np.einsum("nbi,bi->nb", run.states[:, :, :2], run.axes)
    times, errors = phase_error_samples(run.t, axial, run.lags)
    late = errors[times > 6.0]
    assert late.size >= 2 and np.all(np.abs(wrap_angle(late)) < np.radians(10))
    json.dumps({k: v for k, v in m.items()})  # metrics are plain JSON types


def test_barrier_off_lets_balls_collide_where_on_keeps_them_apart(small):
    """The same adversarial-ish swap without the barrier: straight paths through each other."""
    from dataclasses import replace

    from magman.control.swap import SwapController

    class Straight(SwapController):
        def position(self, t):
            tau = min(max((t - self.t_start) / self.duration, 0.0), 1.0)
            shape = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
            return self.start + shape * (self.start[::-1] - self.start)

    def straight_task():
        task = build_task("swap", small, seed=4)
        task.controller = Straight(multiball_platform(small, 2), task.initial_states[:, :2])
        return task

    with_barrier = SCENARIOS["swap"].stack
    off = run_scenario("swap", small, seed=4, duration=3.5, task=straight_task(),
                       stack=replace(with_barrier, barrier_rate=None))
    on = run_scenario("swap", small, seed=4, duration=3.5, task=straight_task(), stack=with_barrier)
    assert off.metrics["collisions"] > 0 or off.metrics["min_distance"] < 0.0205
    assert on.metrics["collisions"] == 0
    assert on.metrics["min_distance"] > 0.021


def test_swap_short_run(small):
    run = run_scenario("swap", small, seed=1, duration=6.0)
    assert run.metrics["collisions"] == 0
    assert run.metrics["final_error"] < 0.006
    assert SCENARIOS["swap"].ball_count == 2


def test_allocator_block_tells_the_allocation_the_rim_height(small):
    """On the flat the centre height is d; on the rim d + z(rho) of the ball-centre profile."""
    from magman.geometry.profiles import centre_profile
    from magman.loop.components import CentreHeights
    from magman.loop.stack import control_blocks

    platform = multiball_platform(small, 2)
    allocator = control_blocks(platform, build_task("sync2", small).controller, options=SCENARIOS["sync2"].stack)[-1]
    assert isinstance(allocator.heights, CentreHeights) and allocator.barrier is not None
    profile = centre_profile(platform.surface, platform.balls[0].radius)
    positions = np.array([[0.01, 0.0], [0.0, 0.075]])
    z = allocator.heights(positions)
    assert z[0] == pytest.approx(platform.coils.height)
    assert z[1] == pytest.approx(platform.coils.height + float(profile.height(0.075)), abs=1e-7)
    assert z[1] > platform.coils.height + 1e-3
