"""The loop-side pieces of the dashboard: two blocks the live diagram gains, and nothing that waits.

``CoilGate`` (after the allocator, before the driver) holds every coil off while "all coils off" is
engaged: in the tick where the flag is first seen, the board's excitation, weights and applied force
are replaced by zeros, so the driver sends zeros in that very tick (the page's request takes effect
within one control period) and the estimator is told next tick that no force acted.

``DashboardTap`` (last, after the driver) runs the page's queued commands between ticks (a new target,
path or gains are applied in the loop thread, never while a block is stepping) and every
``decimation`` ticks publishes one small snapshot (plain floats and lists, SI units) into the
:class:`~magman.dashboard.buffer.StateBuffer`. Nothing here blocks: the buffer drops its oldest item
when full, and a page that stalls is not even known to the loop.

Both are marked ``hardware`` so that the wall-clock executor's warm-up (which steps the controller
side on synthetic frames) leaves them out.
"""

from __future__ import annotations

import math
import threading
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np

from magman.loop.blocks import exact_period


class CoilGate:
    """"All coils off" as a block: while ``off`` is set the board's coil signals are zero."""

    name = "coil_gate"
    inputs = ("excitation", "force_applied")
    outputs: tuple[str, ...] = ()
    hardware = True

    def __init__(self, period: float, coil_count: int, ball_count: int):
        self.period = exact_period(period)
        self.off = False
        self.engaged_at = math.nan
        """Loop time of the first tick that held the coils off (NaN when not engaged)."""
        self._zeros = np.zeros(coil_count)
        self._no_force = np.zeros((ball_count, 2))

    def reset(self) -> None:
        self.off = False
        self.engaged_at = math.nan

    def initial_outputs(self) -> dict[str, Any]:
        return {}

    def step(self, t: float, board: Any) -> dict[str, Any]:
        if self.off:
            if math.isnan(self.engaged_at):
                self.engaged_at = t
            board["excitation"] = self._zeros
            board["weights"] = self._zeros
            board["force_applied"] = self._no_force
            board["allocation_status"] = "off"
        elif not math.isnan(self.engaged_at):
            self.engaged_at = math.nan
        return {}


def _pairs(array: Any) -> list[list[float]]:
    return [[float(row[0]), float(row[1])] for row in array]


class DashboardTap:
    """Publishes the loop's state into a buffer and applies the page's commands, between ticks.

    Parameters
    ----------
    buffer : a :class:`~magman.dashboard.buffer.StateBuffer`.
    period : the control period (s); the tap steps every tick.
    decimation : publish every this many ticks (270 Hz / 5 = 54 snapshots per second).
    reference : ``reference(t) -> (B, 2) array or None``: where the task wants the balls now.
    status : ``status() -> dict`` merged into each snapshot (supervisor state, gate, ...).
    lateness : ``lateness(t) -> float`` s, how late this tick started (NaN when unknown).
    """

    name = "dashboard"
    inputs = ("estimate", "excitation", "measurement")
    outputs: tuple[str, ...] = ()
    hardware = True

    def __init__(self, buffer: Any, period: float, *, decimation: int = 5,
                 reference: Callable[[float], Any] | None = None, status: Callable[[], dict] | None = None,
                 lateness: Callable[[float], float] | None = None):
        self.buffer = buffer
        self.period = exact_period(period)
        self.decimation = max(1, int(decimation))
        self.reference = reference
        self.status = status
        self.lateness = lateness
        self.commands: deque[Callable[[float], Any]] = deque()
        self.errors: deque[str] = deque(maxlen=16)
        self._count = 0
        self._last_frame = -1
        self._innovation = math.nan
        self._lock = threading.Lock()

    def reset(self) -> None:
        self._count = 0
        self._last_frame = -1

    def initial_outputs(self) -> dict[str, Any]:
        return {}

    def submit(self, command: Callable[[float], Any]) -> None:
        """Run ``command(t)`` in the loop thread after the current tick (from any thread)."""
        self.commands.append(command)

    def step(self, t: float, board: Any) -> dict[str, Any]:
        commands = self.commands
        while commands:
            command = commands.popleft()
            try:
                command(t)
            except Exception as error:  # a refused path or gain: the page is told, the loop goes on
                self.errors.append(str(error))
        measurement = board["measurement"]
        estimate = board["estimate"]
        if measurement.sequence != self._last_frame and measurement.sequence >= 0:
            self._last_frame = measurement.sequence
            self._innovation = _innovation(measurement, estimate, t)
        self._count += 1
        if (self._count - 1) % self.decimation:
            return {}
        self.buffer.publish(self.snapshot(t, board))
        return {}

    def snapshot(self, t: float, board: Any) -> dict[str, Any]:
        """One state message: SI units, plain Python numbers (NaN becomes None when sent)."""
        measurement = board["measurement"]
        estimate = board["estimate"]
        state: dict[str, Any] = {
            "t": float(t),
            "est": [[float(p[0]), float(p[1]), float(v[0]), float(v[1])]
                    for p, v in zip(estimate.positions, estimate.velocities)],
            "meas": _pairs(measurement.positions),
            "frame": int(measurement.sequence),
            "u": [float(u) for u in board["excitation"]],
            "force": _pairs(board.get("force_desired", ())),
            "alloc": str(board.get("allocation_status", "")),
            "innovation": self._innovation,
            "lateness": self.lateness(t) if self.lateness is not None else math.nan,
        }
        plant = board.get("plant_state")
        if plant is not None:
            state["plant"] = [[float(s[0]), float(s[1]), float(s[2]), float(s[3])] for s in plant]
        if self.reference is not None:
            reference = self.reference(t)
            state["ref"] = None if reference is None else _pairs(reference)
        if self.status is not None:
            state.update(self.status())
        if self.errors:
            state["refused"] = self.errors.popleft()
        return state


def _innovation(measurement: Any, estimate: Any, t: float) -> float:
    """Largest distance (m) from an estimate, taken back to the frame's time, to its nearest detection.

    (Detections of several balls may come in any order, so each estimate is paired with the nearest.)
    """
    age = t - float(measurement.time)
    worst = math.nan
    for (px, py), (vx, vy) in zip(estimate.positions, estimate.velocities):
        x, y = px - vx * age, py - vy * age
        nearest = math.inf
        for mx, my in measurement.positions:
            distance = math.hypot(mx - x, my - y)
            if distance < nearest:
                nearest = distance
        if math.isfinite(nearest) and not nearest <= worst:
            worst = nearest
    return worst
