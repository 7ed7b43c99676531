import gc

import numpy as np
import pytest

from magman.runtime.realtime import RealtimeLoop


class SimulatedTime:
    """A clock that only moves when the loop sleeps, spins (a tiny step per read) or a tick works."""

    def __init__(self):
        self.now = 10.0

    def clock(self):
        self.now += 1e-6
        return self.now

    def sleep(self, seconds):
        self.now += seconds + 20e-6  # the OS wakes us a little late


def test_absolute_schedule_lateness_and_skipped_slots_on_a_simulated_clock():
    time = SimulatedTime()
    period = 1 / 270
    loop = RealtimeLoop(period, spin=0.0005, clock=time.clock, sleep=time.sleep, freeze_gc=False)
    starts = []

    def tick(k, t):
        starts.append((k, t, time.now))
        if k == 50:
            time.now += 2.5 * period  # one slow tick: it overruns, slot 51 is skipped, 52 starts late

    summary = loop.run(tick, ticks=100)
    ks = [k for k, _, _ in starts]
    assert ks == list(range(51)) + list(range(52, 100))
    assert summary.ticks == 99 and summary.missed == 1 and summary.overruns == 1
    for k, t, started in starts:
        assert t == pytest.approx(k * period, abs=1e-12)
        if k != 52:
            # Released on time: deadlines come from the tick count, so there is no drift.
            assert 0 <= started - (loop.start + k * period) < 5e-6
    # The late start is recorded against the slot it was due in (51): 1.5 periods.
    assert summary.lateness_max == pytest.approx(1.5 * period, abs=2e-5)
    assert summary.lateness_median < 5e-6


def test_stop_from_inside_a_tick():
    time = SimulatedTime()
    loop = RealtimeLoop(0.001, clock=time.clock, sleep=time.sleep, freeze_gc=False)
    summary = loop.run(lambda k, t: loop.stop() if k == 9 else None, duration=1.0)
    assert summary.ticks == 10


def test_short_real_run_freezes_the_collector_and_summarizes():
    enabled_inside = []
    buffer = np.zeros(16)

    def tick(k, t):
        enabled_inside.append(gc.isenabled())
        buffer[:] = t  # in place: no allocation in the tick

    loop = RealtimeLoop(1 / 270)
    summary = loop.run(tick, duration=0.3)
    assert not any(enabled_inside) and gc.isenabled()
    assert summary.ticks + summary.missed == round(0.3 * 270)
    assert summary.ticks == len(loop.lateness) == len(loop.work)
    assert 0 <= summary.lateness_median <= summary.lateness_p99 <= summary.lateness_max
    assert 0 < summary.cpu_share and summary.work_share < 1
    assert "ticks at 270 Hz" in summary.text()
    with pytest.raises(ValueError):
        RealtimeLoop(0.0)
