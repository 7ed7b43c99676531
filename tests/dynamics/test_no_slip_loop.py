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
from magman.loop.scenarios import _track, run_scenario

MU_S = 0.03


def smooth(cap: bool):
    return config.replace(config.load("filip2015"), allocation={"no_slip_cap": cap}, plant=dict(
        static_friction=MU_S, kinetic_friction=0.8 * MU_S, viscous_drag=0.0, rolling_resistance=0.0,
        pull_friction=0.0, unevenness=0.0, tilt_deg=0.0))


def sliding_on_flat(result, platform) -> float:
    plant = result.record.channels["plant"]
    on_flat = np.hypot(plant["x"], plant["y"]) <= platform.surface.flat_radius
    return float(np.sum((plant["sliding"] > 0.5) & on_flat) * (plant["t"][1] - plant["t"][0]))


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
    assert not runs[True].metrics["escaped"]
