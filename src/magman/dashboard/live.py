"""The loop the page watches and steers: any scenario on the wall-clock executor, in its own thread.

:func:`attach` gives a built wall-clock loop (``magman.runtime.app.build``) the dashboard's two blocks
(:class:`~magman.dashboard.tap.CoilGate` before the driver, :class:`~magman.dashboard.tap.DashboardTap`
after it) and returns the executor that runs them; ``magman run --dashboard`` uses it on the real (or
emulated) platform. :class:`LiveSession` does the same for a simulated platform started from the page
(``--coils sim --camera sim``: the simulated plant advanced to the wall clock at every tick, the
simulated camera block, the same supervisor), so what the page shows runs in real time by construction.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from magman.errors import MagmanError

from .tap import CoilGate, DashboardTap

#: Snapshots per second the tap aims at (the decimation is rounded from the control rate).
SNAPSHOT_RATE = 54.0


@dataclass
class Attached:
    """A wall-clock executor with the dashboard's blocks, and those blocks."""

    executor: Any
    tap: DashboardTap
    gate: CoilGate
    steering: Any = None


def attach(loop: Any, buffer: Any, *, task: str = "", ball_count: int = 1) -> Attached:
    """A new :class:`~magman.runtime.session.WallClockExecutor` of ``loop``'s blocks with the gate and the tap.

    Same driver, rate, limits, log, spin and signal handling as ``loop``; the gate sits right before the
    driver block, the tap after it.
    """
    from magman.loop.components import ControllerBlock
    from magman.runtime.session import DriverBlock, WallClockExecutor

    from .steering import Steering

    blocks = [b for b in loop.blocks if not isinstance(b, DriverBlock)]
    driver_block = next(b for b in loop.blocks if isinstance(b, DriverBlock))
    period = driver_block.period
    gate = CoilGate(period, loop.coil_count, loop.ball_count)
    controller = next((b for b in blocks if isinstance(b, ControllerBlock)), None)
    steering = Steering(loop.platform, controller) if controller is not None and loop.ball_count == 1 else None
    decimation = max(1, round(loop.rate / SNAPSHOT_RATE))
    holder: dict[str, Any] = {}

    def lateness(t: float) -> float:
        executor = holder["executor"]
        return executor.tick_started - (executor.loop.start + t)

    def status() -> dict[str, Any]:
        supervisor = holder["executor"].supervisor
        return {"coils_off": gate.off, "tripped": supervisor.tripped}

    tap = DashboardTap(buffer, period, decimation=decimation, lateness=lateness, status=status,
                       reference=steering.reference if steering is not None else None)
    executor = WallClockExecutor(loop.platform, loop.driver, [*blocks, gate, driver_block, tap], rate=loop.rate,
                                 limits=loop.limits, log=loop.log, spin=loop.loop.spin,
                                 frame_rate=1.0 / loop.frame_period, install_signals=loop.install_signals,
                                 realtime_priority=loop.loop.realtime_priority)
    holder["executor"] = executor
    return Attached(executor, tap, gate, steering)


@dataclass
class SessionChoice:
    """What the page asked to run."""

    task: str = "regulate"
    preset: str | None = None
    plant: dict[str, float | str] = field(default_factory=dict)
    seed: int = 0


class LiveSession:
    """One simulated run started from the page, in a thread; ``stop`` ends it with the coils off.

    ``runs`` is the folder its run log goes to (None: not logged). The supervisor's camera timeout is
    ``frame_timeout`` camera periods (10 by default: a loaded machine stalls the thread for longer than
    the 3 periods hardware gets, and the page is about watching, not about that test).
    """

    def __init__(self, choice: SessionChoice, buffer: Any, *, runs: Path | None = None, frame_timeout: float = 10.0):
        from magman import config
        from magman.loop.plant_options import parse_plant_options
        from magman.loop.scenarios import get_scenario

        self.choice = choice
        self.buffer = buffer
        self.runs = runs
        self.scenario = get_scenario(choice.task)
        preset = choice.preset or self.scenario.preset
        self.platform = self.scenario.prepare(config.load(preset))
        items = [f"{k}={v}" for k, v in choice.plant.items()]
        self.mismatch = parse_plant_options(items, self.scenario.mismatch)
        self.frame_timeout = float(frame_timeout)
        self.attached: Attached | None = None
        self.result: Any = None
        self.error: str | None = None
        self.folder: Path | None = None
        self.started = math.nan
        self._thread: threading.Thread | None = None
        self._ready = threading.Event()

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def start(self, timeout: float = 600.0) -> LiveSession:
        """Build the loop (numba warm-up included) and start it; returns when the clock runs."""
        self._thread = threading.Thread(target=self._run, name="magman-live-loop", daemon=True)
        self._thread.start()
        deadline = time.monotonic() + timeout
        self._ready.wait(timeout)
        while self.running and self.attached is not None and self.attached.executor.ticks == 0:
            if time.monotonic() > deadline:
                break
            time.sleep(0.01)
        if self.error is not None:
            raise MagmanError(self.error)
        self.started = time.monotonic()
        return self

    def _run(self) -> None:
        from contextlib import nullcontext

        from magman.io import RunLog
        from magman.runtime import app as runtime_app
        from magman.runtime.supervisor import SafetyLimits

        choice = self.choice
        meta = {"scenario": choice.task, "seed": choice.seed, "mode": "wall-clock", "coils": "sim", "camera": "sim",
                "plant_mismatch": self.mismatch.as_dict(), "preset": choice.preset or self.scenario.preset,
                "ball_count": self.scenario.ball_count, "known_start": self.scenario.ball_count > 1,
                "dashboard": True}
        log_context = (RunLog.create(self.runs, name=f"run-{choice.task}", platform=self.platform, meta=meta)
                       if self.runs is not None else nullcontext(None))
        try:
            with log_context as log:
                limits = SafetyLimits.for_platform(self.platform, frame_timeout_periods=self.frame_timeout)
                built = runtime_app.build(choice.task, coils="sim", camera="sim", platform=self.platform,
                                          seed=choice.seed, mismatch=self.mismatch, log=log, limits=limits,
                                          install_signals=False)
                self.built = built
                self.attached = attach(built.loop, self.buffer, task=choice.task, ball_count=built.task.ball_count)
                self.folder = None if log is None else log.folder
                self._ready.set()
                self.result = self.attached.executor.run(None)
        except Exception as error:  # shown on the page; the executor has switched the coils off already
            self.error = f"{type(error).__name__}: {error}"
        finally:
            self._ready.set()

    def stop(self, timeout: float = 5.0) -> None:
        """End the run after the current tick (coils off, run log closed)."""
        if self.attached is not None:
            self.attached.executor.loop.stop()
        if self._thread is not None:
            self._thread.join(timeout)

    def submit(self, command: Any) -> None:
        if self.attached is None:
            raise MagmanError("no run: press start first")
        self.attached.tap.submit(command)

    def ended(self) -> dict[str, Any] | None:
        """Why the run ended (None while it runs)."""
        if self.running:
            return None
        if self.error is not None:
            return {"cause": "exception", "message": self.error}
        if self.result is None:
            return {"cause": None, "message": "not started"}
        return {"cause": self.result.cause, "message": self.result.message or "stopped"}
