"""The closed loop against the simulated plant: the issue's targets (fast subset; full matrix is slow).

Realistic plant (b = 0.1 kg/s, rolling resistance, tilt 0.2 deg, bumps), camera noise 0.3 mm,
latency 26.1 ms (one frame, as the thesis models it). Targets (issue 5): steady oscillation
within 6 s, flat-region speed within +-5 % of 24 cm/s, cross-axis RMS <= 1 mm, no escape;
circle of 30 mm tracked with RMS <= 2 mm; apex within +-3 mm; the same with mass +-20 %, force
constant +-20 %, tilt 0.5 deg or one extra frame of latency on the plant side, known (frames
stamped with their exposure time) or unknown to the controller (the scenarios' latency-adaptive
estimator finds it). The cross-axis target holds on every bump pattern 0-9
(``test_natural_oscillation_cross_axis_over_bump_patterns``) thanks to the oscillation
controllers' repetitive cross-force feed-forward.
"""

import numpy as np
import pytest

from magman import config
from magman.loop.runner import PlantMismatch
from magman.loop.scenarios import TARGET_SPEED, build_task, run_scenario
from magman.loop.runner import simulated_loop
from magman.loop.stack import StackOptions

PLATFORM = config.load("filip2015")
FRAME = 1.0 / PLATFORM.camera.rate

MISMATCHES = {
    "nominal": PlantMismatch(),
    "mass-20%": PlantMismatch(mass_scale=0.8),
    "mass+20%": PlantMismatch(mass_scale=1.2),
    "force-20%": PlantMismatch(force_scale=0.8),
    "force+20%": PlantMismatch(force_scale=1.2),
    "tilt0.5": PlantMismatch(tilt_deg=0.5),
    "latency+1frame-stamped": PlantMismatch(latency=PLATFORM.camera.latency + FRAME, timestamped=True),
    "latency+1frame-unknown": PlantMismatch(latency=PLATFORM.camera.latency + FRAME),
}
#: One extra frame of latency that the controller side does not know about (frames stamped with
#: the nominal latency). With one delay-compensated estimator the along-axis estimate lags by
#: v * 22 ms = 5 mm, the allocation evaluates the coil forces at the wrong place and the cross axis
#: suffers (measured 1.4-2.0 mm); the latency bank (the scenarios' default) picks the late member.
UNKNOWN_LATENCY = MISMATCHES["latency+1frame-unknown"]


def check_oscillation(metrics):
    assert not metrics["escaped"]
    assert metrics["steady_time"] <= 6.0
    assert abs(metrics["speed_mean"] / TARGET_SPEED - 1) <= 0.05
    assert metrics["cross_rms"] <= 1e-3


def test_natural_oscillation_meets_the_targets_on_the_realistic_plant():
    result = run_scenario("oscillate-natural", PLATFORM, duration=10.0, seed=1)
    check_oscillation(result.metrics)
    assert 0.0 < result.metrics["coil_mean"] < 0.3


def test_natural_oscillation_survives_one_unknown_extra_frame_of_latency():
    result = run_scenario("oscillate-natural", PLATFORM, duration=10.0, seed=1, mismatch=UNKNOWN_LATENCY)
    check_oscillation(result.metrics)


@pytest.mark.slow
def test_one_delay_compensated_estimator_misses_the_unknown_extra_frame():
    # Why the scenarios use the bank: the same run with one nominal-latency estimator.
    result = run_scenario("oscillate-natural", PLATFORM, duration=15.0, seed=0, mismatch=UNKNOWN_LATENCY,
                          estimator="delay")
    assert result.metrics["cross_rms"] > 1.2e-3


def test_circle_is_tracked_within_2_mm():
    result = run_scenario("track-circle", PLATFORM, duration=8.0, seed=0)
    assert not result.metrics["escaped"]
    assert result.metrics["track_rms"] <= 2e-3


def test_apex_height_within_3_mm():
    result = run_scenario("apex", PLATFORM, duration=12.0, seed=0)
    assert result.metrics["apex_count"] >= 1
    assert result.metrics["apex_error"] <= 3e-3
    assert not result.metrics["escaped"]


def test_delay_compensation_beats_the_thesis_estimators():
    from magman.viz.loop_figures import estimation_errors, estimation_run

    record, _ = estimation_run(PLATFORM, duration=6.0, seed=0)
    t = record.channels["control"]["t"]
    late = t >= 3.0
    rms = {name: np.sqrt(np.nanmean(e[late] ** 2)) for name, e in estimation_errors(record).items()}
    assert rms["delay"] < 0.5 * rms["observer"]
    assert rms["delay"] < 0.5 * rms["reset"]
    assert rms["delay"] < 0.3 * rms["measurement"]


def test_a_reset_loop_repeats_exactly():
    task = build_task("oscillate-natural", PLATFORM, seed=3)
    loop = simulated_loop(PLATFORM, task.controller, task.initial_state, seed=3,
                          options=StackOptions(estimator="delay"))
    first = loop.run(1.0)
    loop.reset()
    second = loop.run(1.0)
    np.testing.assert_array_equal(first.channels["plant"]["x"], second.channels["plant"]["x"])
    np.testing.assert_array_equal(first.channels["coils"]["u5"], second.channels["coils"]["u5"])


def test_mismatch_changes_only_the_plant():
    heavy = PlantMismatch(mass_scale=1.2, force_scale=0.8, b=0.15, tilt_deg=0.5)
    plant = heavy.plant_platform(PLATFORM)
    assert plant.ball.mass == pytest.approx(1.2 * PLATFORM.ball.mass)
    assert plant.ball.force_scale == pytest.approx(0.8)
    assert plant.plant.viscous_drag == 0.15 and plant.plant.tilt_deg == 0.5
    assert PLATFORM.ball.mass == 0.110  # the nominal platform is untouched


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("case", list(MISMATCHES))
def test_robustness_matrix_oscillation(case, seed):
    result = run_scenario("oscillate-natural", PLATFORM, duration=20.0, seed=seed, mismatch=MISMATCHES[case])
    check_oscillation(result.metrics)


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(10))
def test_natural_oscillation_cross_axis_over_bump_patterns(seed):
    # The bumps' slope is a cross force that repeats with the along-axis position, strongest on the
    # rim where the coils barely reach; before the learned cross feed-forward patterns 2, 3 and 9
    # gave 1.13-1.27 mm (12 s), with it 0.6-0.8 mm. Kept at 0.9 mm to leave margin visible.
    result = run_scenario("oscillate-natural", PLATFORM, duration=12.0, seed=seed)
    check_oscillation(result.metrics)
    assert result.metrics["cross_rms"] <= 0.9e-3


@pytest.mark.slow
def test_learned_cross_feedforward_stays_bounded_over_minutes():
    # Without the learner's Q filter (diffusion + leak) the harmonics above ~4 Hz, whose pass factor
    # exceeds 1, grew: cross RMS 0.3 mm at 20 s, 0.8-1.4 mm per 6 s window after 40 s (seed 0).
    result = run_scenario("oscillate-natural", PLATFORM, duration=90.0, seed=0)
    plant = result.record.channels["plant"]
    last = plant["t"] >= 60.0
    assert not result.metrics["escaped"]
    assert np.sqrt(np.mean(plant["y"][last] ** 2)) <= 0.6e-3


@pytest.mark.slow
@pytest.mark.parametrize("case", list(MISMATCHES))
def test_robustness_matrix_circle(case):
    result = run_scenario("track-circle", PLATFORM, duration=15.0, seed=0, mismatch=MISMATCHES[case])
    assert not result.metrics["escaped"]
    assert result.metrics["track_rms"] <= 2e-3


@pytest.mark.slow
@pytest.mark.parametrize("case", list(MISMATCHES))
def test_robustness_matrix_apex(case):
    result = run_scenario("apex", PLATFORM, duration=30.0, seed=0, mismatch=MISMATCHES[case])
    assert not result.metrics["escaped"]
    assert result.metrics["apex_count"] >= 2
    assert result.metrics["apex_error"] <= 3e-3


def test_record_tables_grow_past_their_first_capacity():
    from magman.loop.recorder import Table

    table = Table(("a", "b"), 16)
    for i in range(40):  # rows past the first capacity land in the grown table, none is lost
        table.row()[:] = (i, -i)
    np.testing.assert_array_equal(table.as_dict()["a"], np.arange(40.0))
    np.testing.assert_array_equal(table.as_dict()["b"], -np.arange(40.0))
