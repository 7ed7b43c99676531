"""A real-time loop on an absolute schedule, with per-tick lateness recorded.

Tick k is due at ``start + k T``: deadlines come from the tick counter, never from "now + T", so
lateness does not accumulate into drift. Waiting sleeps until ``spin`` seconds before the deadline
(the OS wakes a sleeper 50 us to several ms late, depending on load) and busy-waits the rest, which
buys precise release at the cost of CPU for the spin window. A tick that starts a whole period late
skips the slots it missed (counted in ``missed``) rather than running a burst of stale ticks.

After set-up the garbage collector is frozen (everything allocated so far is moved out of its view)
and disabled, so no collection pause can land in a tick; the tick functions are expected not to
allocate arrays (preallocated buffers, in-place updates), and the lateness/work records here are
preallocated too. Both are restored when the loop ends.
"""

from __future__ import annotations

import gc
import math
import os
import time
from dataclasses import asdict, dataclass
from typing import Callable

import numpy as np

DEFAULT_SPIN = 0.0005
"""Seconds before a deadline at which the loop stops sleeping and spins."""


@dataclass(frozen=True)
class LatenessSummary:
    """How well a real-time run kept its schedule (all times in seconds).

    ``lateness`` is the delay between a tick's deadline and the moment its work started; ``work`` the
    time the tick function took; ``missed`` the number of whole slots skipped because a tick started
    more than one period late; ``overruns`` the ticks that ended after the next deadline;
    ``cpu_share`` the process CPU time over wall time (includes the spin-waits and other threads).
    """

    period: float
    ticks: int
    wall: float
    lateness_median: float
    lateness_p99: float
    lateness_max: float
    lateness_mean: float
    work_median: float
    work_p99: float
    work_max: float
    missed: int
    overruns: int
    cpu_share: float
    work_share: float

    def as_dict(self) -> dict[str, float]:
        return asdict(self)

    def text(self) -> str:
        us = 1e6
        return (
            f"{self.ticks} ticks at {1 / self.period:.0f} Hz over {self.wall:.2f} s: lateness median "
            f"{self.lateness_median * us:.0f} us, p99 {self.lateness_p99 * us:.0f} us, "
            f"max {self.lateness_max * us:.0f} us; "
            f"work median {self.work_median * us:.0f} us, p99 {self.work_p99 * us:.0f} us; missed {self.missed}, "
            f"overruns {self.overruns}; CPU {100 * self.cpu_share:.0f} % (work {100 * self.work_share:.0f} %)"
        )


def summarize(period: float, lateness: np.ndarray, work: np.ndarray, *, missed: int, overruns: int, wall: float,
              cpu: float) -> LatenessSummary:
    """Summary statistics of recorded lateness and work times."""
    if len(lateness) == 0:
        nan = math.nan
        return LatenessSummary(period, 0, wall, nan, nan, nan, nan, nan, nan, nan, missed, overruns,
                               cpu / wall if wall > 0 else nan, 0.0)
    return LatenessSummary(
        period=period,
        ticks=int(len(lateness)),
        wall=wall,
        lateness_median=float(np.median(lateness)),
        lateness_p99=float(np.percentile(lateness, 99)),
        lateness_max=float(np.max(lateness)),
        lateness_mean=float(np.mean(lateness)),
        work_median=float(np.median(work)),
        work_p99=float(np.percentile(work, 99)),
        work_max=float(np.max(work)),
        missed=int(missed),
        overruns=int(overruns),
        cpu_share=cpu / wall if wall > 0 else math.nan,
        work_share=float(np.sum(work)) / wall if wall > 0 else math.nan,
    )


class RealtimeLoop:
    """Call ``tick(k, t)`` at ``t = k * period`` on the wall clock (``time.monotonic``), k = 0, 1, ...

    Parameters
    ----------
    period : seconds between ticks (1/270 for the control loop).
    spin : seconds of busy-waiting before each deadline (0 = sleep only).
    freeze_gc : freeze and disable the garbage collector while running.
    capacity : most ticks recorded; a longer run keeps the statistics of the last ``capacity`` ticks.
    realtime_priority : try SCHED_FIFO and mlockall (need privileges; otherwise silently normal; see
        ``priority_raised`` and ``memory_locked`` after the run).

    clock, sleep : time source and sleep function (a test may pass simulated ones).

    ``stop()`` (from the tick or a signal handler) ends the run after the current tick.
    ``time_of_tick(k)`` is the wall-clock deadline of tick k once running; ``now()`` the loop time.
    """

    def __init__(self, period: float, *, spin: float = DEFAULT_SPIN, freeze_gc: bool = True,
                 capacity: int = 2_000_000, realtime_priority: bool = False,
                 clock: Callable[[], float] = time.monotonic, sleep: Callable[[float], None] = time.sleep):
        if not (period > 0 and math.isfinite(period)):
            raise ValueError(f"period = {period}: must be a positive number of seconds")
        self.period = float(period)
        self.spin = max(0.0, float(spin))
        self.freeze_gc = freeze_gc
        self.capacity = int(capacity)
        self.realtime_priority = realtime_priority
        self.clock = clock
        self.sleep = sleep
        self.start = math.nan
        self.running = False
        self.summary: LatenessSummary | None = None
        self.lateness = np.zeros(0)
        self.work = np.zeros(0)
        self.priority_raised = False
        self.memory_locked = False

    def stop(self) -> None:
        """End the run after the tick in progress (safe to call from a signal handler)."""
        self.running = False

    def now(self) -> float:
        """Seconds since the loop's tick 0 deadline."""
        return self.clock() - self.start

    def _raise_priority(self) -> None:
        """SCHED_FIFO and locked memory (no page faults in a tick), each if the OS allows it."""
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))
            self.priority_raised = True
        except (AttributeError, OSError, PermissionError):
            self.priority_raised = False
        try:
            import ctypes
            import ctypes.util

            libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
            current_and_future = 1 | 2  # MCL_CURRENT | MCL_FUTURE
            self.memory_locked = libc.mlockall(current_and_future) == 0
        except (OSError, AttributeError):
            self.memory_locked = False

    def _restore_priority(self) -> None:
        if self.priority_raised:
            try:
                os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
            except OSError:
                pass
        if self.memory_locked:
            try:
                import ctypes
                import ctypes.util

                ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6").munlockall()
            except OSError:
                pass

    def run(self, tick: Callable[[int, float], object], *, duration: float | None = None,
            ticks: int | None = None, on_start: Callable[[float], object] | None = None) -> LatenessSummary:
        """Run until ``ticks`` ticks, ``duration`` seconds, or :meth:`stop`; return the summary.

        ``on_start(start)`` is called once the set-up (collector frozen, priority) is done, with the
        wall-clock deadline of tick 0, one period ahead.
        """
        if ticks is None:
            ticks = math.ceil(duration / self.period - 1e-9) if duration is not None else None
        total = ticks if ticks is not None else self.capacity * 1_000_000
        slots = min(total, self.capacity) if ticks is not None else self.capacity
        lateness = np.zeros(slots)
        work = np.zeros(slots)
        period, spin, clock, sleep = self.period, self.spin, self.clock, self.sleep
        missed = overruns = 0
        recorded = 0
        gc_was_enabled = gc.isenabled()
        if self.realtime_priority:
            self._raise_priority()
        if self.freeze_gc:
            gc.collect()
            gc.freeze()
            gc.disable()
        self.running = True
        cpu_start = time.process_time()
        self.start = start = clock() + period  # one period to settle before tick 0
        if on_start is not None:
            on_start(start)
        k = 0
        try:
            while self.running and k < total:
                deadline = start + k * period
                remaining = deadline - clock()
                if remaining > spin:
                    sleep(remaining - spin)
                while clock() < deadline:
                    pass
                began = clock()
                late = began - deadline  # recorded as is, also when slots are skipped below
                if late >= period:
                    skipped = int(late // period)
                    if k + skipped >= total:
                        missed += total - k
                        break
                    missed += skipped
                    k += skipped
                    deadline = start + k * period
                tick(k, k * period)
                ended = clock()
                slot = recorded % slots
                lateness[slot] = late
                work[slot] = ended - began
                recorded += 1
                if ended > deadline + period:
                    overruns += 1
                k += 1
        finally:
            wall = clock() - start
            cpu = time.process_time() - cpu_start
            self.running = False
            if self.realtime_priority:
                self._restore_priority()
            if self.freeze_gc:
                gc.unfreeze()
                if gc_was_enabled:
                    gc.enable()
        kept = min(recorded, slots)
        if recorded > slots:  # ring buffer wrapped: put it back in time order
            order = np.roll(np.arange(slots), -(recorded % slots))
            lateness, work = lateness[order], work[order]
        self.lateness, self.work = lateness[:kept], work[:kept]
        self.summary = summarize(period, self.lateness, self.work, missed=missed, overruns=overruns,
                                 wall=max(wall, 0.0), cpu=cpu)
        return self.summary
