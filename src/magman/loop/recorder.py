"""Recording a loop's declared signals into the run-log channels of :mod:`magman.loop.channels`.

:class:`LoopRecorder` reads the signal board once per control step, after the diagram's last
block has stepped, and writes one row of each channel. It knows the blocks only through their
declared outputs (``estimate``, ``force_desired``, ``force_applied``, ``allocation_status``,
``excitation``, ``measurement``, ``plant_state``/``plant_time``, ``barrier_active``/``barrier_slack``,
``estimate_NAME``) and, for the centre height z of the plant rows, the plant block's
``centre_heights`` (computed in batches: per row it would cost more than the rest of a step's
recording). Every executor records through it, so a simulated, a real and a replayed run have the
same channels.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numba
import numpy as np

from .channels import (BARRIER_COLUMNS, PLANT_BALL_COLUMNS, camera_columns, coil_columns, control_columns,
                       estimate_columns, plant_columns, status_code)

PLANT_WIDTH = len(PLANT_BALL_COLUMNS)  # columns per ball of a plant row


class Table:
    """A growable float table of fixed width (rows appended by the recorder)."""

    def __init__(self, columns, capacity):
        self.columns = tuple(columns)
        self.data = np.empty((max(int(capacity), 16), len(self.columns)))
        self.count = 0
        self.flushed = 0

    def next_index(self) -> int:
        """Index of a new row at the end (the table doubles when full)."""
        if self.count == len(self.data):
            self.data = np.concatenate([self.data, np.empty_like(self.data)])
        index = self.count
        self.count += 1
        return index

    def row(self) -> np.ndarray:
        index = self.next_index()  # first: growing replaces self.data
        return self.data[index]

    def as_dict(self) -> dict[str, np.ndarray]:
        view = self.data[: self.count]
        return {name: view[:, i].copy() for i, name in enumerate(self.columns)}


@dataclass
class LoopRecord:
    """Everything one run produced: one dict of arrays per channel, plus the blocks' summaries.

    ``channels[name]`` maps column name -> (N,) array (see :mod:`magman.loop.channels`);
    ``summaries[block]`` the end-of-run counters of the blocks that report them (camera frames,
    plant contacts and events, association misses).
    """

    channels: dict[str, dict[str, np.ndarray]]
    events: list = field(default_factory=list)
    escaped: bool = False
    duration: float = 0.0
    camera_stats: dict[str, int] = field(default_factory=dict)
    summaries: dict[str, dict] = field(default_factory=dict)
    ball_count: int = 1

    def column(self, channel: str, name: str) -> np.ndarray:
        return self.channels[channel][name]

    def _plant(self, names) -> np.ndarray:
        p = self.channels["plant"]
        if self.ball_count == 1:
            return np.column_stack([p[n] for n in names])
        return np.stack([np.column_stack([p[f"{n}{b}"] for n in names]) for b in range(self.ball_count)], axis=1)

    def plant_positions(self) -> np.ndarray:
        """(N, 2) for one ball, (N, B, 2) for several."""
        return self._plant(("x", "y"))

    def plant_velocities(self) -> np.ndarray:
        return self._plant(("vx", "vy"))

    def plant_states(self) -> np.ndarray:
        """(N, B, 5) true states (x, y, vx, vy, s) at the plant rows' times."""
        states = self._plant(("x", "y", "vx", "vy", "s"))
        return states[:, None, :] if self.ball_count == 1 else states

    def excitation(self) -> np.ndarray:
        """(N, K) commanded coil excitations."""
        coils = self.channels["coils"]
        return np.column_stack([coils[k] for k in coils if k != "t"])


@numba.njit(cache=True)
def _write_control(control, row, t, positions, velocities, desired, applied, status, frame, coils, excitation):
    """One control step's rows of the control and coils tables, in one compiled call.

    The widths come from the tables (a signal with more balls or coils than the recorder was made for
    is cut to the table, never written past it)."""
    control[row, 0] = t
    column = 1
    balls = min(positions.shape[0], desired.shape[0], applied.shape[0], (control.shape[1] - 3) // 8)
    for b in range(balls):
        control[row, column], control[row, column + 1] = positions[b, 0], positions[b, 1]
        control[row, column + 2], control[row, column + 3] = velocities[b, 0], velocities[b, 1]
        control[row, column + 4], control[row, column + 5] = desired[b, 0], desired[b, 1]
        control[row, column + 6], control[row, column + 7] = applied[b, 0], applied[b, 1]
        column += 8
    control[row, column] = status
    control[row, column + 1] = frame
    coils[row, 0] = t
    for k in range(min(excitation.shape[0], coils.shape[1] - 1)):
        coils[row, 1 + k] = excitation[k]


@numba.njit(cache=True)
def _write_plant(plant, row, t, state, sliding):
    """A plant row: t, then (x, y, vx, vy, s, z, sliding) per ball (z filled later, in batches)."""
    plant[row, 0] = t
    column = 1
    for b in range(min(state.shape[0], (plant.shape[1] - 1) // PLANT_WIDTH)):
        for q in range(5):
            plant[row, column + q] = state[b, q]
        plant[row, column + 5] = np.nan
        plant[row, column + 6] = sliding[b] if b < sliding.shape[0] else 0.0
        column += PLANT_WIDTH


class LoopRecorder:
    """Tables of a loop's channels, one row per control step from the signal board.

    Parameters
    ----------
    ball_count, coil_count : int
    capacity : int
        Rows reserved at first (the tables grow).
    plant : block with ``centre_heights``, optional
        Record the ``plant`` channel (simulated plants); without ``centre_heights`` z stays NaN.
    watched : sequence of str
        Names NAME of watched estimators (signals ``estimate_NAME``, channels of the same name).
    barrier : bool
        Record the ``barrier`` channel (several balls with a pair barrier).
    """

    def __init__(self, *, ball_count: int, coil_count: int, capacity: int = 8192, plant=None, watched=(),
                 barrier: bool = False):
        self.ball_count = int(ball_count)
        self.coil_count = int(coil_count)
        self.capacity = int(capacity)
        self.plant = plant
        self.watched = tuple(watched)
        self.barrier = bool(barrier)
        self.reset()

    @classmethod
    def for_diagram(cls, diagram, capacity: int = 8192, coil_count: int | None = None) -> LoopRecorder:
        """A recorder for what ``diagram`` declares (ball and coil counts from its initial signals)."""
        board = diagram.initial_board()
        estimate = board.get("estimate")
        ball_count = estimate.ball_count if estimate is not None else 1
        if coil_count is None:
            coil_count = len(board["excitation"]) if "excitation" in board else 0
        plant = diagram.producer("plant_state")
        watched = [s[len("estimate_"):] for b in diagram.blocks for s in b.outputs if s.startswith("estimate_")]
        allocator = diagram.producer("barrier_active")
        barrier = ball_count > 1 and getattr(allocator, "barrier", None) is not None
        return cls(ball_count=ball_count, coil_count=coil_count, capacity=capacity, plant=plant, watched=watched,
                   barrier=barrier)

    def reset(self, initial_board: dict | None = None, t0: float = 0.0) -> None:
        """Empty tables; with a plant, its initial state (from ``initial_board``) is the row at ``t0``."""
        B, capacity = self.ball_count, self.capacity
        tables = {
            "control": Table(control_columns(B), capacity),
            "coils": Table(coil_columns(self.coil_count), capacity),
            "camera": Table(camera_columns(B), capacity // 6 + 16),
        }
        if self.plant is not None:
            tables["plant"] = Table(plant_columns(B), capacity)
        for name in self.watched:
            tables[f"estimate_{name}"] = Table(estimate_columns(1), capacity)
        if self.barrier:
            tables["barrier"] = Table((*BARRIER_COLUMNS, "slack"), capacity)
        self.tables = tables
        self._codes: dict[str, float] = {}
        self._last_sequence = -1
        from .blocks import Estimate, Measurement

        self._no_measurement = Measurement(-1, np.nan, np.nan, np.full((B, 2), np.nan))
        self._no_estimate = Estimate.unknown(B)
        self._nan_forces = np.full((B, 2), np.nan)
        self._rolling = np.zeros(B)  # the plant's sliding flags when it publishes none
        self._no_excitation = np.full(self.coil_count, np.nan)
        self._heights_done = 0
        if self.plant is not None and initial_board is not None and "plant_state" in initial_board:
            plant = tables["plant"]
            index = plant.next_index()
            _write_plant(plant.data, index, t0, np.asarray(initial_board["plant_state"], dtype=float),
                         np.asarray(initial_board.get("plant_sliding", self._rolling), dtype=float))

    # --- one control step ---------------------------------------------------------------------------------
    def record(self, t: float, board: dict) -> None:
        """The rows of the control step at ``t`` (every block of the step has stepped)."""
        tables = self.tables
        control, coils = tables["control"], tables["coils"]
        row = control.next_index()
        coils.next_index()
        # a diagram of one's own need not produce every signal: what is missing is logged as NaN / off
        status = board.get("allocation_status", "off")
        code = self._codes.get(status)
        if code is None:
            code = self._codes[status] = float(status_code(status))
        measurement = board.get("measurement") or self._no_measurement
        sequence = measurement.sequence
        estimate = board.get("estimate") or self._no_estimate
        nan = self._nan_forces
        _write_control(control.data, row, t, estimate.positions, estimate.velocities, board.get("force_desired", nan),
                       board.get("force_applied", nan), code, float(sequence), coils.data,
                       board.get("excitation", self._no_excitation))
        if sequence > self._last_sequence:
            self._last_sequence = sequence
            self.record_frame(measurement)
        if self.plant is not None:
            plant = tables["plant"]
            index = plant.next_index()  # first: growing replaces plant.data
            _write_plant(plant.data, index, board["plant_time"], board["plant_state"],
                         board.get("plant_sliding", self._rolling))
        for name in self.watched:
            other = board[f"estimate_{name}"]
            line = tables[f"estimate_{name}"].row()
            line[0] = t
            line[1:3] = other.position
            line[3:5] = other.velocity
        if self.barrier:
            line = tables["barrier"].row()
            line[0], line[1], line[2] = t, float(board["barrier_active"]), board.get("barrier_slack", 0.0)

    def record_frame(self, measurement) -> None:
        """A camera row: arrival, time, sequence, then the detections (NaN-padded to the ball count)."""
        line = self.tables["camera"].row()
        line[0], line[1], line[2] = measurement.arrival, measurement.time, measurement.sequence
        line[3:] = np.nan
        positions = measurement.positions
        count = min(len(positions), self.ball_count)
        line[3 : 3 + 2 * count] = positions[:count].reshape(-1)

    # --- batches ----------------------------------------------------------------------------------------
    def fill_heights(self) -> None:
        """The z columns of the plant rows recorded since the last call (one batch)."""
        if self.plant is None or not hasattr(self.plant, "centre_heights"):
            return
        table = self.tables["plant"]
        start, end = self._heights_done, table.count
        if end > start:
            B = self.ball_count
            block = table.data[start:end, 1:].reshape(end - start, B, PLANT_WIDTH)
            block[:, :, 5] = self.plant.centre_heights(block[:, :, :5])
        self._heights_done = end

    def open_channels(self, log) -> dict:
        """The run-log channels of these tables."""
        return {name: log.channel(name, table.columns) for name, table in self.tables.items()}

    def flush(self, channels: dict, *, keep: bool = True, hold: tuple[str, ...] = ()) -> None:
        """Append the rows not yet written to the run-log channels (heights filled first).

        ``keep=False`` drops the written rows (a wall-clock run streams to its log and keeps its tables
        small however long it runs); tables named in ``hold`` wait for a later call.
        """
        if "plant" not in hold:
            self.fill_heights()
        for name, table in self.tables.items():
            if name in hold:
                continue
            if table.count > table.flushed:
                channels[name].extend(table.data[table.flushed : table.count])
                table.flushed = table.count
            if not keep:
                table.count = table.flushed = 0
                if name == "plant":
                    self._heights_done = 0

    def channels(self) -> dict[str, dict[str, np.ndarray]]:
        self.fill_heights()
        return {name: table.as_dict() for name, table in self.tables.items()}


def block_summaries(diagram) -> dict[str, dict[str, Any]]:
    """The end-of-run ``summary()`` of every block that offers one, by block name."""
    return {b.name: b.summary() for b in diagram.blocks if callable(getattr(b, "summary", None))}
