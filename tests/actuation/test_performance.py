"""Platform performance (thesis §2.3, eqs. 2.4-2.5): a ball from rest over the optimally excited array."""

import math

import numpy as np
import pytest

from magman import config
from magman.actuation.performance import PATHS, array_pass, best_pass, single_coil_profile

PLATFORM = config.load("filip2015")


@pytest.fixture(scope="module")
def passes():
    best, every = best_pass(PLATFORM)
    return best, {p.path: p for p in every}


def test_exit_speed_over_one_row_is_in_the_expected_range(passes):
    best, _ = passes
    # physics.md §3: 0.65-0.75 m/s over one pass of an optimally excited row (thesis eq. 2.4: 0.75).
    assert best.path == "row"
    assert 0.65 <= best.exit_speed <= 0.75
    # eq. 2.5: h = 7 v^2 / (10 g) for the homogeneous ball (thesis: 40 mm for 0.75 m/s).
    assert best.climb_height == pytest.approx(7 * best.exit_speed**2 / (10 * 9.80665), rel=1e-3)
    assert 0.030 <= best.climb_height <= 0.040


def test_integrated_speed_equals_the_energy_balance_on_every_path(passes):
    # Two formulations: solve_ivp of p'' = F / ((1 + k) m) with switching, and the potential
    # differences U_k(start) - U_k(switch-off) of the coils that were on.
    _, by_path = passes
    assert set(by_path) == set(PATHS)
    for result in by_path.values():
        assert result.exit_speed == pytest.approx(result.energy_speed, rel=1e-6)
        assert result.lateral_deviation < 1e-9  # no sideways pull on these paths
        assert result.speed_bound >= result.exit_speed


def test_speed_bound_of_a_row_matches_the_closed_form(passes):
    # From far behind, each of the row's four coils gives its whole potential depth |c| w_max / (4 d^4).
    _, by_path = passes
    coils, ball = PLATFORM.coils, PLATFORM.ball
    w_max = coils.field_coefficients[0] * coils.i_max**2 - coils.field_coefficients[1] * coils.i_max**3
    depth = abs(coils.force_constant) * ball.force_scale * w_max / (4 * coils.height**4)
    expected = math.sqrt(2 * 4 * depth / ((1 + ball.inertia_factor) * ball.mass))
    assert by_path["row"].speed_bound == pytest.approx(expected, rel=1e-9)


def test_only_coils_ahead_of_the_ball_are_on(passes):
    _, by_path = passes
    positions = np.asarray(PLATFORM.coil_positions)
    for result in by_path.values():
        ahead = (positions[None, :, :] - result.positions[:, None, :]) @ result.direction  # (N, K)
        assert np.all(ahead[result.coil_on] > -1e-6)
        assert result.coil_on[0].any()
        # At the exit every coil has been passed, except one standing right on the flat's edge (the
        # diagonal's corner coil, at rho = R = 53 mm), which the ball reaches as it leaves the flat.
        still_on = positions[result.coil_on[-1]]
        assert np.all(np.hypot(still_on[:, 0], still_on[:, 1]) >= PLATFORM.surface.flat_radius - 1e-4)
        speeds = result.speeds
        assert np.all(np.diff(speeds) >= -1e-9)  # never decelerated
        assert speeds[0] == 0.0


def test_speed_scales_with_force_over_mass():
    # The work of the coils does not depend on the mass: v ~ sqrt(force_scale / m).
    base = array_pass(PLATFORM, "row")
    ball = PLATFORM.ball.model_dump()
    heavy = config.replace(PLATFORM, balls=[{**ball, "mass": 2 * ball["mass"]}])
    weak = config.replace(PLATFORM, balls=[{**ball, "force_scale": 0.75}])
    assert array_pass(heavy, "row").exit_speed == pytest.approx(base.exit_speed / math.sqrt(2), rel=1e-6)
    assert array_pass(weak, "row").exit_speed == pytest.approx(base.exit_speed * math.sqrt(0.75), rel=1e-6)


def test_single_coil_profile_peaks_at_the_thesis_value():
    r = np.linspace(0.0, 0.03, 30001)
    force = single_coil_profile(PLATFORM, r)
    assert force.max() == pytest.approx(0.71, abs=0.005)
    assert r[force.argmax()] == pytest.approx(PLATFORM.coils.height / math.sqrt(5), abs=2e-6)
    assert force[0] == 0.0


def test_unknown_path_is_refused():
    with pytest.raises(ValueError):
        array_pass(PLATFORM, "spiral")
