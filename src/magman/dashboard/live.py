"""The loop the page watches and steers, in the loop's process, and what answers the page's requests.

:func:`attach` gives a built wall-clock loop (``magman.runtime.app.build``) the dashboard's two blocks
(:class:`~magman.dashboard.tap.CoilGate` before the driver, :class:`~magman.dashboard.tap.DashboardTap`
after it, both on the link's shared ring) and returns the executor that runs them; ``magman run
--dashboard`` uses it on the real (or emulated) platform and answers the page with a :class:`RunHost`.
:class:`LiveSession` does the same for a simulated platform started from the page (``--coils sim
--camera sim``: the simulated plant advanced to the wall clock at every tick, the simulated camera
block, the same supervisor), so what the page shows runs in real time by construction;
:class:`LiveHost` starts, stops and resets those sessions for ``magman dashboard``.

The hosts run in the link's thread (:class:`~magman.dashboard.link.LoopLink`), never in the loop's:
they build what the page asks for there and hand it to the tap, which applies it between two ticks.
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
#: Longest wait (s) for the loop to apply a change (it does so within one tick while it runs).
APPLY_TIMEOUT = 2.0
#: Ring capacity of ``magman dashboard``, whose tasks and presets are chosen on the page.
LIVE_COILS, LIVE_BALLS = 64, 8


@dataclass
class Attached:
    """A wall-clock executor with the dashboard's blocks, and those blocks."""

    executor: Any
    tap: DashboardTap
    gate: CoilGate
    steering: Any = None


def attach(loop: Any, ring: Any, *, task: str = "", ball_count: int = 1) -> Attached:
    """A new :class:`~magman.runtime.session.WallClockExecutor` of ``loop``'s blocks with the gate and the tap.

    Same driver, rate, limits, log, spin and signal handling as ``loop``; the gate sits right before the
    driver block and reads the ring's coil switch, the tap after it writes into ``ring``.
    """
    from magman.loop.components import ControllerBlock
    from magman.runtime.session import DriverBlock, WallClockExecutor

    from .steering import Steering

    if not ring.fits(loop.coil_count, loop.ball_count):
        raise MagmanError(f"dashboard: {loop.coil_count} coils and {loop.ball_count} balls; the page's ring holds "
                          f"at most {ring.layout.coils} and {ring.layout.balls}")
    blocks = [b for b in loop.blocks if not isinstance(b, DriverBlock)]
    driver_block = next(b for b in loop.blocks if isinstance(b, DriverBlock))
    period = driver_block.period
    gate = CoilGate(period, loop.coil_count, loop.ball_count, switch=ring.switch)
    controller = next((b for b in blocks if isinstance(b, ControllerBlock)), None)
    steering = Steering(loop.platform, controller) if controller is not None else None
    decimation = max(1, round(loop.rate / SNAPSHOT_RATE))
    holder: dict[str, Any] = {}

    def lateness(t: float) -> float:
        executor = holder["executor"]
        return executor.tick_started - (executor.loop.start + t)

    def tripped() -> bool:
        return holder["executor"].supervisor.tripped

    tap = DashboardTap(ring, period, decimation=decimation, lateness=lateness, tripped=tripped, gate=gate,
                       reference=steering.reference if steering is not None else None)
    executor = WallClockExecutor(loop.platform, loop.driver, [*blocks, gate, driver_block, tap], rate=loop.rate,
                                 limits=loop.limits, log=loop.log, spin=loop.loop.spin,
                                 frame_rate=1.0 / loop.frame_period, install_signals=loop.install_signals,
                                 realtime_priority=loop.loop.realtime_priority)
    holder["executor"] = executor
    return Attached(executor, tap, gate, steering)


def steer(attached: Attached, name: str, args: dict) -> None:
    """The page's ``target``, ``path``, ``oscillate`` or ``gains`` (each for ``ball``, the first by default):
    built here, applied by the loop's tap between two ticks (waits until it is applied; a refusal raises
    MagmanError with its reason)."""
    steering = attached.steering
    if steering is None:
        raise MagmanError(f"{name}: this task has no controller block to steer")
    ball = int(args.get("ball") or 0)
    if name == "target":
        change = steering.target(float(args["x"]), float(args["y"]), ball=ball)
    elif name == "path":
        change = steering.follow(args["points"], float(args.get("speed", 0.05)), ball=ball)
    elif name == "oscillate":
        amplitude, speed = args.get("amplitude"), args.get("speed")
        change = steering.oscillate(speed=None if speed is None else float(speed),
                                    amplitude=None if amplitude is None else float(amplitude),
                                    angle_deg=float(args.get("angle_deg", 0.0)), ball=ball)
    elif name == "gains":
        change = steering.gains(float(args["kp"]), float(args["ki"]), float(args["kd"]), ball=ball)
    else:
        raise MagmanError(f"unknown command {name!r}")
    applied = threading.Event()
    failure: list[BaseException] = []

    def apply(t: float, board: Any) -> None:
        try:
            change(t, board)
        except Exception as error:
            failure.append(error)
        finally:
            applied.set()

    attached.tap.submit(apply)
    if not applied.wait(APPLY_TIMEOUT):
        raise MagmanError(f"{name}: the loop did not take it within {APPLY_TIMEOUT:g} s (is it running?)")
    if failure:
        raise MagmanError(str(failure[0]))


def _steering_session(attached: Attached | None) -> dict[str, Any]:
    steering = None if attached is None else attached.steering
    return {"paths": None if steering is None else [None if p is None else p.tolist() for p in steering.paths],
            "gains": None if steering is None else steering.current_gains()}


class RunHost:
    """Answers the page for a ``magman run`` loop (attached with :func:`attach`): steering and stop."""

    def __init__(self, attached: Attached, platform: Any, task: str):
        self.attached, self.platform, self.task = attached, platform, task

    def command(self, name: str, args: dict) -> None:
        executor = self.attached.executor
        if name == "stop":
            executor.loop.stop()
        elif name in ("start", "reset"):
            raise MagmanError(f"{name}: this dashboard watches a `magman run`; start and reset are its own")
        elif not executor.loop.running:
            raise MagmanError(f"{name}: the run is not going")
        else:
            steer(self.attached, name, args)

    def describe(self) -> dict[str, Any]:
        executor = self.attached.executor
        supervisor = executor.supervisor
        return {"running": bool(executor.loop.running), "task": self.task, "platform": self.platform,
                "ended": None if executor.loop.running or not supervisor.tripped else
                {"cause": supervisor.cause, "message": supervisor.message},
                **_steering_session(self.attached)}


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

    def __init__(self, choice: SessionChoice, ring: Any, *, runs: Path | None = None, frame_timeout: float = 10.0,
                 on_end: Any = None):
        from magman import config
        from magman.loop.plant_options import parse_plant_options
        from magman.loop.scenarios import get_scenario

        self.choice = choice
        self.ring = ring
        self.on_end = on_end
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
                self.attached = attach(built.loop, self.ring, task=choice.task, ball_count=built.task.ball_count)
                self.folder = None if log is None else log.folder
                self._ready.set()
                self.result = self.attached.executor.run(None)
        except Exception as error:  # shown on the page; the executor has switched the coils off already
            self.error = f"{type(error).__name__}: {error}"
        finally:
            self._ready.set()
            if self.on_end is not None:
                self.on_end()

    def stop(self, timeout: float = 5.0) -> None:
        """End the run after the current tick (coils off, run log closed)."""
        if self.attached is not None:
            self.attached.executor.loop.stop()
        if self._thread is not None:
            self._thread.join(timeout)

    def ended(self) -> dict[str, Any] | None:
        """Why the run ended (None while it runs)."""
        if self.running:
            return None
        if self.error is not None:
            return {"cause": "exception", "message": self.error}
        if self.result is None:
            return {"cause": None, "message": "not started"}
        return {"cause": self.result.cause, "message": self.result.message or "stopped"}


class LiveHost:
    """Answers the page for ``magman dashboard``: starts, stops and resets simulated runs, steers them.

    ``ring``: the link's snapshot ring (sized :data:`LIVE_COILS`, :data:`LIVE_BALLS`); ``runs``: where the
    runs are logged; ``changed()``: called when a run ends by itself (the link tells the server).
    """

    def __init__(self, ring: Any, *, preset: str = "filip2015", runs: Path | None = None, changed: Any = None):
        from magman import config

        self.ring = ring
        self.runs = runs
        self.changed = changed
        self.platform = config.load(preset)
        self.session: LiveSession | None = None
        self.choice: SessionChoice | None = None
        self.task = ""

    def command(self, name: str, args: dict) -> None:
        if name in ("start", "reset", "stop"):
            self._lifecycle(name, args)
            return
        session = self.session
        if session is None or not session.running:
            raise MagmanError(f"{name}: no run is going: press start")
        steer(session.attached, name, args)

    def _lifecycle(self, name: str, args: dict) -> None:
        if self.session is not None:
            self.session.stop()
        if name == "stop":
            return
        if name == "start":
            plant = {str(k): v for k, v in (args.get("plant") or {}).items() if v not in (None, "")}
            choice = SessionChoice(task=str(args.get("task") or "regulate"), preset=args.get("preset") or None,
                                   plant=plant, seed=int(args.get("seed", 0)))
        else:
            if self.choice is None:
                raise MagmanError("reset: nothing was started yet")
            choice = SessionChoice(self.choice.task, self.choice.preset, self.choice.plant, self.choice.seed + 1)
        session = LiveSession(choice, self.ring, runs=self.runs, on_end=self._ended)  # checks task, preset, plant
        self.choice, self.task, self.session = choice, choice.task, None
        self.ring.coils_off = False  # a new run starts with the coils on, as its own gate would
        session.start()
        self.session = session
        self.platform = session.platform  # the task's (ball count, rates): the geometry the page draws

    def _ended(self) -> None:
        if self.changed is not None and self.session is not None:
            self.changed()

    def describe(self) -> dict[str, Any]:
        session, choice = self.session, self.choice
        return {"running": bool(session is not None and session.running), "task": self.task,
                "ended": None if session is None else session.ended(), "platform": self.platform,
                "choice": None if choice is None else {"task": choice.task, "preset": choice.preset,
                                                       "plant": choice.plant},
                "folder": None if session is None or session.folder is None else str(session.folder),
                **_steering_session(None if session is None else session.attached)}

    def close(self) -> None:
        if self.session is not None:
            self.session.stop()


def live_link(*, preset: str = "filip2015", runs: Path | None = None) -> Any:
    """The loop side of ``magman dashboard``: a :class:`~magman.dashboard.link.LoopLink` whose ring fits any
    task and preset of the page, answered by a :class:`LiveHost`."""
    from .link import LoopLink

    link = LoopLink(coils=LIVE_COILS, balls=LIVE_BALLS)
    link.host = LiveHost(link.ring, preset=preset, runs=runs, changed=link.push_session)
    return link
