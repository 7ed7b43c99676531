import tomllib

import numpy as np
import pytest
from pydantic import ValidationError

from magman import config
from magman.cli.main import main
from magman.errors import ConfigError


@pytest.mark.parametrize("name", ["filip2015", "filip2015-small-ball", "flat"])
def test_presets_load_and_round_trip_through_toml(name):
    platform = config.load(name)
    again = config.from_dict(tomllib.loads(config.to_toml(platform)))
    assert again == platform


def test_thesis_platform_values():
    p = config.load("filip2015")
    assert p.coil_positions.shape == (16, 2)
    # The corner coils sit at rho = 53 mm, which is why the flat region has R = 53 mm.
    assert np.max(np.hypot(*p.coil_positions.T)) == pytest.approx(0.053, abs=5e-4)
    assert p.ball.mass == 0.110 and p.surface.rim_radius_design == 0.1045
    assert p.frames_per_control == 6
    small = config.load("filip2015-small-ball")
    assert (small.ball.mass, small.ball.radius, small.ball.force_scale) == (0.039, 0.010, 0.75)


def test_platform_is_immutable():
    p = config.load("filip2015")
    with pytest.raises(ValidationError):
        p.coils.pitch = 1.0  # type: ignore[misc]
    with pytest.raises(ValueError):
        p.coil_positions[0, 0] = 1.0


@pytest.mark.parametrize(
    "data, field",
    [
        ({"coils": {"pitch": -0.025}}, "coils.pitch"),
        ({"coils": {"height": 0.0}}, "coils.height"),
        ({"surface": {"alpha_max_deg": 90.0}}, "surface.alpha_max_deg"),
        ({"surface": {"rim_radius": 0.03}}, "surface.rim_radius"),
        ({"balls": [{"radius": 0.2}]}, "balls[0].radius"),
        ({"surface": {"colour": "white"}}, "surface.colour"),
        ({"coils": {"rows": "4"}}, "coils.rows"),
        ({"balls": [{"mass": "heavy"}]}, "balls[0].mass"),
        ({"rates": {"control": 100.0}}, "rates.control"),
        ({"camera": {"R": [[1, 0, 0], [0, 1, 0], [0, 0, -1]]}}, "camera.R"),
    ],
)
def test_bad_values_name_the_field(data, field):
    with pytest.raises(ConfigError) as info:
        config.from_dict(data)
    message = str(info.value)
    assert field in message and "\n" not in message


def test_design_from_alpha_max():
    given = config.from_dict({"surface": {"rim_radius": 0.1045, "alpha_max_deg": 28.5}})
    assert given.surface.rim_radius_design == 0.1045  # a given rim radius wins over the design angle
    designed = config.from_dict({"surface": {"alpha_max_deg": 28.5}})
    assert designed.surface.rim_radius_design == pytest.approx(0.1048, abs=2e-4)
    # A designed rim survives the round trip through TOML (no radius is written for it).
    again = config.from_dict(tomllib.loads(config.to_toml(designed)))
    assert again.surface.rim_radius_design == designed.surface.rim_radius_design


def test_replace_revalidates():
    p = config.load("filip2015")
    q = config.replace(p, camera={"rate": 35.0}, rates={"control": 210.0, "plant": 1050.0})
    assert q.frames_per_control == 6
    with pytest.raises(ConfigError):
        config.replace(p, camera={"rate": 40.0})


def test_cli_config_check_exit_status(tmp_path, capsys):
    good = tmp_path / "good.toml"
    good.write_text(config.to_toml(config.load("filip2015")))
    assert main(["config", "check", str(good)]) == 0
    bad = tmp_path / "bad.toml"
    bad.write_text("[coils]\npitch = -1.0\n")
    assert main(["config", "check", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "coils.pitch" in err and "Traceback" not in err
    assert main(["config", "show", "nonexistent-preset"]) == 2
