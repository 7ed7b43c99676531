"""The closed loop against hardware (or the simulator) on the wall clock, supervised and logged.

Every control tick (absolute schedule of :class:`~magman.runtime.realtime.RealtimeLoop`)::

    signals?  -> sensing blocks (camera; for --coils sim also the plant, caught up to now)
              -> supervisor: camera timeout, ball lost, region
              -> control blocks (estimator -> task controller -> allocator: ``magman.loop`` blocks)
              -> supervisor: estimate vs measurement
              -> driver.send(excitation) -> supervisor: link / device status
              -> run-log rows

The blocks are the very ones the simulated loop (``magman.loop``) runs on its exact fake clock; here
``t`` is the tick's scheduled time on the wall clock. Any exception trips the supervisor (coils off)
and ends the run; so do its other causes. Whatever happens, the driver is told ``all_off`` and closed
in a ``finally`` before :meth:`HardwareLoop.run` returns or raises.

Channels written to the run log (same names and columns as ``magman.loop.runner`` where they overlap):
``control`` (t, x_est, y_est, vx_est, vy_est, fx_desired, fy_desired, fx_applied, fy_applied, status),
``coils`` (t, u0..u{K-1}), ``camera`` (arrival, time, sequence, x, y), ``driver`` (t, ok, status,
round_trip, i0..i{K-1}), ``timing`` (t, lateness, work), and with a simulated plant ``plant``
(t, x, y, vx, vy, s, z).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from magman.loop.components import status_code

from .realtime import DEFAULT_SPIN, LatenessSummary, RealtimeLoop
from .supervisor import SafetyLimits, Supervisor

CONTROL_COLUMNS = ("t", "x_est", "y_est", "vx_est", "vy_est", "fx_desired", "fy_desired", "fx_applied", "fy_applied",
                   "status")
CAMERA_COLUMNS = ("arrival", "time", "sequence", "x", "y")
PLANT_COLUMNS = ("t", "x", "y", "vx", "vy", "s", "z")
TIMING_COLUMNS = ("t", "lateness", "work")
PLANT_BATCH = 12
"""Plant rows gathered before their heights are computed in one batch and logged (12 ticks = 44 ms at
270 Hz, within the run log's 0.1 s crash-safety promise)."""


class WallClockPlantBlock:
    """The simulated plant seen through a :class:`~magman.runtime.driver.SimulatedCoilDriver`.

    Each step first advances the plant to the present wall-clock moment with the weights the driver
    holds (``driver.sync()``), then publishes ``plant_state`` and ``escaped`` for the camera block.
    """

    name = "plant"
    inputs: tuple[str, ...] = ()
    outputs = ("plant_state", "escaped")

    def __init__(self, driver: Any, period: float):
        from magman.loop.blocks import exact_period

        self.driver = driver
        self.simulator = driver.plant
        self.period = exact_period(period)

    def reset(self) -> None:
        """The plant runs on the wall clock: it is not rewound."""

    def initial_outputs(self) -> dict[str, Any]:
        return {"plant_state": self.simulator.states, "escaped": self.simulator.escaped}

    def step(self, t: float, inputs: Any) -> dict[str, Any]:
        self.driver.sync()
        return {"plant_state": self.simulator.states, "escaped": self.simulator.escaped}


@dataclass
class SessionResult:
    """What a hardware run ended with."""

    timing: LatenessSummary
    ticks: int
    cause: str | None
    """None when the run ended by its duration, else the supervisor's cause."""
    message: str
    trip_time: float
    off_latency: float
    """Wall seconds from the supervisor deciding to the all-off being confirmed (NaN if not tripped)."""
    metrics: dict[str, Any] = field(default_factory=dict)


class HardwareLoop:
    """Sensing and control blocks, a coil driver and a supervisor on the wall clock.

    Parameters
    ----------
    platform : the nominal platform.
    driver : a :class:`~magman.runtime.driver.CoilDriver` (opened by ``run``).
    sensing : blocks that produce ``measurement`` (and, for a simulated plant, ``plant_state``).
    control : blocks from ``measurement`` to ``excitation`` (estimator, controller, allocator).
    rate : control rate (Hz), default ``platform.rates.control``.
    limits : :class:`SafetyLimits` (default :meth:`SafetyLimits.for_platform`).
    log : a :class:`magman.io.RunLog` (optional; channels are created here).
    spin : busy-wait before each deadline (s).
    frame_rate : camera rate for the camera timeout (default ``platform.camera.rate``).
    install_signals : take over SIGINT/SIGTERM while running (main thread only).
    realtime_priority : ask for SCHED_FIFO and locked memory (best effort, reported in the metrics).
    """

    def __init__(self, platform: Any, driver: Any, sensing: Sequence[Any], control: Sequence[Any], *,
                 rate: float | None = None, limits: SafetyLimits | None = None, log: Any = None,
                 spin: float = DEFAULT_SPIN, frame_rate: float | None = None, install_signals: bool = True,
                 realtime_priority: bool = False):
        self.platform = platform
        self.driver = driver
        self.sensing = list(sensing)
        self.control = list(control)
        self.rate = float(rate if rate is not None else platform.rates.control)
        self.period = 1.0 / self.rate
        self.log = log
        self.loop = RealtimeLoop(self.period, spin=spin, realtime_priority=realtime_priority)
        self.frame_period = 1.0 / float(frame_rate if frame_rate is not None else platform.camera.rate)
        self.limits = limits if limits is not None else SafetyLimits.for_platform(platform)
        self.supervisor = Supervisor(driver, frame_period=self.frame_period, limits=self.limits, log=log,
                                     on_trip=self.loop.stop)
        self.install_signals = install_signals
        self.board: dict[str, Any] = {}
        for block in self.sensing + self.control:
            self.board.update(block.initial_outputs())
        self.coil_count = int(driver.coil_count)
        self.ticks = 0
        self.tick_started = math.nan
        """Wall-clock (monotonic) start of the latest tick, for tests of the reaction time."""

    # -- logging ------------------------------------------------------------------------------------------
    def _open_channels(self) -> None:
        K = self.coil_count
        self._rows = {
            "control": np.zeros(len(CONTROL_COLUMNS)),
            "coils": np.zeros(1 + K),
            "camera": np.zeros(len(CAMERA_COLUMNS)),
            "driver": np.zeros(4 + K),
            "timing": np.zeros(len(TIMING_COLUMNS)),
            "plant": np.zeros((PLANT_BATCH, len(PLANT_COLUMNS))),
        }
        self._plant_rows = 0
        self._channels = {}
        self._simulator = next((b.simulator for b in self.sensing if isinstance(b, WallClockPlantBlock)), None)
        if self.log is None:
            return
        log = self.log
        self._channels = {
            "control": log.channel("control", CONTROL_COLUMNS),
            "coils": log.channel("coils", ("t", *(f"u{k}" for k in range(K)))),
            "camera": log.channel("camera", CAMERA_COLUMNS),
            "driver": log.channel("driver", ("t", "ok", "status", "round_trip", *(f"i{k}" for k in range(K)))),
            "timing": log.channel("timing", TIMING_COLUMNS),
        }
        if self._simulator is not None:
            from magman.loop.runner import batch_heights

            self._channels["plant"] = log.channel("plant", PLANT_COLUMNS)
            simulator = self._simulator
            self._plant_heights = batch_heights(lambda: simulator)

    def _record(self, t: float, fresh: Any, reply: Any, lateness: float, work: float) -> None:
        channels, rows, board = self._channels, self._rows, self.board
        if not channels:
            return
        estimate = board.get("estimate")
        row = rows["control"]
        row[0] = t
        if estimate is not None:
            row[1:3] = estimate.position
            row[3:5] = estimate.velocity
        row[5:7] = board.get("force_desired", (math.nan, math.nan))
        row[7:9] = board.get("force_applied", (math.nan, math.nan))
        status = board.get("allocation_status", "off")
        row[9] = -1 if status == "off" else status_code(status)
        channels["control"].append(row)
        row = rows["coils"]
        row[0] = t
        row[1:] = board.get("excitation", 0.0)
        channels["coils"].append(row)
        if fresh is not None:
            row = rows["camera"]
            row[0] = fresh.arrival
            row[1] = fresh.time
            row[2] = fresh.sequence
            row[3:5] = fresh.positions[0]
            channels["camera"].append(row)
        if reply is not None:
            row = rows["driver"]
            row[0] = t
            row[1] = reply.ok
            row[2] = reply.status
            row[3] = reply.round_trip
            row[4:] = reply.currents
            channels["driver"].append(row)
        row = rows["timing"]
        row[0], row[1], row[2] = t, lateness, work
        channels["timing"].append(row)
        if self._simulator is not None:
            row = rows["plant"][self._plant_rows]
            # The plant's own time in loop time (it runs on the wall clock since the driver opened).
            row[0] = self._simulator.t - self._plant_origin + (self._opened_at - self.loop.start)
            row[1:6] = self._simulator.states[0]
            if self._plant_heights is None:
                row[6] = self._simulator.positions3[0, 2]
            self._plant_rows += 1
            if self._plant_rows == PLANT_BATCH:
                self._flush_plant_rows()

    def _flush_plant_rows(self) -> None:
        """Log the gathered plant rows, their heights z computed in one batch."""
        count = self._plant_rows
        if not count or "plant" not in self._channels:
            return
        batch = self._rows["plant"][:count]
        if self._plant_heights is not None:
            batch[:, 6] = self._plant_heights(batch[:, 1:6])
        self._channels["plant"].extend(batch)
        self._plant_rows = 0

    # -- the tick -----------------------------------------------------------------------------------------
    def _tick(self, k: int, t: float) -> None:
        began = time.monotonic()
        self.tick_started = began
        lateness = began - (self.loop.start + t)
        supervisor, board = self.supervisor, self.board
        self.ticks += 1
        if supervisor.check_signals(t):
            return
        fresh = None
        where = "sensing"
        try:
            for block in self.sensing:
                where = block.name
                outputs = block.step(t, board)
                if outputs:
                    board.update(outputs)
            measurement = board.get("measurement")
            if measurement is not None and measurement.sequence > self._last_sequence:
                fresh = measurement
                self._last_sequence = measurement.sequence
            if supervisor.check_camera(t, fresh):
                return
            for block in self.control:
                where = block.name
                outputs = block.step(t, board)
                if outputs:
                    board.update(outputs)
            if "estimate" in board and supervisor.check_estimate(t, board["estimate"], fresh):
                return
            where = "driver"
            reply = self.driver.send(board["excitation"])
        except Exception as error:
            supervisor.check_exception(t, where, error)
            return
        supervisor.check_reply(t, reply)
        self._record(t, fresh, reply, lateness, time.monotonic() - began)
        if self.log is not None:
            self.log.flush()  # every row of this tick is in the kernel (kill -9 safe) before the next one

    # -- running ------------------------------------------------------------------------------------------
    def warm_up(self, ticks: int = 5) -> float:
        """Step the control blocks (and a copy of a simulated plant, a first camera frame) before the clock
        starts; returns the seconds it took.

        Just-in-time compilation (numba), cache loading and first-call costs otherwise land in the first
        ticks (seconds, not microseconds) and the supervisor rightly stops a loop that stalls. The blocks
        are reset afterwards (the :class:`magman.loop.blocks.Block` contract), so the run starts clean.
        """
        import copy

        from magman.loop.blocks import Measurement

        started = time.monotonic()
        board: dict[str, Any] = {}
        for block in self.sensing + self.control:
            board.update(block.initial_outputs())
        position = np.array([[0.01, 0.005]])
        for i in range(ticks):
            t = i * self.period
            board["measurement"] = Measurement(i, t - 0.02, t, position + 1e-4 * i)
            for block in self.control:
                outputs = block.step(t, board)
                if outputs:
                    board.update(outputs)
        for block in self.control:
            block.reset()
        for block in self.sensing:
            capture = getattr(block, "capture", None)
            if capture is not None and hasattr(capture, "prime"):
                capture.prime()
            if isinstance(block, WallClockPlantBlock):
                try:
                    simulator = copy.deepcopy(block.simulator)
                    simulator.advance(self.period, np.zeros(self.coil_count))
                    board["plant_state"], board["escaped"] = simulator.states, simulator.escaped
                    simulator.positions3  # noqa: B018 (logged every tick; its first call compiles)
                except Exception:  # a plant that cannot be copied simply compiles in its first tick
                    pass
            elif capture is None and "plant_state" in board:
                try:  # e.g. the simulated camera block: a copy steps over a few ticks
                    twin = copy.deepcopy(block)
                    for i in range(2 * ticks):
                        twin.step(i * self.period, board)
                except Exception:
                    pass
        for block in self.sensing + self.control:
            self.board.update(block.initial_outputs())
        return time.monotonic() - started

    def _on_start(self, start: float) -> None:
        """The clock starts: a simulated plant and the camera thread start their time now."""
        restart = getattr(self.driver, "restart_clock", None)
        if restart is not None:
            restart()
        self._opened_at = time.monotonic()
        self._plant_origin = self._simulator.t if self._simulator is not None else 0.0
        for block in self.sensing:
            capture = getattr(block, "capture", None)
            if capture is not None and hasattr(capture, "start"):
                capture.realtime_priority = self.loop.realtime_priority
                capture.start(start)  # measurement times in loop time: tick 0 is at `start`

    def run(self, duration: float | None = None) -> SessionResult:
        """Run until ``duration`` (s), a supervisor trip, or a signal. The coils are off when it returns."""
        supervisor = self.supervisor
        self._last_sequence = -1
        self._open_channels()
        if self.install_signals:
            supervisor.install()
        try:
            self.warm_up_seconds = self.warm_up() if self.control else 0.0
            self.driver.open()
            if self.log is not None:
                # Rows are flushed at the end of each tick instead (see RunLog.stop_background_flush).
                self.log.stop_background_flush()
            supervisor.start(0.0)
            if self.log is not None:
                self.log.event(0.0, "start", f"real-time loop at {self.rate:g} Hz", rate=self.rate)
            timing = self.loop.run(self._tick, duration=duration, on_start=self._on_start)
        finally:
            off = self.driver.all_off()
            self._flush_plant_rows()
            try:
                self.driver.close()
            finally:
                for block in self.sensing:
                    capture = getattr(block, "capture", None)
                    if capture is not None and hasattr(capture, "stop"):
                        capture.stop()
                if self.install_signals:
                    supervisor.uninstall()
        result = SessionResult(
            timing=timing,
            ticks=self.ticks,
            cause=supervisor.cause,
            message=supervisor.message,
            trip_time=supervisor.trip_time,
            off_latency=supervisor.off_latency,
            metrics={
                "ticks": self.ticks,
                "fail_safe": supervisor.cause,
                "fail_safe_message": supervisor.message,
                "fail_safe_time": supervisor.trip_time,
                "fail_safe_off_latency": supervisor.off_latency,
                "final_all_off_ok": bool(off.ok),
                "realtime_priority": self.loop.priority_raised,
                "memory_locked": self.loop.memory_locked,
                **{f"timing_{key}": value for key, value in timing.as_dict().items()},
            },
        )
        if self.log is not None:
            self.log.event(self.loop.now(), "stop", supervisor.message or "duration reached",
                           cause=supervisor.cause, coils_off_confirmed=bool(off.ok))
            self.log.write_metrics(result.metrics)
        return result



class SteppingClock:
    """A simulated monotonic clock: 1 us passes per reading, a sleep adds the time asked for.

    Lets :class:`HardwareLoop` run its real schedule as fast as the machine allows (tests, benchmarks).
    """

    def __init__(self, start: float = 1000.0):
        self.now = float(start)

    def __call__(self) -> float:
        self.now += 1e-6
        return self.now

    def sleep(self, seconds: float) -> None:
        self.now += max(seconds, 0.0)


@dataclass
class TickAllocation:
    """What :func:`measure_tick_allocation` found (``peaks``: bytes per control-block step)."""

    result: SessionResult
    growth: int
    """Change of ``sys.getallocatedblocks()`` over the measured ticks."""
    peaks: dict[str, list[int]]


def measure_tick_allocation(loop: HardwareLoop, *, warm_up: int = 1500, measured: int = 1000,
                            traced: int = 150) -> TickAllocation:
    """Run ``loop`` (built with a simulated driver) on a :class:`SteppingClock` and measure allocation.

    After ``warm_up`` ticks (numpy, numba and run-log caches fill during the first ~1400), the growth of
    the interpreter's allocated memory blocks over ``measured`` ticks (the collector is frozen and
    disabled by the real-time loop, so anything a tick keeps counts), then for ``traced`` ticks
    tracemalloc's transient peak of every control block's step (bytes above the memory in use when the
    step began: the Python objects of the call, plus any array it makes).
    """
    import sys
    import tracemalloc

    clock = SteppingClock()
    loop.loop.clock, loop.loop.sleep = clock, clock.sleep
    if hasattr(loop.driver, "clock"):
        loop.driver.clock = clock  # a simulated plant then advances one control period per tick
    counts: dict[str, int] = {}
    peaks: dict[str, list[int]] = {block.name: [] for block in loop.control}
    tick = loop._tick
    first_traced = warm_up + measured

    def traced_step(block):
        step = block.step

        def measured_step(t, inputs):
            tracemalloc.reset_peak()
            start = tracemalloc.get_traced_memory()[0]
            outputs = step(t, inputs)
            peaks[block.name].append(tracemalloc.get_traced_memory()[1] - start)
            return outputs

        return measured_step

    def counting_tick(k: int, t: float) -> None:
        if k == warm_up:
            counts["before"] = sys.getallocatedblocks()
        if k == first_traced:
            counts["after"] = sys.getallocatedblocks()
            tracemalloc.start()
            for block in loop.control:
                block.step = traced_step(block)
        tick(k, t)

    loop._tick = counting_tick
    try:
        result = loop.run(duration=(first_traced + traced) * loop.period)
    finally:
        tracemalloc.stop()
        del loop._tick
        for block in loop.control:
            block.__dict__.pop("step", None)
    growth = counts.get("after", 0) - counts.get("before", 0)
    return TickAllocation(result, growth, peaks)
