"""The no-slip cap in the closed loop: driven hard, the ball slides with the cap off and not with it on.

The thesis platform's friction (mu_s = 0.3) is out of the coils' reach on the flat (physics.md
§6a), so the runs use a smooth surface, mu_s = 0.03, with the plant's other effects off (drag,
rolling resistance, unevenness, tilt), which the cap does not model: the realistic plant's 3-D
coil law and its pull stay.
"""

from __future__ import annotations

import numpy as np

from magman import config
from magman.loop.channels import status_code
from magman.loop.scenarios import Task, _at_rest, _track, random_flat_point, run_scenario

MU_S = 0.03


def smooth(cap: bool):
    return config.replace(config.load("filip2015"), allocation={"no_slip_cap": cap}, plant=dict(
        static_friction=MU_S, kinetic_friction=0.8 * MU_S, viscous_drag=0.0, rolling_resistance=0.0,
        pull_friction=0.0, unevenness=0.0, tilt_deg=0.0))


def sliding_on_flat(result, platform) -> float:
    plant = result.record.channels["plant"]
    on_flat = np.hypot(plant["x"], plant["y"]) <= platform.surface.flat_radius
    return float(np.sum((plant["sliding"] > 0.5) & on_flat) * (plant["t"][1] - plant["t"][0]))


def slide_onsets(result, platform) -> tuple[int, int]:
    """How many slides started on the flat and on the rim."""
    plant = result.record.channels["plant"]
    sliding = plant["sliding"] > 0.5
    starts = np.nonzero(sliding[1:] & ~sliding[:-1])[0] + 1
    on_flat = np.hypot(plant["x"][starts], plant["y"][starts]) <= platform.surface.flat_radius
    return int(on_flat.sum()), int((~on_flat).sum())


def capped_steps(result) -> int:
    return int(np.sum(result.record.channels["control"]["status"] == status_code("slip-capped")))


def test_a_fast_figure_eight_slides_without_the_cap_and_not_with_it():
    from magman.control.trajectory import figure_eight

    runs = {}
    for cap in (False, True):
        platform = smooth(cap)
        task = _track(lambda p: figure_eight(0.035, 2.0))(platform, np.random.default_rng(0))
        runs[cap] = run_scenario("track-eight", platform, duration=8.0, task=task)
    assert runs[False].metrics["sliding_time"] > 0.5
    assert capped_steps(runs[False]) == 0
    assert runs[True].metrics["sliding_time"] == 0.0
    assert capped_steps(runs[True]) > 100
    # the run's metrics report the binding cap (the share of control steps with status "slip-capped")
    steps = len(runs[True].record.channels["control"]["status"])
    assert runs[True].metrics["slip_capped_fraction"] == capped_steps(runs[True]) / steps
    assert runs[False].metrics["slip_capped_fraction"] == 0.0
    assert not runs[True].metrics["escaped"]


def test_apex_launches_at_high_exit_speed_slide_on_the_flat_only_without_the_cap():
    from magman.control import ApexController

    height = 0.008  # 8 mm apex: 0.33 m/s off the flat
    onsets = {}
    for cap in (False, True):
        platform = smooth(cap)
        controller = ApexController(platform, height, 0.0, shots=3)
        task = Task(controller, _at_rest(random_flat_point(platform, np.random.default_rng(0))), "apex", 0.0,
                    apex_height=height, settle_time=0.0)
        result = run_scenario("apex", platform, duration=15.0, task=task)
        onsets[cap] = slide_onsets(result, platform)
        assert not result.metrics["escaped"]
        assert (capped_steps(result) > 0) == cap
    assert onsets[False][0] >= 1  # the launches: the coils ask for more than friction carries
    assert onsets[True][0] == 0
    # up the rim the ball slides either way: beyond atan(3.5 mu_s) = 6 deg gravity alone asks for more
    # than friction carries, which no cap on the coils' force can change
    assert onsets[True][1] >= 1
