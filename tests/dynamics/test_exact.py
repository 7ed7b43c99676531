"""Physics oracles of the exact rolling model (physics.md §6): conserved quantities and closed forms."""

import numpy as np
import pytest

from magman import config
from magman.actuation.coils import CoilModel
from magman.dynamics import exact as ex
from magman.dynamics import simulate
from magman.dynamics.accurate import branches_of, episode_derivative_flat, episode_fields
from magman.dynamics.system import PackedSystem

from .conftest import quiet_plant

G = 9.81


def kernel_derivative(system, states, weights, env):
    states = np.asarray(states, dtype=float)
    count = len(states)
    branches = branches_of(states, system.ball, system.profiles)
    model = episode_fields(system.ball, system.profiles, system.effects.bumps, env, system.coils, weights)
    y = episode_derivative_flat(states.reshape(-1).copy(), model, branches, np.ones(count, dtype=bool))
    return y.reshape(count, 5)


def random_states(rng, count, reach=0.085):
    r = rng.uniform(0.0, reach, count)
    a = rng.uniform(0, 2 * np.pi, count)
    return np.column_stack([r * np.cos(a), r * np.sin(a), rng.normal(0, 0.3, (count, 2)), rng.normal(0, 10, count)])


@pytest.mark.parametrize("plant", ["ideal", "realistic"])
@pytest.mark.parametrize("preset", ["filip2015", "filip2015-small-ball"])
def test_kernel_matches_the_numpy_second_formulation(preset, plant):
    """3-D vector form (numba, packed profile) == 2x2 chart system (numpy, geometry profiles, CoilModel)."""
    platform = config.load(preset)
    system = PackedSystem.build(platform, 6, plant=plant)
    rng = np.random.default_rng(3)
    states = random_states(rng, 6, reach=system.ball_profiles[0].rho_max * 0.99)
    weights = rng.uniform(0, 0.9, 16)
    env = system.env(2.0, weights)
    env[ex.ENV_ATTRACTION] = 0.0  # pair forces are not part of the single-ball reference
    got = kernel_derivative(system, states, weights, env)
    want = ex.reference_derivative(states, system.arrays(), system.ball_profiles, system.coil_model, weights, env,
                                   system.effects.bumps)
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9 * np.abs(want).max())


@pytest.mark.parametrize("model", ["exact", "simplified"])
def test_lean_polar_derivative_matches_the_cartesian_kernel(bowl, model):
    """disc_arc_derivative (polar frame, the lean batch step) == the general Cartesian kernel on both branches.

    Tilted gravity, both branches on both sides of the join (the smooth extensions), and the axis.
    """
    system = PackedSystem.build(bowl, 1, plant="ideal")
    env = system.env(0.0, np.zeros(16))
    env[ex.ENV_GX], env[ex.ENV_GY], env[ex.ENV_GZ] = 0.3, -0.2, -9.8
    env[ex.ENV_MODEL] = 1.0 if model == "simplified" else 0.0
    par, kind = system.profiles.par, system.profiles.kind
    assert kind[0] == ex.KIND_ARC
    join, arc = par[0, ex.PROF_R], par[0, ex.PROF_ARC]
    m, rb, k = system.ball[0, ex.BALL_MASS], system.ball[0, ex.BALL_RADIUS], system.ball[0, ex.BALL_K]
    environment = ex.environment_scalars(env)
    g = env[:3] / (1 + k)
    rng = np.random.default_rng(11)
    states = random_states(rng, 300, reach=par[0, ex.PROF_RHO_MAX])
    states[0, :2] = 0.0  # the axis
    states[1:40, :2] *= (join + rng.uniform(-2e-3, 2e-3, (39, 1))) / np.hypot(*states[1:40, :2].T)[:, None]
    worst = 0.0
    for branch in (0, 1):
        for x, y, vx, vy, s in states:
            if branch == 1 and np.hypot(x, y) < 0.5 * join:
                continue  # the rim formula's extension is only ever used near the join (a cone point at the axis)
            want = np.array(ex.point_derivative(x, y, vx, vy, s, kind, par, system.profiles.table, 0,
                                                system.effects.bumps,
                                                system.coils, np.zeros((1, 16)), 0, m, rb, k, 1.0, environment,
                                                0.0, 0.0, 0.0, branch, True)[:3])
            got = np.array(ex.disc_arc_derivative(x, y, vx, vy, s, branch == 1, join, arc, 1 / arc, *g,
                                                  k * rb / (1 + k),
                                                  1 / rb, 0.0 if model == "simplified" else 1.0))
            worst = max(worst, np.abs(got - want).max() / (np.abs(want).max() + 1e-3))
    assert worst < 1e-12


def test_tabulated_parabolic_rim_matches_its_profile(bowl):
    """The dense Hermite table of the offset parabola reproduces the OffsetProfile's z, z', z''."""
    platform = config.replace(bowl, surface={"kind": "parabolic", "parabola_coefficient": 6.0})
    system = PackedSystem.build(platform, 1, plant="ideal")
    profile = system.ball_profiles[0]
    assert system.profiles.kind[0] == ex.KIND_TABLE
    rng = np.random.default_rng(0)
    rho = rng.uniform(profile.join_radius + 1e-6, profile.rho_max, 200)
    got = np.array([ex.surface_kernel(system.profiles.kind, system.profiles.par, system.profiles.table, 0,
                                      system.effects.bumps, r, 0.0, 1)[:4] for r in rho])
    np.testing.assert_allclose(got[:, 0], profile.height(rho), atol=1e-12)
    np.testing.assert_allclose(got[:, 1], profile.slope(rho), atol=1e-9)
    np.testing.assert_allclose(got[:, 3], profile.second(rho), rtol=1e-5)


def test_flat_acceleration_is_five_sevenths_of_force_over_mass(bowl):
    """On the flat, xdd = (5/7) F / m with F from the coil model (planar law, ideal plant)."""
    system = PackedSystem.build(bowl, 3, plant="ideal")
    rng = np.random.default_rng(1)
    xy = rng.uniform(-0.035, 0.035, (3, 2))
    states = np.column_stack([xy, rng.normal(0, 0.2, (3, 2)), rng.normal(0, 5, 3)])
    weights = rng.uniform(0, 0.95, 16)
    got = kernel_derivative(system, states, weights, system.env(0.0, weights))
    force = CoilModel.from_platform(bowl, 3).force(xy, weights)
    np.testing.assert_allclose(got[:, 2:4], 5 / 7 * force / bowl.ball.mass, rtol=1e-12)
    np.testing.assert_array_equal(got[:, 4], 0.0)


@pytest.mark.parametrize("engine", ["accurate", "fast"])
def test_constant_force_on_the_flat_gives_uniform_acceleration(flat, engine):
    """A tilted flat board is a constant tangential force m g sin(t): x = x0 + v0 t + (5/7) g sin(t) t^2 / 2."""
    tilt, azimuth = 1.5, 40.0
    platform = quiet_plant(flat, tilt_deg=tilt, tilt_azimuth_deg=azimuth)
    start = np.array([[-0.02, -0.01, 0.01, -0.02, 3.0]])
    result = simulate(platform, start, 0.4, plant="realistic", engine=engine, dt=1e-3)
    t = result.t
    a = 5 / 7 * G * np.sin(np.radians(tilt)) * np.array([np.cos(np.radians(azimuth)), np.sin(np.radians(azimuth))])
    expected = start[0, :2] + np.outer(t, start[0, 2:4]) + 0.5 * np.outer(t**2, a)
    np.testing.assert_allclose(result.states[:, 0, :2], expected, atol=1e-11)
    np.testing.assert_allclose(result.states[:, 0, 4], 3.0, atol=1e-12)


@pytest.mark.parametrize("engine", ["accurate", "fast"])
def test_energy_is_conserved_with_spin_on_oblique_rim_passes(bowl, engine):
    start = [[0.0375, 0.0, 0.2, 0.05, 8.0]]
    result = simulate(bowl, start, 6.0, engine=engine, dt=1e-3)
    energy = result.energy[:, 0]
    assert np.ptp(energy) / energy[0] < 1e-8
    assert np.max(np.hypot(result.states[:, 0, 0], result.states[:, 0, 1])) > 0.07  # it did climb the rim
    assert np.ptp(result.states[:, 0, 4]) > 0.1  # and the spin changed there


def test_flat_region_keeps_angular_momentum_and_spin(flat):
    start = [[0.01, -0.02, 0.05, 0.03, -4.0]]
    result = simulate(flat, start, 1.0, engine="fast", dt=1e-3)
    x, y, vx, vy, s = result.states[:, 0].T
    L = x * vy - y * vx
    np.testing.assert_allclose(L, L[0], atol=1e-15)
    np.testing.assert_allclose(s, -4.0, atol=0)


def _rim_passes(result, join):
    """States where the ball enters and leaves the rim (first sample on each side)."""
    rho = np.hypot(result.states[:, 0, 0], result.states[:, 0, 1])
    outside = rho > join
    change = np.nonzero(np.diff(outside.astype(int)))[0]
    entries = [(k, k + 1) for k in change if not outside[k]]
    exits = [(k, k + 1) for k in change if outside[k]]
    return entries, exits


def test_unforced_rim_pass_returns_same_speed_momentum_and_spin(bowl):
    """(L, s) is a fixed function of the meridian position on the rim: each pass returns them unchanged."""
    dt = 1e-4
    result = simulate(bowl, [[0.0375, -0.01, 0.18, 0.09, 5.0]], 3.0, engine="accurate", dt=dt)
    x, y, vx, vy, s = result.states[:, 0].T
    L = x * vy - y * vx
    speed = np.hypot(vx, vy)
    join = bowl.surface.flat_radius
    entries, exits = _rim_passes(result, join)
    assert len(entries) >= 2 and len(exits) >= 2
    # on the flat the three quantities are constant, so compare the flat stretches before and after each pass
    for (before, _), (_, after) in zip(entries, exits):
        assert after > before
        assert abs(speed[after] - speed[before]) < 1e-8
        assert abs(L[after] - L[before]) < 1e-10
        assert abs(s[after] - s[before]) < 1e-7
        # while on the rim they did change
        assert np.ptp(s[before:after]) > 1e-2


@pytest.mark.parametrize("rho", [0.065, 0.08, 0.09])
def test_steady_rim_orbit(bowl, rho):
    """A circular orbit at slope theta with s = 0 needs v_phi^2 = (5/7) g rho tan(theta)."""
    system = PackedSystem.build(bowl, 1, plant="ideal")
    theta = float(system.ball_profiles[0].slope_angle(rho))
    v = np.sqrt(5 / 7 * G * rho * np.tan(theta))
    result = simulate(bowl, [[rho, 0.0, 0.0, v, 0.0]], 2.0, engine="accurate", dt=1e-3)
    radius = np.hypot(result.states[:, 0, 0], result.states[:, 0, 1])
    np.testing.assert_allclose(radius, rho, atol=1e-9)
    np.testing.assert_allclose(np.hypot(result.states[:, 0, 2], result.states[:, 0, 3]), v, rtol=1e-8)
    np.testing.assert_allclose(result.states[:, 0, 4], 0.0, atol=1e-9)
    # a wrong speed does not stay on the circle (the oracle can fail)
    off = simulate(bowl, [[rho, 0.0, 0.0, 1.05 * v, 0.0]], 2.0, engine="accurate", dt=1e-3)
    assert np.ptp(np.hypot(off.states[:, 0, 0], off.states[:, 0, 1])) > 1e-4


@pytest.mark.parametrize("engine", ["accurate", "fast"])
def test_radial_motion_keeps_zero_spin_in_its_vertical_plane(bowl, engine):
    angle = np.radians(30)
    start = [[0.0875 * np.cos(angle), 0.0875 * np.sin(angle), 0.0, 0.0, 0.0]]
    result = simulate(bowl, start, 3.0, engine=engine, dt=1e-3)
    x, y, _, _, s = result.states[:, 0].T
    np.testing.assert_allclose(-np.sin(angle) * x + np.cos(angle) * y, 0.0, atol=1e-13)
    np.testing.assert_allclose(s, 0.0, atol=1e-13)
    along = np.cos(angle) * x + np.sin(angle) * y
    assert along.min() < -0.08  # it crossed to the other side of the rim


def test_exact_and_simplified_agree_when_spin_stays_zero_and_differ_on_oblique_passes(bowl):
    radial = [[0.0875, 0.0, 0.0, 0.0, 0.0]]
    a = simulate(bowl, radial, 2.0, model="exact", engine="fast", dt=1e-3)
    b = simulate(bowl, radial, 2.0, model="simplified", engine="fast", dt=1e-3)
    np.testing.assert_allclose(a.states[:, 0, :4], b.states[:, 0, :4], atol=1e-14)
    oblique = [[0.0375, 0.0, 0.2, 0.1, 0.0]]  # thesis eq. 3.54
    a = simulate(bowl, oblique, 4.0, model="exact", engine="fast", dt=1e-3)
    b = simulate(bowl, oblique, 4.0, model="simplified", engine="fast", dt=1e-3)
    gap = np.max(np.hypot(*(a.states[:, 0, :2] - b.states[:, 0, :2]).T))
    assert 2e-4 < gap < 1e-2  # a fraction of a millimetre to millimetres after a few rim passes
    assert np.max(np.abs(a.states[:, 0, 4])) > 0.05  # the exact model acquired spin on the rim
