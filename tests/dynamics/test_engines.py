"""The two engines agree; events (escape, wall, impacts) and the slip report behave physically."""

import numpy as np
import pytest

from magman import config
from magman.actuation.coils import CoilModel
from magman.dynamics import simulate
from magman.errors import MagmanError

from .conftest import quiet_plant

G = 9.81


def corner_weights(value=0.6):
    w = np.zeros(16)
    w[[0, 5, 10]] = value
    return w


@pytest.mark.parametrize(
    "plant, weights, start",
    [
        ("ideal", None, [[0.0375, 0.0, 0.2, 0.05, 6.0]]),
        ("ideal", corner_weights(), [[0.02, 0.03, -0.1, 0.05, -3.0]]),
        ("realistic", corner_weights(), [[0.02, 0.03, -0.1, 0.05, -3.0]]),
    ],
)
def test_fast_and_accurate_engines_agree(bowl, plant, weights, start):
    fast = simulate(bowl, start, 2.0, plant=plant, engine="fast", dt=1e-3, weights=weights)
    accurate = simulate(bowl, start, 2.0, plant=plant, engine="accurate", dt=1e-3, weights=weights)
    np.testing.assert_allclose(fast.t, accurate.t)
    assert np.max(np.abs(fast.states[..., :2] - accurate.states[..., :2])) < 1e-7
    assert np.max(np.abs(fast.states[..., 2:4] - accurate.states[..., 2:4])) < 1e-6
    np.testing.assert_allclose(fast.energy, accurate.energy, atol=1e-9)


def test_time_varying_weights_are_held_per_step(bowl):
    coils = CoilModel.from_platform(bowl)

    def pull_to_centre(t, states):
        # one coil at a time, the one nearest to the centre-facing side: force changes with position
        w = np.zeros(16)
        k = int(np.argmin(np.linalg.norm(coils.positions - 0.5 * states[0, :2], axis=1)))
        w[k] = 0.4
        return w

    start = [[0.03, -0.02, 0.0, 0.1, 0.0]]
    fast = simulate(bowl, start, 0.5, engine="fast", dt=1e-3, weights=pull_to_centre)
    accurate = simulate(bowl, start, 0.5, engine="accurate", dt=1e-3, weights=pull_to_centre)
    assert np.max(np.abs(fast.states[..., :2] - accurate.states[..., :2])) < 1e-6
    still = simulate(bowl, start, 0.5, engine="fast", dt=1e-3)
    assert np.max(np.abs(fast.states[..., :2] - still.states[..., :2])) > 1e-3  # the coils did act


@pytest.mark.parametrize("engine", ["accurate", "fast"])
def test_escape_over_the_rim_freezes_the_ball_without_nan(bowl, engine):
    result = simulate(bowl, [[0.0, 0.0, 0.6, 0.0, 0.0]], 1.0, engine=engine, dt=1e-3)
    assert result.escaped[0]
    assert np.all(np.isfinite(result.states)) and np.all(np.isfinite(result.energy))
    [event] = [e for e in result.events if e.kind == "escaped"]
    after = result.t > event.t
    assert np.all(result.states[after, 0] == result.states[-1, 0])
    rim = 0.053 + (0.103 - 0.053) * (0.1045 - 0.015) / 0.1045
    assert np.hypot(*result.states[-1, 0, :2]) == pytest.approx(rim, abs=1e-9)
    # a radial climb (no spin) costs kinetic energy: (7/10) m |v|^2 = (7/10) m v0^2 - m g h at the edge
    h = float(result.positions3[-1, 0, 2])
    vx, vy = result.states[-1, 0, 2:4]
    slope = (rim - 0.053) / np.sqrt((0.1045 - 0.015) ** 2 - (rim - 0.053) ** 2)
    speed_squared = (vx**2 + vy**2) * (1 + slope**2)
    assert speed_squared == pytest.approx(0.6**2 - 10 / 7 * G * h, rel=1e-6)


def test_engines_agree_on_the_escape_time(bowl):
    times = [simulate(bowl, [[0.0, 0.0, 0.6, 0.05, 0.0]], 1.0, engine=e).escape_time[0] for e in ("accurate", "fast")]
    assert abs(times[0] - times[1]) < 1e-7


def test_wall_bounce_on_the_flat_board(flat):
    elastic = simulate(flat, [[0.0, 0.0, 0.3, 0.1, 0.0]], 1.0, engine="fast", plant="ideal")
    walls = [e for e in elastic.events if e.kind == "wall"]
    assert len(walls) == 2
    np.testing.assert_allclose(elastic.energy[:, 0], elastic.energy[0, 0], rtol=1e-12)
    rho_max = 0.103 - 0.015
    assert np.max(np.hypot(elastic.states[:, 0, 0], elastic.states[:, 0, 1])) <= rho_max + 1e-12
    accurate = simulate(flat, [[0.0, 0.0, 0.3, 0.1, 0.0]], 1.0, engine="accurate", plant="ideal")
    assert np.max(np.abs(accurate.states - elastic.states)) < 1e-9
    lossy = simulate(quiet_plant(flat, restitution=0.5), [[0.0, 0.0, 0.3, 0.0, 0.0]], 0.5, engine="fast",
                     plant="realistic")
    assert np.hypot(*lossy.states[-1, 0, 2:4]) == pytest.approx(0.15, rel=1e-9)


@pytest.mark.parametrize("engine", ["accurate", "fast"])
def test_head_on_elastic_impact_of_equal_balls_exchanges_velocities(bowl, engine):
    platform = bowl.with_ball_count(2)
    start = [[-0.03, 0.0, 0.15, 0.0, 0.0], [0.03, 0.0, -0.05, 0.0, 0.0]]
    result = simulate(platform, start, 0.3, engine=engine, plant="ideal", dt=1e-3)
    assert result.contacts == 1
    np.testing.assert_allclose(result.states[-1, :, 2:4], [[-0.05, 0.0], [0.15, 0.0]], atol=1e-12)
    assert result.min_distance == pytest.approx(0.03, abs=2e-4 if engine == "fast" else 1e-9)
    np.testing.assert_allclose(result.energy.sum(axis=1), result.energy[0].sum(), rtol=1e-12)


def test_restitution_and_attraction_in_the_realistic_plant(bowl):
    platform = quiet_plant(bowl.with_ball_count(2), restitution=0.5, attraction=0.002, attraction_range=0.005)
    start = [[-0.016, 0.0, 0.005, 0.0, 0.0], [0.016, 0.0, -0.005, 0.0, 0.0]]
    result = simulate(platform, start, 1.0, engine="fast", plant="realistic", dt=1e-3)
    assert result.contacts >= 1
    # the impact lost (1 - e^2) of the closing energy; the attraction well (~ A * range) then holds them together
    separation = np.hypot(*(result.states[-1, 0, :2] - result.states[-1, 1, :2]))
    assert separation < 0.03 + 0.001
    free = simulate(quiet_plant(bowl.with_ball_count(2), restitution=0.5), start, 1.0, engine="fast", plant="realistic")
    assert free.contacts == 1
    gap = np.hypot(*(free.states[-1, 0, :2] - free.states[-1, 1, :2]))
    assert gap == pytest.approx(0.03 + 2 * 0.8 * 0.0025, abs=1e-4)
    # after the impact the separating speed is e times the closing speed
    assert np.hypot(*free.states[-1, 0, 2:4]) == pytest.approx(0.5 * 0.005, rel=1e-6)


def test_slip_ratio_on_the_flat_is_two_sevenths_of_force_over_friction_times_load(bowl):
    """N_t = -(2/7) F_t on the flat: demand / mu_s = (2/7)|F| / (mu_s m g) for the planar (ideal) coil law."""
    w = np.zeros(16)
    w[5] = 0.95
    start = np.array([[-0.0125 + 0.0065, -0.0125, 0.0, 0.0, 0.0]])  # 6.5 mm from coil 5's axis: peak force
    slippery = config.replace(bowl, plant={"static_friction": 0.15, "kinetic_friction": 0.12})
    result = simulate(slippery, start, 1e-3, engine="fast", plant="ideal", dt=1e-3, weights=w)
    force = np.linalg.norm(CoilModel.from_platform(bowl).force(start[:, :2], w))
    expected = 2 / 7 * force / (0.15 * bowl.ball.mass * G)
    assert result.slip_ratio[0, 0] == pytest.approx(expected, rel=1e-12)
    assert result.normal_load[0, 0] == pytest.approx(bowl.ball.mass * G, rel=1e-12)
    assert expected > 1 and any(e.kind == "slip" for e in result.events)  # 0.7 N exceeds (7/2) mu_s m g at mu_s 0.15
    grippy = simulate(bowl, start, 1e-3, engine="fast", plant="ideal", dt=1e-3, weights=w)
    assert grippy.slip_ratio[0, 0] < 1 and not any(e.kind == "slip" for e in grippy.events)
    # the realistic plant's downward pull raises the normal load and lowers the demand
    real = simulate(quiet_plant(slippery), start, 1e-3, engine="fast", plant="realistic", dt=1e-3, weights=w)
    assert real.normal_load[0, 0] > bowl.ball.mass * G + 0.1


def test_realistic_effects_dissipate_and_turn_the_trajectory(bowl):
    start = [[0.0375, 0.0, 0.2, 0.0, 0.0]]
    ideal = simulate(bowl, start, 3.0, engine="fast", plant="ideal")
    real = simulate(bowl, start, 3.0, engine="fast", plant="realistic")
    assert real.energy[-1, 0] < real.energy[0, 0] - 1e-4
    assert np.max(np.abs(ideal.states[:, 0, 1])) < 1e-12  # radial in the ideal bowl
    assert np.max(np.abs(real.states[:, 0, 1])) > 1e-4  # tilt and bumps turn it
    # seeded: the same again
    again = simulate(bowl, start, 3.0, engine="fast", plant="realistic")
    np.testing.assert_array_equal(real.states, again.states)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"initial_states": [[0, 0, 0, 0]]}, "shape"),
        ({"initial_states": [[0.2, 0, 0, 0, 0]]}, "beyond"),
        ({"initial_states": [[np.nan, 0, 0, 0, 0]]}, "finite"),
        ({"model": "lagrange"}, "model"),
        ({"engine": "slow"}, "engine"),
        ({"plant": "wet"}, "plant"),
        ({"duration": -1.0}, "duration"),
        ({"weights": np.ones(3)}, "weights"),
    ],
)
def test_bad_input_raises_one_line_errors(bowl, kwargs, message):
    args = {"initial_states": [[0, 0, 0, 0, 0]], "duration": 0.1}
    args.update(kwargs)
    with pytest.raises(MagmanError, match=message):
        simulate(bowl, args.pop("initial_states"), args.pop("duration"), **args)


def test_independent_batch_equals_single_runs(bowl):
    rng = np.random.default_rng(5)
    starts = np.column_stack([rng.uniform(-0.04, 0.04, (4, 2)), rng.normal(0, 0.15, (4, 2)), rng.normal(0, 3, 4)])
    batch = simulate(bowl, starts, 1.0, engine="fast", independent=True, save_every=10)
    for b in range(4):
        single = simulate(bowl, starts[b : b + 1], 1.0, engine="fast", save_every=10)
        np.testing.assert_array_equal(batch.states[:, b], single.states[:, 0])
