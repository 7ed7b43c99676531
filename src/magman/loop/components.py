"""The standard blocks of the control loop, for any number of balls B: plant, estimator, controller, allocator.

Each wraps a plain object of a lower layer (``magman.dynamics.PlantSimulator``,
``magman.estimation`` estimators and ``DetectionAssociator``, ``magman.control`` task controllers
and ``PairBarrier``, ``magman.actuation.Allocator``) and gives it a period and the signal names of
:mod:`magman.loop.blocks`. Wiring, in execution order at a tick::

    camera      plant_state                -> measurement
    estimator   measurement, force_applied -> estimate          (force of the previous period)
    controller  estimate                   -> force_desired
    allocator   estimate, force_desired    -> weights, excitation, force_applied, allocation_status,
                                              barrier_active
    plant       weights                    -> plant_state, plant_time, escaped  (end of the period)

On hardware the plant block is replaced by a coil driver block (input ``excitation``) and the
camera block by a frame-grabber block (output ``measurement``); :mod:`magman.loop.stack` builds the
estimator, controller and allocator blocks of a task for every executor alike.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from .blocks import Block, Estimate, Measurement, exact_period
from .channels import status_code

__all__ = ["AllocatorBlock", "CentreHeights", "ControllerBlock", "EstimatorBlock", "PlantBlock", "status_code"]


class PlantBlock(Block):
    """The simulated plant: holds the coil weights over its period and integrates finely inside.

    Parameters
    ----------
    make_simulator : callable () -> magman.dynamics.PlantSimulator
        Builds the simulator in its initial state (called again by :meth:`reset` after a run,
        so a reset run repeats exactly). The simulator integrates at its own fixed step
        (``platform.rates.plant``, >= 1 kHz) within ``advance``.
    period : float or Fraction
        How long the weights are held per step (the control period).

    Outputs ``plant_state`` (B, 5) and ``plant_time`` (the end of the step's period), ``escaped``
    (B,), ``plant_sliding`` (B,) 1.0 for a ball sliding at the end of the step.
    :meth:`centre_heights` gives the centre heights of recorded states (the run log's z
    column) and :meth:`summary` the run's contacts, closest approach and events.
    """

    name = "plant"
    inputs = ("weights",)
    outputs = ("plant_state", "plant_time", "escaped", "plant_sliding")

    def __init__(self, make_simulator, period):
        self._make_simulator = make_simulator
        self.simulator = make_simulator()
        self.period = exact_period(period)
        self._duration = float(self.period)
        self._fresh = True
        self.events: list = []
        self._published: dict = {}
        self._read_escaped()

    def _read_escaped(self) -> None:
        # A ball escapes only with an "escaped" event (its state is frozen from then on), so the flags are
        # read again only after a step that returned events: the same (B,) array is published otherwise.
        self._published["escaped"] = escaped = self.simulator.escaped
        #: True once some ball has left the surface (a plain bool: the loop's stop test reads it every tick).
        self.any_escaped = bool(escaped.any())
        #: True once every ball has left the surface.
        self.all_escaped = bool(escaped.all())

    def reset(self) -> None:
        if not self._fresh:
            self.simulator = self._make_simulator()
            self._fresh = True
        self.events = []
        self._read_escaped()

    def initial_outputs(self):
        return {"plant_state": self.simulator.states, "plant_time": self.simulator.t, "escaped": self.simulator.escaped,
                "plant_sliding": self.simulator.sliding.astype(float)}

    def step(self, t, inputs):
        self._fresh = False
        simulator = self.simulator
        events = simulator.advance(self._duration, inputs["weights"])
        published = self._published
        if events:
            self.events.extend(events)
            self._read_escaped()
        published["plant_state"] = simulator.states
        published["plant_time"] = t + self._duration
        published["plant_sliding"] = simulator.last_sliding.astype(float)
        return published

    def centre_heights(self, states: np.ndarray) -> np.ndarray:
        """Centre heights z (N, B) of plant states (N, B, 5) on this plant's surface (bumps included)."""
        from magman.dynamics.simulate import centre_points

        return centre_points(self.simulator.system, np.asarray(states, dtype=float))[..., 2]

    def summary(self) -> dict:
        simulator = self.simulator
        return {"contacts": int(simulator.contacts), "min_distance": float(simulator.min_distance),
                "events": list(self.events), "escaped": simulator.escaped.copy()}


class EstimatorBlock(Block):
    """One estimator of ``magman.estimation`` per ball at the control rate, with the association.

    At each step: propagate every ball from the previous step to now with the force that the
    allocator applied over the last period (``predict``; equivalent to the estimator's own order
    correct, read, predict, because that force is only known after this block has stepped), then
    fuse a new camera measurement if one arrived (``correct`` with its time stamp; a
    delay-compensating estimator propagates it to now with its stored inputs).

    With one ball every detection is the ball. With several, the frame's detections are assigned
    to the balls by ``associator`` (a :class:`~magman.estimation.association.DetectionAssociator`:
    gated, optimal assignment against each ball's estimate taken back to the exposure time), so the
    camera may deliver them in any order.

    Start: with ``initial_positions`` (B, 2) (a simulation that placed the balls) every estimator
    starts there at rest at t = 0; otherwise at the first frame that shows every ball (position
    measured, velocity zero; several balls get their identities in the frame's order). Before the
    start the estimate is NaN and the controller and allocator blocks command nothing.

    ``order``: ``"predict-correct"`` (the default, above) or ``"correct-predict"``: fuse the frame
    into the estimate of now, publish it, then predict to the next step with the force on the
    board, which is the one applied over the *last* period (the controller of this step has not run
    yet), so the model's input lags one period. The several-ball scenarios keep that order: their
    phase loop was tuned with it, and with predict-correct the three-ball synchronization with the
    plant's balls 20 % lighter than the model succeeded on 86 of 100 seeds instead of 97 (the
    estimates themselves are closer to the truth: 0.81 against 1.06 mm RMS on those seeds).

    The published :class:`Estimate` is one object per block, updated in place every step: for one
    ball in the predict-correct order its arrays are the estimator's own live views when it offers
    them (``estimate_views``), else rows written by ``write_estimate``: nothing is allocated per step.
    """

    ORDERS = ("predict-correct", "correct-predict")

    name = "estimator"
    inputs = ("measurement", "force_applied")
    outputs = ("estimate",)

    def __init__(self, estimators, period, *, associator=None, initial_positions=None, name: str = "estimator",
                 output: str = "estimate", order: str = "predict-correct"):
        if order not in self.ORDERS:
            raise ValueError(f"{name}: order = {order!r}: allowed {', '.join(self.ORDERS)}")
        self.predict_first = order == "predict-correct"
        self.estimators = list(estimators) if isinstance(estimators, (list, tuple)) else [estimators]
        self.ball_count = len(self.estimators)
        if self.ball_count > 1 and associator is None:
            raise ValueError(f"{name}: {self.ball_count} balls need an associator")
        self.associator = associator
        self.initial_positions = None if initial_positions is None else np.asarray(initial_positions, dtype=float)
        if self.initial_positions is not None and self.initial_positions.shape != (self.ball_count, 2):
            raise ValueError(f"{name}: initial_positions must be ({self.ball_count}, 2)")
        self.period = exact_period(period)
        # Several estimators can run side by side (one drives the controller, the others are
        # only watched, e.g. for the thesis's Fig. 5.3): each gets its own name and output.
        self.name = name
        self.output = output
        self.outputs = (output,)
        self._zero = np.zeros(2)
        self.reset()

    @property
    def estimator(self):
        """The first ball's estimator (the one-ball loop's)."""
        return self.estimators[0]

    def reset(self) -> None:
        self._started = False
        self._last_sequence = -1
        self.misses = 0
        self._waiting = {self.output: Estimate.unknown(self.ball_count)}  # before the start
        one_live = self.ball_count == 1 and self.predict_first
        views = getattr(self.estimators[0], "estimate_views", None) if one_live else None
        self._live = views is not None
        if views is not None:
            position, velocity = views()
            self._estimate = Estimate(0.0, position, velocity)
        else:
            self._estimate = Estimate(0.0, np.zeros((self.ball_count, 2)), np.zeros((self.ball_count, 2)))
        self._published = {self.output: self._estimate}
        self._force_source = None
        self._force_rows: list = []
        if self.associator is not None:
            self.associator.reset(0.0)
        if self.initial_positions is not None:
            for b, estimator in enumerate(self.estimators):
                estimator.reset(self.initial_positions[b], self._zero, 0.0)
            self._started = True

    def initial_outputs(self):
        return {self.output: Estimate.unknown(self.ball_count)}

    def summary(self) -> dict:
        return {"association_misses": int(self.misses)}

    def _publish(self, t: float) -> dict:
        estimate = self._estimate
        estimate.time = t
        if not self._live:
            for b, estimator in enumerate(self.estimators):
                write = getattr(estimator, "write_estimate", None)
                if write is not None:
                    write(estimate.positions[b], estimate.velocities[b])
                else:
                    estimate.positions[b] = estimator.position
                    estimate.velocities[b] = estimator.velocity
        return self._published

    def _rows(self, force):
        """Per-ball row views of the applied force (made again only when the allocator's array changes)."""
        if force is not self._force_source:
            self._force_source = force
            force = np.asarray(force, dtype=float).reshape(self.ball_count, 2)
            self._force_rows = [force[b] for b in range(self.ball_count)]
        return self._force_rows

    def _start(self, measurement: Measurement, t: float) -> bool:
        positions = measurement.positions
        found = positions[np.all(np.isfinite(positions), axis=1)]
        if len(found) < self.ball_count:
            return False
        for b, estimator in enumerate(self.estimators):
            estimator.reset(found[b], self._zero, t)
        if self.associator is not None:
            self.associator.reset(t)
        self._started = True
        return True

    def step(self, t, inputs):
        measurement: Measurement = inputs["measurement"]
        fresh = measurement.sequence > self._last_sequence
        if fresh:
            self._last_sequence = measurement.sequence
        if self.ball_count == 1:
            return self._step_one(t, inputs, measurement, fresh)
        if not self._started:
            if fresh and self._start(measurement, t):
                return self._publish(t)
            self._waiting[self.output].time = t
            return self._waiting
        forces = self._rows(inputs["force_applied"])
        if self.predict_first:
            for estimator, force in zip(self.estimators, forces):
                estimator.predict(force)
        estimate = self._publish(t)[self.output]
        detections = measurement.positions
        if fresh and not np.isfinite(detections).all():  # a detector's padding rows: no detection
            detections = detections[np.all(np.isfinite(detections), axis=1)]
        if fresh and len(detections):
            # where each ball was at the exposure: the estimate now, back along its velocity
            predicted = estimate.positions - estimate.velocities * max(t - measurement.time, 0.0)
            result = self.associator.assign(detections, predicted, measurement.time)
            for b, estimator in enumerate(self.estimators):
                if result.matched[b]:
                    estimator.correct(result.measured[b], measurement.time)
                else:
                    self.misses += 1
            self._publish(t)
        elif fresh:
            self.misses += self.ball_count
        if not self.predict_first:  # the published rows keep this step's estimate; the estimators move on
            for estimator, force in zip(self.estimators, forces):
                estimator.predict(force)
        return self._published

    def _step_one(self, t, inputs, measurement: Measurement, fresh: bool):
        valid = False
        if fresh and len(measurement.positions):
            position = measurement.positions[0]
            valid = math.isfinite(position[0]) and math.isfinite(position[1])
        estimator = self.estimators[0]
        if not self._started:
            if valid:
                estimator.reset(position, self._zero, t)
                self._started = True
                return self._publish(t)
            waiting = self._waiting
            waiting[self.output].time = t
            return waiting
        force = self._rows(inputs["force_applied"])[0]
        if self.predict_first:
            estimator.predict(force)
        if valid:
            estimator.correct(position, measurement.time)
        elif fresh:
            self.misses += 1
        published = self._publish(t)
        if not self.predict_first:
            estimator.predict(force)
        return published


class ControllerBlock(Block):
    """Runs a task controller at the control rate: ``update(t, position, velocity) -> force``.

    A one-ball controller (B = 1) gets the ball's (2,) position and velocity and returns (2,); a
    several-ball controller (``ball_count`` attribute > 1) gets (B, 2) arrays and returns (B, 2).
    The published ``force_desired`` is one (B, 2) array overwritten every step: a ball whose
    estimate or requested force is not finite gets zero. Controllers with
    ``update_into(t, p, v, out)`` write their force into a buffer of the block instead of
    returning a new array.
    """

    name = "controller"
    inputs = ("estimate",)
    outputs = ("force_desired",)

    def __init__(self, controller, period, ball_count: int | None = None):
        self.controller = controller
        self.period = exact_period(period)
        self.ball_count = int(ball_count if ball_count is not None else getattr(controller, "ball_count", 1))
        self._force = np.zeros((self.ball_count, 2))
        self._row = self._force[0]  # the one-ball path writes here (a view made once, not per step)
        self._wanted = np.zeros(2)
        self._update_into = getattr(controller, "update_into", None) if self.ball_count == 1 else None
        self._published = {"force_desired": self._force}

    def reset(self) -> None:
        self.controller.reset()
        self._force[:] = 0.0

    def use_controller(self, controller) -> None:
        """Drive the same balls with another controller from the next step (call between steps)."""
        balls = int(getattr(controller, "ball_count", 1))
        if balls != self.ball_count:
            raise ValueError(f"controller for {balls} balls, block has {self.ball_count}")
        self.controller = controller
        self._update_into = getattr(controller, "update_into", None) if self.ball_count == 1 else None

    def initial_outputs(self):
        return {"force_desired": np.zeros((self.ball_count, 2))}

    def step(self, t, inputs):
        estimate: Estimate = inputs["estimate"]
        force = self._force
        if self.ball_count > 1:
            if not (np.isfinite(estimate.positions).all() and np.isfinite(estimate.velocities).all()):
                force[:] = 0.0
                return self._published
            wanted = np.asarray(self.controller.update(t, estimate.positions, estimate.velocities), dtype=float)
            force[:] = np.where(np.isfinite(wanted).all(axis=1, keepdims=True), wanted, 0.0)
            return self._published
        row = self._row
        if not (_finite_pair(estimate.position) and _finite_pair(estimate.velocity)):
            row[0] = row[1] = 0.0
            return self._published
        update_into = self._update_into
        if update_into is not None:  # the controller writes into the block's buffer (no array made)
            wanted = update_into(t, estimate.position, estimate.velocity, self._wanted)
        else:
            wanted = self.controller.update(t, estimate.position, estimate.velocity)
        fx, fy = float(wanted[0]), float(wanted[1])
        if math.isfinite(fx) and math.isfinite(fy):
            row[0], row[1] = fx, fy
        else:
            row[0] = row[1] = 0.0
        return self._published


def _finite_pair(vector) -> bool:
    return math.isfinite(vector[0]) and math.isfinite(vector[1])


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


class CentreHeights:
    """Ball-centre heights above the coil plane, d + z(rho), tabulated per ball.

    On the rim a ball sits higher than the flat's d and every coil pulls it less. The allocation
    is told (its ``heights``), so the forces it aims for (and reports to the estimators) are the
    ones the 3-D coil law gives there, also on a rim ball that only the other balls' coils reach.
    """

    def __init__(self, platform, *, samples: int = 2001, reach: float = 0.2):
        from magman.geometry.profiles import centre_profile

        self.ball_count = len(platform.balls)
        self._rho = np.linspace(0.0, reach, samples)
        tables = []
        for ball in platform.balls:
            profile = centre_profile(platform.surface, ball.radius)
            tables.append(platform.coils.height + profile.height(np.minimum(self._rho, profile.rho_max)))
        self._tables = np.stack(tables)
        self._out = np.empty(self.ball_count)

    def __call__(self, positions: np.ndarray) -> np.ndarray:
        """(B,) heights at ``positions`` (B, 2) (m); the array is reused by the next call."""
        _table_heights(np.ascontiguousarray(positions, dtype=np.float64), float(self._rho[1]), self._tables, self._out)
        return self._out


class AllocatorBlock(Block):
    """Turns the desired forces into coil weights at the estimated positions, every control step.

    ``lead`` (in control periods) evaluates the force model at the position predicted for a
    moment inside the coming hold interval, p + lead T v: the weights act over the whole
    interval while the ball moves, and the middle (lead 0.5) is where the mean force is best
    matched to first order.

    Several balls: ``heights`` (a :class:`CentreHeights`, optional) gives the allocation each
    ball's centre height; ``barrier`` (a :class:`~magman.control.barrier.PairBarrier`, optional)
    keeps the balls apart. The barrier's rows enter the allocation only when they bind: when the
    unconstrained (box) optimum meets every row it is also the optimum of the constrained QP (zero
    slack costs nothing; the regularized QP's optimum is unique), so the larger QP is solved only
    when a row is violated, and directly when the desired forces themselves violate one (the box
    optimum almost always does too). Exact either way.

    The allocator's inputs are preallocated (B, 2) arrays filled with floats; with an
    ``Allocator(..., reuse_results=True)`` (as :mod:`magman.loop.stack` builds it) the published
    weights, excitation and force are the allocator's own buffers, overwritten by the next step.
    """

    name = "allocator"
    inputs = ("estimate", "force_desired")
    outputs = ("weights", "excitation", "force_applied", "allocation_status", "barrier_active", "barrier_slack")

    def __init__(self, allocator, period, *, lead: float = 0.5, heights: CentreHeights | None = None, barrier=None):
        self.allocator = allocator
        self.period = exact_period(period)
        self.lead_time = float(lead) * float(self.period)
        self.heights = heights
        self.barrier = barrier
        self._coil_count = int(allocator.coil_count)
        self.ball_count = int(getattr(allocator, "ball_count", 1))
        self._position = np.zeros((self.ball_count, 2))
        self._desired = np.zeros((self.ball_count, 2))
        self.reset()

    def reset(self) -> None:
        reset_allocator = getattr(self.allocator, "reset", None)
        if reset_allocator is not None:  # the allocator's warm start, so a reset loop repeats exactly
            reset_allocator()
        self._off = np.zeros(self._coil_count)
        self._off_outputs = {"weights": self._off, "excitation": self._off,
                             "force_applied": np.zeros((self.ball_count, 2)), "allocation_status": "off",
                             "barrier_active": False, "barrier_slack": 0.0}
        self._published: dict = {"barrier_active": False, "barrier_slack": 0.0}
        self._result = None

    def initial_outputs(self):
        return {
            "weights": np.zeros(self._coil_count),
            "excitation": np.zeros(self._coil_count),
            "force_applied": np.zeros((self.ball_count, 2)),
            "allocation_status": "off",
            "barrier_active": False,
            "barrier_slack": 0.0,
        }

    def step(self, t, inputs):
        estimate: Estimate = inputs["estimate"]
        if not _allocation_inputs(estimate.positions, estimate.velocities, inputs["force_desired"], self.lead_time,
                                  self._position, self._desired):
            return self._off_outputs
        position, desired = self._position, self._desired
        z = self.heights(position) if self.heights is not None else None
        barrier = self.barrier
        published = self._published
        if barrier is None:
            result = self.allocator.solve(position, desired, heights=z)
        else:
            barrier.update(estimate.positions, estimate.velocities)
            constrain = barrier.violated_by(desired)
            if not constrain:
                result = self.allocator.solve(position, desired, heights=z)
                constrain = not result.ok or barrier.violated_by(result.force)
            slack = 0.0
            if constrain:
                result = self.allocator.solve(position, desired, constraints=barrier.last_constraints(), heights=z)
                if result.constraint_slack.size:
                    slack = float(result.constraint_slack.max())
            published["barrier_active"] = constrain
            published["barrier_slack"] = slack
        if result is not self._result:  # a fresh result (or the first of a reused one): new views
            self._result = result
            published["weights"] = result.w
            published["excitation"] = result.u
            published["force_applied"] = result.force
        published["allocation_status"] = result.status
        return published


@numba.njit(cache=True)
def _allocation_inputs(p, v, wanted, lead, position, desired):
    """The allocator's inputs in place: position (B, 2) = p + lead v (v ignored where not finite), desired (B, 2).

    Returns False (inputs untouched) when some estimated position is not finite: coils off.
    """
    for b in range(p.shape[0]):
        if not (math.isfinite(p[b, 0]) and math.isfinite(p[b, 1])):
            return False
    for b in range(p.shape[0]):
        vx, vy = v[b, 0], v[b, 1]
        position[b, 0] = p[b, 0] + (lead * vx if math.isfinite(vx) else 0.0)
        position[b, 1] = p[b, 1] + (lead * vy if math.isfinite(vy) else 0.0)
        desired[b, 0], desired[b, 1] = wanted[b, 0], wanted[b, 1]
    return True
