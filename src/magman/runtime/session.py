"""The wall-clock executor: a diagram against hardware (or the simulator) in real time, supervised and logged.

Every control tick (absolute schedule of :class:`~magman.runtime.realtime.RealtimeLoop`), the
diagram's due blocks step in order, exactly as the exact-clock :class:`~magman.loop.scheduler.Scheduler`
steps them, with the supervisor checking the signals as they appear::

    signals?  -> sensing blocks (camera; for --coils sim also the plant, caught up to now)
              -> supervisor: camera timeout, balls lost, region     (after the ``measurement`` producer)
              -> estimator -> supervisor: estimate vs measurement    (after the ``estimate`` producer)
              -> task controller -> allocator
              -> driver block: send(excitation) -> supervisor: link / device status (``driver_reply``)
              -> run-log rows (:class:`~magman.loop.recorder.LoopRecorder`, plus ``driver`` and ``timing``)

The blocks are the very ones the simulated loop runs on its exact clock (``magman.loop.stack``
builds the controller side for both); here ``t`` is the tick's scheduled time on the wall clock.
The diagram's wiring is checked and every block period must be a whole number of ticks (the tick
is the control period). Any exception trips the supervisor (coils off) and ends the run; so do its
other causes. Whatever happens, the driver is told ``all_off`` and closed in a ``finally`` before
:meth:`WallClockExecutor.run` returns or raises.

Channels: those of :mod:`magman.loop.channels` (``control``, ``coils``, ``camera``, and ``plant``
with a simulated plant), plus ``driver`` (t, ok, status, round_trip, i0..i{K-1}) and ``timing``
(t, lateness, work).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from magman.loop.diagram import Diagram
from magman.loop.recorder import LoopRecorder

from .realtime import DEFAULT_SPIN, LatenessSummary, RealtimeLoop
from .supervisor import SafetyLimits, Supervisor

TIMING_COLUMNS = ("t", "lateness", "work")
PLANT_BATCH = 12
"""Plant rows gathered before their heights are computed in one batch and logged (12 ticks = 44 ms at
270 Hz, within the run log's 0.1 s crash-safety promise)."""


class WallClockPlantBlock:
    """The simulated plant seen through a :class:`~magman.runtime.driver.SimulatedCoilDriver`.

    Each step first advances the plant to the present wall-clock moment with the weights the driver
    holds (``driver.sync()``), then publishes ``plant_state``, ``plant_time`` (in loop time) and
    ``escaped`` for the camera block and the recorder.
    """

    name = "plant"
    inputs: tuple[str, ...] = ()
    outputs = ("plant_state", "plant_time", "escaped")
    hardware = True

    def __init__(self, driver: Any, period: float):
        from magman.loop.blocks import exact_period

        self.driver = driver
        self.simulator = driver.plant
        self.period = exact_period(period)
        self._offset = 0.0

    def reset(self) -> None:
        """The plant runs on the wall clock: it is not rewound."""

    def start(self, loop_start: float) -> None:
        """The loop's clock starts at monotonic ``loop_start``: plant time maps to loop time from now."""
        self._offset = (time.monotonic() - loop_start) - self.simulator.t

    def initial_outputs(self) -> dict[str, Any]:
        return {"plant_state": self.simulator.states, "plant_time": 0.0, "escaped": self.simulator.escaped}

    def step(self, t: float, inputs: Any) -> dict[str, Any]:
        self.driver.sync()
        simulator = self.simulator
        return {"plant_state": simulator.states, "plant_time": simulator.t + self._offset, "escaped": simulator.escaped}

    def centre_heights(self, states: np.ndarray) -> np.ndarray:
        from magman.dynamics.simulate import centre_points

        return centre_points(self.simulator.system, np.asarray(states, dtype=float))[..., 2]

    def summary(self) -> dict:
        return {"contacts": int(self.simulator.contacts), "min_distance": float(self.simulator.min_distance),
                "escaped": self.simulator.escaped.copy()}


class DriverBlock:
    """The coil driver as the diagram's last block: sends the excitations, publishes the reply."""

    name = "driver"
    inputs = ("excitation",)
    outputs = ("driver_reply",)
    hardware = True

    def __init__(self, driver: Any, period: float):
        from magman.loop.blocks import exact_period

        self.driver = driver
        self.period = exact_period(period)
        self._published: dict[str, Any] = {}

    def reset(self) -> None:
        """A driver has no state to rewind."""

    def initial_outputs(self) -> dict[str, Any]:
        return {}

    def step(self, t: float, inputs: Any) -> dict[str, Any]:
        self._published["driver_reply"] = self.driver.send(inputs["excitation"])
        return self._published


@dataclass
class SessionResult:
    """What a wall-clock run ended with."""

    timing: LatenessSummary
    ticks: int
    cause: str | None
    """None when the run ended by its duration, else the supervisor's cause."""
    message: str
    trip_time: float
    off_latency: float
    """Wall seconds from the supervisor deciding to the all-off being confirmed (NaN if not tripped)."""
    metrics: dict[str, Any] = field(default_factory=dict)


def _is_hardware(block: Any) -> bool:
    return bool(getattr(block, "hardware", False)) or hasattr(block, "capture")


class WallClockExecutor:
    """A diagram, a coil driver and a supervisor on the wall clock.

    Parameters
    ----------
    platform : the nominal platform.
    driver : a :class:`~magman.runtime.driver.CoilDriver` (opened by ``run``).
    blocks : Diagram or sequence of blocks
        Sensing, control and, last, a :class:`DriverBlock` of ``driver`` (added when missing).
    rate : control rate (Hz): the tick; default ``platform.rates.control``.
    limits : :class:`SafetyLimits` (default :meth:`SafetyLimits.for_platform`).
    log : a :class:`magman.io.RunLog` (optional; channels are created here).
    spin : busy-wait before each deadline (s).
    frame_rate : camera rate for the camera timeout (default ``platform.camera.rate``).
    install_signals : take over SIGINT/SIGTERM while running (main thread only).
    realtime_priority : ask for SCHED_FIFO and locked memory (best effort, reported in the metrics).
    """

    def __init__(self, platform: Any, driver: Any, blocks, *, rate: float | None = None,
                 limits: SafetyLimits | None = None, log: Any = None, spin: float = DEFAULT_SPIN,
                 frame_rate: float | None = None, install_signals: bool = True, realtime_priority: bool = False):
        from magman.loop.blocks import period_from_rate

        self.platform = platform
        self.driver = driver
        self.rate = float(rate if rate is not None else platform.rates.control)
        self.period = 1.0 / self.rate
        blocks = list(blocks.blocks if isinstance(blocks, Diagram) else blocks)
        if not any(isinstance(b, DriverBlock) for b in blocks):
            blocks.append(DriverBlock(driver, period_from_rate(self.rate)))
        self.diagram = Diagram(blocks, base_period=period_from_rate(self.rate))
        self.blocks = self.diagram.blocks
        # the controller side: what follows the camera (the measurement's producer), the driver excepted
        camera = self.diagram.producer("measurement")
        after = self.blocks[self.blocks.index(camera) + 1:] if camera in self.blocks else self.blocks
        self.control = [b for b in after if not _is_hardware(b)]
        self.log = log
        self.loop = RealtimeLoop(self.period, spin=spin, realtime_priority=realtime_priority)
        self.frame_period = 1.0 / float(frame_rate if frame_rate is not None else platform.camera.rate)
        self.recorder = LoopRecorder.for_diagram(self.diagram, capacity=64, coil_count=int(driver.coil_count))
        self.ball_count = self.recorder.ball_count
        self.limits = limits if limits is not None else SafetyLimits.for_platform(platform)
        self.supervisor = Supervisor(driver, frame_period=self.frame_period, limits=self.limits, log=log,
                                     on_trip=self.loop.stop, ball_count=self.ball_count)
        self.install_signals = install_signals
        self.board: dict[str, Any] = self.diagram.initial_board()
        self.coil_count = int(driver.coil_count)
        self._camera = self.diagram.producer("measurement")
        self._estimator = self.diagram.producer("estimate")
        self._simulator = next((b.simulator for b in self.blocks if isinstance(b, WallClockPlantBlock)), None)
        self.ticks = 0
        self.tick_started = math.nan
        """Wall-clock (monotonic) start of the latest tick, for tests of the reaction time."""

    # -- logging ------------------------------------------------------------------------------------------
    def _open_channels(self) -> None:
        K = self.coil_count
        self._rows = {"driver": np.zeros(4 + K), "timing": np.zeros(len(TIMING_COLUMNS))}
        self.recorder.reset(self.board, 0.0)
        self._plant_table = self.recorder.tables.get("plant")
        self._channels: dict[str, Any] = {}
        if self.log is None:
            return
        log = self.log
        self._channels = self.recorder.open_channels(log)
        self._channels["driver"] = log.channel("driver", ("t", "ok", "status", "round_trip",
                                                          *(f"i{k}" for k in range(K))))
        self._channels["timing"] = log.channel("timing", TIMING_COLUMNS)

    def _record(self, t: float, reply: Any, lateness: float, work: float) -> None:
        channels, rows = self._channels, self._rows
        if not channels:
            return
        recorder = self.recorder
        recorder.record(t, self.board)
        plant = self._plant_table
        # the plant rows wait for a batch (their heights are computed together), the others go now
        recorder.flush(channels, keep=False, hold=("plant",) if plant is not None and
                       plant.count - plant.flushed < PLANT_BATCH else ())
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
        reply = None
        where = "sensing"
        camera, estimator = self._camera, self._estimator
        try:
            for block in self.diagram.due(k):
                where = block.name
                outputs = block.step(t, board)
                if outputs:
                    board.update(outputs)
                if block is camera:
                    measurement = board["measurement"]
                    if measurement.sequence > self._last_sequence:
                        fresh = measurement
                        self._last_sequence = measurement.sequence
                    if supervisor.check_camera(t, fresh):
                        return
                elif block is estimator:
                    if supervisor.check_estimate(t, board["estimate"], fresh):
                        return
                elif isinstance(block, DriverBlock):
                    reply = board["driver_reply"]
                    if supervisor.check_reply(t, reply):
                        break
        except Exception as error:
            supervisor.check_exception(t, where, error)
            return
        self._record(t, reply, lateness, time.monotonic() - began)
        if self.log is not None:
            self.log.flush()  # every row of this tick is in the kernel (kill -9 safe) before the next one

    # -- running ------------------------------------------------------------------------------------------
    def _synthetic_measurement(self, i: int, t: float):
        from magman.loop.blocks import Measurement

        B = self.ball_count
        spread = np.column_stack([0.01 + 0.03 * np.cos(2 * np.pi * np.arange(B) / B) * (B > 1),
                                  0.005 + 0.03 * np.sin(2 * np.pi * np.arange(B) / B) * (B > 1)])
        return Measurement(i, t - 0.02, t, spread + 1e-4 * i)

    def warm_up(self, ticks: int = 5) -> float:
        """Step the control blocks (and a copy of a simulated plant or camera) before the clock starts;
        returns the seconds it took.

        Just-in-time compilation (numba), cache loading and first-call costs otherwise land in the first
        ticks (seconds, not microseconds) and the supervisor rightly stops a loop that stalls. The blocks
        are reset afterwards (the :class:`magman.loop.blocks.Block` contract), so the run starts clean.
        """
        import copy

        started = time.monotonic()
        board = self.diagram.initial_board()
        steppers = self.control
        for i in range(ticks):
            t = i * self.period
            board["measurement"] = self._synthetic_measurement(i, t)
            for block in steppers:
                outputs = block.step(t, board)
                if outputs:
                    board.update(outputs)
        # the recorder's kernels compile here, not in tick 0
        scratch = LoopRecorder.for_diagram(self.diagram, capacity=16, coil_count=self.coil_count)
        scratch.reset(board, 0.0)
        for i in range(2):
            scratch.record(i * self.period, board)
        scratch.fill_heights()
        for block in steppers:
            block.reset()
        for block in self.blocks:
            capture = getattr(block, "capture", None)
            if capture is not None and hasattr(capture, "prime"):
                capture.prime()
            if isinstance(block, WallClockPlantBlock):
                try:
                    simulator = copy.deepcopy(block.simulator)
                    simulator.advance(self.period, np.zeros(self.coil_count))
                    board["plant_state"], board["escaped"] = simulator.states, simulator.escaped
                    block.centre_heights(simulator.states[None])  # logged in batches; its first call compiles
                except Exception:  # a plant that cannot be copied simply compiles in its first tick
                    pass
            elif not _is_hardware(block) and "plant_state" in block.inputs and "plant_state" in board:
                try:  # e.g. the simulated camera block: a copy steps over a few ticks
                    twin = copy.deepcopy(block)
                    for i in range(2 * ticks):
                        twin.step(i * self.period, board)
                except Exception:
                    pass
        self.board.clear()
        self.board.update(self.diagram.initial_board())
        return time.monotonic() - started

    def _on_start(self, start: float) -> None:
        """The clock starts: a simulated plant and the camera thread start their time now."""
        restart = getattr(self.driver, "restart_clock", None)
        if restart is not None:
            restart()
        for block in self.blocks:
            if isinstance(block, WallClockPlantBlock):
                block.start(start)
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
                self.log.event(0.0, "start", f"real-time loop at {self.rate:g} Hz", rate=self.rate,
                               balls=self.ball_count)
            timing = self.loop.run(self._tick, duration=duration, on_start=self._on_start)
        finally:
            off = self.driver.all_off()
            if self._channels:
                self.recorder.flush(self._channels, keep=False)
            try:
                self.driver.close()
            finally:
                for block in self.blocks:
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
                "ball_count": self.ball_count,
                "fail_safe": supervisor.cause,
                "fail_safe_message": supervisor.message,
                "fail_safe_time": supervisor.trip_time,
                "fail_safe_off_latency": supervisor.off_latency,
                "final_all_off_ok": bool(off.ok),
                "realtime_priority": self.loop.priority_raised,
                "memory_locked": self.loop.memory_locked,
                **{f"timing_{key}": value for key, value in timing.as_dict().items()},
                **supervisor.link_metrics(getattr(self.driver, "link_counts", dict)()),
            },
        )
        if self.log is not None:
            link = {key[5:]: value for key, value in result.metrics.items() if key.startswith("link_")}
            if link["failures"] or link.get("crc") or link.get("late"):
                self.log.event(self.loop.now(), "link-health", f"{link['failures']} of {link['commands']} commands "
                               f"without a valid reply, {link.get('crc', 0)} frames with a bad CRC, "
                               f"{link.get('late', 0)} late replies", **link)
            self.log.event(self.loop.now(), "stop", supervisor.message or "duration reached",
                           cause=supervisor.cause, coils_off_confirmed=bool(off.ok))
            self.log.write_metrics(result.metrics)
        return result


class SteppingClock:
    """A simulated monotonic clock: 1 us passes per reading, a sleep adds the time asked for.

    Lets :class:`WallClockExecutor` run its real schedule as fast as the machine allows (tests, benchmarks).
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


def measure_tick_allocation(loop: WallClockExecutor, *, warm_up: int = 1500, measured: int = 1000,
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
