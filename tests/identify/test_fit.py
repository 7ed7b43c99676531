"""Identification and verification on logs of the simulated realistic plant, written as run folders.

The logs come through the real path: ``magman simulate identify`` writes a run folder, the fit
reads it back from the files. The hidden plant differs from the run's config.toml (what the fit
starts from) in the parameters named in each test; camera noise (0.3 mm) and latency are on.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from magman import config
from magman.cli.main import main
from magman.identify import from_run, identify, verify
from magman.identify.report import merge_snippet, toml_snippet, write_report
from magman.identify.simulation import Variant, camera_means, simulate_variants
from magman.identify.windows import cut_windows
from magman.io.runlog import resolve_run

SHORT_TRUTH = {"viscous_drag": 0.14, "force_scale": 0.88, "latency": 0.031}


def _simulate(tmp_path, duration, seed, plant):
    out = tmp_path / "runs"
    args = ["simulate", "identify", "--duration", str(duration), "--seed", str(seed), "--out", str(out), "--json"]
    for item in plant:
        args += ["--plant", item]
    assert main(args) == 0
    return resolve_run("latest", out)


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("identify")
    return _simulate(tmp, 8.0, 0, [f"b={SHORT_TRUTH['viscous_drag']}", f"force_scale={SHORT_TRUTH['force_scale']}",
                                   f"latency={SHORT_TRUTH['latency']}"])


def test_the_model_reproduces_the_plant_to_the_camera_noise(short_run):
    """With the hidden values and the true start states the residual is the camera noise (0.3 mm per axis)."""
    log = from_run(short_run)
    windows = cut_windows([log], 0.5)
    truth = config.replace(log.platform, plant={"viscous_drag": SHORT_TRUTH["viscous_drag"]},
                           balls=[{**log.platform.balls[0].model_dump(), "force_scale": SHORT_TRUTH["force_scale"]}])
    t, states = log.truth["t"], log.truth["states"]
    start = np.array([[np.interp(t0, t, states[:, k]) for k in range(4)] for t0 in windows.start_time])
    trajectories = simulate_variants(windows, [Variant(truth, start)])[0]

    def rms(latency):
        error = camera_means(windows, trajectories, latency) - windows.measured
        return float(np.sqrt(np.mean(error**2)))

    assert 0.25e-3 < rms(SHORT_TRUTH["latency"]) < 0.35e-3
    assert rms(SHORT_TRUTH["latency"] - 0.005) > 1.08 * rms(SHORT_TRUTH["latency"])


def test_identify_recovers_hidden_parameters_of_a_short_log(short_run):
    log = from_run(short_run)
    result = identify([log], ["viscous_drag", "force_scale", "latency"])
    assert result.converged, result.message
    params = result.public_params()
    for name, true in SHORT_TRUTH.items():
        value, std = params[name]["value"], params[name]["std"]
        assert abs(value - true) <= 4 * std, (name, value, std)
        assert params[name]["bootstrap_std"] == pytest.approx(std, rel=0.6)
    assert abs(params["force_scale"]["value"] / SHORT_TRUTH["force_scale"] - 1) < 0.05
    assert abs(params["latency"]["value"] - SHORT_TRUTH["latency"]) < 0.003
    assert result.rms_after < result.rms_before
    assert set(result.diagnosis) == set(result.names)


def test_report_files_and_snippet_are_accepted_by_the_platform(short_run, tmp_path):
    log = from_run(short_run)
    result = identify([log], ["force_scale", "latency"], bootstrap=50)
    written = write_report(result, tmp_path / "report")
    names = {p.name for p in written}
    assert {"identification.json", "identified.toml", "platform_identified.toml", "fit.png", "residuals.png",
            "correlations.png"} <= names
    data = json.loads((tmp_path / "report" / "identification.json").read_text())
    assert set(data) >= {"params", "rms_before", "rms_after", "windows"}
    assert set(data["params"]["latency"]) >= {"value", "std"}
    merged = merge_snippet(log.platform, toml_snippet(result))
    assert merged.balls[0].force_scale == pytest.approx(result.value("force_scale"))
    assert merged.camera.latency == pytest.approx(result.value("latency"))
    loaded = config.load(tmp_path / "report" / "platform_identified.toml")
    assert loaded.camera.latency == pytest.approx(result.value("latency"))
    # nothing overwrote the run's own platform file
    assert config.load(short_run / "config.toml").camera.latency == log.platform.camera.latency


def test_the_force_product_is_reported_as_undetermined(short_run):
    log = from_run(short_run)
    result = identify([log], ["force_scale", "force_constant"], bootstrap=50, max_iterations=4)
    for name in ("force_scale", "force_constant"):
        assert not result.diagnosis[name]["determined"]
        assert "product" in result.diagnosis[name]["reason"]


def test_verify_and_its_figure(short_run, tmp_path, capsys):
    check = verify([from_run(short_run)], window=0.5)
    summary = check.summary()
    assert summary["windows"] == check.windows.count >= 10
    # the configured plant is wrong (drag, force, latency): errors well above the noise, yet bounded
    assert 0.3e-3 < summary["rms"] < 0.02
    plot = tmp_path / "fig3_4.png"
    assert main(["verify", str(short_run), "--plot", str(plot), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert plot.stat().st_size > 10_000 and math.isclose(out["rms"], summary["rms"], rel_tol=1e-9)


@pytest.mark.slow
def test_sixty_second_experiment_meets_the_accuracy_targets(tmp_path):
    """The issue's targets: drag and force scale within 5 %, tilt 0.05 deg, latency 2 ms, truth within 3 std."""
    truth = {"viscous_drag": 0.13, "force_scale": 0.9, "tilt_deg": 0.35, "tilt_azimuth_deg": -60.0, "latency": 0.031}
    plant = [f"b={truth['viscous_drag']}", f"force_scale={truth['force_scale']}", f"tilt_deg={truth['tilt_deg']}",
             f"tilt_azimuth_deg={truth['tilt_azimuth_deg']}", f"latency={truth['latency']}"]
    run = _simulate(tmp_path, 60.0, 0, plant)
    result = identify([from_run(run)])
    assert result.converged, result.message
    params = result.public_params()
    for name in ("viscous_drag", "force_scale"):
        assert abs(params[name]["value"] / truth[name] - 1) < 0.05, (name, params[name])
    assert abs(params["tilt_deg"]["value"] - truth["tilt_deg"]) < 0.05
    assert abs(params["latency"]["value"] - truth["latency"]) < 0.002
    for name, true in truth.items():
        assert abs(params[name]["value"] - true) <= 3 * params[name]["std"], (name, params[name])
