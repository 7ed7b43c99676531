"""``magman run``: a scenario's task on the wall clock, against the simulator or the real platform.

``--coils sim --camera sim``  the whole loop in real time against the simulated plant (a
                              :class:`~magman.runtime.driver.SimulatedCoilDriver`) seen by the simulated
                              camera block of ``magman.loop`` (exposure, latency, noise).
``--coils serial:PORT --camera DEVICE|FILE``  the real platform: the board on a serial port, frames
                              from the camera, the vision layer's tracker and ray cast.
``--coils serial:PORT --camera sim``  a test bench: the real driver and board (or its emulator); the
                              simulated plant is driven by the currents the board *measures*.

Any scenario of the registry (``magman.loop.scenarios``), one ball or several: the controller side is
built exactly as ``magman simulate`` builds it (``magman.loop.stack.control_blocks``), on the nominal
platform, and the diagram runs on the wall-clock executor (``magman.runtime.session``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from magman.errors import MagmanError

from .driver import CoilDriver, DriverReply, SerialCoilDriver, SimulatedCoilDriver, parse_coils_spec
from .session import SessionResult, WallClockExecutor, WallClockPlantBlock
from .supervisor import SafetyLimits


class MeasuredCurrentPlantDriver(SimulatedCoilDriver):
    """A real coil driver whose *measured* currents drive a simulated plant (hardware-in-the-loop bench).

    ``send`` forwards to the inner driver, then holds the weights f(i_measured)^2 on the plant until the
    next call; a missing reply (NaN currents) counts as coils off for the plant.
    """

    def __init__(self, inner: CoilDriver, platform: Any, plant: Any, **options: Any):
        super().__init__(platform, plant, **options)
        if inner.coil_count != self.coil_count:
            raise MagmanError(f"coils: the board drives {inner.coil_count} coils, the platform has {self.coil_count}")
        self.inner = inner

    def open(self) -> MeasuredCurrentPlantDriver:
        self.inner.open()
        super().open()
        return self

    def _follow(self, reply: DriverReply) -> DriverReply:
        currents = np.nan_to_num(reply.currents, nan=0.0)
        self.weights[:] = self.coils.weights_from_excitation(currents / self.i_max)
        return reply

    def send(self, excitations: np.ndarray) -> DriverReply:
        self._catch_up()
        return self._follow(self.inner.send(excitations))

    def all_off(self) -> DriverReply:
        self._catch_up()
        reply = self.inner.all_off()
        self.weights[:] = 0.0
        return reply

    def close(self) -> None:
        self.inner.close()

    def link_counts(self) -> dict[str, int]:
        return self.inner.link_counts()


@dataclass
class Built:
    """A ready-to-run wall-clock loop and what it was made of."""

    loop: WallClockExecutor
    task: Any
    platform: Any
    scenario: Any = None
    camera_block: Any = None
    simulator: Any = None


def build(task_name: str, *, coils: str, camera: str, platform: Any, seed: int = 0, estimator: str | None = None,
          mismatch: Any = None, log: Any = None, limits: SafetyLimits | None = None, spin: float | None = None,
          reply_timeout: float = 0.0025, install_signals: bool = True, realtime_priority: bool = False,
          thresholds: str = "default") -> Built:
    """Assemble the wall-clock loop of ``magman run`` (see the module docstring), for any scenario."""
    from dataclasses import replace

    from magman.loop.blocks import period_from_rate
    from magman.loop.runner import simulated_camera
    from magman.loop.scenarios import get_scenario
    from magman.loop.stack import control_blocks, initial_positions_of

    scenario = get_scenario(task_name)
    platform = scenario.prepare(platform)
    kind, port = parse_coils_spec(coils)
    task = scenario.build(platform, np.random.default_rng(seed))
    B = task.ball_count
    mismatch = mismatch or scenario.mismatch
    options = scenario.stack if estimator is None else replace(scenario.stack, estimator=estimator)
    period = period_from_rate(platform.rates.control)
    simulator = None
    camera_block = None
    if camera == "sim":
        from magman.dynamics import PlantSimulator

        plant_platform = mismatch.plant_platform(platform)
        simulator = PlantSimulator(plant_platform, task.initial_states, plant=mismatch.plant, seed=seed)
        if kind == "sim":
            driver: CoilDriver = SimulatedCoilDriver(platform, simulator)
        else:
            driver = MeasuredCurrentPlantDriver(SerialCoilDriver(port, len(platform.coil_positions),
                                                                 reply_timeout=reply_timeout), platform, simulator)
        camera_block = simulated_camera(platform, mismatch, seed=seed, ball_count=B, unordered=B > 1)
        sensing = [WallClockPlantBlock(driver, period), camera_block]
        # the simulator placed the balls: several-ball estimators start there, as in magman simulate
        start = initial_positions_of(task.initial_states) if B > 1 else None
    else:
        if kind == "sim":
            raise MagmanError("--coils sim needs --camera sim (a real camera cannot see the simulated ball)")
        from .capture import CaptureBlock, FrameCapture, VisionLocator, open_frame_source, stamps_on_the_wall_clock

        source = open_frame_source(camera, platform)
        pace = None if stamps_on_the_wall_clock(source) else platform.camera.rate  # files play at the camera rate
        capture = FrameCapture(source, VisionLocator(platform, thresholds=thresholds), latency=platform.camera.latency,
                               exposure=platform.camera.exposure, pace=pace)
        sensing = [CaptureBlock(capture, period, ball_count=B)]
        driver = SerialCoilDriver(port, len(platform.coil_positions), reply_timeout=reply_timeout)
        start = None  # real balls: the estimators start at the first frame that shows them all
    control = control_blocks(platform, task.controller, ball_count=B, options=options, initial_positions=start)
    if limits is None:
        limits = SafetyLimits.for_platform(platform)
    spin_option = {} if spin is None else {"spin": spin}
    loop = WallClockExecutor(platform, driver, [*sensing, *control], limits=limits, log=log,
                             install_signals=install_signals, realtime_priority=realtime_priority, **spin_option)
    return Built(loop, task, platform, scenario, camera_block, simulator)


def task_metrics(built: Built, folder: Path, result: SessionResult) -> dict[str, Any]:
    """The scenario's own metrics (``magman.loop.scenarios.score_run``) for a run against the simulated plant."""
    from magman.io import open_run
    from magman.loop.recorder import LoopRecord
    from magman.loop.scenarios import score_run

    if built.simulator is None:
        return {}
    run = open_run(folder)
    channels = run.channels
    if "plant" not in channels or len(channels["plant"]["t"]) < 2:
        return {}
    camera = built.camera_block
    plant_summary = {"contacts": int(built.simulator.contacts), "min_distance": float(built.simulator.min_distance)}
    record = LoopRecord(
        channels=channels,
        escaped=bool(np.any(built.simulator.escaped)),
        duration=float(channels["plant"]["t"][-1]),
        camera_stats=camera.summary(),
        summaries={"plant": plant_summary, "camera": camera.summary()},
        ball_count=built.task.ball_count,
        events=list(built.simulator.events),
    )
    return score_run(built.scenario, built.task, record, built.platform, seed=int(run.meta.get("seed", 0)))
