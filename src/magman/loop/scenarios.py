"""Closed-loop scenarios for one ball: what to do, from where, and how it is scored.

=====================  ===========================================================================
``regulate``           hold the ball at the centre, from rest at a random point of the flat
``oscillate-reference`` oscillate along x by tracking the thesis's triangle reference (Fig. 5.4)
``oscillate-natural``  oscillate along x by pumping energy (thesis §5.5.3; limit cycle), y held at 0
``track-circle``       follow a circle of 30 mm radius (period 3 s), checked for reachability first
``track-eight``        follow a figure eight (35 mm half-width, period 5 s)
``apex``               launch the ball along x up the rim to a commanded apex height (3 shots)
=====================  ===========================================================================

Every scenario uses the latency-adaptive bank of delay-compensated estimators unless told otherwise, the
nominal platform on the controller side and a :class:`~magman.loop.runner.PlantMismatch` on the
plant side. Starts are seeded: a ball at rest at a random point (oscillation, regulation) or
near the start of the path (tracking).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from magman.errors import MagmanError

from . import metrics as m
from .runner import ClosedLoop, LoopRecord, PlantMismatch

#: Flat-region speed of the oscillation tasks (thesis §5.5.2: 24 cm/s).
TARGET_SPEED = 0.24
#: Commanded apex height of the ``apex`` scenario above the flat (m).
APEX_HEIGHT = 0.006
#: Launches of the ``apex`` scenario (each scored; later ones correct the exit speed).
APEX_SHOTS = 3
#: Circle radius and period of ``track-circle``.
CIRCLE_RADIUS, CIRCLE_PERIOD = 0.03, 3.0
#: Half-width and period of ``track-eight``.
EIGHT_SIZE, EIGHT_PERIOD = 0.035, 5.0
ESTIMATORS = ("adaptive", "delay", "observer", "reset")
#: The scenarios' estimator: the latency bank (delay-compensated members for 0 to 1.5 extra frames).
#: An unknown extra frame of camera delay otherwise lags the along-axis estimate by v x 22 ms and
#: the allocation computes the coil forces for a ball 5 mm away (cross RMS 1.4-2.0 mm instead of
#: 0.7); the bank costs about twice one delay-compensated estimator (~55 vs ~26 us per step).
DEFAULT_ESTIMATOR = "adaptive"
#: Bandwidth (rad/s) of the cross-axis loop of the oscillation tasks (thesis gains: about 4 rad/s).
CROSS_BANDWIDTH = 10.0
#: Bandwidth (rad/s) of the along-axis loop of ``oscillate-reference`` (thesis gains: about 4 rad/s).
ALONG_BANDWIDTH = 6.0


@dataclass
class Task:
    """What one scenario run asks for, built from the nominal platform and the run's random generator."""

    controller: Any
    initial_state: np.ndarray
    kind: str  # "oscillation" | "tracking" | "regulation" | "apex"
    axis_angle: float = 0.0
    target_speed: float | None = None
    target: np.ndarray | None = None
    path: Any = None
    apex_height: float | None = None
    settle_time: float = 0.0
    notes: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Scenario:
    """A named closed-loop task with its default duration."""

    name: str
    summary: str
    duration: float
    build: Callable[[Any, np.random.Generator], Task]


@dataclass
class ScenarioResult:
    """The outcome of :func:`run_scenario`."""

    name: str
    metrics: dict[str, Any]
    record: LoopRecord
    task: Task
    folder: Any = None


def random_flat_point(platform, rng: np.random.Generator, fraction: float = 0.6) -> np.ndarray:
    """A point uniformly distributed on the disc of ``fraction`` R (the flat region's radius R)."""
    radius = fraction * platform.surface.flat_radius * np.sqrt(rng.random())
    angle = 2 * np.pi * rng.random()
    return radius * np.array([np.cos(angle), np.sin(angle)])


def _at_rest(position) -> np.ndarray:
    return np.array([position[0], position[1], 0.0, 0.0, 0.0])


def _regulate(platform, rng) -> Task:
    from magman.control.regulation import PositionRegulator

    return Task(
        controller=PositionRegulator(platform, (0.0, 0.0)),
        initial_state=_at_rest(random_flat_point(platform, rng)),
        kind="regulation",
        target=np.zeros(2),
        settle_time=3.0,
    )


def cross_axis_gains(platform, bandwidth: float = CROSS_BANDWIDTH):
    """PID gains that make M s^2 + (b + K_D) s + K_P have natural frequency ``bandwidth`` rad/s.

    Cross axis of the oscillation tasks: the thesis's Tab. 5.1 gains (about 4 rad/s) leave 1.1 mm
    of cross-axis RMS on the realistic plant; with the delay-compensated estimate a 10 rad/s loop
    is stable and halves it. The along-axis PID of ``oscillate-reference`` uses 6 rad/s: with
    the thesis's gains the ball needs 14 s to lock onto the triangle reference, with 6 rad/s 1.4 s.
    """
    from magman.control import PIDGains

    ball = platform.ball
    inertance = (1.0 + ball.inertia_factor) * ball.mass
    return PIDGains.from_bandwidth(inertance, bandwidth, damping=0.8, drag=platform.plant.viscous_drag)


def _oscillate_reference(platform, rng) -> Task:
    from magman.control.oscillation import ReferenceOscillation

    controller = ReferenceOscillation(platform, TARGET_SPEED, 0.0, gains=cross_axis_gains(platform, ALONG_BANDWIDTH),
                                      cross_gains=cross_axis_gains(platform))
    return Task(controller, _at_rest(random_flat_point(platform, rng)), "oscillation", 0.0, TARGET_SPEED, settle_time=6.0)


def _oscillate_natural(platform, rng) -> Task:
    from magman.control.oscillation import NaturalOscillation

    controller = NaturalOscillation(platform, TARGET_SPEED, 0.0, cross_gains=cross_axis_gains(platform))
    return Task(controller, _at_rest(random_flat_point(platform, rng)), "oscillation", 0.0, TARGET_SPEED, settle_time=6.0)


def _track(path_factory) -> Callable[[Any, np.random.Generator], Task]:
    def build(platform, rng) -> Task:
        from magman.control.trajectory import TrajectoryTracker

        path = path_factory(platform)
        controller = TrajectoryTracker(platform, path)  # checks reachability, raises MagmanError
        start, _, _ = path.sample(np.array(0.0))
        offset = rng.normal(0.0, 0.002, 2)
        return Task(controller, _at_rest(np.asarray(start) + offset), "tracking", path=path,
                    settle_time=float(path.ramp) + 1.0)

    return build


def _circle(platform):
    from magman.control.trajectory import circle

    return circle(CIRCLE_RADIUS, CIRCLE_PERIOD)


def _eight(platform):
    from magman.control.trajectory import figure_eight

    return figure_eight(EIGHT_SIZE, EIGHT_PERIOD)


def _apex(platform, rng) -> Task:
    from magman.control import ApexController

    controller = ApexController(platform, APEX_HEIGHT, 0.0, shots=APEX_SHOTS)
    return Task(controller, _at_rest(random_flat_point(platform, rng)), "apex", 0.0, apex_height=APEX_HEIGHT,
                settle_time=0.0)


SCENARIOS: dict[str, Scenario] = {
    s.name: s
    for s in (
        Scenario("regulate", "hold the ball at the centre from a random start", 10.0, _regulate),
        Scenario("oscillate-reference", "oscillate along x tracking the thesis's triangle reference (Fig. 5.4)", 30.0,
                 _oscillate_reference),
        Scenario("oscillate-natural", "oscillate along x by energy pumping (limit cycle), y held at 0", 30.0,
                 _oscillate_natural),
        Scenario("track-circle", "follow a 30 mm circle (period 3 s)", 15.0, _track(_circle)),
        Scenario("track-eight", "follow a figure eight (35 mm, period 5 s)", 20.0, _track(_eight)),
        Scenario("apex", f"launch the ball up the rim to a {1e3 * APEX_HEIGHT:.0f} mm apex, {APEX_SHOTS} shots", 30.0,
                 _apex),
    )
}


def make_estimator(name: str, platform):
    """The estimator called ``name`` for the nominal platform.

    ``adaptive``: :class:`~magman.estimation.LatencyAdaptiveEstimator` (the default); ``delay``:
    :class:`~magman.estimation.DelayCompensatedEstimator` with the nominal latency; ``observer``,
    ``reset``: the thesis's estimators.
    """
    from magman import estimation

    if name == "adaptive":
        return estimation.LatencyAdaptiveEstimator(platform)
    if name == "delay":
        return estimation.DelayCompensatedEstimator(platform)
    if name == "observer":
        return estimation.PredictionObserver(platform)
    if name == "reset":
        return estimation.ResetModelEstimator(platform)
    raise MagmanError(f"estimator = {name!r}: allowed {', '.join(ESTIMATORS)}")


def build_task(name: str, platform, seed: int = 0) -> Task:
    """The :class:`Task` of scenario ``name`` for the nominal platform and a seed."""
    scenario = get_scenario(name)
    return scenario.build(platform, np.random.default_rng(seed))


def get_scenario(name: str) -> Scenario:
    try:
        return SCENARIOS[name]
    except KeyError:
        raise MagmanError(f"scenario = {name!r}: unknown (allowed: {', '.join(SCENARIOS)})") from None


def reference_positions(task: Task, t: np.ndarray) -> np.ndarray | None:
    """Reference positions (N, 2) of a task at times t, or None if it has no position reference."""
    if task.kind == "tracking":
        p, _, _ = task.path.sample(np.asarray(t, dtype=float))
        return np.asarray(p)
    if task.kind == "regulation":
        return np.broadcast_to(task.target, (len(t), 2)).copy()
    reference = getattr(task.controller, "reference", None)
    if task.kind == "oscillation" and callable(reference):
        s_ref = np.asarray(reference(np.asarray(t, dtype=float))[0])
        along = np.array([np.cos(task.axis_angle), np.sin(task.axis_angle)])
        return s_ref[:, None] * along[None, :]
    return None


def score(task: Task, record: LoopRecord, platform) -> dict[str, Any]:
    """The metrics of a run (see :mod:`magman.loop.metrics` for the definitions)."""
    plant = record.channels["plant"]
    t = plant["t"]
    p = record.plant_positions()
    v = record.plant_velocities()
    coils = record.channels["coils"]
    excitation = np.column_stack([coils[k] for k in coils if k != "t"])
    result: dict[str, Any] = {"escaped": bool(record.escaped), "duration": float(record.duration)}
    axis = (np.cos(task.axis_angle), np.sin(task.axis_angle))
    if task.kind == "oscillation":
        result.update(
            m.oscillation_metrics(t, p, v, flat_radius=platform.surface.flat_radius, axis=axis,
                                  target_speed=task.target_speed)
        )
    reference = reference_positions(task, t)
    if reference is not None:
        result["track_rms"] = m.tracking_rms(t, p, reference, task.settle_time)
        error = np.linalg.norm(p - reference, axis=1)
        late = t >= task.settle_time
        result["track_max"] = float(error[late].max()) if late.any() else float("nan")
        if task.kind == "regulation":
            result["settle_time"] = m.settling_time(t, error, 2e-3)
    if task.kind == "apex":
        # Only the climbs on the launch side are shots (the ball may graze the far rim while caught).
        launch_side = p @ np.asarray(axis) > platform.surface.flat_radius
        result.update(m.apex_metrics(t, plant["z"], task.apex_height, task.settle_time, where=launch_side))
    result.update(m.coil_metrics(excitation))
    result.update(record.camera_stats)
    return result


def run_scenario(
    name: str,
    platform,
    *,
    duration: float | None = None,
    seed: int = 0,
    mismatch: PlantMismatch | None = None,
    estimator: str = DEFAULT_ESTIMATOR,
    log=None,
    vision: bool = False,
    task: Task | None = None,
) -> ScenarioResult:
    """Run one scenario on the nominal ``platform`` against a (mismatched) simulated plant.

    ``log``: a :class:`magman.io.RunLog` to stream every signal into (plus metrics.json).
    ``task``: the scenario's task if already built (:func:`build_task` with the same seed).
    """
    scenario = get_scenario(name)
    duration = scenario.duration if duration is None else float(duration)
    if not (np.isfinite(duration) and duration > 0):
        raise MagmanError(f"duration = {duration}: must be a positive number of seconds")
    mismatch = mismatch or PlantMismatch()
    if mismatch.latency is not None and mismatch.latency < platform.camera.exposure:
        raise MagmanError(
            f"--plant latency = {mismatch.latency}: must be >= the exposure {platform.camera.exposure} s "
            "(the frame ends before it can be delivered)"
        )
    if task is None:
        task = scenario.build(platform, np.random.default_rng(seed))
    loop = ClosedLoop(platform, task.controller, make_estimator(estimator, platform), task.initial_state,
                      mismatch=mismatch, seed=seed, vision=vision)
    record = loop.run(duration, log=log)
    metrics = score(task, record, platform)
    if log is not None:
        t = record.channels["plant"]["t"]
        reference = reference_positions(task, t)
        if reference is not None:
            log.channel("reference", ["t", "x_ref", "y_ref"]).extend(np.column_stack([t, reference]))
        log.write_metrics(metrics)
    return ScenarioResult(name, metrics, record, task, getattr(log, "folder", None))
