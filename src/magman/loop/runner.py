"""A diagram on the exact simulated clock, recorded: :class:`ClosedLoop`, and the simulated parts.

:class:`ClosedLoop` runs any :class:`~magman.loop.diagram.Diagram` (the blocks are given to it) on
the exact-clock :class:`~magman.loop.scheduler.Scheduler` and records the declared signals with a
:class:`~magman.loop.recorder.LoopRecorder`. :func:`simulated_loop` assembles the standard diagram
of a task: simulated camera, the control stack of :mod:`magman.loop.stack`, simulated plant.

The controller side (estimator, task controller, allocator) uses the *nominal* platform; the
simulated plant and its camera may differ (:class:`PlantMismatch`): heavier ball, weaker coils,
more drag, tilt, later or noisier camera. That is how robustness to model error is studied.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from magman import config
from magman.errors import MagmanError

from .blocks import period_from_rate
from .camera import CameraBlock
from .components import PlantBlock
from .diagram import Diagram
from .recorder import LoopRecord, LoopRecorder, block_summaries
from .scheduler import Scheduler
from .stack import StackOptions, control_blocks, initial_positions_of

#: Camera noise (m, per axis) of the realistic simulated camera (0.3 mm, the tracker's on real frames).
DEFAULT_NOISE = 3e-4


@dataclass(frozen=True)
class PlantMismatch:
    """How the simulated plant (and its camera) differs from the controller's nominal platform.

    Attributes
    ----------
    mass_scale, force_scale : float
        Multiply every ball's mass and coil force scale.
    b : float or None
        Viscous drag of the plant (kg/s); None keeps ``platform.plant.viscous_drag``.
    tilt_deg, tilt_azimuth_deg : float or None
        Surface tilt; None keeps the platform's.
    latency : float or None
        True camera latency (s) on the plant side; the controller keeps assuming the nominal one.
    timestamped : bool
        The camera stamps its frames with the exposure time, so a latency change is known to
        the estimator (a driver with frame timestamps); default False (stamps from the nominal
        latency).
    noise : float
        Camera noise (m per axis).
    drop : float
        Probability of a dropped frame.
    unevenness : float or None
        Amplitude of the surface bumps (m).
    plant : str
        ``realistic`` (friction, tilt, bumps) or ``ideal``.
    """

    mass_scale: float = 1.0
    force_scale: float = 1.0
    b: float | None = None
    tilt_deg: float | None = None
    tilt_azimuth_deg: float | None = None
    latency: float | None = None
    timestamped: bool = False
    noise: float = DEFAULT_NOISE
    drop: float = 0.0
    unevenness: float | None = None
    plant: str = "realistic"

    def plant_platform(self, platform):
        """The platform the simulator uses (the controller keeps ``platform``)."""
        balls = [
            ball.model_copy(update={"mass": ball.mass * self.mass_scale,
                                    "force_scale": ball.force_scale * self.force_scale})
            for ball in platform.balls
        ]
        plant_changes: dict[str, Any] = {}
        if self.b is not None:
            plant_changes["viscous_drag"] = float(self.b)
        if self.tilt_deg is not None:
            plant_changes["tilt_deg"] = float(self.tilt_deg)
        if self.tilt_azimuth_deg is not None:
            plant_changes["tilt_azimuth_deg"] = float(self.tilt_azimuth_deg)
        if self.unevenness is not None:
            plant_changes["unevenness"] = float(self.unevenness)
        data = {"balls": [b.model_dump() for b in balls]}
        if plant_changes:
            data["plant"] = plant_changes
        return config.replace(platform, **data)

    def as_dict(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


def simulated_plant(plant_platform, initial_states, *, plant: str = "realistic", seed: int = 0,
                    period=None) -> PlantBlock:
    """A :class:`PlantBlock` of ``magman.dynamics.PlantSimulator`` from (B, 5) initial states."""
    from magman.dynamics import PlantSimulator

    states = np.atleast_2d(np.asarray(initial_states, dtype=float)).copy()
    period = period_from_rate(plant_platform.rates.control) if period is None else period

    def make_simulator():
        return PlantSimulator(plant_platform, states, plant=plant, seed=seed)

    return PlantBlock(make_simulator, period)


def simulated_camera(platform, mismatch: PlantMismatch | None = None, *, seed: int = 0, vision: bool = False,
                     ball_count: int | None = None, unordered: bool = False, period=None) -> CameraBlock:
    """The camera block of a simulated run: the plant side's latency, noise and drops, the nominal stamps."""
    mismatch = mismatch or PlantMismatch()
    pipeline = None
    if vision:
        from .camera import VisionPipeline

        pipeline = VisionPipeline(mismatch.plant_platform(platform), seed=seed)
    period = period_from_rate(platform.rates.control) if period is None else period
    return CameraBlock(platform, period, latency=mismatch.latency, assumed_latency=platform.camera.latency,
                       noise=mismatch.noise, drop_probability=mismatch.drop, seed=seed, vision=pipeline,
                       timestamped=mismatch.timestamped, ball_count=ball_count, unordered=unordered)


class ClosedLoop:
    """A diagram on the exact clock, with its recorder.

    Parameters
    ----------
    diagram : Diagram or sequence of blocks
        In execution order; for a plant in the loop the plant block steps last (it publishes the
        state at the end of its period, which the camera samples at the next tick).
    recorder : LoopRecorder, optional
        Default :meth:`LoopRecorder.for_diagram`. It records once per control step, after the
        diagram's last block.
    capacity_seconds : float
        Rows reserved in the recorder's tables at first (they grow beyond).
    """

    def __init__(self, diagram, *, recorder: LoopRecorder | None = None, capacity_seconds: float = 30.0):
        self.diagram = diagram if isinstance(diagram, Diagram) else Diagram(diagram)
        self.scheduler = Scheduler(self.diagram)
        last = self.diagram.blocks[-1]
        if recorder is None:
            rate = 1 / float(last.period)
            recorder = LoopRecorder.for_diagram(self.diagram, capacity=int(capacity_seconds * rate))
        self.recorder = recorder
        self._last = last
        self._plant = self.diagram.producer("plant_state")
        scheduler = self.scheduler

        def record(t, block, outputs):
            recorder.record(t, scheduler.signals)

        scheduler.add_recorder(last.name, record)
        recorder.reset(scheduler.signals, scheduler.t)

    def block(self, name: str):
        return self.diagram.block(name)

    def describe(self) -> str:
        return self.diagram.describe()

    def reset(self) -> None:
        """Back to the start: clock zero, every block (plant, camera noise, estimator...) reset, records cleared."""
        self.scheduler.reset()
        self.recorder.reset(self.scheduler.signals, self.scheduler.t)

    def _escape_test(self):
        """A stop test for when every ball has escaped (cheap: the flags change only with an event)."""
        if "escaped" not in self.scheduler.signals:
            return None
        seen: list = [None, False]

        def stop(board) -> bool:
            escaped = board["escaped"]
            if escaped is not seen[0]:
                seen[0], seen[1] = escaped, bool(np.all(escaped))
            return seen[1]

        return stop

    def run(self, duration: float, *, log=None, chunk: float = 1.0, stop_on_escape: bool = True,
            progress=None) -> LoopRecord:
        """Run for ``duration`` s (stops early when every ball has escaped); stream to ``log`` (RunLog) if given.

        ``progress(fraction)`` is called after each chunk (of ``chunk`` simulated seconds).
        """
        if not np.isfinite(duration) or duration <= 0:
            raise MagmanError(f"duration = {duration}: must be a positive number of seconds")
        recorder = self.recorder
        channels = recorder.open_channels(log) if log is not None else {}
        total = self.scheduler.ticks_for(duration)
        per_chunk = max(1, self.scheduler.ticks_for(chunk))
        stop = self._escape_test() if stop_on_escape else None
        done = 0
        escaped = False
        while done < total:
            ticks = self.scheduler.run_ticks(min(per_chunk, total - done), stop=stop)
            done += ticks
            if log is not None:
                recorder.flush(channels)
            if progress is not None:
                progress(done / total)
            if stop is not None and stop(self.scheduler.signals):
                escaped = True
                break
        summaries = block_summaries(self.diagram)
        plant = summaries.get(self._plant.name, {}) if self._plant is not None else {}
        events = list(plant.get("events", ()))
        if log is not None:
            for event in events:
                log.event(float(event.t), str(event.kind), str(getattr(event, "detail", "")), ball=int(event.ball))
        board_escaped = self.scheduler.signals.get("escaped")
        escaped = escaped or bool(board_escaped is not None and np.any(board_escaped)) or bool(
            np.any(plant.get("escaped", False)))
        camera = next((s for s in summaries.values() if "frames_taken" in s), {})
        return LoopRecord(
            channels=recorder.channels(),
            events=events,
            escaped=escaped,
            duration=self.scheduler.t,
            camera_stats=dict(camera),
            summaries=summaries,
            ball_count=recorder.ball_count,
        )


def simulated_loop(platform, controller, initial_states, *, mismatch: PlantMismatch | None = None, seed: int = 0,
                   options: StackOptions | None = None, vision: bool = False, unordered: bool | None = None,
                   known_start: bool | None = None, watched_estimators: dict | None = None,
                   capacity_seconds: float = 30.0) -> ClosedLoop:
    """The standard simulated diagram of a task: camera, control stack, plant (B = rows of ``initial_states``).

    ``unordered`` (default: several balls) makes the camera deliver unordered detections;
    ``known_start`` (default: several balls) starts the estimators at the placed balls.
    """
    mismatch = mismatch or PlantMismatch()
    states = np.atleast_2d(np.asarray(initial_states, dtype=float))
    B = states.shape[0]
    several = B > 1
    if len(platform.balls) != B:
        platform = platform.with_ball_count(B)
    camera = simulated_camera(platform, mismatch, seed=seed, vision=vision, ball_count=B,
                              unordered=several if unordered is None else unordered)
    start = initial_positions_of(states) if (several if known_start is None else known_start) else None
    control = control_blocks(platform, controller, ball_count=B, options=options, initial_positions=start,
                             watched=watched_estimators)
    plant = simulated_plant(mismatch.plant_platform(platform), states, plant=mismatch.plant, seed=seed)
    return ClosedLoop([camera, *control, plant], capacity_seconds=capacity_seconds)
