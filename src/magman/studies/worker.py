"""The unit of work of every executor: :func:`run_batch` runs a few episodes and returns their rows.

The same function runs in-process (``--local 0``), on a LocalCluster's worker processes, on a
scheduler's workers started by hand, by dask-jobqueue on Slurm/PBS or on Kubernetes pods: its
inputs are the spec's data (a small dict) and (cell, index) pairs, its output plain rows, so a
worker needs nothing but an installed ``magman``. An episode that raises a :class:`MagmanError`
(e.g. a path the task cannot reach) gives a row with ``error`` set and ``passed`` false, not a
lost batch; any other exception is a bug and fails the batch loudly.
"""

from __future__ import annotations

import os
import platform as python_platform
import time
from functools import lru_cache
from typing import Any

import magman
from magman.errors import MagmanError

from .episodes import Episode, episode, simulate_command
from .metrics import flatten
from .spec import StudySpec, parse_spec

#: Metric keys the rows already hold under their own names (the several-ball metrics repeat them).
_REPEATED = ("scenario", "seed", "phase_lags_deg")


@lru_cache(maxsize=4)
def _spec(text: str) -> StudySpec:
    import json

    return parse_spec(json.loads(text), "spec")


@lru_cache(maxsize=4)
def _platform(preset: str):
    from magman import config

    return config.load(preset)


@lru_cache(maxsize=1)
def run_record() -> dict[str, Any]:
    """Software and machine of this process (every row carries it)."""
    from magman.io.runlog import _git_commit

    return {"magman_version": magman.__version__, "git_commit": _git_commit() or "",
            "host": python_platform.node(), "pid": os.getpid()}


def run_episode(spec: StudySpec, item: Episode) -> dict[str, Any]:
    """One episode's row: keys, parameters, metrics, criteria, wall time."""
    from magman.loop.plant_options import parse_plant_options
    from magman.loop.scenarios import get_scenario, run_scenario
    from magman.loop.stack_options import parse_stack_options

    scenario = get_scenario(spec.scenario)
    row: dict[str, Any] = {"key": item.key, "cell": item.cell, "seed_index": item.index, "seed": item.seed}
    row.update({f"plant.{k}": v for k, v in item.plant.items()})
    row.update({f"stack.{k}": ("none" if v is None else v) for k, v in item.stack.items()})
    started = time.perf_counter()
    try:
        mismatch = parse_plant_options(item.plant_items(), scenario.mismatch)
        stack = parse_stack_options(item.stack_items(), scenario.stack)
        result = run_scenario(spec.scenario, _platform(spec.preset_name), duration=spec.scenario_duration,
                              seed=item.seed, mismatch=mismatch, stack=stack)
        metrics = {k: v for k, v in result.metrics.items() if k not in _REPEATED}
        row.update(flatten(metrics))
        row["passed"] = all(c.holds(result.metrics) for c in spec.criteria)
        row["error"] = ""
    except MagmanError as error:
        row["passed"] = False
        row["error"] = str(error)
    row["wall_time"] = time.perf_counter() - started
    row["command"] = simulate_command(spec, item)
    return row


def run_batch(spec_text: str, pairs: list[tuple[int, int]]) -> list[dict[str, Any]]:
    """Run the episodes ``pairs`` ((cell, seed index), ...) of the spec given as JSON text; their rows.

    The rows carry the run record (magman version, git commit, host, process) and the spec hash.
    """
    spec = _spec(spec_text)
    record = {**run_record(), "spec_hash": spec.spec_hash()}
    return [{**run_episode(spec, episode(spec, cell, index)), **record} for cell, index in pairs]
