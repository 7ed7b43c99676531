"""The real-time tick allocates nothing in the steady state (issue 7, item 3).

``magman run --coils sim --camera sim`` as built by :func:`magman.runtime.app.build`, driven by the real
:class:`~magman.runtime.realtime.RealtimeLoop` on a simulated clock (so the test does not depend on the
machine's speed). After a warm-up, (1) the number of memory blocks the interpreter holds
(``sys.getallocatedblocks``) does not grow over a thousand ticks, and (2) each control block's step
(estimator, controller adapter, allocator) leaves tracemalloc's peak at most a few hundred bytes above
where it started: the Python objects of a call, no arrays (a (16,) float array alone is 256 bytes; the
blocks used to take 1.1-2.3 kB per step).
"""

from __future__ import annotations

import sys
import tracemalloc

import numpy as np
import pytest

from magman import config
from magman.io import RunLog
from magman.runtime.app import build

WARM_UP = 1500  # ticks: caches of numpy, numba and the run log fill during the first ~1400
MEASURED = 1000
TRACED = 150
STEP_PEAK_LIMIT = 1024  # bytes of transient memory one block step may take (Python objects only)


class SteppingClock:
    """A monotonic clock that moves 1 us per reading and by the requested time per sleep."""

    def __init__(self):
        self.now = 1000.0

    def __call__(self) -> float:
        self.now += 1e-6
        return self.now

    def sleep(self, seconds: float) -> None:
        self.now += max(seconds, 0.0)


@pytest.mark.parametrize("task", ["regulate", "oscillate-natural"])
def test_steady_state_tick_allocates_nothing(tmp_path, task):
    platform = config.load("filip2015")
    with RunLog.create(tmp_path, name="allocation", platform=platform, meta={}) as log:
        built = build(task, coils="sim", camera="sim", platform=platform, log=log, install_signals=False)
        hw = built.loop
        clock = SteppingClock()
        hw.loop.clock, hw.loop.sleep = clock, clock.sleep
        hw.driver.clock = clock  # the plant advances one control period per tick
        blocks: dict[str, int] = {}
        peaks: dict[str, list[int]] = {block.name: [] for block in hw.control}
        tick = hw._tick
        first_traced = WARM_UP + MEASURED

        def traced(block):
            step = block.step

            def measured_step(t, inputs):
                tracemalloc.reset_peak()
                start = tracemalloc.get_traced_memory()[0]
                outputs = step(t, inputs)
                peaks[block.name].append(tracemalloc.get_traced_memory()[1] - start)
                return outputs

            return measured_step

        def counting_tick(k, t):
            if k == WARM_UP:
                blocks["before"] = sys.getallocatedblocks()
            if k == first_traced:
                blocks["after"] = sys.getallocatedblocks()
                tracemalloc.start()
                for block in hw.control:
                    block.step = traced(block)
            tick(k, t)

        hw._tick = counting_tick
        try:
            result = hw.run(duration=(first_traced + TRACED) * hw.period)
        finally:
            tracemalloc.stop()
    assert result.cause is None, result.message
    assert result.ticks == first_traced + TRACED
    # (1) no growth: the collector is frozen and disabled during the run, so anything kept would count.
    assert abs(blocks["after"] - blocks["before"]) <= 20, blocks
    # (2) no arrays made per step by the magman.loop blocks the tick calls.
    for name, values in peaks.items():
        assert len(values) == TRACED
        assert np.median(values) <= STEP_PEAK_LIMIT and max(values) <= STEP_PEAK_LIMIT, (name, max(values))
    # The blocks publish the same arrays every step (preallocated outputs).
    estimate = hw.board["estimate"]
    assert estimate.position is hw.control[0]._estimate.position
    assert hw.board["excitation"] is built.loop.control[2].allocator._result.u
