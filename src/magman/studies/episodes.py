"""A study's episodes: which grid cell, which seed, which drawn parameters, and the command that re-runs one.

An episode is named by two integers, its grid cell and its seed index; everything else follows
from the spec:

* the **seed** of seed index i is ``SeedSequence(entropy, spawn_key=(0, i))`` reduced to 53 bits
  (or the spec's explicit seed i). Every cell uses the same seeds (common random numbers: the
  cells differ by their parameters, not by their starts and noise), and seed i does not depend on
  how many seeds the study has, so a study grows without changing its first episodes;
* the **drawn** plant parameters of seed index i come from ``SeedSequence(entropy, spawn_key=(1, i))``,
  also shared by the cells;
* the episode runs with the ``--plant``/``--stack`` items fixed + cell + drawn, exactly what
  :func:`simulate_command` prints, so any row of the results re-runs alone with ``magman simulate``.

The plan is a generator: a study of 10^5 episodes never holds them all.
"""

from __future__ import annotations

import shlex
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from .spec import StudySpec, plant_item, stack_item

#: Seeds are kept below 2^53 (exact in JSON, in float columns and in every numpy integer path).
SEED_BITS = 53


@dataclass(frozen=True)
class Episode:
    cell: int
    index: int
    seed: int
    plant: dict[str, Any]
    stack: dict[str, Any]

    @property
    def key(self) -> int:
        return episode_key(self.cell, self.index)

    def plant_items(self) -> list[str]:
        return [plant_item(k, v) for k, v in self.plant.items()]

    def stack_items(self) -> list[str]:
        return [stack_item(k, v) for k, v in self.stack.items()]


def episode_key(cell: int, index: int) -> int:
    """One integer per episode (cell in the high bits): the results' unique key."""
    return (int(cell) << 32) | int(index)


def episode_seed(spec: StudySpec, index: int) -> int:
    if isinstance(spec.seeds, list):
        return int(spec.seeds[index])
    if not isinstance(spec.seeds, int):
        return int(spec.seeds.start + index)
    state = np.random.SeedSequence(spec.entropy, spawn_key=(0, int(index))).generate_state(1, np.uint64)[0]
    return int(state) >> (64 - SEED_BITS)


def drawn_parameters(spec: StudySpec, index: int) -> dict[str, float]:
    if not spec.distributions.plant:
        return {}
    rng = np.random.default_rng(np.random.SeedSequence(spec.entropy, spawn_key=(1, int(index))))
    return {key: distribution.draw(rng) for key, distribution in spec.distributions.plant.items()}


def episode(spec: StudySpec, cell: int, index: int) -> Episode:
    """Episode (cell, index) of the study, with its seed and every plant and stack value."""
    cell_values = spec.cells[cell]
    plant = {**spec.plant, **cell_values["plant"], **drawn_parameters(spec, index)}
    stack = {**spec.stack, **cell_values["stack"]}
    return Episode(int(cell), int(index), episode_seed(spec, index), plant, stack)


def plan(spec: StudySpec, seeds: int | None = None, done: Iterable[int] = ()) -> Iterator[tuple[int, int]]:
    """(cell, index) of every episode not in ``done`` (keys), seed by seed across the cells.

    Seed-major order: a study stopped early has every cell with about the same number of seeds.
    """
    if isinstance(spec.seeds, list) and seeds is not None and seeds > len(spec.seeds):
        from magman.errors import MagmanError

        raise MagmanError(f"--seeds {seeds}: the spec lists only {len(spec.seeds)} seeds")
    done = set(done)
    for index in range(spec.seed_count(seeds)):
        for cell in range(len(spec.cells)):
            if episode_key(cell, index) not in done:
                yield cell, index


def simulate_command(spec: StudySpec, episode: Episode) -> str:
    """The ``magman simulate`` command line that runs ``episode`` alone (same metrics to round-off)."""
    words = ["magman", "simulate", spec.scenario, "--preset", spec.preset_name,
             "--duration", repr(float(spec.scenario_duration)), "--seed", str(episode.seed)]
    for item in episode.plant_items():
        words += ["--plant", item]
    for item in episode.stack_items():
        words += ["--stack", item]
    return shlex.join(words)
