import pytest

from magman import config


@pytest.fixture(scope="session")
def bowl():
    return config.load("filip2015")


@pytest.fixture(scope="session")
def flat():
    return config.load("flat")


def quiet_plant(platform, **plant):
    """A 'realistic' platform with every effect off except the given ones (to isolate one effect)."""
    base = {"viscous_drag": 0.0, "rolling_resistance": 0.0, "pull_friction": 0.0, "eddy_damping": 0.0, "tilt_deg": 0.0,
            "unevenness": 0.0, "attraction": 0.0, "restitution": 1.0}
    base.update(plant)
    return config.replace(platform, plant=base)
