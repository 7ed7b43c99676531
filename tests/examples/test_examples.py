"""The scripts in examples/ run as a lab member would run them, and do what they say."""

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


def _load(name: str):
    spec = importlib.util.spec_from_file_location(f"example_{name}", EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_a_plant_block_of_ones_own_closes_the_loop():
    error = _load("point_mass_plant").main(duration=4.0)
    assert error < 2e-3


def test_a_controller_of_ones_own_drives_the_ball_to_its_target():
    error = _load("own_controller").main(duration=5.0)
    assert error < 3e-3


def test_a_camera_block_reading_image_files_feeds_the_estimator():
    speed = _load("camera_from_files").main(frames=30)
    assert speed == pytest.approx(0.1, rel=0.1)


def test_every_example_has_a_command_line():
    for script in sorted(EXAMPLES.glob("*.py")):
        done = subprocess.run([sys.executable, str(script), "--help"], capture_output=True, text=True, timeout=120)
        assert done.returncode == 0, (script.name, done.stderr[-400:])
        assert "usage" in done.stdout.lower()
