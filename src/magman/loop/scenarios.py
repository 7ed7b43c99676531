"""The scenario registry: every closed-loop task, for one ball or several, what it asks and how it is scored.

=====================  ===========================================================================
``regulate``           hold the ball at the centre, from rest at a random point of the flat
``oscillate-reference`` oscillate along x by tracking the thesis's triangle reference (Fig. 5.4)
``oscillate-natural``  oscillate along x by pumping energy (thesis §5.5.3; limit cycle), y held at 0
``track-circle``       follow a circle of 30 mm radius (period 3 s), checked for reachability first
``track-eight``        follow a figure eight (35 mm half-width, period 5 s)
``apex``               launch the ball along x up the rim to a commanded apex height (3 shots)
``sync2``              two balls on perpendicular axes, a quarter period apart (thesis §5.7)
``sync3``              three balls on axes 60 deg apart, a third of a period apart
``swap``               two balls exchange their positions without touching
``identify``           excite one ball informatively on the flat for plant identification (``magman identify``)
=====================  ===========================================================================

A :class:`Scenario` builds a :class:`Task` (the controller and the start) from the nominal
platform and a seeded generator, and says how its control stack is made
(:class:`~magman.loop.stack.StackOptions`), what the plant side differs by default
(:class:`~magman.loop.runner.PlantMismatch`) and how a run is scored. :func:`run_scenario` runs
any of them on the exact clock; ``magman run`` runs the same tasks on the wall clock
(``magman.runtime.app``) and ``magman replay`` replays them.

Several balls use the multi-ball rates (camera 35 Hz as in thesis §5.7, control 210 Hz, plant
1050 Hz), the latency-compensated estimator per ball with association of unordered detections,
the allocation told each ball's centre height, and the pair barrier. Their starts: balls at rest
on the flat, at least 30 mm apart.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from magman import config
from magman.errors import MagmanError

from . import metrics as m
from .recorder import LoopRecord
from .runner import PlantMismatch, simulated_loop
from .stack import DEFAULT_ESTIMATOR, ESTIMATORS, StackOptions, make_estimator  # noqa: F401 (the scenarios' names)
from .stack_options import with_controller_options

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
#: Multi-ball rates (thesis §5.7: camera 35 Hz with two balls), integer multiples of each other.
MULTIBALL_CAMERA_RATE = 35.0
MULTIBALL_CONTROL_RATE = 210.0
MULTIBALL_PLANT_RATE = 1050.0


@dataclass
class Task:
    """What one scenario run asks for, built from the nominal platform and the run's random generator."""

    controller: Any
    initial_state: np.ndarray
    """(5,) for one ball, (B, 5) for several: x, y, vx, vy, s."""
    kind: str  # "oscillation" | "tracking" | "regulation" | "apex" | "sync" | "swap"
    axis_angle: float = 0.0
    target_speed: float | None = None
    target: np.ndarray | None = None
    path: Any = None
    apex_height: float | None = None
    settle_time: float = 0.0
    notes: dict[str, Any] = field(default_factory=dict)

    @property
    def initial_states(self) -> np.ndarray:
        """(B, 5) initial states."""
        return np.atleast_2d(np.asarray(self.initial_state, dtype=float))

    @property
    def ball_count(self) -> int:
        return self.initial_states.shape[0]


def _one_ball_platform(platform):
    return platform if len(platform.balls) == 1 else platform.with_ball_count(1)


@dataclass(frozen=True)
class Scenario:
    """A named closed-loop task: how to build it, run it and score it.

    ``prepare`` turns the nominal platform into the one the run uses (ball count, rates);
    ``build`` makes the task from it and a seeded generator; ``stack`` and ``mismatch`` are the
    defaults of the control stack and the plant side; ``score`` computes the metrics of a run.
    """

    name: str
    summary: str
    duration: float
    build: Callable[[Any, np.random.Generator], Task]
    ball_count: int = 1
    preset: str = "filip2015"
    prepare: Callable[[Any], Any] = _one_ball_platform
    stack: StackOptions = StackOptions()
    mismatch: PlantMismatch = PlantMismatch()
    score: Callable[..., dict] | None = None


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


def cross_axis_gains(platform, bandwidth: float | None = None):
    """PID gains that make M s^2 + (b + K_D) s + K_P have natural frequency ``bandwidth`` rad/s.

    Default: ``[controller] cross_bandwidth`` (10 rad/s), the cross axis of the oscillation tasks:
    the thesis's Tab. 5.1 gains (about 4 rad/s) leave 1.1 mm of cross-axis RMS on the realistic
    plant; with the delay-compensated estimate a 10 rad/s loop is stable and halves it. The
    along-axis PID of ``oscillate-reference`` uses ``along_bandwidth`` (6 rad/s): with the thesis's
    gains the ball needs 14 s to lock onto the triangle reference, with 6 rad/s 1.4 s.
    """
    from magman.control import PIDGains

    ball = platform.ball
    inertance = (1.0 + ball.inertia_factor) * ball.mass
    bandwidth = platform.controller.cross_bandwidth if bandwidth is None else bandwidth
    return PIDGains.from_bandwidth(inertance, bandwidth, damping=0.8, drag=platform.plant.viscous_drag)


def task_gains(platform, bandwidth: float | None = None):
    """The oscillation tasks' PID gains: ``cross_axis_gains`` or, with ``[controller] gains = "thesis"``, Tab. 5.1."""
    if platform.controller.gains == "thesis":
        from magman.control import PIDGains

        return PIDGains.thesis(platform)
    return cross_axis_gains(platform, bandwidth)


def _oscillate_reference(platform, rng) -> Task:
    from magman.control.oscillation import ReferenceOscillation

    along = task_gains(platform, platform.controller.along_bandwidth)
    controller = ReferenceOscillation(platform, TARGET_SPEED, 0.0, gains=along, cross_gains=task_gains(platform))
    return Task(controller, _at_rest(random_flat_point(platform, rng)), "oscillation", 0.0, TARGET_SPEED,
                settle_time=6.0)


def _oscillate_natural(platform, rng) -> Task:
    from magman.control.oscillation import NaturalOscillation

    controller = NaturalOscillation(platform, TARGET_SPEED, 0.0, cross_gains=task_gains(platform),
                                    mode=platform.controller.oscillation)
    return Task(controller, _at_rest(random_flat_point(platform, rng)), "oscillation", 0.0, TARGET_SPEED,
                settle_time=6.0)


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


def _identify(platform, rng) -> Task:
    from magman.control.excitation import ExcitationController

    controller = ExcitationController(platform, seed=int(rng.integers(0, 2**31)))
    return Task(controller, _at_rest(random_flat_point(platform, rng, 0.3)), "identification")


# --------------------------------------------------------------------------- several balls
def multiball_platform(platform, ball_count: int):
    """``platform`` with ``ball_count`` balls and the multi-ball rates (35 / 210 / 1050 Hz)."""
    platform = platform.with_ball_count(ball_count)
    return config.replace(platform, camera={"rate": MULTIBALL_CAMERA_RATE},
                          rates={"control": MULTIBALL_CONTROL_RATE, "plant": MULTIBALL_PLANT_RATE})


def random_start(platform, ball_count: int, rng: np.random.Generator, *, min_separation: float = 0.03,
                 radius: float | None = None, attempts: int = 10_000) -> np.ndarray:
    """(B, 2) positions at rest on the flat, pairwise >= ``min_separation`` apart (rejection sampling).

    ``radius``: largest distance from the centre (default: flat radius minus the ball radius, so
    every ball starts fully on the flat). The separation is at least the contact distance of the
    largest balls plus 2 mm: 30 mm centre to centre is contact for the 30 mm-diameter balls of
    ``filip2015``, and a start in contact is no test of collision avoidance.
    """
    largest = max(b.radius for b in platform.balls)
    min_separation = max(float(min_separation), 2 * largest + 0.002)
    limit = platform.surface.flat_radius - largest if radius is None else radius
    positions = np.zeros((ball_count, 2))
    for _ in range(attempts):
        rho = limit * np.sqrt(rng.random(ball_count))
        angle = rng.uniform(0, 2 * np.pi, ball_count)
        positions = np.column_stack([rho * np.cos(angle), rho * np.sin(angle)])
        d = np.linalg.norm(positions[:, None] - positions[None], axis=-1)
        if np.all(d[np.triu_indices(ball_count, 1)] >= min_separation):
            return positions
    raise MagmanError(f"no start with {ball_count} balls {min_separation} m apart within {limit} m")


def _at_rest_all(positions) -> np.ndarray:
    states = np.zeros((len(positions), 5))
    states[:, :2] = positions
    return states


def _sync(axis_angles, phase_lags):
    def build(platform, rng) -> Task:
        from magman.control.cascade import CascadeController

        start = random_start(platform, len(axis_angles), rng)
        controller = CascadeController(platform, axis_angles, phase_lags)
        return Task(controller, _at_rest_all(start), "sync")

    return build


def _swap(platform, rng) -> Task:
    from magman.control.swap import SwapController

    start = random_start(platform, 2, rng)
    return Task(SwapController(platform, start), _at_rest_all(start), "swap")


def _prepare_for(ball_count: int):
    return lambda platform: multiball_platform(platform, ball_count)


def score_several(task: Task, record: LoopRecord, platform, *, name: str = "", seed: int = 0) -> dict[str, Any]:
    """The metrics of a several-ball run (:mod:`magman.loop.multiball_metrics`)."""
    from .multiball_metrics import run_view, scenario_metrics

    view = run_view(name, seed, platform, task, record)
    metrics = scenario_metrics(view)
    metrics["allocation_statuses"] = m.status_counts(record.channels["control"]["status"])
    metrics["slip_capped_fraction"] = m.slip_capped_fraction(record.channels["control"]["status"])
    barrier = record.channels.get("barrier")
    metrics["barrier_active_fraction"] = float(np.mean(barrier["active"])) if barrier and len(barrier["t"]) else 0.0
    metrics["association_misses"] = int(record.summaries.get("estimator", {}).get("association_misses", 0))
    return metrics


#: The several-ball scenarios' stack: one delay-compensated estimator per ball (the latency bank's
#: cost times B would not fit the 210 Hz step), corrected then predicted (the order the phase loop
#: was tuned with; see EstimatorBlock), the allocation evaluated where the balls are (no lead) and
#: told their centre heights, the pair barrier.
MULTIBALL_STACK = StackOptions(estimator="delay", lead=0.0, rim_heights=True, barrier_rate=12.0,
                               estimator_order="correct-predict")
#: The several-ball plant side: the realistic camera's noise and 2 % dropped frames.
MULTIBALL_MISMATCH = PlantMismatch(drop=0.02)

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
        Scenario("identify", "excite the ball on the flat for identification (steps, random force, coasting)",
                 60.0, _identify),
        # The sync patterns' fly-bys (pairs >= 50 mm apart at up to 0.3-0.4 m/s relative speed, both balls
        # pulled toward the centre on the rim) meet the exponential barrier condition unaided for lam >= 8, so
        # at 12 the barrier stays idle on the pattern and acts only on real conflicts.
        Scenario("sync2", "two balls on perpendicular axes, a quarter period apart", 75.0,
                 _sync((0.0, np.pi / 2), (0.0, np.pi / 2)), ball_count=2, preset="filip2015-small-ball",
                 prepare=_prepare_for(2), stack=MULTIBALL_STACK, mismatch=MULTIBALL_MISMATCH, score=score_several),
        # Directions 0, 120, 240 deg are the lines 0, 60, 120 deg (60 deg apart). With the lag of each ball
        # equal to its direction angle, the pairs never come closer than 56 mm on the nominal orbit; the
        # same lags on directions 0, 60, 120 deg would pass two pairs at 32 mm.
        Scenario("sync3", "three balls on axes 60 deg apart, a third of a period apart", 75.0,
                 _sync((0.0, 2 * np.pi / 3, 4 * np.pi / 3), (0.0, 2 * np.pi / 3, 4 * np.pi / 3)), ball_count=3,
                 preset="filip2015-small-ball", prepare=_prepare_for(3), stack=MULTIBALL_STACK,
                 mismatch=MULTIBALL_MISMATCH, score=score_several),
        # swap passes the balls deliberately close: the early, gentle braking of lam = 5 keeps them apart.
        Scenario("swap", "two balls exchange their positions without touching", 8.0, _swap, ball_count=2,
                 preset="filip2015-small-ball", prepare=_prepare_for(2),
                 stack=replace(MULTIBALL_STACK, barrier_rate=5.0),
                 mismatch=MULTIBALL_MISMATCH, score=score_several),
    )
}


def build_task(name: str, platform, seed: int = 0) -> Task:
    """The :class:`Task` of scenario ``name`` for the nominal platform (prepared by the scenario) and a seed."""
    scenario = get_scenario(name)
    return scenario.build(scenario.prepare(platform), np.random.default_rng(seed))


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
    """The metrics of a one-ball run (see :mod:`magman.loop.metrics` for the definitions)."""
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
    result["slip_capped_fraction"] = m.slip_capped_fraction(record.channels["control"]["status"])
    if "sliding" in plant:  # time the ball slid (physics.md §6a), counted over the plant rows
        result["sliding_time"] = float(np.sum(plant["sliding"] > 0.5) * (t[1] - t[0])) if len(t) > 1 else 0.0
    result.update(record.camera_stats)
    return result


def score_run(scenario: Scenario, task: Task, record: LoopRecord, platform, *, seed: int = 0) -> dict[str, Any]:
    """The scenario's metrics of a run on ``platform`` (the prepared one)."""
    if scenario.score is None:
        return score(task, record, platform)
    return scenario.score(task, record, platform, name=scenario.name, seed=seed)


def run_scenario(
    name: str,
    platform,
    *,
    duration: float | None = None,
    seed: int = 0,
    mismatch: PlantMismatch | None = None,
    estimator: str | None = None,
    log=None,
    vision: bool = False,
    task: Task | None = None,
    stack: StackOptions | None = None,
    progress=None,
) -> ScenarioResult:
    """Run one scenario on the nominal ``platform`` against a (mismatched) simulated plant.

    ``mismatch`` defaults to the scenario's; ``estimator`` (and ``stack``) override the scenario's
    control stack. ``log``: a :class:`magman.io.RunLog` to stream every signal into (plus
    metrics.json). ``task``: the scenario's task if already built (:func:`build_task` with the
    same seed). ``progress(fraction)`` after each simulated second.
    """
    scenario = get_scenario(name)
    duration = scenario.duration if duration is None else float(duration)
    if not (np.isfinite(duration) and duration > 0):
        raise MagmanError(f"duration = {duration}: must be a positive number of seconds")
    mismatch = mismatch or scenario.mismatch
    if mismatch.latency is not None and mismatch.latency < platform.camera.exposure:
        raise MagmanError(
            f"--plant latency = {mismatch.latency}: must be >= the exposure {platform.camera.exposure} s "
            "(the frame ends before it can be delivered)"
        )
    stack = stack or scenario.stack
    if estimator is not None:
        stack = replace(stack, estimator=estimator)
    platform = scenario.prepare(with_controller_options(platform, stack))
    if task is None:
        task = scenario.build(platform, np.random.default_rng(seed))
    loop = simulated_loop(platform, task.controller, task.initial_states, mismatch=mismatch, seed=seed, options=stack,
                          vision=vision, capacity_seconds=min(duration, 120.0))
    record = loop.run(duration, log=log, progress=progress)
    metrics = score_run(scenario, task, record, platform, seed=seed)
    if log is not None:
        t = record.channels["plant"]["t"]
        reference = reference_positions(task, t)
        if reference is not None:
            log.channel("reference", ["t", "x_ref", "y_ref"]).extend(np.column_stack([t, reference]))
        log.write_metrics(metrics)
    return ScenarioResult(name, metrics, record, task, getattr(log, "folder", None))
