"""Offline replay: re-run the estimator and the controller on the measurements of a logged run.

For tuning without the platform: the camera measurements (channel ``camera``: arrival, time, sequence,
x, y) are fed to a fresh estimator at the logged control ticks (channel ``control``: t, ...), with the
force that was *actually applied* at each tick (``fx_applied``, ``fy_applied``: what the ball felt,
whatever the replayed controller would now ask). The replayed controller and allocator then compute
what they would have commanded. Works for runs of ``magman simulate`` and ``magman run`` alike.

Output: channel ``replay`` (t, x_est, y_est, vx_est, vy_est, fx_desired, fy_desired, fx_applied,
fy_applied, status) and metrics comparing it with the logged estimate and, when the run has the true
plant state (simulated plant), the estimation error of both estimators against the truth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from magman.errors import MagmanError

REPLAY_COLUMNS = ("t", "x_est", "y_est", "vx_est", "vy_est", "fx_desired", "fy_desired", "fx_applied", "fy_applied",
                  "status")


@dataclass
class ReplayResult:
    channels: dict[str, np.ndarray]
    metrics: dict[str, Any]


def _rms(values: np.ndarray) -> float:
    values = values[np.all(np.isfinite(values), axis=1)] if values.ndim > 1 else values[np.isfinite(values)]
    if len(values) == 0:
        return math.nan
    norms = np.linalg.norm(values, axis=1) if values.ndim > 1 else np.abs(values)
    return float(np.sqrt(np.mean(norms**2)))


def replay(run: Any, *, estimator: str | None = None, scenario: str | None = None, seed: int | None = None) -> ReplayResult:
    """Replay a run (an :class:`magman.io.Run`) with a fresh estimator and the scenario's controller."""
    from magman.actuation import Allocator
    from magman.loop import AllocatorBlock, ControllerBlock, EstimatorBlock
    from magman.loop.blocks import Measurement, period_from_rate
    from magman.loop.components import status_code
    from magman.loop.scenarios import DEFAULT_ESTIMATOR, build_task, make_estimator

    for needed in ("camera", "control"):
        if needed not in run.channels:
            raise MagmanError(f"run {run.folder.name}: no {needed!r} channel to replay")
    platform = run.platform
    if platform is None:
        raise MagmanError(f"run {run.folder.name}: no config.toml, the platform is unknown")
    scenario = scenario or run.meta.get("scenario")
    if not scenario:
        raise MagmanError(f"run {run.folder.name}: no scenario in meta.json (give --scenario)")
    estimator = estimator or run.meta.get("estimator") or DEFAULT_ESTIMATOR
    seed = int(run.meta.get("seed", 0) if seed is None else seed)
    period = period_from_rate(platform.rates.control)
    task = build_task(scenario, platform, seed)
    blocks = [
        EstimatorBlock(make_estimator(estimator, platform), period),
        ControllerBlock(task.controller, period),
        AllocatorBlock(Allocator(platform, 1), period),
    ]
    board: dict[str, Any] = {"measurement": Measurement(-1, math.nan, math.nan, np.full((1, 2), np.nan))}
    for block in blocks:
        board.update(block.initial_outputs())
    control = run.channels["control"]
    camera = run.channels["camera"]
    ticks = control["t"]
    applied = np.column_stack([control["fx_applied"], control["fy_applied"]])
    order = np.argsort(camera["arrival"], kind="stable")
    arrivals = camera["arrival"][order]
    out = np.full((len(ticks), len(REPLAY_COLUMNS)), np.nan)
    delivered = 0
    for i, t in enumerate(ticks):
        # The newest frame that had arrived by this tick (the same rule as the live loop's hold).
        newest = int(np.searchsorted(arrivals, t + 1e-9, side="right"))
        if newest > delivered:
            j = order[newest - 1]
            board["measurement"] = Measurement(int(camera["sequence"][j]), float(camera["time"][j]),
                                               float(camera["arrival"][j]),
                                               np.array([[camera["x"][j], camera["y"][j]]]))
            delivered = newest
        board["force_applied"] = applied[i - 1] if i > 0 else np.zeros(2)
        for block in blocks:
            outputs = block.step(float(t), board)
            if outputs:
                board.update(outputs)
        estimate = board["estimate"]
        row = out[i]
        row[0] = t
        row[1:3] = estimate.position
        row[3:5] = estimate.velocity
        row[5:7] = board["force_desired"]
        row[7:9] = board["force_applied"]
        status = board["allocation_status"]
        row[9] = -1 if status == "off" else status_code(status)
    channels = {name: out[:, k].copy() for k, name in enumerate(REPLAY_COLUMNS)}
    logged_p = np.column_stack([control["x_est"], control["y_est"]])
    replay_p = out[:, 1:3]
    metrics: dict[str, Any] = {
        "replay_of": str(run.folder),
        "scenario": scenario,
        "estimator": estimator,
        "ticks": int(len(ticks)),
        "frames": int(len(arrivals)),
        "estimate_difference_rms": _rms(replay_p - logged_p),
        "force_difference_rms": _rms(out[:, 5:7] - np.column_stack([control["fx_desired"], control["fy_desired"]])),
    }
    plant = run.channels.get("plant")
    if plant is not None and len(plant["t"]) > 1:
        truth = np.column_stack([np.interp(ticks, plant["t"], plant["x"]), np.interp(ticks, plant["t"], plant["y"])])
        truth_v = np.column_stack([np.interp(ticks, plant["t"], plant["vx"]), np.interp(ticks, plant["t"], plant["vy"])])
        metrics["logged_position_error_rms"] = _rms(logged_p - truth)
        metrics["replay_position_error_rms"] = _rms(replay_p - truth)
        metrics["logged_velocity_error_rms"] = _rms(np.column_stack([control["vx_est"], control["vy_est"]]) - truth_v)
        metrics["replay_velocity_error_rms"] = _rms(out[:, 3:5] - truth_v)
    return ReplayResult(channels, metrics)
