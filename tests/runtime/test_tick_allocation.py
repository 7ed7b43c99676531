"""The real-time tick allocates nothing in the steady state (issue 7, item 3).

``magman run --coils sim --camera sim`` as built by :func:`magman.runtime.app.build`, driven by the real
:class:`~magman.runtime.realtime.RealtimeLoop` on a simulated clock (so the test does not depend on the
machine's speed), measured by :func:`magman.runtime.session.measure_tick_allocation`: after a warm-up,
(1) the number of memory blocks the interpreter holds (``sys.getallocatedblocks``) does not grow over a
thousand ticks, and (2) each control block's step (estimator, controller adapter, allocator) leaves
tracemalloc's peak at most a few hundred bytes above where it started: the Python objects of a call,
no arrays (a (16,) float array alone is 256 bytes; the blocks used to take 1.1-2.3 kB per step).
"""

from __future__ import annotations

import numpy as np
import pytest

from magman import config
from magman.actuation import Allocator
from magman.io import RunLog
from magman.runtime.app import build
from magman.runtime.session import measure_tick_allocation

STEP_PEAK_LIMIT = 1024  # bytes of transient memory one block step may take (Python objects only)


@pytest.mark.parametrize("task", ["regulate", "oscillate-natural"])
def test_steady_state_tick_allocates_nothing(tmp_path, task):
    platform = config.load("filip2015")
    with RunLog.create(tmp_path, name="allocation", platform=platform, meta={}) as log:
        built = build(task, coils="sim", camera="sim", platform=platform, log=log, install_signals=False)
        found = measure_tick_allocation(built.loop, warm_up=1500, measured=1000, traced=150)
    assert found.result.cause is None, found.result.message
    assert found.result.ticks == 2650
    # (1) no growth: the collector is frozen and disabled during the run, so anything kept would count.
    assert abs(found.growth) <= 20, found.growth
    # (2) no arrays made per step by the magman.loop blocks the tick calls.
    for name, values in found.peaks.items():
        assert len(values) == 150
        assert max(values) <= STEP_PEAK_LIMIT, (name, max(values))
    # The blocks publish the same arrays every step (preallocated outputs).
    hw = built.loop
    assert hw.board["estimate"].position is hw.control[0]._estimate.position
    assert hw.board["excitation"] is hw.control[2].allocator._result.u


def test_an_allocator_that_returns_fresh_arrays_is_caught(tmp_path):
    platform = config.load("filip2015")
    with RunLog.create(tmp_path, name="allocation", platform=platform, meta={}) as log:
        built = build("regulate", coils="sim", camera="sim", platform=platform, log=log, install_signals=False)
        built.loop.control[2].allocator = Allocator(platform, 1)  # reuse_results=False: new arrays per solve
        found = measure_tick_allocation(built.loop, warm_up=300, measured=10, traced=50)
    assert np.median(found.peaks["allocator"]) > STEP_PEAK_LIMIT


def test_the_tick_allocates_nothing_while_the_no_slip_cap_binds(tmp_path):
    from magman.io import open_run
    from magman.loop.channels import status_code

    platform = config.load("filip2015")
    assert platform.allocation.no_slip_cap  # on by default
    # The allocator believes in a smooth surface, so its cap scales the oscillation's forces down; the
    # plant keeps the preset's friction, so the ball never slips (a slipping plant keeps an event per slip).
    smooth = config.replace(platform, plant={"static_friction": 0.005, "kinetic_friction": 0.004})
    with RunLog.create(tmp_path, name="allocation", platform=platform, meta={}) as log:
        built = build("oscillate-natural", coils="sim", camera="sim", platform=platform, log=log,
                      install_signals=False)
        built.loop.control[2].allocator = Allocator(smooth, 1, reuse_results=True, no_slip=True)
        found = measure_tick_allocation(built.loop, warm_up=1500, measured=1000, traced=150)
        folder = log.folder
    assert found.result.cause is None, found.result.message
    assert not built.simulator.events
    codes = open_run(folder).channels["control"]["status"]
    capped = int(np.sum(codes[1500:] == status_code("slip-capped")))
    assert capped >= 500, capped  # the cap binds through the measured ticks
    assert abs(found.growth) <= 20, found.growth
    assert max(found.peaks["allocator"]) <= STEP_PEAK_LIMIT, max(found.peaks["allocator"])
