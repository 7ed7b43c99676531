"""The standard blocks of the one-ball loop: plant, estimator, task controller, allocator.

Each wraps a plain object of a lower layer (``magman.dynamics.PlantSimulator``,
``magman.estimation`` estimators, ``magman.control`` task controllers,
``magman.actuation.Allocator``) and gives it a period and the signal names of
:mod:`magman.loop.blocks`. Wiring, in execution order at a tick::

    camera      plant_state               -> measurement
    estimator   measurement, force_applied -> estimate           (force of the previous period)
    controller  estimate                  -> force_desired
    allocator   estimate, force_desired   -> weights, excitation, force_applied
    plant       weights                   -> plant_state, escaped  (state at the end of the period)

On hardware the plant block is replaced by a coil driver block (input ``weights`` or
``excitation``) and the camera block by a frame-grabber block (output ``measurement``).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from .blocks import Block, Estimate, Measurement, exact_period

_STATUS_CODES: dict[str, int] = {}


def status_code(status: str) -> int:
    """A small integer per allocation status (for numeric logs); see ``magman.actuation.allocation.STATUSES``."""
    code = _STATUS_CODES.get(status)
    if code is None:
        from magman.actuation.allocation import STATUSES

        code = _STATUS_CODES[status] = STATUSES.index(status) if status in STATUSES else 99
    return code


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
    """

    name = "plant"
    inputs = ("weights",)
    outputs = ("plant_state", "escaped")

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

    def reset(self) -> None:
        if not self._fresh:
            self.simulator = self._make_simulator()
            self._fresh = True
        self.events = []
        self._read_escaped()

    def initial_outputs(self):
        return {"plant_state": self.simulator.states, "escaped": self.simulator.escaped}

    def step(self, t, inputs):
        self._fresh = False
        simulator = self.simulator
        events = simulator.advance(self._duration, inputs["weights"])
        published = self._published
        if events:
            self.events.extend(events)
            self._read_escaped()
        published["plant_state"] = simulator.states
        return published


class EstimatorBlock(Block):
    """Runs an estimator of ``magman.estimation`` at the control rate.

    At each step: propagate from the previous step to now with the force that the allocator
    applied over the last period (``predict``; equivalent to the estimator's own order correct,
    read, predict, because that force is only known after this block has stepped), then fuse a
    new camera measurement if one arrived (``correct`` with its time stamp; a delay-compensating
    estimator propagates it to now with its stored inputs). The estimator starts at the first
    valid measurement (position measured, velocity zero); before that the estimate is NaN and the
    controller block commands no force.

    The published :class:`Estimate` is one object per block, updated in place every step: its
    arrays are the estimator's own live views when it offers them (``estimate_views``, the
    delay-compensated estimators), else copies (``write_estimate``): nothing is allocated per step.
    """

    name = "estimator"
    inputs = ("measurement", "force_applied")
    outputs = ("estimate",)

    def __init__(self, estimator, period, ball: int = 0, *, name: str = "estimator", output: str = "estimate"):
        self.estimator = estimator
        self.period = exact_period(period)
        self.ball = int(ball)
        # Several estimators can run side by side (one drives the controller, the others are
        # only watched, e.g. for the thesis's Fig. 5.3): each gets its own name and output.
        self.name = name
        self.output = output
        self.outputs = (output,)
        self._zero = np.zeros(2)
        self.reset()

    def reset(self) -> None:
        self._started = False
        self._last_sequence = -1
        self._waiting = {self.output: Estimate(0.0, np.full(2, np.nan), np.full(2, np.nan))}  # before the start
        views = getattr(self.estimator, "estimate_views", None)
        self._live = views is not None
        position, velocity = views() if views is not None else (np.zeros(2), np.zeros(2))
        self._estimate = Estimate(0.0, position, velocity)
        self._published = {self.output: self._estimate}

    def initial_outputs(self):
        return {self.output: Estimate(0.0, np.full(2, np.nan), np.full(2, np.nan))}

    def _publish(self, t: float) -> dict:
        estimate, estimator = self._estimate, self.estimator
        estimate.time = t
        if not self._live:
            write = getattr(estimator, "write_estimate", None)
            if write is not None:
                write(estimate.position, estimate.velocity)
            else:
                estimate.position[:] = estimator.position
                estimate.velocity[:] = estimator.velocity
        return self._published

    def step(self, t, inputs):
        measurement: Measurement = inputs["measurement"]
        fresh = measurement.sequence > self._last_sequence
        valid = False
        if fresh:
            self._last_sequence = measurement.sequence
            position = measurement.positions[self.ball]
            valid = math.isfinite(position[0]) and math.isfinite(position[1])
        estimator = self.estimator
        if not self._started:
            if valid:
                estimator.reset(position, self._zero, t)
                self._started = True
                return self._publish(t)
            waiting = self._waiting
            waiting[self.output].time = t
            return waiting
        estimator.predict(inputs["force_applied"])
        if valid:
            estimator.correct(position, measurement.time)
        return self._publish(t)


def _finite_pair(vector) -> bool:
    return math.isfinite(vector[0]) and math.isfinite(vector[1])


class ControllerBlock(Block):
    """Runs a task controller (``update(t, position, velocity) -> force (2,)``) at the control rate.

    The published ``force_desired`` is one (2,) array overwritten every step (zero when the estimate
    or the controller's answer is not finite). Controllers with ``update_into(t, p, v, out)`` write
    their force into a buffer of the block instead of returning a new array.
    """

    name = "controller"
    inputs = ("estimate",)
    outputs = ("force_desired",)

    def __init__(self, controller, period):
        self.controller = controller
        self.period = exact_period(period)
        self._force = np.zeros(2)
        self._wanted = np.zeros(2)
        self._update_into = getattr(controller, "update_into", None)
        self._published = {"force_desired": self._force}

    def reset(self) -> None:
        self.controller.reset()
        self._force[:] = 0.0

    def initial_outputs(self):
        return {"force_desired": np.zeros(2)}

    def step(self, t, inputs):
        estimate: Estimate = inputs["estimate"]
        force = self._force
        if not (_finite_pair(estimate.position) and _finite_pair(estimate.velocity)):
            force[0] = force[1] = 0.0
            return self._published
        update_into = self._update_into
        if update_into is not None:  # the controller writes into the block's buffer (no array made)
            wanted = update_into(t, estimate.position, estimate.velocity, self._wanted)
        else:
            wanted = self.controller.update(t, estimate.position, estimate.velocity)
        fx, fy = float(wanted[0]), float(wanted[1])
        if math.isfinite(fx) and math.isfinite(fy):
            force[0], force[1] = fx, fy
        else:
            force[0] = force[1] = 0.0
        return self._published


class AllocatorBlock(Block):
    """Turns the desired force into coil weights at the estimated position (contract A).

    ``lead`` (in control periods) evaluates the force model at the position predicted for a
    moment inside the coming hold interval, p + lead T v: the weights act over the whole
    interval while the ball moves, and the middle (lead 0.5) is where the mean force is best
    matched to first order.

    The inputs of the allocator are preallocated (1, 2) arrays filled with floats; with an
    ``Allocator(..., reuse_results=True)`` (as :class:`~magman.loop.runner.ClosedLoop` builds it)
    the published weights, excitation and force are the allocator's own buffers, overwritten by
    the next step: nothing is allocated per step.
    """

    name = "allocator"
    inputs = ("estimate", "force_desired")
    outputs = ("weights", "excitation", "force_applied", "allocation_status")

    def __init__(self, allocator, period, *, lead: float = 0.5):
        self.allocator = allocator
        self.period = exact_period(period)
        self.lead_time = float(lead) * float(self.period)
        self._coil_count = int(allocator.coil_count)
        self._position = np.zeros((1, 2))
        self._desired = np.zeros((1, 2))
        self.reset()

    def reset(self) -> None:
        reset_allocator = getattr(self.allocator, "reset", None)
        if reset_allocator is not None:  # the allocator's warm start, so a reset loop repeats exactly
            reset_allocator()
        self._off = np.zeros(self._coil_count)
        self._off_outputs = {"weights": self._off, "excitation": self._off, "force_applied": np.zeros(2),
                             "allocation_status": "off"}
        self._published: dict = {}
        self._result = None

    def initial_outputs(self):
        return {
            "weights": np.zeros(self._coil_count),
            "excitation": np.zeros(self._coil_count),
            "force_applied": np.zeros(2),
            "allocation_status": "off",
        }

    def step(self, t, inputs):
        estimate: Estimate = inputs["estimate"]
        if not _allocation_inputs(estimate.position, estimate.velocity, inputs["force_desired"], self.lead_time,
                                  self._position, self._desired):
            return self._off_outputs
        result = self.allocator.solve(self._position, self._desired)
        published = self._published
        if result is not self._result:  # a fresh result (or the first of a reused one): new views
            self._result = result
            published["weights"] = result.w
            published["excitation"] = result.u
            published["force_applied"] = result.force[0]
        published["allocation_status"] = result.status
        return published


@numba.njit(cache=True)
def _allocation_inputs(p, v, wanted, lead, position, desired):
    """The allocator's inputs in place: position (1, 2) = p + lead v (v ignored where not finite), desired (1, 2).

    Returns False (inputs untouched) when the estimated position is not finite: coils off.
    """
    px, py = p[0], p[1]
    if not (math.isfinite(px) and math.isfinite(py)):
        return False
    vx, vy = v[0], v[1]
    position[0, 0] = px + (lead * vx if math.isfinite(vx) else 0.0)
    position[0, 1] = py + (lead * vy if math.isfinite(vy) else 0.0)
    desired[0, 0], desired[0, 1] = wanted[0], wanted[1]
    return True
