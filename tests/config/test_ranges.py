"""Every number of a platform is finite and within its documented range, and a refusal names the field."""

import math
import re
from pathlib import Path

import pytest

from magman import config
from magman.errors import ConfigError

DOCS = Path(__file__).resolve().parents[2] / "docs" / "reliability.md"
FINITE_ONLY = {f"camera.K[{i}][{j}]" for i in range(3) for j in range(3)} | {
    f"camera.R[{i}][{j}]" for i in range(3) for j in range(3)} | {f"camera.dist[{i}]" for i in range(5)}
"""Entries checked as a whole by their model (K's shape and focal lengths, R a rotation), finite each."""


def leaves(data, path=()):
    """(path, value) of every number in a model dump."""
    if isinstance(data, dict):
        for key, value in data.items():
            yield from leaves(value, (*path, key))
    elif isinstance(data, list):
        for index, value in enumerate(data):
            yield from leaves(value, (*path, index))
    elif isinstance(data, (int, float)) and not isinstance(data, bool):
        yield path, data


def dotted(path) -> str:
    return "".join(f"[{part}]" if isinstance(part, int) else f".{part}" for part in path).lstrip(".")


def with_value(data, path, value):
    data = config.load("filip2015").model_dump(mode="json") if data is None else data
    target = data
    for part in path[:-1]:
        target = target[part]
    target[path[-1]] = value
    return data


PRESET = config.load("filip2015").model_dump(mode="json")
FLOAT_PATHS = [path for path, value in leaves(PRESET) if isinstance(value, float)]
NUMBER_PATHS = [path for path, _ in leaves(PRESET)]


def test_every_float_field_is_covered():
    # A sanity check of the parametrization below: all sections, matrix entries included.
    names = {dotted(p) for p in FLOAT_PATHS}
    assert {"coils.pitch", "balls[0].mass", "camera.K[1][1]", "plant.viscous_drag", "rates.plant"} <= names
    assert len(FLOAT_PATHS) >= 60


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf], ids=["nan", "inf", "-inf"])
@pytest.mark.parametrize("path", FLOAT_PATHS, ids=dotted)
def test_nan_and_infinities_are_refused_with_the_field_named(path, value):
    with pytest.raises(ConfigError) as info:
        config.from_dict(with_value(None, path, value))
    assert str(info.value) == f"config: {dotted(path)} = {value!r}: must be a finite number"


def test_every_number_has_a_range_or_is_checked_as_a_matrix():
    ranges = config.field_ranges(config.Platform)
    for path in NUMBER_PATHS:
        name = re.sub(r"^balls\[\d+\]", "balls[]", dotted(path))
        assert name in ranges or name in FINITE_ONLY, f"{name} has no plausible range"


def _outside(bounds, side: str):
    """The nearest value outside one end of a range: the bound itself if open, else just past it."""
    if side == "low":
        bound, is_open, direction = bounds.low, bounds.low_open, -1
    else:
        bound, is_open, direction = bounds.high, bounds.high_open, 1
    if isinstance(bounds.low, int) and isinstance(bounds.high, int):
        return bound + direction
    return bound if is_open else bound + direction * max(abs(bound) * 1e-6, 1e-12)


@pytest.mark.parametrize("name", sorted(config.field_ranges(config.Platform)))
def test_values_just_outside_a_range_are_refused(name):
    bounds = config.field_ranges(config.Platform)[name]
    path = tuple(int(p) if p.isdigit() else p for p in re.split(r"[.\[\]]+", name.replace("[]", "[0]")) if p)
    candidates = [_outside(bounds, "low")] if math.isfinite(bounds.low) else []
    for value in [*candidates, _outside(bounds, "high")]:
        with pytest.raises(ConfigError) as info:
            config.from_dict(with_value(None, path, value))
        message = str(info.value)
        assert f"{dotted(path)} = " in message and bounds.text() in message and "\n" not in message


def test_the_documented_ranges_are_the_models_ranges():
    # docs/reliability.md has a table | `field` | interval | ...; it must list exactly the models' ranges.
    rows = re.findall(r"^\| `([^`]+)` \| ([^|]+?) \|", DOCS.read_text(encoding="utf-8"), flags=re.MULTILINE)
    documented = dict(rows)
    actual = {name: bounds.text() for name, bounds in config.field_ranges(config.Platform).items()}
    assert documented == actual


def test_presets_and_defaults_lie_inside_their_ranges():
    for name in config.preset_names():
        config.load(name)
    config.Platform()


@pytest.mark.parametrize(
    "data, message",
    [
        ({"coils": {"rows": "4"}}, "coils.rows = '4': must be an integer"),
        ({"balls": [{"mass": True}]}, "balls[0].mass = True: must be a number"),
        ({"balls": [{"mass": "heavy"}]}, "balls[0].mass = 'heavy': must be a number"),
        ({"coils": 5}, "coils = 5: must be a table"),
        ({"camera": {"t": 0.385}}, "camera.t = 0.385: must be an array"),
        ({"balls": [{"color": "white"}]}, "balls[0].color = 'white': must be 'blue', 'red', 'green' or 'yellow'"),
        ({"name": "two\nlines"}, "name = 'two\\nlines': must be one line of printable text"),
        ({"plant": {"seed": -1}}, "plant.seed = -1: must be in [0, 9223372036854775807]"),
        ({"coils": {"force_constant": 1.85e-9}}, "coils.force_constant = 1.85e-09: a negative (attractive) constant "
         "expected; -1.85e-09? (allowed < 0 N m^5)"),
    ],
)
def test_type_errors_read_as_what_is_allowed(data, message):
    with pytest.raises(ConfigError) as info:
        config.from_dict(data)
    assert str(info.value) == f"config: {message}"


def test_a_huge_value_is_shortened_in_the_message():
    with pytest.raises(ConfigError) as info:
        config.from_dict({"balls": [{"mass": 10**400}]})
    message = str(info.value)
    assert message.startswith("config: balls[0].mass = ") and message.endswith(": must be a number")
    assert len(message) < 120
