"""The thesis's result figures drawn by the identification and experiment code (Figs. 3.4, 5.4, 5.6)."""

from __future__ import annotations

import numpy as np
import pytest

from magman import config
from magman.identify import verify
from magman.viz import thesis_results


@pytest.fixture(scope="module")
def platform():
    return config.load("filip2015")


def test_measured_free_run_is_the_plant_seen_by_the_camera(platform):
    log = thesis_results.measured_free_run(platform, np.array([0.07, 0.0, 0.0, 0.0, 0.0]), 3.0, seed=1)
    # the frames are the hidden plant's exposure means plus 0.3 mm noise: compare with the truth at mid-exposure
    mid = log.arrival - platform.camera.latency + platform.camera.exposure / 2
    truth = np.column_stack([np.interp(mid, log.truth["t"], log.truth["states"][:, k]) for k in range(2)])
    error = log.positions - truth
    assert 0.25e-3 < float(np.std(error)) < 0.35e-3
    assert abs(float(np.mean(error))) < 0.1e-3
    # the configured model, started from estimated states, departs from the hidden plant over 2 s windows
    check = verify([log], window=1.0, estimate_frames=5)
    assert check.overall_rms > 0.5e-3


def test_thesis_ch3_and_ch5_reference_figures(platform, tmp_path):
    written = thesis_results.write_ch3(platform, tmp_path)
    assert [p.name for p in written] == ["fig3_4_verification.png", "fig3_4_verification.txt"]
    assert "RMS error" in written[1].read_text()
    figure, caption = thesis_results.figure_5_4(platform)
    assert "period" in caption and figure.axes


@pytest.mark.slow
def test_figure_5_6_experiments(platform, tmp_path):
    figure, caption = thesis_results.figure_5_6(platform, duration=8.0)
    assert len(figure.axes) >= 8 and "y RMS" in caption
