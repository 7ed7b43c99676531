"""Implausible platforms (unit slips, geometry that cannot work) are refused with the likely cause."""

import numpy as np
import pytest

from magman import config
from magman.errors import ConfigError

BOWL = config.load("filip2015")
SMALL = config.load("filip2015-small-ball")
FLAT = config.load("flat")


def refusal(platform, **sections) -> str:
    with pytest.raises(ConfigError) as info:
        config.replace(platform, **sections)
    message = str(info.value)
    assert "\n" not in message
    return message


@pytest.mark.parametrize(
    "sections, expected",
    [
        ({"coils": {"pitch": 25}}, "coils.pitch = 25: metres expected; 0.025? (allowed [0.002, 0.5] m)"),
        ({"coils": {"height": 14.5}}, "coils.height = 14.5: metres expected; 0.0145?"),
        ({"balls": [{"mass": 110}]}, "balls[0].mass = 110: kilograms expected; 0.11? (allowed (0, 10] kg)"),
        ({"balls": [{"radius": 15}]}, "balls[0].radius = 15: metres expected; 0.015?"),
        ({"coils": {"i_max": 420}}, "coils.i_max = 420: amperes expected; 0.42? (allowed (0, 100] A)"),
        ({"coils": {"i_max": 42.0}}, "coils.i_max = 42.0: must be < 2a/(3b) = 0.5441 A, where f(i)^2 = a i^2 - b i^3 "
         "stops increasing; amperes expected, 0.042?"),
        ({"coils": {"force_constant": -1.85e6}}, "N m^5 expected, -1.85e-09?"),
        ({"coils": {"max_rate": 0.3}}, "coils.max_rate = 0.3: Hz expected; 300?"),
        ({"surface": {"flat_radius": 53}}, "surface.flat_radius = 53: metres expected; 0.053?"),
        ({"surface": {"rim_radius": 104.5}}, "surface.rim_radius = 104.5: metres expected; 0.1045?"),
        ({"surface": {"rim_radius": None, "alpha_max_deg": 0.4974}}, "surface.alpha_max_deg = 0.4974: degrees "
         "expected; 28.5?"),
        ({"surface": {"kind": "parabolic", "parabola_coefficient": 0.005}}, "surface.parabola_coefficient = 0.005: "
         "the rim would rise to a slope of only 0.0286 deg at build_radius (at least 1 deg holds a ball); 1/m "
         "expected, 5?"),
        ({"camera": {"t": [0.0, 0.0, 385.0]}}, "camera.t[2] = 385.0: metres expected; 0.385?"),
        ({"camera": {"latency": 26.1}}, "camera.latency = 26.1: seconds expected; 0.0261?"),
        ({"camera": {"exposure": 7.5}}, "camera.exposure = 7.5: seconds expected; 0.0075?"),
        ({"rates": {"control": 0.27}}, "rates.control = 0.27: Hz expected; 270?"),
        ({"plant": {"viscous_drag": 100}}, "plant.viscous_drag = 100: kg/s expected; 0.1?"),
        ({"plant": {"unevenness": 0.2}}, "plant.unevenness = 0.2: metres expected; 0.0002?"),
        ({"plant": {"attraction": 2}}, "plant.attraction = 2: newtons expected; 0.002?"),
        ({"plant": {"attraction_range": 5}}, "plant.attraction_range = 5: metres expected; 0.005?"),
    ],
)
def test_unit_slips_name_the_likely_intended_value(sections, expected):
    assert expected in refusal(BOWL, **sections)


def test_a_mass_or_radius_slip_inside_both_ranges_shows_in_the_density():
    message = refusal(BOWL, balls=[{"mass": 0.00011}])
    assert message.startswith("filip2015: balls[0].mass = 0.00011: with radius 0.015 m the ball would have a density")
    assert "mass 0.11 kg?" in message
    message = refusal(BOWL, balls=[{"radius": 0.0015}])
    assert "radius 0.015 m?" in message


def test_a_force_constant_in_the_wrong_units_shows_in_the_pull():
    message = refusal(BOWL, coils={"force_constant": -1.85e6})
    assert message.startswith("filip2015: coils.force_constant = -1850000.0: one fully excited coil would pull")
    assert "times its weight" in message
    # A weak force constant: a thousandth of the ball's weight moves nothing.
    assert "coils.force_constant = -1.85e-15" in refusal(BOWL, coils={"force_constant": -1.85e-15})


@pytest.mark.parametrize(
    "coils, expected",
    [
        ({"pitch": 0.08}, "coils.pitch = 0.08: the outer coils of the 4 x 4 array would sit at rho = 0.1697 m, beyond "
         "the edge of the surface (surface.build_radius = 0.103 m)"),
        ({"rows": 2, "columns": 2, "pitch": 0.1}, "coils.pitch = 0.1: no coil lies under the flat region"),
        ({"rows": 1, "columns": 1, "pitch": 0.3}, "coils.pitch = 0.3: a coil of this diameter is wider than the whole "
         "surface (2 * surface.build_radius = 0.206 m)"),
        ({"rows": 16, "columns": 16}, "coils.pitch = 0.025: the outer coils of the 16 x 16 array"),
    ],
)
def test_coils_must_lie_under_the_surface(coils, expected):
    assert expected in refusal(BOWL, coils=coils)


def test_coils_under_the_rim_are_allowed():
    # The thesis's corner coils sit 0.03 mm outside the flat region, larger arrays well under the rim.
    assert np.max(np.hypot(*BOWL.coil_positions.T)) > BOWL.surface.flat_radius
    for side in (8, 9):
        config.replace(BOWL, coils={"rows": side, "columns": side, "pitch": 0.012})


def test_balls_must_fit_the_surface():
    message = refusal(FLAT, coils={"rows": 1, "columns": 1}, surface={"flat_radius": 0.02, "build_radius": 0.03},
                      balls=[{"radius": 0.04}])
    assert "balls[0].radius = 0.04: must be smaller than surface.build_radius = 0.03 m" in message
    message = refusal(BOWL, surface={"rim_radius": 0.06}, balls=[{"radius": 0.07, "mass": 11.0 / 10}])
    assert "balls[0].radius = 0.07" in message and "cusp" in message
    message = refusal(BOWL, surface={"kind": "parabolic", "parabola_coefficient": 40.0})
    assert "balls[0].radius = 0.015: must be smaller than the rim's smallest curvature radius" in message


def test_a_bowl_rim_must_reach_build_radius_before_it_turns_vertical():
    # r_s = build_radius - flat_radius would make the arc vertical exactly at the edge.
    reach = BOWL.surface.build_radius - BOWL.surface.flat_radius
    assert "surface.rim_radius" in refusal(BOWL, surface={"rim_radius": reach})


def test_damping_that_stops_a_ball_within_one_plant_step_is_refused():
    # 10 kg/s of eddy damping per unit excitation, 16 coils on: a 39 g ball would stop in 0.3 ms.
    message = refusal(SMALL, plant={"eddy_damping": 10.0})
    assert message.startswith("filip2015-small-ball: plant.eddy_damping = 10.0: would slow balls[0]")
    config.replace(SMALL, plant={"viscous_drag": 10.0})  # 0.2 s: heavy, but resolved


def test_surface_bumps_must_be_gentle_and_wider_than_the_ball():
    assert "would slope up to" in refusal(BOWL, plant={"unevenness_wavelength": 0.001})
    # Slope 0.05, but curving with a 4 mm radius under a 15 mm ball.
    message = refusal(BOWL, plant={"unevenness": 1e-5, "unevenness_wavelength": 2 * np.pi / (0.7 * 5000)})
    assert "tighter than the ball" in message
    config.replace(BOWL, plant={"unevenness": 0.0, "unevenness_wavelength": 0.001})  # no bumps, no constraint


def test_the_camera_must_look_at_the_bowl():
    assert "camera.t = (0.0, 0.0, -0.385)" in refusal(BOWL, camera={"t": [0.0, 0.0, -0.385]})


def test_the_plant_step_must_resolve_the_motion():
    assert "rates.plant = 90.0: must be in [100, 1e+06] Hz" in refusal(
        BOWL, camera={"rate": 45.0}, rates={"control": 90.0, "plant": 90.0})
    assert "rates.plant = 1.08: Hz expected; 1080?" in refusal(BOWL, rates={"plant": 1.08})


def test_deliberate_model_mismatches_stay_plausible():
    # `--plant mass_scale=10` and `force_scale=10` (the loop's mismatch options) give valid platforms.
    ball = BOWL.ball.model_dump()
    config.replace(BOWL, balls=[{**ball, "mass": 10 * ball["mass"]}])
    config.replace(BOWL, balls=[{**ball, "mass": 0.1 * ball["mass"], "force_scale": 10.0}])


@pytest.mark.parametrize(
    "sections",
    [
        {"coils": {"i_max": 0.6}},  # a plausible current, just beyond the field law's peak
        {"coils": {"pitch": 0.08}},  # a possible coil, not under this bowl; 0.08 mm is no coil either
        {"surface": {"kind": "parabolic", "parabola_coefficient": 0.1}},  # x1000 would be a cusp
        {"camera": {"rate": 45.0}, "rates": {"control": 90.0, "plant": 90.0}},  # 90 kHz is no plant rate
        {"plant": {"unevenness_wavelength": 0.001}},
    ],
)
def test_no_unit_slip_is_suggested_where_none_explains_the_value(sections):
    assert "?" not in refusal(BOWL, **sections)
