import numpy as np
import pytest

from magman import config
from magman.errors import ConfigError
from magman.geometry import ArcRimProfile, OffsetProfile, ParabolicRimProfile, centre_profile, support_profile


@pytest.fixture
def bowl():
    return config.load("filip2015").surface


def test_exact_offset_of_the_arc_matches_the_closed_form(bowl):
    support = support_profile(bowl)
    exact = centre_profile(bowl, 0.015)
    numeric = OffsetProfile(support, 0.015, z_shift=-0.015)
    rho = np.linspace(0.0, exact.rho_max, 301)
    assert numeric.rho_max == pytest.approx(exact.rho_max, abs=1e-12)
    np.testing.assert_allclose(numeric.height(rho), exact.height(rho), atol=1e-12)
    np.testing.assert_allclose(numeric.slope(rho), exact.slope(rho), atol=1e-10)
    rim = rho[rho > bowl.flat_radius + 1e-6]
    np.testing.assert_allclose(numeric.second(rim), exact.second(rim), rtol=1e-9)


def test_centre_is_one_ball_radius_from_the_support(bowl):
    support, centre, r_b = support_profile(bowl), centre_profile(bowl, 0.015), 0.015
    s = np.linspace(0.0, support.rho_max, 200)
    # Distance from each centre point to the support curve (densely sampled) is r_b.
    dense = np.linspace(0.0, support.rho_max, 40001)
    curve = np.stack([dense, support.height(dense) - r_b], axis=-1)
    rho = np.linspace(0.0, centre.rho_max, 50)
    points = np.stack([rho, centre.height(rho)], axis=-1)
    distance = np.min(np.linalg.norm(points[:, None, :] - curve[None], axis=-1), axis=1)
    np.testing.assert_allclose(distance, r_b, atol=2e-6)
    assert s.size == 200


def test_slope_and_curvature_are_derivatives_of_height(bowl):
    for profile in (support_profile(bowl), centre_profile(bowl, 0.015), ParabolicRimProfile(0.053, 5.0, 0.1)):
        rho = np.linspace(0.06, profile.rho_max - 1e-3, 50)
        h = 1e-6
        np.testing.assert_allclose(profile.slope(rho), (profile.height(rho + h) - profile.height(rho - h)) / (2 * h),
                                   rtol=1e-6, atol=1e-9)
        np.testing.assert_allclose(profile.second(rho), (profile.slope(rho + h) - profile.slope(rho - h)) / (2 * h),
                                   rtol=1e-5)


def test_surface_derivatives_in_xy(bowl):
    centre = centre_profile(bowl, 0.015)
    xy = np.array([[0.07, 0.02], [0.0, 0.0], [0.01, 0.0], [-0.05, 0.06]])
    h = 1e-7
    grad = centre.gradient_xy(xy)
    for axis in range(2):
        step = np.zeros(2)
        step[axis] = h
        numeric = (centre.height_xy(xy + step) - centre.height_xy(xy - step)) / (2 * h)
        np.testing.assert_allclose(grad[:, axis], numeric, atol=1e-7)
        hess_numeric = (centre.gradient_xy(xy + step) - centre.gradient_xy(xy - step)) / (2 * h)
        np.testing.assert_allclose(centre.hessian_xy(xy)[[0, 3], :, axis], hess_numeric[[0, 3]], rtol=1e-5)
    n = centre.normal_xy(xy)
    np.testing.assert_allclose(np.linalg.norm(n, axis=-1), 1.0)
    np.testing.assert_allclose(n[1], [0, 0, 1])


def test_principal_curvatures_of_the_arc(bowl):
    support = support_profile(bowl)
    rho = np.array([0.07, 0.09])
    np.testing.assert_allclose(support.meridian_curvature(rho), 1 / bowl.rim_radius_design)
    assert np.all(support.parallel_curvature(rho) > 0)
    assert np.degrees(support.max_slope_angle) == pytest.approx(28.59, abs=0.01)


def test_parabola_cusp_is_refused():
    support = ParabolicRimProfile(0.053, 40.0, 0.1)  # smallest curvature radius 12.5 mm
    with pytest.raises(ConfigError, match="cusp"):
        OffsetProfile(support, 0.015)
    OffsetProfile(support, 0.010)


def test_arc_that_cannot_reach_the_rim_is_refused():
    with pytest.raises(ConfigError):
        ArcRimProfile(0.053, 0.04, 0.103)


def test_flat_board_has_a_wall():
    flat = config.load("flat").surface
    centre = centre_profile(flat, 0.015)
    assert centre.boundary == "wall" and centre.rho_max == pytest.approx(0.088)
