"""Rate blocks: the pieces of a control loop, each with a declared period and its own state.

A block is a discrete-time system that the scheduler (``magman.loop.scheduler``) steps at its
period. It reads the signals it needs from a shared signal board (the last value every block
published, held between updates: a zero-order hold) and returns the signals it produces:

    outputs = block.step(t, inputs)       # t: time of this step (s), inputs: Mapping name -> value

State lives inside the block, so ``reset()`` puts a block back to its initial condition and a
run can be repeated. A block knows nothing about clocks: in simulation the scheduler's exact
tick counter gives ``t``, on hardware the runtime's wall-clock loop does. The plant and the
camera are blocks like the others, so a hardware coil driver and a frame grabber replace them
without the estimator, controller or allocator noticing.

Signal names of the control loop, for any number of balls B (the names blocks agree on):

``plant_state``      (B, 5) true states (x, y, vx, vy, s), published by a simulated plant block
``plant_time``       time (s) the published plant state refers to
``escaped``          (B,) bool, published by a simulated plant block
``measurement``      :class:`Measurement`, the newest camera measurement (held between frames); its
                     rows are in ball order (simulated camera with identities) or an unordered set
                     of detections (a real detector, the several-ball simulated camera)
``estimate``         :class:`Estimate`, the estimator's state of every ball now
``force_desired``    (B, 2) N, the task controller's request
``weights``          (K,) coil weights w = f(i)^2 to hold until the next control step
``excitation``       (K,) coil excitations u in [0, 1]
``force_applied``    (B, 2) N, the force those weights produce at the estimated positions (model)
``allocation_status`` str, one of ``magman.actuation.allocation.STATUSES`` or ``"off"``
``barrier_active``   bool, the pair barrier's constraints shaped this step's allocation
``driver_reply``     the coil driver's answer to this step's command (wall clock only)

A block declares what it reads (``inputs``) and writes (``outputs``); a
:class:`~magman.loop.diagram.Diagram` checks the wiring before anything runs.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass
from fractions import Fraction
from typing import Any

import numpy as np

#: Largest denominator accepted when a float period is turned into an exact fraction: enough
#: for any rate given in Hz with up to six decimals, small enough to snap 1/270 back to 1/270.
PERIOD_DENOMINATOR_LIMIT = 10**9


def exact_period(value: float | Fraction) -> Fraction:
    """A period (s) as an exact fraction; floats are snapped to the nearest simple fraction.

    ``exact_period(1 / 270) == Fraction(1, 270)``: the scheduler counts integer ticks of the
    greatest common divisor of the periods, so times never drift however long a run is.
    """
    if isinstance(value, Fraction):
        period = value
    elif isinstance(value, int):
        period = Fraction(value)
    else:
        value = float(value)
        if not np.isfinite(value):
            raise ValueError(f"period = {value}: must be finite")
        period = Fraction(value).limit_denominator(PERIOD_DENOMINATOR_LIMIT)
    if period <= 0:
        raise ValueError(f"period = {float(period)}: must be > 0")
    return period


def period_from_rate(rate: float) -> Fraction:
    """The exact period 1/rate of a rate in Hz (``period_from_rate(45.0) == Fraction(1, 45)``)."""
    rate_fraction = Fraction(float(rate)).limit_denominator(10**6)
    if rate_fraction <= 0:
        raise ValueError(f"rate = {rate}: must be > 0")
    return 1 / rate_fraction


@dataclass(frozen=True)
class Measurement:
    """One camera measurement as the controller side sees it.

    Attributes
    ----------
    sequence : int
        Frame counter of the camera (increases by one per frame taken, dropped ones included).
    time : float
        Time the position refers to (s), as the controller side believes it: the middle of the
        exposure, computed from the arrival time and the *assumed* latency.
    arrival : float
        Time the measurement became available to the controller (s).
    positions : ndarray (B, 2)
        Measured ball centres (m), horizontal components; NaN rows where a ball was not found.
    """

    sequence: int
    time: float
    arrival: float
    positions: np.ndarray

    @property
    def position(self) -> np.ndarray:
        """The first ball's measured centre (2,)."""
        return self.positions[0]


class Estimate:
    """The estimator's belief about every ball at the time of the control step.

    ``positions`` and ``velocities`` are (B, 2); ``position`` and ``velocity`` are views of the
    first ball's row (the one-ball controllers' inputs). Mutable:
    :class:`~magman.loop.components.EstimatorBlock` publishes one object per block and overwrites
    its time and arrays in place every step (no allocation in the tick), so a consumer that keeps an
    estimate beyond the current step must copy it.
    """

    __slots__ = ("time", "positions", "velocities", "position", "velocity")

    def __init__(self, time: float, positions: np.ndarray, velocities: np.ndarray):
        self.time = time
        self.positions = positions if positions.ndim == 2 else positions.reshape(1, 2)
        self.velocities = velocities if velocities.ndim == 2 else velocities.reshape(1, 2)
        self.position = self.positions[0]
        self.velocity = self.velocities[0]

    @classmethod
    def unknown(cls, ball_count: int = 1, time: float = 0.0) -> Estimate:
        """An estimate before the estimator has started: NaN everywhere."""
        return cls(time, np.full((ball_count, 2), np.nan), np.full((ball_count, 2), np.nan))

    @property
    def ball_count(self) -> int:
        return self.positions.shape[0]

    def __repr__(self) -> str:
        return (f"Estimate(time={self.time!r}, positions={self.positions.tolist()}, "
                f"velocities={self.velocities.tolist()})")


class Block(ABC):
    """A discrete-time block with a declared period.

    Subclasses set ``name``, ``period`` (use :func:`exact_period`), ``inputs`` and ``outputs``
    (the signal names they read and write; the scheduler checks that every input is produced
    by some block) and implement :meth:`step` and :meth:`reset`.
    """

    name: str = "block"
    period: Fraction = Fraction(1)
    inputs: tuple[str, ...] = ()
    outputs: tuple[str, ...] = ()

    @abstractmethod
    def step(self, t: float, inputs: Mapping[str, Any]) -> dict[str, Any]:
        """Advance the block's state to time ``t`` and return its outputs (a subset of ``outputs``)."""

    @abstractmethod
    def reset(self) -> None:
        """Return to the initial condition (the state right after construction)."""

    def initial_outputs(self) -> dict[str, Any]:
        """Outputs held on the signal board before the block first steps (default: none)."""
        return {}

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r}, period={self.period})"


class FunctionBlock(Block):
    """A stateless block made from a function ``f(t, inputs) -> dict`` (for tests and glue)."""

    def __init__(self, name, period, function, inputs=(), outputs=(), initial=None):
        self.name = name
        self.period = exact_period(period)
        self.inputs = tuple(inputs)
        self.outputs = tuple(outputs)
        self._function = function
        self._initial = dict(initial or {})

    def step(self, t, inputs):
        return self._function(t, inputs)

    def reset(self) -> None:
        """Nothing to reset: the block has no state."""

    def initial_outputs(self):
        return dict(self._initial)
