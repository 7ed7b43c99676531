"""Timing of the multirate scheduler: exact ticks, rates, order, one-step delays."""

from fractions import Fraction

import numpy as np
import pytest

from magman.loop.blocks import FunctionBlock, exact_period, period_from_rate
from magman.loop.scheduler import Scheduler


def recording_block(name, rate, log, inputs=(), outputs=(), initial=None):
    def step(t, board):
        log.append((name, t, {k: board[k] for k in inputs}))
        return {out: (name, t) for out in outputs}

    return FunctionBlock(name, period_from_rate(rate), step, inputs, outputs, initial)


def test_exact_period_snaps_floats_to_simple_fractions():
    assert exact_period(1 / 270) == Fraction(1, 270)
    assert exact_period(1 / 1080) == Fraction(1, 1080)
    assert period_from_rate(45.0) == Fraction(1, 45)
    with pytest.raises(ValueError):
        exact_period(0.0)
    with pytest.raises(ValueError):
        exact_period(float("nan"))


def test_rates_and_counts_over_one_second():
    log = []
    blocks = [
        recording_block("camera", 45, log),
        recording_block("control", 270, log),
        recording_block("plant", 1080, log),
    ]
    sched = Scheduler(blocks)
    assert sched.base_period == Fraction(1, 1080)
    assert sched.ticks_per_step == {"camera": 24, "control": 4, "plant": 1}
    sched.run(1.0)
    counts = {name: sum(1 for n, *_ in log if n == name) for name in ("camera", "control", "plant")}
    assert counts == {"camera": 45, "control": 270, "plant": 1080}
    assert sched.tick == 1080
    assert sched.t == 1.0


def test_clock_has_no_drift_after_many_ticks():
    blocks = [FunctionBlock("control", 1 / 270, lambda t, b: {}), FunctionBlock("plant", 1 / 1080, lambda t, b: {})]
    sched = Scheduler(blocks)
    sched.run(600.0)  # ten minutes of simulated time: 648 000 ticks of 1/1080 s
    assert sched.tick == 600 * 1080
    assert sched.t == 600.0
    # Summing the float period the naive way drifts; the tick clock is exact to the last bit.
    naive = 0.0
    for _ in range(100_000):
        naive += 1 / 1080
    assert naive != 100_000 / 1080
    assert sched.time_of(100_000) == 100_000 / 1080


def test_step_times_are_exact_multiples_of_the_periods():
    log = []
    sched = Scheduler([recording_block("camera", 45, log), recording_block("control", 270, log)])
    sched.run(10.0)
    camera_times = np.array([t for n, t, _ in log if n == "camera"])
    control_times = np.array([t for n, t, _ in log if n == "control"])
    np.testing.assert_array_equal(camera_times, np.arange(450) / 45)
    np.testing.assert_array_equal(control_times, np.arange(2700) / 270)


def test_order_within_a_tick_and_one_step_delay_for_later_blocks():
    log = []
    # estimator reads the force the allocator published at the previous control step.
    blocks = [
        recording_block("estimator", 270, log, inputs=("force",), outputs=("estimate",)),
        recording_block("allocator", 270, log, inputs=("estimate",), outputs=("force",), initial={"force": None}),
    ]
    sched = Scheduler(blocks)
    sched.run_ticks(3)
    names = [n for n, *_ in log]
    assert names == ["estimator", "allocator"] * 3
    # allocator sees the estimate of the same tick, estimator the force of the previous one.
    assert log[1][2]["estimate"] == ("estimator", 0.0)
    assert log[0][2]["force"] is None
    assert log[2][2]["force"] == ("allocator", 0.0)


def test_slow_signal_is_held_between_updates():
    log = []
    blocks = [
        recording_block("camera", 45, log, outputs=("measurement",)),
        recording_block("control", 270, log, inputs=("measurement",)),
    ]
    sched = Scheduler(blocks)
    sched.run(2 / 45)
    seen = [entry[2]["measurement"][1] for entry in log if entry[0] == "control"]
    assert seen == [0.0] * 6 + [1 / 45] * 6


def test_wiring_errors_are_reported():
    with pytest.raises(ValueError, match="produced by no block"):
        Scheduler([FunctionBlock("a", 0.01, lambda t, b: {}, inputs=("nothing",))])
    with pytest.raises(ValueError, match="no initial value"):
        Scheduler(
            [
                FunctionBlock("a", 0.01, lambda t, b: {}, inputs=("x",)),
                FunctionBlock("b", 0.01, lambda t, b: {"x": 1}, outputs=("x",)),
            ]
        )
    with pytest.raises(ValueError, match="unique"):
        Scheduler([FunctionBlock("a", 0.01, lambda t, b: {}), FunctionBlock("a", 0.02, lambda t, b: {})])
    with pytest.raises(ValueError, match="integer multiple"):
        Scheduler([FunctionBlock("a", 0.01, lambda t, b: {})], base_period=0.003)


def test_stop_condition_and_reset():
    counter = {"n": 0}

    def step(t, board):
        counter["n"] += 1
        return {"count": counter["n"]}

    sched = Scheduler([FunctionBlock("c", 0.001, step, outputs=("count",))])
    done = sched.run(1.0, stop=lambda board: board["count"] >= 10)
    assert done == 10 and sched.tick == 10
    sched.reset()
    assert sched.tick == 0 and "count" not in sched.signals


def test_irregular_rates_without_a_table():
    log = []
    blocks = [recording_block("a", 1000, log), recording_block("b", 270, log)]
    sched = Scheduler(blocks)
    assert sched.base_period == Fraction(1, 27000)
    sched.run(1.0)
    assert sum(1 for n, *_ in log if n == "a") == 1000
    assert sum(1 for n, *_ in log if n == "b") == 270


class _NoForce:
    """A task controller that never pushes (the ball rolls freely)."""

    def update(self, t, position, velocity):
        return np.zeros(2)

    def reset(self):
        pass


def test_closed_loop_stops_at_the_escape_tick():
    # A ball sent outwards at 1.5 m/s climbs far above the rim: the plant's escape event must stop the
    # loop at that very tick (the stop test reads the plant block's flag, refreshed on events only).
    from magman import config
    from magman.loop.runner import simulated_loop
    from magman.loop.stack import StackOptions

    platform = config.load("filip2015")
    loop = simulated_loop(platform, _NoForce(), [0.0, 0.0, 1.5, 0.0, 0.0], seed=0,
                          options=StackOptions(estimator="delay"))
    record = loop.run(3.0)
    assert record.escaped and loop.block("plant").any_escaped
    escapes = [e for e in record.events if e.kind == "escaped"]
    assert len(escapes) == 1
    period = 1 / platform.rates.control
    # The tick that contained the escape is the last one run.
    assert record.duration - period <= escapes[0].t + 1e-9 <= record.duration + 1e-9
    assert record.duration < 1.0
    assert bool(loop.scheduler.signals["escaped"][0])
    loop.reset()
    assert not loop.block("plant").any_escaped and not loop.scheduler.signals["escaped"].any()
