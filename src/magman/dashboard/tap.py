"""The loop-side pieces of the dashboard: two blocks the live diagram gains, and nothing that waits.

``CoilGate`` (after the allocator, before the driver) holds every coil off while "all coils off" is
engaged: in the tick where the switch is first seen set, the board's excitation, weights and applied
force are replaced by zeros, so the driver sends zeros in that very tick (the page's request takes
effect within one control period) and the estimator is told next tick that no force acted. The switch
is one integer in the shared memory of :class:`~magman.dashboard.shared.SnapshotRing`, set by the
server process itself (no message to wait for).

``DashboardTap`` (last, after the driver) runs the page's queued commands between ticks (a new target,
path or gains are applied in the loop thread, never while a block is stepping) and every
``decimation`` ticks writes one snapshot (float64 numbers, SI units) into the ring. Nothing here
blocks: the ring overwrites its oldest slot, and a page that stalls is not even known to the loop.

Both are marked ``hardware`` so that the wall-clock executor's warm-up (which steps the controller
side on synthetic frames) leaves them out.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np

from magman.loop.blocks import exact_period


class CoilGate:
    """"All coils off" as a block: while the switch is set the board's coil signals are zero.

    ``switch``: a writable one-integer buffer (the ring's :attr:`~magman.dashboard.shared.SnapshotRing.switch`);
    by default one of its own.
    """

    name = "coil_gate"
    inputs = ("excitation", "force_applied")
    outputs: tuple[str, ...] = ()
    hardware = True

    def __init__(self, period: float, coil_count: int, ball_count: int, switch: Any = None):
        self.period = exact_period(period)
        self.switch = switch if switch is not None else memoryview(bytearray(8)).cast("q")
        self.engaged_at = math.nan
        """Loop time of the first tick that held the coils off (NaN when not engaged)."""
        self._zeros = np.zeros(coil_count)
        self._no_force = np.zeros((ball_count, 2))

    def reset(self) -> None:
        self.engaged_at = math.nan

    def initial_outputs(self) -> dict[str, Any]:
        return {}

    def step(self, t: float, board: Any) -> dict[str, Any]:
        if self.switch[0]:
            if math.isnan(self.engaged_at):
                self.engaged_at = t
            board["excitation"] = self._zeros
            board["weights"] = self._zeros
            board["force_applied"] = self._no_force
            board["allocation_status"] = "off"
        elif not math.isnan(self.engaged_at):
            self.engaged_at = math.nan
        return {}


class DashboardTap:
    """Writes the loop's state into the ring and applies the page's commands, between ticks.

    Parameters
    ----------
    ring : a :class:`~magman.dashboard.shared.SnapshotRing` (created by this process).
    period : the control period (s); the tap steps every tick.
    decimation : publish every this many ticks (270 Hz / 5 = 54 snapshots per second).
    reference : ``reference(t) -> (B, 2) array or None``: where the task wants the balls now.
    lateness : ``lateness(t) -> float`` s, how late this tick started (NaN when unknown).
    tripped : ``tripped() -> bool``, the supervisor's state.
    gate : the :class:`CoilGate` whose state the snapshots show (``coils_off``: it held them off).
    """

    name = "dashboard"
    inputs = ("estimate", "excitation", "measurement")
    outputs: tuple[str, ...] = ()
    hardware = True

    def __init__(self, ring: Any, period: float, *, decimation: int = 5,
                 reference: Callable[[float], Any] | None = None, lateness: Callable[[float], float] | None = None,
                 tripped: Callable[[], bool] | None = None, gate: CoilGate | None = None):
        self.ring = ring
        self.period = exact_period(period)
        self.decimation = max(1, int(decimation))
        self.reference = reference
        self.lateness = lateness
        self.tripped = tripped
        self.gate = gate
        self.commands: deque[Callable[[float, Any], Any]] = deque()
        self._count = 0
        self._last_frame = -1
        self._innovation = math.nan

    def reset(self) -> None:
        self._count = 0
        self._last_frame = -1

    def initial_outputs(self) -> dict[str, Any]:
        return {}

    def submit(self, command: Callable[[float, Any], Any]) -> None:
        """Run ``command(t, board)`` in the loop thread at the end of the current tick (from any thread)."""
        self.commands.append(command)

    def step(self, t: float, board: Any) -> dict[str, Any]:
        commands = self.commands
        while commands:
            command = commands.popleft()
            try:
                command(t, board)
            except Exception:  # noqa: S110 (the command reports its own failure; the loop goes on)
                pass
        measurement = board["measurement"]
        estimate = board["estimate"]
        if measurement.sequence != self._last_frame and measurement.sequence >= 0:
            self._last_frame = measurement.sequence
            self._innovation = _innovation(measurement, estimate, t)
        self._count += 1
        if (self._count - 1) % self.decimation:
            return {}
        gate = self.gate
        self.ring.write(
            t, frame=measurement.sequence, innovation=self._innovation,
            lateness=self.lateness(t) if self.lateness is not None else math.nan,
            coils_off=gate is not None and not math.isnan(gate.engaged_at),
            tripped=self.tripped is not None and self.tripped(),
            status=str(board.get("allocation_status", "")), excitation=board["excitation"],
            positions=estimate.positions, velocities=estimate.velocities, measurements=measurement.positions,
            force=board.get("force_desired", ()), plant=board.get("plant_state"),
            reference=self.reference(t) if self.reference is not None else None)
        return {}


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
