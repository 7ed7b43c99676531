"""Property: a mutated preset either simulates to finite states or is refused in one line (exit status 2).

One to three fields of a bundled preset are set to arbitrary values: NaN, infinities, zero, negative,
huge and tiny numbers, the preset's own value scaled by factors from 1e-9 to 1e9, strings, booleans,
arrays and tables. Whatever comes out must be either

* refused with a one-line :class:`ConfigError`, and ``magman config check`` on the same data written
  as TOML exits with status 2 and one ``error:`` line, or
* accepted, ``magman config check`` exits 0, and one second of the fast engine, with one coil
  half on, in the ideal and in the realistic plant, ends with finite states.

That is the contract of the platform models: validation is complete enough that nothing it lets
through makes the simulation produce nan.
"""

import contextlib
import copy
import io
import math
import os
import tempfile
from pathlib import Path

import numpy as np
import tomli_w
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from magman import config
from magman.cli.main import main
from magman.errors import ConfigError

EXAMPLES = int(os.environ.get("MAGMAN_CONFIG_PROPERTY_EXAMPLES", "100"))
"""Examples per run; the default run is derandomized (the same 100 every time), a larger count explores."""
DUMPS = {name: config.load(name).model_dump(mode="json") for name in config.preset_names()}


def _get(data, path):
    for part in path:
        data = data[part]
    return data


def _paths(data, path=()):
    """Every leaf and every container below the top level (so whole arrays and sections get replaced too)."""
    if path:
        yield path
    if isinstance(data, dict):
        for key, value in data.items():
            yield from _paths(value, (*path, key))
    elif isinstance(data, list):
        for index, value in enumerate(data):
            yield from _paths(value, (*path, index))


def _is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


# Numbers first: the shrinker and the first examples favour the start of a sampled list.
PATHS = {name: sorted(_paths(dump), key=lambda path, dump=dump: not _is_number(_get(dump, path)))
         for name, dump in DUMPS.items()}
SPECIAL = [math.nan, math.inf, -math.inf, 0, 0.0, -0.0, -1.0, 1.0, 1e-300, 5e-324, 1e300, 10**30, -(10**30),
           2**63, True, False, "0.1", "", "nan", [], [1.0], [0.0, 0.0, 0.0], {}, {"x": 1.0}, None]
FACTORS = [-1.0, 1e-9, 1e-6, 1e-3, 1e-2, 0.1, 0.5, 0.9, 0.99, 1.01, 1.1, 2.0, 10.0, 100.0, 1e3, 1e6, 1e9]


def _set(data, path, value):
    target = _get(data, path[:-1])
    target[path[-1]] = value


@st.composite
def mutation(draw, name):
    path = draw(st.sampled_from(PATHS[name]))
    original = _get(DUMPS[name], path)
    wild = st.one_of(st.sampled_from(SPECIAL), st.floats(allow_nan=True, allow_infinity=True),
                     st.integers(-(2**70), 2**70))
    if isinstance(original, str):
        return path, draw(st.one_of(st.text(max_size=300), wild))
    if not _is_number(original):
        return path, draw(wild)
    # Numbers: half of the values near the preset's (mostly plausible, so that many platforms get
    # simulated), a fifth scaled by orders of magnitude (unit slips), the rest anything at all.
    kind = draw(st.sampled_from(["near"] * 5 + ["scaled"] * 2 + ["wild"] * 3))
    if kind == "near":
        value = original * draw(st.floats(0.5, 2.0))
        return path, round(value) if isinstance(original, int) else value
    if kind == "scaled":
        return path, original * draw(st.sampled_from(FACTORS))
    return path, draw(wild)


@st.composite
def mutated_preset(draw):
    name = draw(st.sampled_from(sorted(DUMPS)))
    data = copy.deepcopy(DUMPS[name])
    count = draw(st.sampled_from([1, 1, 1, 2, 3]))  # mostly one change, so that some platforms stay valid
    changes = [draw(mutation(name)) for _ in range(count)]
    for path, value in changes:
        try:
            _set(data, path, value)
        except (KeyError, IndexError, TypeError):
            pass  # an earlier change replaced the container
    return name, changes, data


def _cli_check(data) -> tuple[int | None, str]:
    """`magman config check` on the data written as TOML; (None, '') if TOML cannot express it (None values)."""
    try:
        text = tomli_w.dumps(data)
    except (TypeError, ValueError):
        return None, ""
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "mutated.toml"
        path.write_text(text, encoding="utf-8")
        err = io.StringIO()
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            code = main(["config", "check", str(path)])
    return code, err.getvalue()


def _simulate_one_second(platform):
    from magman.dynamics import simulate

    ball, surface = platform.ball, platform.surface
    x0 = 0.4 * min(surface.flat_radius, surface.build_radius - ball.radius)
    start = np.array([[x0, 0.3 * x0, 0.05, -0.03, 0.0]])
    weights = np.zeros(platform.coils.count)
    weights[platform.coils.count // 2] = 0.5 * platform.coils.weight_max
    for plant in ("ideal", "realistic"):
        result = simulate(platform, start, 1.0, engine="fast", plant=plant, weights=weights)
        assert np.all(np.isfinite(result.states)), f"{plant} plant: non-finite states"
        assert np.all(np.isfinite(result.energy)), f"{plant} plant: non-finite energy"


@settings(max_examples=EXAMPLES, deadline=None, database=None, derandomize=EXAMPLES <= 100,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(mutated_preset())
def test_a_mutated_preset_simulates_finitely_or_is_refused_in_one_line(case):
    name, changes, data = case
    try:
        platform = config.from_dict(copy.deepcopy(data), name)
    except ConfigError as error:
        message = str(error)
        assert message and "\n" not in message and len(message) < 600, message
        event("refused")
        code, err = _cli_check(data)
        if code is not None:
            assert code == 2, (changes, err)
            lines = err.splitlines()
            assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in err, err
        return
    code, err = _cli_check(data)
    assert code in (None, 0), (changes, err)
    event("accepted")
    _simulate_one_second(platform)
