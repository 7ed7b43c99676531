"""Assemble the one-ball closed loop from blocks, run it on the exact clock, record every signal.

The controller side (estimator, task controller, allocator) uses the *nominal* platform; the
simulated plant and its camera may differ (:class:`PlantMismatch`): heavier ball, weaker coils,
more drag, tilt, later or noisier camera. That is how robustness to model error is studied.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numba
import numpy as np

from magman import config
from magman.errors import MagmanError

from .blocks import period_from_rate
from .camera import CameraBlock
from .components import AllocatorBlock, ControllerBlock, EstimatorBlock, PlantBlock, status_code
from .scheduler import Scheduler

#: Camera noise (m, per axis) of the realistic simulated camera (issue 5 targets: 0.3 mm).
DEFAULT_NOISE = 3e-4


@dataclass(frozen=True)
class PlantMismatch:
    """How the simulated plant (and its camera) differs from the controller's nominal platform.

    Attributes
    ----------
    mass_scale, force_scale : float
        Multiply every ball's mass and coil force scale.
    b : float or None
        Viscous drag of the plant (kg/s); None keeps ``platform.plant.viscous_drag``.
    tilt_deg, tilt_azimuth_deg : float or None
        Surface tilt; None keeps the platform's.
    latency : float or None
        True camera latency (s) on the plant side; the controller keeps assuming the nominal one.
    timestamped : bool
        The camera stamps its frames with the exposure time, so a latency change is known to
        the estimator (a driver with frame timestamps); default False (stamps from the nominal
        latency).
    noise : float
        Camera noise (m per axis).
    drop : float
        Probability of a dropped frame.
    unevenness : float or None
        Amplitude of the surface bumps (m).
    plant : str
        ``realistic`` (friction, tilt, bumps) or ``ideal``.
    """

    mass_scale: float = 1.0
    force_scale: float = 1.0
    b: float | None = None
    tilt_deg: float | None = None
    tilt_azimuth_deg: float | None = None
    latency: float | None = None
    timestamped: bool = False
    noise: float = DEFAULT_NOISE
    drop: float = 0.0
    unevenness: float | None = None
    plant: str = "realistic"

    def plant_platform(self, platform):
        """The platform the simulator uses (the controller keeps ``platform``)."""
        balls = [
            ball.model_copy(update={"mass": ball.mass * self.mass_scale, "force_scale": ball.force_scale * self.force_scale})
            for ball in platform.balls
        ]
        plant_changes: dict[str, Any] = {}
        if self.b is not None:
            plant_changes["viscous_drag"] = float(self.b)
        if self.tilt_deg is not None:
            plant_changes["tilt_deg"] = float(self.tilt_deg)
        if self.tilt_azimuth_deg is not None:
            plant_changes["tilt_azimuth_deg"] = float(self.tilt_azimuth_deg)
        if self.unevenness is not None:
            plant_changes["unevenness"] = float(self.unevenness)
        data = {"balls": [b.model_dump() for b in balls]}
        if plant_changes:
            data["plant"] = plant_changes
        return config.replace(platform, **data)

    def as_dict(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


def batch_heights(simulator):
    """A function: plant rows (N, 5) -> centre heights z (N,), in one batch; None if unavailable.

    ``simulator`` is a callable returning the current ``PlantSimulator`` (a reset makes a new one).
    The plant's own ``positions3`` (bumps included) costs more per call than the rest of a step's
    recording; ``magman.dynamics.simulate.centre_points`` does the same for a batch of rows.
    """
    try:
        from magman.dynamics.simulate import centre_points

        simulator().system  # noqa: B018 (present in this version of the dynamics)
    except (ImportError, AttributeError):
        return None

    def heights(rows: np.ndarray) -> np.ndarray:
        return centre_points(simulator().system, np.asarray(rows, dtype=float)[:, None, :])[:, 0, 2]

    return heights


@dataclass
class LoopRecord:
    """Everything one run produced: one dict of arrays per channel, plus events.

    ``channels[name]`` maps column name -> (N,) array; channels ``plant`` (t, x, y, vx, vy, s, z,
    at the end of each plant period), ``control`` (t, estimate, desired and applied force,
    allocation status), ``coils`` (t, u_0..u_{K-1}), ``camera`` (arrival, time, sequence, x, y).
    """

    channels: dict[str, dict[str, np.ndarray]]
    events: list = field(default_factory=list)
    escaped: bool = False
    duration: float = 0.0
    camera_stats: dict[str, int] = field(default_factory=dict)

    def column(self, channel: str, name: str) -> np.ndarray:
        return self.channels[channel][name]

    def plant_positions(self) -> np.ndarray:
        p = self.channels["plant"]
        return np.column_stack([p["x"], p["y"]])

    def plant_velocities(self) -> np.ndarray:
        p = self.channels["plant"]
        return np.column_stack([p["vx"], p["vy"]])


class _Table:
    """A growable float table of fixed width (rows appended by the recorders)."""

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


@numba.njit(cache=True)
def _record_control_period(plant, plant_row, control, coils, row, t, t_end, state, position, velocity, desired,
                           applied, status, excitation):
    """One control period's rows of the plant, control and coils tables, written in one compiled call.

    plant[plant_row]: (t_end, x, y, vx, vy, s) of ball 0 (the z column is filled later, in batches);
    control[row]: (t, estimated position and velocity, desired and applied force, status code);
    coils[row]: (t, u_0..u_{K-1}).
    """
    plant[plant_row, 0] = t_end
    for column in range(5):
        plant[plant_row, 1 + column] = state[0, column]
    control[row, 0] = t
    control[row, 1], control[row, 2], control[row, 3], control[row, 4] = position[0], position[1], velocity[0], velocity[1]
    control[row, 5], control[row, 6], control[row, 7], control[row, 8] = desired[0], desired[1], applied[0], applied[1]
    control[row, 9] = status
    coils[row, 0] = t
    for k in range(excitation.shape[0]):
        coils[row, 1 + k] = excitation[k]


class ClosedLoop:
    """The one-ball loop: camera -> estimator -> controller -> allocator -> plant.

    Parameters
    ----------
    platform : Platform
        Nominal platform (controller side).
    controller : task controller (``update(t, p, v) -> F``, ``reset()``)
    estimator : estimator of ``magman.estimation`` (``reset``, ``predict``, ``correct``)
    initial_state : (5,) array
        Initial plant state (x, y, vx, vy, s).
    mismatch : PlantMismatch
    seed : int
        Seeds the camera noise and the plant.
    allocator : optional ``Allocator``; default ``Allocator(platform, 1)``.
    vision : bool
        Render frames and run the detector in the loop (slow).
    allocation_lead : float
        Evaluate the force model this many control periods ahead (see :class:`AllocatorBlock`).
    watched_estimators : dict name -> estimator, optional
        Extra estimators fed the same measurements and forces but not driving the controller;
        each is recorded in channel ``estimate_<name>``.
    """

    def __init__(self, platform, controller, estimator, initial_state, *, mismatch: PlantMismatch | None = None,
                 seed: int = 0, allocator=None, vision: bool = False, allocation_lead: float = 0.5,
                 watched_estimators: dict | None = None):
        from magman.actuation import Allocator
        from magman.dynamics import PlantSimulator

        self.platform = platform
        self.mismatch = mismatch or PlantMismatch()
        self.plant_platform = self.mismatch.plant_platform(platform)
        control_period = period_from_rate(platform.rates.control)
        self.control_period = control_period
        state = np.asarray(initial_state, dtype=float).reshape(1, 5)
        plant_platform, plant_kind = self.plant_platform, self.mismatch.plant

        def make_simulator():
            return PlantSimulator(plant_platform, state, plant=plant_kind, seed=seed)

        vision_pipeline = None
        if vision:
            from .camera import VisionPipeline

            vision_pipeline = VisionPipeline(self.plant_platform, seed=seed)
        self.camera = CameraBlock(
            platform,
            control_period,
            latency=self.mismatch.latency,
            assumed_latency=platform.camera.latency,
            noise=self.mismatch.noise,
            drop_probability=self.mismatch.drop,
            seed=seed,
            vision=vision_pipeline,
            timestamped=self.mismatch.timestamped,
        )
        self.allocator = allocator if allocator is not None else Allocator(platform, 1, reuse_results=True)
        self.estimator_block = EstimatorBlock(estimator, control_period)
        self.controller_block = ControllerBlock(controller, control_period)
        self.allocator_block = AllocatorBlock(self.allocator, control_period, lead=allocation_lead)
        self.plant_block = PlantBlock(make_simulator, control_period)
        self.watched = [
            EstimatorBlock(other, control_period, name=f"estimator_{name}", output=f"estimate_{name}")
            for name, other in (watched_estimators or {}).items()
        ]
        self.scheduler = Scheduler(
            [self.camera, self.estimator_block, *self.watched, self.controller_block, self.allocator_block,
             self.plant_block]
        )
        self._install_recorders()

    # --- recording ----------------------------------------------------------------------------------
    def _new_tables(self) -> dict[str, _Table]:
        """Empty tables, the plant's holding its initial state as the row at t = 0."""
        capacity = 30 * int(self.platform.rates.control)
        tables = {
            "plant": _Table(("t", "x", "y", "vx", "vy", "s", "z"), capacity),
            "control": _Table(
                ("t", "x_est", "y_est", "vx_est", "vy_est", "fx_desired", "fy_desired", "fx_applied", "fy_applied",
                 "status"),
                capacity,
            ),
            "coils": _Table(("t", *(f"u{k}" for k in range(self.allocator.coil_count))), capacity),
            "camera": _Table(("arrival", "time", "sequence", "x", "y"), capacity // 6 + 16),
        }
        for block in self.watched:
            tables[block.output] = _Table(("t", "x_est", "y_est", "vx_est", "vy_est"), capacity)
        simulator = self.plant_block.simulator
        initial = tables["plant"].row()
        initial[0] = self.scheduler.t
        initial[1:6] = simulator.states[0]
        initial[6] = simulator.positions3[0, 2]
        self._heights_done = 1
        return tables

    def _fill_heights(self) -> None:
        """The z column of the plant rows recorded since the last call (batch mode)."""
        table = self.tables["plant"]
        start, end = self._heights_done, table.count
        if self._heights is not None and end > start:
            table.data[start:end, 6] = self._heights(table.data[start:end, 1:6])
        self._heights_done = end

    def _install_recorders(self) -> None:
        self.tables = self._new_tables()
        plant_block = self.plant_block
        plant_period = float(self.control_period)
        self._heights = batch_heights(lambda: self.plant_block.simulator)
        heights_in_batches = self._heights is not None
        scheduler = self.scheduler
        codes: dict[str, float] = {"off": -1.0}

        def on_plant(t, block, outputs):
            # Every block of the loop steps every control period and the plant steps last, so the board
            # now holds this period's estimate, request and allocation: one recorder writes all three rows.
            tables, board = self.tables, scheduler.signals
            plant, control, coils = tables["plant"], tables["control"], tables["coils"]
            plant_row, row = plant.next_index(), control.next_index()
            coils.next_index()
            status = board["allocation_status"]
            code = codes.get(status)
            if code is None:
                code = codes[status] = float(status_code(status))
            estimate = board["estimate"]
            _record_control_period(plant.data, plant_row, control.data, coils.data, row, t, t + plant_period,
                                   outputs["plant_state"], estimate.position, estimate.velocity, board["force_desired"],
                                   board["force_applied"], code, board["excitation"])
            if not heights_in_batches:
                plant.data[plant_row, 6] = plant_block.simulator.positions3[0, 2]

        def on_camera(t, block, outputs):
            if outputs:
                m = outputs["measurement"]
                row = self.tables["camera"].row()
                row[:] = (m.arrival, m.time, m.sequence, m.positions[0, 0], m.positions[0, 1])

        def on_watched(t, block, outputs):
            estimate = outputs[block.output]
            row = self.tables[block.output].row()
            row[0] = t
            row[1:3] = estimate.position
            row[3:5] = estimate.velocity

        for block in self.watched:
            self.scheduler.add_recorder(block.name, on_watched)
        self.scheduler.add_recorder("plant", on_plant)
        self.scheduler.add_recorder("camera", on_camera)

    def reset(self) -> None:
        """Back to the start: clock zero, every block (plant, camera noise, estimator...) reset, records cleared."""
        self.scheduler.reset()
        self.tables = self._new_tables()

    # --- running ------------------------------------------------------------------------------------
    def run(self, duration: float, *, log=None, chunk: float = 1.0, stop_on_escape: bool = True) -> LoopRecord:
        """Run for ``duration`` s (stops early when the ball escapes); stream to ``log`` (RunLog) if given."""
        if not np.isfinite(duration) or duration <= 0:
            raise MagmanError(f"duration = {duration}: must be a positive number of seconds")
        channels = {}
        if log is not None:
            channels = {name: log.channel(name, table.columns) for name, table in self.tables.items()}
        total = self.scheduler.ticks_for(duration)
        per_chunk = max(1, self.scheduler.ticks_for(chunk))
        plant_block = self.plant_block
        stop = (lambda board: plant_block.any_escaped) if stop_on_escape else None
        done = 0
        escaped = False
        while done < total:
            ticks = self.scheduler.run_ticks(min(per_chunk, total - done), stop=stop)
            done += ticks
            self._fill_heights()
            if log is not None:
                self._flush(channels)
            if stop is not None and stop(self.scheduler.signals):
                escaped = True
                break
        events = list(self.plant_block.events)
        if log is not None:
            for event in events:
                log.event(float(event.t), str(event.kind), str(getattr(event, "detail", "")), ball=int(event.ball))
        escaped = escaped or bool(np.any(self.scheduler.signals["escaped"])) or bool(np.any(plant_block.simulator.escaped))
        return LoopRecord(
            channels={name: table.as_dict() for name, table in self.tables.items()},
            events=events,
            escaped=escaped,
            duration=self.scheduler.t,
            camera_stats={
                "frames_taken": self.camera.frames_taken,
                "frames_dropped": self.camera.frames_dropped,
                "frames_delivered": self.camera.frames_delivered,
            },
        )

    def _flush(self, channels) -> None:
        for name, table in self.tables.items():
            if table.count > table.flushed:
                channels[name].extend(table.data[table.flushed : table.count])
                table.flushed = table.count
