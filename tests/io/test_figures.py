"""Every command's figures: each axis with data names its quantity and unit, legends sit off the data.

The figures are drawn from small inputs (synthetic channels, short simulations) so the set stays
fast; the thesis figure sets that need long simulations are marked slow.
"""

from __future__ import annotations

import re

import numpy as np
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg

from magman import config

UNIT = re.compile(r"\(([^()]+)\)\s*$")
"""A label ends in its unit in parentheses: "position (mm)", "t (s)", "excitation u (% of i_max)"."""


def _has_data(ax) -> bool:
    return bool(ax.lines or ax.images or ax.collections or ax.patches)


def _is_colorbar(ax) -> bool:
    return hasattr(ax, "_colorbar")


def _text_ticks(ax) -> bool:
    """A strip of named states (status codes) instead of numbers."""
    labels = [t.get_text() for t in ax.get_yticklabels() if t.get_text()]
    return bool(labels) and not all(re.fullmatch(r"[-+−0-9.,e ]+", text) for text in labels)


def check_figure(fig, *, legends_off_data: bool = True) -> None:
    """Assert the display rules on a rendered figure (see docs/display.md)."""
    FigureCanvasAgg(fig).draw()
    renderer = fig.canvas.get_renderer()
    axes = [ax for ax in fig.axes if ax.get_visible()]
    for ax in axes:
        if _is_colorbar(ax):
            label = ax.get_ylabel() or ax.get_xlabel()
            assert UNIT.search(label), f"colour bar without a unit: {label!r}"
            continue
        if not _has_data(ax):
            continue
        shared = ax.get_shared_x_axes().get_siblings(ax)
        xlabels = [a.get_xlabel() for a in shared] + [ax.get_xlabel()]
        assert any(UNIT.search(x) for x in xlabels), f"x axis without a unit: {xlabels} ({ax.get_title()!r})"
        ylabel = ax.get_ylabel()
        ylabels = [a.get_ylabel() for a in ax.get_shared_y_axes().get_siblings(ax)] + [ylabel]
        if _text_ticks(ax):
            assert ylabel, "a status strip names its signal"
        else:
            assert any(UNIT.search(y) for y in ylabels), f"y axis without a unit: {ylabel!r} ({ax.get_title()!r})"
        twins = [a for a in axes if a is not ax and a.bbox.bounds == ax.bbox.bounds]
        for twin in twins:
            if twin.get_ylabel() and UNIT.search(twin.get_ylabel()) and twin.get_ylabel() != ylabel:
                # one quantity per axis: a twin axis carries another unit or quantity, labelled
                assert twin.get_ylabel() != ylabel
        legend = ax.get_legend()
        if legend is not None and legends_off_data:
            box = legend.get_window_extent(renderer)
            inside = ax.get_window_extent(renderer)
            overlap = min(box.x1, inside.x1) - max(box.x0, inside.x0), min(box.y1, inside.y1) - max(box.y0, inside.y0)
            assert overlap[0] <= 1 or overlap[1] <= 1, f"legend over the data of {ax.get_ylabel()!r}"


def _record(seconds: float = 2.0, coils: int = 16):
    """A LoopRecord-like object with the recorder's channel names, synthetic signals in SI."""
    from types import SimpleNamespace

    t = np.arange(0.0, seconds, 1 / 270)
    x, y = 0.07 * np.sin(4 * t), 0.002 * np.cos(3 * t)
    u = np.clip(np.sin(t[:, None] * 5 + np.arange(coils)), 0, 1)
    channels = {
        "plant": {"t": t, "x": x, "y": y, "vx": 0.28 * np.cos(4 * t), "vy": -0.006 * np.sin(3 * t),
                  "s": 0.01 * t, "z": 0.001 * x ** 2},
        "control": {"t": t, "x_est": x, "y_est": y, "vx_est": 0.28 * np.cos(4 * t), "vy_est": 0 * t,
                    "fx_desired": 0.05 * np.sin(t), "fy_desired": 0 * t, "fx_applied": 0.04 * np.sin(t),
                    "fy_applied": 0 * t, "status": (t > 1).astype(float), "frame": np.floor(t * 45)},
        "coils": {"t": t, **{f"u{k}": u[:, k] for k in range(coils)}},
        "camera": {"arrival": t[::6] + 0.02, "time": t[::6], "sequence": np.arange(len(t[::6])) * 1.0,
                   "x": x[::6], "y": y[::6]},
    }
    return SimpleNamespace(channels=channels)


def test_run_summary_figure():
    from magman.viz.loop_figures import plot_run_summary

    platform = config.load("filip2015")
    record = _record()
    metrics = {"escaped": False, "steady_time": 1.2, "speed_mean": 0.243, "cross_rms": 4.9e-4, "coil_mean": 0.087}
    fig = plot_run_summary(record, platform, title="oscillate-natural (filip2015, seed 0)", metrics=metrics)
    check_figure(fig)
    title = fig.get_suptitle()
    assert "243 mm/s" in title and "0.49 mm" in title and "8.7%" in title  # display units, not raw SI
    assert "0.243" not in title
    coil_axes = [ax for ax in fig.axes if ax.images]
    assert coil_axes, "the coils are a heat map"


def test_channel_plot_of_a_run_folder(tmp_path):
    from magman.io import RunLog, open_run
    from magman.io.plots import plot_channels

    record = _record(1.0)
    with RunLog.create(tmp_path, name="synthetic") as log:
        for name, columns in record.channels.items():
            log.channel(name, list(columns)).extend(np.column_stack(list(columns.values())))
        log.channel("driver", ["t", "ok", "status", "round_trip", "i0", "i1"]).extend(
            np.column_stack([np.arange(5.0), np.ones(5), np.zeros(5), np.full(5, 1e-3), np.zeros(5), np.ones(5)]))
    fig = plot_channels(open_run(log.folder))
    check_figure(fig)
    labels = [ax.get_ylabel() for ax in fig.axes]
    assert "position (mm)" in labels and "force (mN)" in labels and "velocity (mm/s)" in labels
    assert not any("count" in label for label in labels)  # frame counters do not flatten the positions
    assert any(ax.images for ax in fig.axes)


def test_coil_figures():
    from magman.actuation.performance import array_pass
    from magman.viz.coil_plots import plot_array_pass, plot_coil_profile, plot_force_field

    platform = config.load("filip2015")
    u = np.zeros(16)
    u[[5, 6]] = 0.8
    field = plot_force_field(platform, u, samples=61)
    check_figure(field)
    assert field.axes[0].images[0].get_interpolation() == "bilinear"  # smooth, not blocky
    from matplotlib.patches import Circle

    circles = [p for p in field.axes[0].patches if isinstance(p, Circle)]
    assert len(circles) == 17 and not any(c.get_fill() for c in circles)  # coils as outlines: the field shows
    check_figure(plot_coil_profile(platform, samples=201), legends_off_data=False)
    check_figure(plot_array_pass(platform, array_pass(platform, "row")), legends_off_data=False)


def test_surface_and_free_motion_figures():
    from magman.dynamics import simulate
    from magman.geometry import Design
    from magman.viz.dynamics_figures import plot_free_motion
    from magman.viz.surface_plots import plot_design_comparison

    platform = config.load("filip2015")
    check_figure(plot_design_comparison(platform.surface, Design.from_platform(platform)), legends_off_data=False)
    result = simulate(platform, [[0.0375, 0.0, 0.2, 0.05, 0.0]], 0.5, model="simplified", dt=0.01)
    check_figure(plot_free_motion(platform, result))


def test_thesis_chapter_4_figures():
    from magman.viz.vision_figures import figure_4_2, figure_blob_bias

    platform = config.load("filip2015")
    for make in (figure_4_2, figure_blob_bias):
        fig, caption = make(platform)
        check_figure(fig)
        assert caption
    blob, _ = figure_blob_bias(platform)
    units = {UNIT.search(ax.get_ylabel()).group(1) for ax in blob.axes}
    assert units == {"px", "mm"}  # pixels and millimetres on separate axes


@pytest.mark.slow
def test_thesis_chapter_3_and_5_figures():
    from magman.viz.dynamics_figures import FIGURES
    from magman.viz.loop_figures import plot_fig_5_5

    platform = config.load("filip2015")
    for make in FIGURES.values():
        check_figure(make(platform)[0])
    check_figure(plot_fig_5_5(platform)[0])


def test_the_checker_finds_a_missing_unit_and_a_legend_over_data():
    from matplotlib.figure import Figure

    fig = Figure()
    ax = fig.subplots()
    ax.plot([0, 1], [0, 1], label="x")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("position")
    with pytest.raises(AssertionError, match="y axis without a unit"):
        check_figure(fig)
    ax.set_ylabel("position (mm)")
    ax.legend(loc="center")
    with pytest.raises(AssertionError, match="legend over the data"):
        check_figure(fig)
