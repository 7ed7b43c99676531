"""The replay executor: re-run the control part of a diagram on the measurements of a logged run.

For tuning without the platform: the control stack of the run's scenario (``magman.loop.stack``,
the very builder of ``magman simulate`` and ``magman run``) steps at the logged control ticks
(channel ``control``: t, ...). At each tick its estimator sees exactly the camera frame the live
loop had seen (the ``frame`` column; older logs without it: the newest frame that had arrived by
the tick) and the force that was *actually applied* over the previous period (``fx_applied``...:
what the balls felt, whatever the replayed controller would now ask). The replayed controller and
allocator then compute what they would have commanded; with the run's own estimator and
controller that is what was logged, to rounding. Works for runs of ``magman simulate`` and
``magman run``, one ball or several.

Output: the recorder's channels (``control`` and ``coils`` of the replay, same columns as a live
run) and metrics comparing them with the logged ones and, when the run has the true plant state
(simulated plant), the estimation error of both against the truth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from magman.errors import MagmanError


@dataclass
class ReplayResult:
    channels: dict[str, dict[str, np.ndarray]]
    metrics: dict[str, Any]


def _rms(values: np.ndarray) -> float:
    values = values[np.all(np.isfinite(values), axis=1)] if values.ndim > 1 else values[np.isfinite(values)]
    if len(values) == 0:
        return math.nan
    norms = np.linalg.norm(values, axis=1) if values.ndim > 1 else np.abs(values)
    return float(np.sqrt(np.mean(norms**2)))


class LoggedFrames:
    """The camera frames of a run log, as the ``measurement`` each control tick saw."""

    def __init__(self, camera: dict[str, np.ndarray], ball_count: int):
        from magman.loop.blocks import Measurement
        from magman.loop.channels import DETECTION_COLUMNS, per_ball

        columns = per_ball(DETECTION_COLUMNS, ball_count)
        self.positions = np.column_stack([camera[c] for c in columns]).reshape(-1, ball_count, 2)
        self.sequence = camera["sequence"].astype(np.int64)
        self.arrival = camera["arrival"]
        self.time = camera["time"]
        self.ball_count = ball_count
        self.by_sequence = {int(s): i for i, s in enumerate(self.sequence)}
        self.none = Measurement(-1, math.nan, math.nan, np.full((ball_count, 2), np.nan))
        self._measurement = Measurement

    def frame(self, index: int):
        """The logged frame ``index`` as a Measurement (padding rows of absent detections dropped)."""
        positions = self.positions[index]
        if self.ball_count > 1:
            positions = positions[np.all(np.isfinite(positions), axis=1)]
        return self._measurement(int(self.sequence[index]), float(self.time[index]), float(self.arrival[index]),
                                 positions.copy())

    def seen_at(self, ticks: np.ndarray, frames: np.ndarray | None) -> list:
        """The measurement on the board at each tick: by the logged ``frame`` column, else by arrival."""
        seen = []
        if frames is not None:
            cache: dict[int, Any] = {}
            for sequence in frames.astype(np.int64):
                sequence = int(sequence)
                if sequence < 0 or sequence not in self.by_sequence:
                    seen.append(self.none if sequence < 0 else seen[-1] if seen else self.none)
                    continue
                if sequence not in cache:
                    cache[sequence] = self.frame(self.by_sequence[sequence])
                seen.append(cache[sequence])
            return seen
        order = np.argsort(self.arrival, kind="stable")
        arrivals = self.arrival[order]
        current, delivered = self.none, 0
        for t in ticks:
            newest = int(np.searchsorted(arrivals, t + 1e-9, side="right"))
            if newest > delivered:
                current, delivered = self.frame(int(order[newest - 1])), newest
            seen.append(current)
        return seen


class ReplayExecutor:
    """Steps a control diagram (no camera, plant or driver) at logged ticks with logged inputs.

    ``blocks``: the control stack (estimator first). At tick i the board gets ``measurement`` =
    ``frames[i]`` and ``force_applied`` = ``applied[i - 1]`` (zero at the first tick) before the
    blocks step; the recorder then takes its rows as in a live run.
    """

    def __init__(self, blocks, recorder=None):
        from magman.loop.diagram import Diagram
        from magman.loop.recorder import LoopRecorder

        self.diagram = Diagram(blocks, initial_signals={"measurement": None})
        self.recorder = recorder or LoopRecorder.for_diagram(self.diagram)

    def run(self, ticks: np.ndarray, frames: list, applied: np.ndarray) -> dict[str, dict[str, np.ndarray]]:
        self.diagram.reset()
        board = self.diagram.initial_board()
        recorder = self.recorder
        recorder.reset()
        blocks = self.diagram.blocks
        zero = np.zeros_like(applied[0]) if len(applied) else None
        for i, t in enumerate(ticks):
            t = float(t)
            board["measurement"] = frames[i]
            board["force_applied"] = applied[i - 1] if i > 0 else zero
            for block in blocks:
                outputs = block.step(t, board)
                if outputs:
                    board.update(outputs)
            recorder.record(t, board)
        return recorder.channels()


def _logged_applied(control: dict[str, np.ndarray], ball_count: int) -> np.ndarray:
    from magman.loop.channels import ball_column

    return np.stack([np.column_stack([control[ball_column("fx_applied", b, ball_count)],
                                      control[ball_column("fy_applied", b, ball_count)]])
                     for b in range(ball_count)], axis=1)


def replay(run: Any, *, estimator: str | None = None, scenario: str | None = None,
           seed: int | None = None) -> ReplayResult:
    """Replay a run (an :class:`magman.io.Run`) with the scenario's control stack (estimator changeable)."""
    from magman.loop.channels import ball_column, ball_count_of
    from magman.loop.scenarios import get_scenario
    from magman.loop.stack import ESTIMATORS, control_blocks, initial_positions_of

    for needed in ("camera", "control"):
        if needed not in run.channels:
            raise MagmanError(f"run {run.folder.name}: no {needed!r} channel to replay")
    platform = run.platform
    if platform is None:
        raise MagmanError(f"run {run.folder.name}: no config.toml, the platform is unknown")
    if run.meta.get("replay_of") and scenario is None:
        raise MagmanError(f"run {run.folder.name} is itself a replay (of {run.meta['replay_of']}): replay that run")
    name = scenario or run.meta.get("scenario")
    if not name:
        raise MagmanError(f"run {run.folder.name}: no scenario in meta.json (give --scenario)")
    spec = get_scenario(name)
    estimator = estimator or run.meta.get("estimator") or spec.stack.estimator
    if estimator not in ESTIMATORS:
        raise MagmanError(f"--estimator = {estimator!r}: allowed {', '.join(ESTIMATORS)}")
    seed = int(run.meta.get("seed", 0) if seed is None else seed)
    control = run.channels["control"]
    B = ball_count_of(control)
    platform = spec.prepare(platform)
    if len(platform.balls) != B:
        raise MagmanError(f"run {run.folder.name}: {B} balls logged, scenario {name!r} has {len(platform.balls)}")
    task = spec.build(platform, np.random.default_rng(seed))
    known_start = bool(run.meta.get("known_start", B > 1 and "plant" in run.channels))
    start = initial_positions_of(task.initial_states) if known_start else None
    blocks = control_blocks(platform, task.controller, ball_count=B, options=replace(spec.stack, estimator=estimator),
                            initial_positions=start)
    ticks = control["t"]
    frames = LoggedFrames(run.channels["camera"], B).seen_at(ticks, control.get("frame"))
    applied = _logged_applied(control, B)
    channels = ReplayExecutor(blocks).run(ticks, frames, applied)
    out = channels["control"]

    def pair(table, x, y):
        return np.concatenate([np.column_stack([table[ball_column(x, b, B)], table[ball_column(y, b, B)]])
                               for b in range(B)])

    metrics: dict[str, Any] = {
        "replay_of": str(run.folder),
        "scenario": name,
        "estimator": estimator,
        "ball_count": B,
        "ticks": int(len(ticks)),
        "frames": int(len(run.channels["camera"]["sequence"])),
        "estimate_difference_rms": _rms(pair(out, "x_est", "y_est") - pair(control, "x_est", "y_est")),
        "force_difference_rms": _rms(pair(out, "fx_desired", "fy_desired") - pair(control, "fx_desired", "fy_desired")),
        "estimate_difference_max": float(np.nanmax(
            np.abs(pair(out, "x_est", "y_est") - pair(control, "x_est", "y_est")), initial=0.0)),
    }
    plant = run.channels.get("plant")
    if plant is not None and len(plant["t"]) > 1:
        def truth(q):
            return np.concatenate([np.interp(ticks, plant["t"], plant[ball_column(q, b, B)]) for b in range(B)])

        true_p = np.column_stack([truth("x"), truth("y")])
        true_v = np.column_stack([truth("vx"), truth("vy")])
        metrics["logged_position_error_rms"] = _rms(pair(control, "x_est", "y_est") - true_p)
        metrics["replay_position_error_rms"] = _rms(pair(out, "x_est", "y_est") - true_p)
        metrics["logged_velocity_error_rms"] = _rms(pair(control, "vx_est", "vy_est") - true_v)
        metrics["replay_velocity_error_rms"] = _rms(pair(out, "vx_est", "vy_est") - true_v)
    return ReplayResult(channels, metrics)
