"""The study specification: one TOML file, validated completely before any episode runs.

A study runs one scenario of ``magman simulate`` many times. Its spec names the scenario, the
preset and duration, the seeds, the plant side's changes (fixed, as grids, as distributions) and
the control stack's (fixed or as grids), and the success criteria::

    name = "oscillate-natural-mass"
    scenario = "oscillate-natural"
    duration = 10.0                    # s; default: the scenario's
    seeds = 50                         # or [0, 1, 2] or {start = 0, count = 100}
    entropy = 2026                     # root of the SeedSequence of the episode seeds

    [plant]                            # fixed plant-side changes (the keys of --plant)
    drop = 0.02
    [grid.plant]                       # every combination of the grids is a cell
    mass_scale = [0.8, 1.0, 1.2]
    [grid.stack]                       # control-stack options (the keys of --stack)
    estimator = ["adaptive", "delay"]
    [[cases]]                          # or listed combinations (one at a time), each times the grids
    plant = {force_scale = 0.8}
    [distributions.plant]              # drawn per episode
    latency = {uniform = [0.026, 0.045]}

    [[criteria]]                       # success = every criterion holds
    metric = "cross_rms"
    max = 0.002

Every value is checked here with the same rules as ``magman simulate --plant/--stack`` (the
episodes run through the same parsers), so a typo fails in a second, not after a day.
"""

from __future__ import annotations

import hashlib
import json
import math
import tomllib
from functools import cached_property
from itertools import product
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from magman.errors import MagmanError

from .metrics import KNOWN_METRICS

Scalar = float | int | bool | str


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class SeedRange(_Model):
    """Consecutive seeds ``start, start + 1, ...`` (e.g. to repeat a study that used seeds 0..99)."""

    start: int = Field(0, ge=0)
    count: int = Field(ge=1)


class Distribution(_Model):
    """One plant-side parameter drawn per episode: exactly one of the forms.

    ``uniform = [low, high]``, ``loguniform = [low, high]`` (low > 0), ``normal = [mean, std]``
    (truncated at 3 std, so its support is known and checked), ``choice = [a, b, ...]``.
    """

    uniform: tuple[float, float] | None = None
    loguniform: tuple[float, float] | None = None
    normal: tuple[float, float] | None = None
    choice: list[float] | None = None

    @model_validator(mode="after")
    def _one_form(self):
        forms = [name for name in ("uniform", "loguniform", "normal", "choice") if getattr(self, name) is not None]
        if len(forms) != 1:
            raise ValueError("give exactly one of uniform, loguniform, normal, choice")
        if self.uniform is not None and not self.uniform[0] < self.uniform[1]:
            raise ValueError(f"uniform = {list(self.uniform)}: need low < high")
        if self.loguniform is not None and not 0 < self.loguniform[0] < self.loguniform[1]:
            raise ValueError(f"loguniform = {list(self.loguniform)}: need 0 < low < high")
        if self.normal is not None and not self.normal[1] > 0:
            raise ValueError(f"normal = {list(self.normal)}: need std > 0")
        if self.choice is not None and not self.choice:
            raise ValueError("choice = []: needs at least one value")
        return self

    def support(self) -> list[float]:
        """The values that bound what can be drawn (checked against the key's allowed range)."""
        if self.uniform is not None:
            return list(self.uniform)
        if self.loguniform is not None:
            return list(self.loguniform)
        if self.normal is not None:
            mean, std = self.normal
            return [mean - 3 * std, mean + 3 * std]
        return list(self.choice)

    def draw(self, rng: np.random.Generator) -> float:
        if self.uniform is not None:
            return float(rng.uniform(*self.uniform))
        if self.loguniform is not None:
            low, high = np.log(self.loguniform)
            return float(np.exp(rng.uniform(low, high)))
        if self.normal is not None:
            mean, std = self.normal
            while True:  # truncated at 3 std: 0.27 % of the draws are repeated
                value = rng.normal(mean, std)
                if abs(value - mean) <= 3 * std:
                    return float(value)
        return float(self.choice[int(rng.integers(len(self.choice)))])


class Criterion(_Model):
    """One condition on a metric: ``min <= value <= max`` or ``value == equals``."""

    metric: str
    min: float | None = None
    max: float | None = None
    equals: bool | float | None = None

    @model_validator(mode="after")
    def _something(self):
        if self.metric not in KNOWN_METRICS:
            raise ValueError(f"metric {self.metric!r}: unknown (known: {', '.join(sorted(KNOWN_METRICS))})")
        if self.min is None and self.max is None and self.equals is None:
            raise ValueError(f"criterion on {self.metric}: give min, max or equals")
        if self.equals is not None and (self.min is not None or self.max is not None):
            raise ValueError(f"criterion on {self.metric}: equals excludes min and max")
        return self

    def holds(self, metrics: dict[str, Any]) -> bool:
        value = metrics.get(self.metric)
        if value is None or (isinstance(value, float) and not math.isfinite(value)):
            return False  # a metric the run could not produce (never synchronized, ...) is a failure
        if self.equals is not None:
            return value == self.equals
        return (self.min is None or value >= self.min) and (self.max is None or value <= self.max)

    def describe(self) -> str:
        if self.equals is not None:
            return f"{self.metric} == {str(self.equals).lower()}"
        from .metrics import display

        unit, factor = display(self.metric)
        unit = f" {unit}" if unit else ""
        parts = [f"{self.min * factor:g}{unit} <=" if self.min is not None else "", self.metric,
                 f"<= {self.max * factor:g}{unit}" if self.max is not None else ""]
        return " ".join(p for p in parts if p)


class Sweep(_Model):
    """Grids of plant-side and control-stack values (their cartesian product is the study's cells)."""

    plant: dict[str, list[Scalar]] = Field(default_factory=dict)
    stack: dict[str, list[Scalar | None]] = Field(default_factory=dict)

    @field_validator("plant", "stack")
    @classmethod
    def _non_empty(cls, grids):
        for key, values in grids.items():
            if not values:
                raise ValueError(f"{key} = []: a grid needs at least one value")
            if len(set(map(repr, values))) != len(values):
                raise ValueError(f"{key} = {values}: repeated value")
        return grids


class Case(_Model):
    """One explicitly listed combination (``[[cases]]``): one-at-a-time variants that are no full grid."""

    label: str = ""
    plant: dict[str, Scalar] = Field(default_factory=dict)
    stack: dict[str, Scalar | None] = Field(default_factory=dict)


class Distributions(_Model):
    plant: dict[str, Distribution] = Field(default_factory=dict)


class ReportOptions(_Model):
    """What the report ranks and plots."""

    worst: str | None = None
    """Metric that ranks the worst episodes (default: the first criterion's)."""
    worst_is: Literal["high", "low"] | None = None
    """``high``: larger is worse (default from the criterion: a max bound means high)."""
    worst_count: int = Field(5, ge=0, le=100)
    metrics: list[str] = Field(default_factory=list)
    """Metrics whose distributions and trends are drawn (default: the criteria's)."""

    @field_validator("metrics")
    @classmethod
    def _known(cls, metrics):
        for metric in metrics:
            if metric not in KNOWN_METRICS:
                raise ValueError(f"metric {metric!r}: unknown (known: {', '.join(sorted(KNOWN_METRICS))})")
        return metrics


class StudySpec(_Model):
    """A validated study (see the module docstring for the file format)."""

    name: str = Field(min_length=1, pattern=r"^[A-Za-z0-9_.-]+$")
    scenario: str
    description: str = ""
    preset: str | None = None
    duration: float | None = Field(None, gt=0, le=3600)
    seeds: int | list[int] | SeedRange = 100
    entropy: int = Field(0, ge=0)
    plant: dict[str, Scalar] = Field(default_factory=dict)
    stack: dict[str, Scalar | None] = Field(default_factory=dict)
    grid: Sweep = Sweep()
    cases: list[Case] = Field(default_factory=list)
    distributions: Distributions = Distributions()
    criteria: list[Criterion] = Field(default_factory=list)
    report: ReportOptions = ReportOptions()

    @field_validator("seeds")
    @classmethod
    def _seeds(cls, seeds):
        if isinstance(seeds, int) and seeds < 1:
            raise ValueError(f"seeds = {seeds}: need >= 1")
        if isinstance(seeds, list):
            if not seeds or min(seeds) < 0 or len(set(seeds)) != len(seeds):
                raise ValueError("seeds: a list of distinct integers >= 0")
        return seeds

    @model_validator(mode="after")
    def _check_against_the_platform(self):
        from magman import config
        from magman.loop.plant_options import parse_plant_options
        from magman.loop.scenarios import get_scenario
        from magman.loop.stack_options import parse_stack_options

        try:
            scenario = get_scenario(self.scenario)
            platform = config.load(self.preset or scenario.preset)
            fixed_plant = [_item(k, v) for k, v in self.plant.items()]
            parse_plant_options(fixed_plant)
            parse_stack_options([_item(k, v) for k, v in self.stack.items()])
            for key, values in self.grid.plant.items():
                parse_plant_options([_item(key, v) for v in values])
            for key, values in self.grid.stack.items():
                parse_stack_options([_item(key, v) for v in values])
            for case in self.cases:
                parse_plant_options([_item(k, v) for k, v in case.plant.items()])
                parse_stack_options([_item(k, v) for k, v in case.stack.items()])
            for key, distribution in self.distributions.plant.items():
                if key in ("plant", "timestamped"):
                    raise MagmanError(f"distributions.plant.{key}: not a number (use a grid)")
                parse_plant_options([_item(key, v) for v in distribution.support()])
        except MagmanError as error:
            raise ValueError(str(error)) from None
        swept = [*self.grid.plant, *self.distributions.plant]
        for key in swept:
            if swept.count(key) > 1 or key in self.plant:
                raise ValueError(f"plant key {key!r} is given more than once (fixed, grid, distribution)")
        for key in self.grid.stack:
            if key in self.stack:
                raise ValueError(f"stack key {key!r} is both fixed and a grid")
        for case in self.cases:
            for key in case.plant:
                if key in swept or key in self.plant:
                    raise ValueError(f"cases: plant key {key!r} is also fixed, a grid or a distribution")
            for key in case.stack:
                if key in self.grid.stack or key in self.stack:
                    raise ValueError(f"cases: stack key {key!r} is also fixed or a grid")
        if len({json.dumps([c.plant, c.stack], sort_keys=True) for c in self.cases}) != len(self.cases):
            raise ValueError("cases: two cases are the same")
        exposure = platform.camera.exposure
        latencies = [self.plant.get("latency"), *self.grid.plant.get("latency", [])]
        if "latency" in self.distributions.plant:
            latencies += self.distributions.plant["latency"].support()
        for latency in latencies:
            if latency is not None and float(latency) < exposure:
                raise ValueError(f"latency = {latency}: must be >= the camera's exposure {exposure} s")
        if self.report.worst is not None and self.report.worst not in KNOWN_METRICS:
            raise ValueError(f"report.worst {self.report.worst!r}: unknown metric")
        return self

    # ------------------------------------------------------------------ derived
    @cached_property
    def cells(self) -> list[dict[str, dict[str, Any]]]:
        """Every cell: {"plant": {key: value}, "stack": {key: value}}: each case (or one empty case) combined
        with every combination of the grids, the case outermost."""
        keys = [("plant", k) for k in self.grid.plant] + [("stack", k) for k in self.grid.stack]
        values = [self.grid.plant[k] for k in self.grid.plant] + [self.grid.stack[k] for k in self.grid.stack]
        cells = []
        for case in self.cases or [Case()]:
            for combination in product(*values):
                cell: dict[str, Any] = {"plant": dict(case.plant), "stack": dict(case.stack), "label": case.label}
                for (side, key), value in zip(keys, combination):
                    cell[side][key] = value
                cells.append(cell)
        return cells

    @property
    def swept(self) -> list[str]:
        """Column names of the swept parameters: grids and distributions (cases are compared cell by cell)."""
        return ([f"plant.{k}" for k in self.grid.plant] + [f"stack.{k}" for k in self.grid.stack]
                + [f"plant.{k}" for k in self.distributions.plant])

    @property
    def scenario_duration(self) -> float:
        from magman.loop.scenarios import get_scenario

        return self.duration if self.duration is not None else get_scenario(self.scenario).duration

    @property
    def preset_name(self) -> str:
        from magman.loop.scenarios import get_scenario

        return self.preset or get_scenario(self.scenario).preset

    def seed_count(self, override: int | None = None) -> int:
        count = (self.seeds if isinstance(self.seeds, int) else len(self.seeds) if isinstance(self.seeds, list)
                 else self.seeds.count)
        return count if override is None else int(override)

    def spec_hash(self) -> str:
        """Hash of everything that decides an episode's outcome; the seed count is left out, so a study
        started with ``--seeds 10`` for a quick look continues into the same folder with more."""
        data = self.model_dump(mode="json", exclude={"seeds", "description", "report"})
        if not isinstance(self.seeds, int):  # explicit seeds decide the episodes' seeds (their count does not)
            data["seeds"] = "list" if isinstance(self.seeds, list) else f"range:{self.seeds.start}"
            if isinstance(self.seeds, list):
                data["seed_values"] = self.seeds
        text = json.dumps(data, sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def criteria_text(self) -> str:
        return " and ".join(c.describe() for c in self.criteria) or "(no criteria)"


def _item(key: str, value: Any) -> str:
    """``key=value`` as ``--plant`` / ``--stack`` read it (floats exactly, bools lower case, None as none)."""
    if isinstance(value, bool):
        text = str(value).lower()
    elif value is None:
        text = "none"
    elif isinstance(value, float):
        text = repr(value)
    else:
        text = str(value)
    return f"{key}={text}"


plant_item = stack_item = _item


def _location(error: dict) -> str:
    return ".".join(str(part) for part in error.get("loc", ()) if not str(part).startswith("function-"))


def parse_spec(data: dict[str, Any], source: str = "spec") -> StudySpec:
    """A :class:`StudySpec` from TOML data; raises :class:`MagmanError` with one line on the first problem."""
    try:
        return StudySpec.model_validate(data)
    except ValidationError as error:
        first = error.errors()[0]
        where = _location(first)
        message = str(first.get("msg", "invalid")).removeprefix("Value error, ")
        raise MagmanError(f"{source}: {where + ': ' if where else ''}{message}") from None


def load_spec(path: Path | str) -> StudySpec:
    """Read and validate a spec file."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as error:
        raise MagmanError(f"{path}: cannot read ({error.strerror})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise MagmanError(f"{path}: not valid TOML ({error})") from None
    return parse_spec(data, str(path))
