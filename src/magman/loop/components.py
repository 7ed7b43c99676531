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

import numpy as np

from .blocks import Block, Estimate, Measurement, exact_period

_STATUS_CODES: dict[str, int] = {}


def status_code(status: str) -> int:
    """A small integer per allocation status (for numeric logs); see ``magman.actuation.allocation.STATUSES``."""
    try:
        from magman.actuation.allocation import STATUSES
    except ImportError:  # pragma: no cover - the allocation module is part of the package
        STATUSES = ()
    if status not in _STATUS_CODES:
        _STATUS_CODES[status] = STATUSES.index(status) if status in STATUSES else 99
    return _STATUS_CODES[status]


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

    def reset(self) -> None:
        if not self._fresh:
            self.simulator = self._make_simulator()
            self._fresh = True
        self.events = []

    def initial_outputs(self):
        return {"plant_state": self.simulator.states, "escaped": self.simulator.escaped}

    def step(self, t, inputs):
        self._fresh = False
        events = self.simulator.advance(self._duration, inputs["weights"])
        if events:
            self.events.extend(events)
        return {"plant_state": self.simulator.states, "escaped": self.simulator.escaped}


class EstimatorBlock(Block):
    """Runs an estimator of ``magman.estimation`` at the control rate.

    At each step: propagate from the previous step to now with the force that the allocator
    applied over the last period (``predict``; equivalent to the estimator's own order correct,
    read, predict, because that force is only known after this block has stepped), then fuse a
    new camera measurement if one arrived (``correct`` with its time stamp; a delay-compensating
    estimator propagates it to now with its stored inputs). The estimator starts at the first
    valid measurement (position measured, velocity zero); before that the estimate is NaN and the
    controller block commands no force.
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
        self.reset()

    def reset(self) -> None:
        self._started = False
        self._last_sequence = -1
        self._nan = np.full(2, np.nan)

    def initial_outputs(self):
        return {self.output: Estimate(0.0, np.full(2, np.nan), np.full(2, np.nan))}

    def step(self, t, inputs):
        key = self.output
        measurement: Measurement = inputs["measurement"]
        fresh = measurement.sequence > self._last_sequence
        position = measurement.positions[self.ball] if fresh else None
        if fresh:
            self._last_sequence = measurement.sequence
        estimator = self.estimator
        if not self._started:
            if fresh and np.all(np.isfinite(position)):
                estimator.reset(position, np.zeros(2), t)
                self._started = True
                return {key: Estimate(t, estimator.position, estimator.velocity)}
            return {key: Estimate(t, self._nan, self._nan)}
        estimator.predict(inputs["force_applied"])
        if fresh and np.all(np.isfinite(position)):
            estimator.correct(position, measurement.time)
        return {key: Estimate(t, estimator.position, estimator.velocity)}


class ControllerBlock(Block):
    """Runs a task controller (``update(t, position, velocity) -> force (2,)``) at the control rate."""

    name = "controller"
    inputs = ("estimate",)
    outputs = ("force_desired",)

    def __init__(self, controller, period):
        self.controller = controller
        self.period = exact_period(period)
        self._zero = np.zeros(2)

    def reset(self) -> None:
        self.controller.reset()

    def initial_outputs(self):
        return {"force_desired": np.zeros(2)}

    def step(self, t, inputs):
        estimate: Estimate = inputs["estimate"]
        if not (np.isfinite(estimate.position).all() and np.isfinite(estimate.velocity).all()):
            return {"force_desired": self._zero}
        force = np.asarray(self.controller.update(t, estimate.position, estimate.velocity), dtype=float)
        if not np.isfinite(force).all():
            force = self._zero
        return {"force_desired": force}


class AllocatorBlock(Block):
    """Turns the desired force into coil weights at the estimated position (contract A).

    ``lead`` (in control periods) evaluates the force model at the position predicted for a
    moment inside the coming hold interval, p + lead T v: the weights act over the whole
    interval while the ball moves, and the middle (lead 0.5) is where the mean force is best
    matched to first order.
    """

    name = "allocator"
    inputs = ("estimate", "force_desired")
    outputs = ("weights", "excitation", "force_applied", "allocation_status")

    def __init__(self, allocator, period, *, lead: float = 0.5):
        self.allocator = allocator
        self.period = exact_period(period)
        self.lead_time = float(lead) * float(self.period)
        self._coil_count = int(allocator.coil_count)
        self._zero_force = np.zeros(2)
        self.reset()

    def reset(self) -> None:
        self._off = np.zeros(self._coil_count)

    def initial_outputs(self):
        return {
            "weights": np.zeros(self._coil_count),
            "excitation": np.zeros(self._coil_count),
            "force_applied": np.zeros(2),
            "allocation_status": "off",
        }

    def step(self, t, inputs):
        estimate: Estimate = inputs["estimate"]
        desired = inputs["force_desired"]
        if not np.isfinite(estimate.position).all():
            return {"weights": self._off, "excitation": self._off, "force_applied": self._zero_force, "allocation_status": "off"}
        velocity = estimate.velocity
        lead = self.lead_time
        # Plain floats: np.nan_to_num on a 2-vector costs more than the rest of this line.
        vx, vy = float(velocity[0]), float(velocity[1])
        position = np.array([estimate.position[0] + (lead * vx if math.isfinite(vx) else 0.0),
                             estimate.position[1] + (lead * vy if math.isfinite(vy) else 0.0)])
        result = self.allocator.solve(position.reshape(1, 2), np.asarray(desired, dtype=float).reshape(1, 2))
        return {
            "weights": result.w,
            "excitation": result.u,
            "force_applied": result.force[0],
            "allocation_status": result.status,
        }
