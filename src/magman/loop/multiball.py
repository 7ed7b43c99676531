"""Several balls in the loop: the sync2, sync3 and swap scenarios (issue 6, thesis §5.7).

The loop is the closed-loop engineer's multirate scheduler (``magman.loop.scheduler``) with the
shared camera block (``magman.loop.camera``), plus the multi-ball blocks of this module:

    camera (35 Hz frames, exposure, latency, noise, drops)  -- samples the plant every control step
    detector      drops the identities: the frame's centres as an unordered set (seeded shuffle)
    estimator     gated Hungarian association to the predictions, one delay-compensated
                  estimator per ball (contract E)
    controller    the task (cascade oscillations or swap paths) -> desired forces (B, 2)
    allocator     the pair barrier's rows as soft LinearForceConstraints in the coupled allocation
                  (contract A, exclusion radius r_c / 5) -> coil weights
    plant         PlantSimulator (contract B) held at the weights over one control period

Rates: camera 35 Hz, control 210 Hz (6 steps per frame), plant 1050 Hz (5 steps per control
step): ``multiball_platform`` sets them. Scenarios:

* ``sync2``: two balls on perpendicular axes, a quarter period apart (thesis's demonstration);
* ``sync3``: three balls on axes 60 deg apart, a third of a period apart (directions 0, 120,
  240 deg with lags 0, 120, 240 deg: every pair stays >= 56 mm apart on the nominal orbit);
* ``swap``: two balls exchange their positions without touching: both follow a half turn about
  their midpoint, moving apart to 50 mm at mid-turn; the barrier guards the rest.

Starts are random (seeded): balls at rest on the flat, at least 30 mm apart.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numba
import numpy as np

from magman import config
from magman.actuation import Allocator
from magman.control.barrier import PairBarrier
from magman.control.cascade import CascadeController, CascadeGains
from magman.errors import MagmanError
from magman.geometry.profiles import centre_profile
from magman.estimation.association import DetectionAssociator

from .blocks import Block, Measurement, period_from_rate
from .camera import CameraBlock
from .components import PlantBlock
from .scheduler import Scheduler

SCENARIOS = ("sync2", "sync3", "swap")

#: Multi-ball rates (thesis §5.7: camera 35 Hz with two balls), integer multiples of each other.
CAMERA_RATE = 35.0
CONTROL_RATE = 210.0
PLANT_RATE = 1050.0


@dataclass(frozen=True)
class ScenarioSpec:
    """What a scenario asks of the balls."""

    name: str
    ball_count: int
    axis_angles: tuple[float, ...] = ()
    phase_lags: tuple[float, ...] = ()
    default_duration: float = 75.0
    barrier_rate: float = 12.0
    """lam of the pair barrier (1/s), see :class:`PairBarrier`: the sync patterns' fly-bys (pairs
    >= 50 mm apart at up to 0.3-0.4 m/s relative speed, both balls pulled toward the centre on
    the rim) meet the exponential CBF condition unaided for lam >= 8, so at 12 the barrier stays
    idle on the pattern and acts only on real conflicts. At lam = 5 it was active in 55 % of the
    steps of a synchronized sync3 run and deformed the orbits the phase loop was trying to lock."""


SPECS = {
    "sync2": ScenarioSpec("sync2", 2, (0.0, np.pi / 2), (0.0, np.pi / 2)),
    # Directions 0, 120, 240 deg are the lines 0, 60, 120 deg (60 deg apart). With the lag of each
    # ball equal to its direction angle, the pairs never come closer than 56 mm on the nominal
    # orbit; the same lags on directions 0, 60, 120 deg would pass two pairs at 32 mm.
    "sync3": ScenarioSpec("sync3", 3, (0.0, 2 * np.pi / 3, 4 * np.pi / 3), (0.0, 2 * np.pi / 3, 4 * np.pi / 3)),
    # swap passes the balls deliberately close: the early, gentle braking of lam = 5 (validated
    # on 300 seeds, every one contact-free) is kept
    "swap": ScenarioSpec("swap", 2, default_duration=8.0, barrier_rate=5.0),
}


def multiball_platform(platform, ball_count: int):
    """``platform`` with ``ball_count`` balls and the multi-ball rates (35 / 210 / 1050 Hz)."""
    platform = platform.with_ball_count(ball_count)
    return config.replace(platform, camera={"rate": CAMERA_RATE}, rates={"control": CONTROL_RATE, "plant": PLANT_RATE})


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


def plant_platform(platform, *, mass_scale: float = 1.0, force_scale: float = 1.0, **plant: Any):
    """The simulated plant's platform: ball masses and force scales multiplied, ``plant`` section edits."""
    balls = tuple(
        b.model_copy(update={"mass": b.mass * mass_scale, "force_scale": b.force_scale * force_scale})
        for b in platform.balls
    )
    modified = platform.model_copy(update={"balls": balls})
    return config.replace(modified, plant=plant) if plant else config.replace(modified)


# --------------------------------------------------------------------------------------- blocks
class DetectorBlock(Block):
    """The blob detector's view of a frame: centres without identities, in a random order.

    Input ``measurement`` (the camera block's, rows in ball order); output ``detections``: a
    :class:`Measurement` whose ``positions`` are the found centres (N <= B rows) shuffled.
    """

    name = "detector"
    inputs = ("measurement",)
    outputs = ("detections",)

    def __init__(self, period, seed: int = 0):
        self.period = period
        self.seed = seed
        self.reset()

    def reset(self) -> None:
        self._rng = np.random.default_rng(self.seed + 7919)
        self._last = -1

    def initial_outputs(self):
        return {"detections": None}

    def step(self, t, inputs):
        m: Measurement = inputs["measurement"]
        if m is None or m.sequence == self._last or m.sequence < 0:
            return {}
        self._last = m.sequence
        found = m.positions[np.all(np.isfinite(m.positions), axis=1)]
        shuffled = found[self._rng.permutation(len(found))]
        return {"detections": Measurement(m.sequence, m.time, m.arrival, shuffled)}


class MultiBallEstimatorBlock(Block):
    """Association + one delay-compensated estimator per ball.

    Inputs ``detections``, ``force_applied`` (B, 2) (held over the last control period); output
    ``estimates``: dict with ``position`` (B, 2), ``velocity`` (B, 2), ``matched`` (B,) of the last frame.
    """

    name = "estimator"
    inputs = ("detections", "force_applied")
    outputs = ("estimates",)

    def __init__(self, platform, initial_positions: np.ndarray, *, gate: float = 0.02, rim_model: bool = True):
        from magman.estimation import DelayCompensatedEstimator

        self.platform = platform
        self.period = period_from_rate(platform.rates.control)
        self.ball_count = len(platform.balls)
        self.initial = np.asarray(initial_positions, dtype=float)
        self.estimators = [
            DelayCompensatedEstimator(platform, float(self.period), ball_index=b, rim_model=rim_model)
            for b in range(self.ball_count)
        ]
        self.associator = DetectionAssociator(self.ball_count, gate=gate)
        self.reset()

    def reset(self) -> None:
        for b, est in enumerate(self.estimators):
            est.reset(self.initial[b], np.zeros(2), 0.0)
        self.associator.reset(0.0)
        self._last = -1
        self._matched = np.ones(self.ball_count, dtype=bool)
        self.misses = 0

    def _current(self) -> dict:
        """The estimates now, in fresh arrays (a signal must not change after it is published)."""
        position = np.empty((self.ball_count, 2))
        velocity = np.empty((self.ball_count, 2))
        for b, est in enumerate(self.estimators):
            est.write_estimate(position[b], velocity[b])
        return {"position": position, "velocity": velocity, "matched": self._matched}

    def initial_outputs(self):
        return {"estimates": self._current(), "force_applied": np.zeros((self.ball_count, 2))}

    def step(self, t, inputs):
        det: Measurement | None = inputs["detections"]
        out = self._current()
        if det is not None and det.sequence != self._last:
            self._last = det.sequence
            position, velocity = out["position"], out["velocity"]
            # where each ball was at the exposure: the estimate now, back along its velocity
            predicted = position - velocity * max(t - det.time, 0.0)
            result = self.associator.assign(det.positions, predicted, det.time)
            self._matched = matched = result.matched
            measured = result.measured
            for b, est in enumerate(self.estimators):
                if matched[b]:
                    est.correct(measured[b], det.time)
                    est.write_estimate(position[b], velocity[b])
                else:
                    self.misses += 1
            out["matched"] = matched
        force = inputs["force_applied"]
        for b, est in enumerate(self.estimators):
            est.predict(force[b])
        return {"estimates": out}


class SwapController:
    """Both balls turn half a circle about their midpoint, moving apart on the way.

    The turn angle follows a minimum-jerk profile over ``duration``; the radius of the turn grows
    from half the start distance to ``radius`` at mid-turn and shrinks back (a sin^2 bulge), so
    the balls pass each other with room to spare for tracking errors instead of grazing the
    barrier. Tracking: F = M (a_ref + k_p e + k_d edot) + b v, the reference's velocity and
    acceleration by central differences of the (smooth) path.
    """

    def __init__(self, platform, start: np.ndarray, *, t_start: float = 0.5, duration: float = 5.0,
                 radius: float = 0.025, stiffness: float = 30.0, damping: float = 11.0, force_limit: float = 0.2):
        self.start = np.asarray(start, dtype=float)
        self.mid = self.start.mean(axis=0)
        self.offset = self.start - self.mid  # (2, 2): +r and -r
        self.r0 = float(np.linalg.norm(self.offset[0]))
        self.radius = max(float(radius), self.r0)
        self.t_start, self.duration = t_start, duration
        self.stiffness, self.damping = stiffness, damping
        balls = platform.balls
        self.inertance = np.array([(1 + b.inertia_factor) * b.mass for b in balls])
        self.force_limit = force_limit * np.array([b.mass for b in balls]) / 0.110
        self.drag = platform.plant.viscous_drag

    def position(self, t: float) -> np.ndarray:
        """Reference positions (2, 2) at time t."""
        tau = min(max((t - self.t_start) / self.duration, 0.0), 1.0)
        angle = np.pi * (10 * tau**3 - 15 * tau**4 + 6 * tau**5)
        grow = 1.0 + (self.radius / max(self.r0, 1e-9) - 1.0) * np.sin(np.pi * tau) ** 2
        c, s = np.cos(angle), np.sin(angle)
        rot = np.array([[c, -s], [s, c]])
        return self.mid + grow * (self.offset @ rot.T)

    def reference(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        h = 1e-3
        p, before, after = self.position(t), self.position(t - h), self.position(t + h)
        return p, (after - before) / (2 * h), (after - 2 * p + before) / h**2

    def update(self, t: float, positions: np.ndarray, velocities: np.ndarray) -> np.ndarray:
        p_ref, v_ref, a_ref = self.reference(t)
        acc = a_ref + self.stiffness * (p_ref - positions) + self.damping * (v_ref - velocities)
        force = self.inertance[:, None] * acc + self.drag * velocities
        norm = np.linalg.norm(force, axis=1)
        return force * np.minimum(1.0, self.force_limit / np.maximum(norm, 1e-12))[:, None]

    def reset(self) -> None:
        """Stateless: the reference is a function of time."""


@numba.njit(cache=True)
def _table_heights(positions, rho_step, tables, out):
    """out_b = tables[b](|p_b|): linear interpolation on a uniform rho grid, clamped at its end."""
    n = tables.shape[1]
    for b in range(positions.shape[0]):
        f = np.sqrt(positions[b, 0] ** 2 + positions[b, 1] ** 2) / rho_step
        if f >= n - 1:
            out[b] = tables[b, n - 1]
        else:
            i = int(f)
            w = f - i
            out[b] = (1.0 - w) * tables[b, i] + w * tables[b, i + 1]


class MultiBallControlBlock(Block):
    """Task controller + pair barrier + coupled allocation, at the control rate.

    Input ``estimates``; outputs ``weights`` (K,), ``excitation`` (K,), ``force_applied`` (B, 2),
    ``force_desired`` (B, 2), ``barrier_slack`` (P,).
    """

    name = "controller"
    inputs = ("estimates",)
    outputs = ("weights", "excitation", "force_applied", "force_desired", "barrier_slack")

    def __init__(self, platform, task, *, barrier: PairBarrier | None, allocator: Allocator,
                 rim_heights: bool = True):
        self.period = period_from_rate(platform.rates.control)
        self.task = task
        self.barrier = barrier
        self.allocator = allocator
        self.ball_count = len(platform.balls)
        self.coil_count = len(platform.coil_positions)
        # Ball-centre height above the coils, d + z(rho), tabulated per ball: on the rim a ball sits
        # higher than the flat's d and every coil pulls it less. The allocation is told (its
        # ``heights``), so the forces it aims for (and reports to the estimators) are the ones
        # the 3-D coil law gives there, also on a rim ball that only the other balls' coils reach.
        self.rim_heights = bool(rim_heights)
        self._rho_table = np.linspace(0.0, 0.2, 2001)
        self._height_tables = np.stack([
            platform.coils.height + centre_profile(platform.surface, b.radius).height(
                np.minimum(self._rho_table, centre_profile(platform.surface, b.radius).rho_max))
            for b in platform.balls])
        self.reset()

    def heights(self, positions: np.ndarray) -> np.ndarray:
        """(B,) ball-centre heights above the coil plane at ``positions`` (B, 2) (m)."""
        out = np.empty(self.ball_count)
        _table_heights(np.ascontiguousarray(positions, dtype=np.float64), float(self._rho_table[1]),
                       self._height_tables, out)
        return out

    def reset(self) -> None:
        self.task.reset()
        self.allocator.reset()  # its warm start too, so that a reset loop repeats exactly
        self.statuses = {}
        self.barrier_active = 0

    def initial_outputs(self):
        return {"weights": np.zeros(self.coil_count), "excitation": np.zeros(self.coil_count)}

    def step(self, t, inputs):
        est = inputs["estimates"]
        p, v = est["position"], est["velocity"]
        desired = self.task.update(t, p, v)
        slack = np.zeros(0)
        barrier = self.barrier
        z = self.heights(p) if self.rim_heights and np.all(np.isfinite(p)) else None
        if barrier is None:
            result = self.allocator.solve(p, desired, heights=z)
        else:
            # Exact shortcuts: when the unconstrained (box) optimum meets every barrier row it is
            # also the optimum of the constrained QP (zero slack costs nothing; the regularized
            # QP's optimum is unique), so the larger QP is solved only when a row is violated.
            # When the desired forces themselves violate a row the box optimum almost always
            # does too: the constrained QP is then solved directly (exact either way).
            barrier.update(p, v)
            constrain = barrier.violated_by(desired)
            if not constrain:
                result = self.allocator.solve(p, desired, heights=z)
                constrain = not result.ok or barrier.violated_by(result.force)
            if constrain:
                result = self.allocator.solve(p, desired, constraints=barrier.last_constraints(), heights=z)
                slack = result.constraint_slack
                self.barrier_active += 1
        statuses = self.statuses
        statuses[result.status] = statuses.get(result.status, 0) + 1
        return {"weights": result.w, "excitation": result.u, "force_applied": result.force,
                "force_desired": desired, "barrier_slack": slack}


# ------------------------------------------------------------------------------------- the run
@dataclass
class MultiBallRun:
    """Everything a multi-ball run produced: traces at the control rate, metrics, the blocks."""

    scenario: str
    seed: int
    platform: Any
    t: np.ndarray
    states: np.ndarray  # (N, B, 5) true
    estimates: np.ndarray  # (N, B, 2) estimated positions
    excitation: np.ndarray  # (N, K)
    slack: np.ndarray  # (N, P)
    lags: np.ndarray  # (B,) phase lags the controller held (sync scenarios)
    axes: np.ndarray  # (B, 2) oscillation axes (sync scenarios)
    start: np.ndarray  # (B, 2)
    metrics: dict = field(default_factory=dict)
    events: list = field(default_factory=list)
    contacts: int = 0
    min_distance: float = float("nan")
    reference: Any = None


def build_loop(scenario: str, platform, *, seed: int = 0, plant_overrides: Mapping[str, float] | None = None,
               noise: float = 3e-4, drop_probability: float = 0.02, barrier: bool = True,
               gains: CascadeGains | None = None, rim_model: bool = True, rim_heights: bool = True):
    """The scheduler and blocks of a scenario: (scheduler, blocks dict, start positions, task).

    ``rim_heights``: give the allocation each ball's true centre height (see
    :class:`MultiBallControlBlock`); False: the flat's d for every ball (the thesis's model)."""
    if scenario not in SPECS:
        raise MagmanError(f"scenario = {scenario!r}: must be one of {', '.join(SCENARIOS)}")
    spec = SPECS[scenario]
    platform = multiball_platform(platform, spec.ball_count)
    rng = np.random.default_rng(seed)
    start = random_start(platform, spec.ball_count, rng)
    states = np.zeros((spec.ball_count, 5))
    states[:, :2] = start
    overrides = dict(plant_overrides or {})
    truth = plant_platform(platform, mass_scale=overrides.pop("mass_scale", 1.0),
                           force_scale=overrides.pop("force_scale", 1.0),
                           **{"seed": seed, **overrides})
    if scenario == "swap":
        task = SwapController(platform, start)
    else:
        task = CascadeController(platform, spec.axis_angles, spec.phase_lags, gains=gains)
    period = period_from_rate(platform.rates.control)
    camera = CameraBlock(platform, noise=noise, drop_probability=drop_probability, seed=seed,
                         ball_count=spec.ball_count)
    detector = DetectorBlock(period, seed=seed)
    estimator = MultiBallEstimatorBlock(platform, start, rim_model=rim_model)
    allocator = Allocator(platform, ball_count=spec.ball_count)
    pair_barrier = PairBarrier(platform, spec.ball_count, rate=spec.barrier_rate) if barrier else None
    controller = MultiBallControlBlock(platform, task, barrier=pair_barrier, allocator=allocator,
                                       rim_heights=rim_heights)
    from magman.dynamics import PlantSimulator

    initial = np.asarray(states, dtype=float)
    plant = PlantBlock(
        lambda: PlantSimulator(truth, initial.copy(), plant="realistic", seed=seed),
        period_from_rate(truth.rates.control),
    )
    blocks = {"camera": camera, "detector": detector, "estimator": estimator, "controller": controller, "plant": plant}
    scheduler = Scheduler(list(blocks.values()))
    return scheduler, blocks, start, task, platform


def run_scenario(scenario: str, platform, *, seed: int = 0, duration: float | None = None,
                 plant_overrides: Mapping[str, float] | None = None, barrier: bool = True,
                 gains: CascadeGains | None = None, rim_model: bool = True, progress=None) -> MultiBallRun:
    """Run one scenario and compute its metrics (``magman.loop.multiball_metrics``)."""
    from .multiball_metrics import scenario_metrics

    spec = SPECS.get(scenario)
    if spec is None:
        raise MagmanError(f"scenario = {scenario!r}: must be one of {', '.join(SCENARIOS)}")
    duration = spec.default_duration if duration is None else float(duration)
    if not duration > 0:
        raise MagmanError(f"duration = {duration}: must be > 0 s")
    scheduler, blocks, start, task, platform = build_loop(scenario, platform, seed=seed, plant_overrides=plant_overrides,
                                                          barrier=barrier, gains=gains, rim_model=rim_model)
    steps = int(round(duration * platform.rates.control))
    B, K = spec.ball_count, len(platform.coil_positions)
    pairs = B * (B - 1) // 2
    t = np.empty(steps)
    states = np.empty((steps, B, 5))
    estimates = np.empty((steps, B, 2))
    excitation = np.empty((steps, K))
    slack = np.zeros((steps, pairs))
    board = scheduler.signals
    chunk = max(1, steps // 100)
    for k in range(steps):
        scheduler.run_ticks(1)
        t[k] = blocks["plant"].simulator.t
        states[k] = board["plant_state"]
        estimates[k] = board["estimates"]["position"]
        excitation[k] = board["excitation"]
        s = board.get("barrier_slack")
        if s is not None and len(s) == pairs:
            slack[k] = s
        if progress is not None and k % chunk == 0:
            progress(k / steps)
        if np.all(board["escaped"]):
            t, states, estimates, excitation, slack = t[: k + 1], states[: k + 1], estimates[: k + 1], excitation[: k + 1], slack[: k + 1]
            break
    sim = blocks["plant"].simulator
    is_sync = scenario != "swap"
    run = MultiBallRun(
        scenario=scenario, seed=seed, platform=platform, t=t, states=states, estimates=estimates,
        excitation=excitation, slack=slack,
        lags=np.asarray(task.lags if is_sync else np.zeros(B)),
        axes=np.asarray(task.axes if is_sync else np.zeros((B, 2))),
        start=start, events=list(blocks["plant"].events), contacts=int(sim.contacts),
        min_distance=float(sim.min_distance), reference=None if is_sync else task,
    )
    run.metrics = scenario_metrics(run)
    run.metrics["allocation_statuses"] = dict(blocks["controller"].statuses)
    run.metrics["barrier_active_fraction"] = blocks["controller"].barrier_active / max(len(t), 1)
    run.metrics["association_misses"] = int(blocks["estimator"].misses)
    return run
