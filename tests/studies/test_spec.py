"""The spec is checked before anything runs; seeds come from SeedSequence and do not depend on the count."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest

from magman.errors import MagmanError
from magman.studies import episode, load_spec, parse_spec, plan, simulate_command
from magman.studies.episodes import episode_key

from .conftest import tiny_text

REPO = Path(__file__).resolve().parents[2]


def _spec(text: str = "", **changes):
    data = tomllib.loads(tiny_text() + text)
    data.update(changes)
    return parse_spec(data, "test.toml")


@pytest.mark.parametrize("change, message", [
    ({"scenario": "juggle"}, "scenario = 'juggle': unknown"),
    ({"plant": {"mass_scale": -1.0}}, "mass_scale = -1.0: must be in"),
    ({"plant": {"colour": 3.0}}, "colour"),
    ({"stack": {"estimator": "kalman"}}, "estimator = 'kalman': allowed"),
    ({"grid": {"plant": {"b": [0.1, "heavy"]}}}, "b = 'heavy': not a number"),
    ({"grid": {"plant": {"mass_scale": [1.0, 1.0]}}}, "repeated value"),
    ({"plant": {"mass_scale": 1.0}}, "more than once"),
    ({"distributions": {"plant": {"noise": {"normal": [0.001, 0.004]}}}}, "noise"),
    ({"distributions": {"plant": {"b": {"uniform": [0.2, 0.1]}}}}, "need low < high"),
    ({"distributions": {"plant": {"b": {"uniform": [0.1, 0.2], "choice": [0.1]}}}}, "exactly one"),
    ({"distributions": {"plant": {"latency": {"uniform": [0.001, 0.03]}}}}, "exposure"),
    ({"criteria": [{"metric": "speed", "max": 1.0}]}, "metric 'speed': unknown"),
    ({"criteria": [{"metric": "cross_rms"}]}, "give min, max or equals"),
    ({"seeds": 0}, "seeds = 0"),
    ({"duration": -1.0}, "duration"),
    ({"preset": "no-such-preset"}, "no-such-preset"),
    ({"bogus": 1}, "bogus"),
])
def test_bad_specs_are_refused_in_one_line(change, message):
    with pytest.raises(MagmanError) as error:
        _spec(**change)
    text = str(error.value)
    assert text.startswith("test.toml: ") and message in text and "\n" not in text


def test_every_spec_in_the_repository_is_valid():
    files = sorted((REPO / "studies").glob("*.toml"))
    assert len(files) >= 7
    for path in files:
        spec = load_spec(path)
        assert spec.name == path.stem and spec.criteria


def test_cells_are_the_grid_product_times_the_cases():
    spec = _spec(grid={"plant": {"mass_scale": [0.8, 1.2]}, "stack": {"estimator": ["delay", "adaptive"]}},
                 cases=[{"label": "nominal"}, {"label": "weak", "plant": {"force_scale": 0.8}}])
    assert len(spec.cells) == 8
    assert spec.cells[5] == {"plant": {"force_scale": 0.8, "mass_scale": 0.8}, "stack": {"estimator": "adaptive"},
                             "label": "weak"}


def test_seeds_from_seed_sequence_shared_by_cells_and_independent_of_the_count():
    small, large = _spec(seeds=3), _spec(seeds=50)
    seeds = [episode(large, 0, i).seed for i in range(50)]
    assert [episode(small, 0, i).seed for i in range(3)] == seeds[:3]
    assert len(set(seeds)) == 50 and all(0 <= s < 2**53 for s in seeds)
    expected = int(np.random.SeedSequence(11, spawn_key=(0, 7)).generate_state(1, np.uint64)[0]) >> 11
    assert seeds[7] == expected
    # common random numbers: the same seed and the same drawn latency in every cell
    a, b = episode(large, 0, 4), episode(large, 1, 4)
    assert a.seed == b.seed and a.plant["latency"] == b.plant["latency"] and a.plant["mass_scale"] != 1.1
    latencies = [episode(large, 0, i).plant["latency"] for i in range(50)]
    assert 0.027 <= min(latencies) and max(latencies) <= 0.04 and np.std(latencies) > 0.002
    explicit = _spec(seeds={"start": 10, "count": 5})
    assert [episode(explicit, 1, i).seed for i in range(5)] == [10, 11, 12, 13, 14]


def test_spec_hash_ignores_the_seed_count_but_not_what_decides_an_episode():
    assert _spec(seeds=3).spec_hash() == _spec(seeds=300).spec_hash()
    assert _spec().spec_hash() != _spec(entropy=12).spec_hash()
    assert _spec().spec_hash() != _spec(duration=0.5).spec_hash()
    assert _spec().spec_hash() == _spec(description="other words").spec_hash()


def test_plan_skips_done_episodes_seed_by_seed():
    spec = _spec(seeds=3)
    assert list(plan(spec)) == [(0, 0), (1, 0), (0, 1), (1, 1), (0, 2), (1, 2)]
    assert list(plan(spec, seeds=2, done={episode_key(1, 0)})) == [(0, 0), (0, 1), (1, 1)]
    with pytest.raises(MagmanError, match="lists only"):
        list(plan(_spec(seeds=[1, 2]), seeds=3))


def test_simulate_command_carries_every_value_exactly():
    spec = _spec()
    item = episode(spec, 1, 2)
    command = simulate_command(spec, item)
    assert command.startswith("magman simulate oscillate-natural --preset filip2015 --duration 0.4 ")
    assert f"--seed {item.seed}" in command and "--plant mass_scale=1.1" in command
    assert f"--plant latency={item.plant['latency']!r}" in command


def test_stack_items_parse_like_the_plant_items():
    from magman.loop.stack import StackOptions
    from magman.loop.stack_options import parse_stack_options

    options = parse_stack_options(["estimator=delay", "lead=0.25", "barrier_rate=none", "rim_heights=true"],
                                  StackOptions(barrier_rate=12.0))
    assert options == StackOptions(estimator="delay", lead=0.25, barrier_rate=None, rim_heights=True)
    for bad, message in [("lead=-1", "must be in [0"), ("gate=1", "unknown key"), ("lead", "expected key=value"),
                         ("estimator_order=backwards", "allowed predict-correct")]:
        with pytest.raises(MagmanError, match=message.replace("[", r"\[")):
            parse_stack_options([bad])


def test_controller_gains_are_stack_keys_a_study_can_sweep():
    from magman import config
    from magman.loop.scenarios import build_task
    from magman.loop.stack_options import parse_stack_options, with_controller_options

    options = parse_stack_options(["cross_bandwidth=4", "gains=tuned", "tracking_bandwidth=12.5"])
    platform = with_controller_options(config.load("filip2015"), options)
    assert (platform.controller.cross_bandwidth, platform.controller.tracking_bandwidth) == (4.0, 12.5)
    assert with_controller_options(platform, parse_stack_options([])) is platform
    # the controllers are built with them: K_P = M w^2 of the bandwidth-designed loop
    ball = platform.ball
    inertance = (1.0 + ball.inertia_factor) * ball.mass
    task = build_task("oscillate-natural", platform, 0)
    assert task.controller.cross_gains.kp == pytest.approx(inertance * 4.0**2)
    tracker = build_task("track-circle", platform, 0).controller
    assert tracker.gains.kp == pytest.approx(inertance * 12.5**2)
    with pytest.raises(MagmanError, match=r"must be in \[0.5, 50\]"):
        parse_stack_options(["cross_bandwidth=0.1"])
    spec = _spec(grid={"stack": {"cross_bandwidth": [4, 8, 12]}})
    assert [c["stack"]["cross_bandwidth"] for c in spec.cells] == [4.0, 8.0, 12.0]
    assert "--stack cross_bandwidth=8" in simulate_command(spec, episode(spec, 1, 0))
