"""The thesis's controller settings without Python: the [controller] section and ``--controller thesis``."""

from __future__ import annotations

import json

import pytest

from magman import config
from magman.cli.main import main
from magman.control import PIDGains
from magman.errors import ConfigError
from magman.io import open_run
from magman.io.runlog import resolve_run
from magman.loop.scenarios import build_task


def test_controller_section_selects_the_thesis_gains_and_push():
    platform = config.load("filip2015")
    assert platform.controller.gains == "tuned" and platform.controller.oscillation == "energy"
    tuned = build_task("oscillate-natural", platform).controller
    assert tuned.mode == "energy" and tuned.cross_gains != PIDGains.thesis(platform)
    thesis = config.replace(platform, controller={"gains": "thesis", "oscillation": "thesis"})
    natural = build_task("oscillate-natural", thesis).controller
    assert natural.mode == "thesis"
    assert natural.cross_gains == PIDGains.thesis(thesis)
    # Tab. 5.1 in SI: K_P = 0.065 N / 25 mm
    assert natural.cross_gains.kp == pytest.approx(0.065 / 0.025)
    reference = build_task("oscillate-reference", thesis).controller
    assert reference.gains == PIDGains.thesis(thesis)


def test_bad_controller_values_are_refused(tmp_path, capsys):
    with pytest.raises(ConfigError, match="controller.gains"):
        config.replace(config.load("filip2015"), controller={"gains": "fast"})
    assert main(["simulate", "oscillate-natural", "--controller", "fast", "--duration", "1"]) == 2
    assert "--controller = 'fast'" in capsys.readouterr().err


def test_simulate_with_the_thesis_controller_writes_it_into_the_run(tmp_path, capsys):
    out = tmp_path / "runs"
    code = main(["simulate", "oscillate-natural", "--controller", "thesis", "--duration", "2", "--out", str(out),
                 "--json"])
    captured = capsys.readouterr()
    metrics = json.loads(captured.out)
    # The thesis's constant push never holds a reference speed: steady_time stays NaN, and simulate says so.
    assert code == 1 and "steady_time NaN" in captured.err
    assert not metrics["escaped"]
    run = open_run(resolve_run("latest", out))
    assert run.platform.controller.gains == "thesis" and run.platform.controller.oscillation == "thesis"
