"""Figures of model verification and identification (thesis Fig. 3.4 and the fit report)."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure


def _flat(ax, platform) -> None:
    angle = np.linspace(0, 2 * np.pi, 200)
    radius = 1e3 * platform.surface.flat_radius
    ax.plot(radius * np.cos(angle), radius * np.sin(angle), color="0.7", lw=0.8, ls="--", label="flat edge")


def _window_curves(windows, trajectories, w):
    t = np.arange(trajectories.shape[0]) * windows.plant_dt
    return t, 1e3 * trajectories[:, w, :2]


def _chosen_windows(errors: np.ndarray, count: int) -> list[int]:
    """A typical and a poor window (median and 90th percentile of the error), or fewer."""
    order = np.argsort(np.nan_to_num(errors, nan=-1.0))
    picks = [order[len(order) // 2], order[int(0.9 * (len(order) - 1))]]
    return list(dict.fromkeys(int(p) for p in picks))[:count]


def plot_verification(check, *, windows: list[int] | None = None, title: str = "") -> Figure:
    """Thesis Fig. 3.4: the model from the estimated start state against the measured path, per window."""
    win = check.windows
    chosen = windows if windows is not None else _chosen_windows(check.rms, 2)
    figure = Figure(figsize=(5.2 * len(chosen), 7.6), layout="constrained")
    axes = figure.subplots(2, len(chosen), squeeze=False, height_ratios=[1.3, 1.0])
    for column, w in enumerate(chosen):
        t, model = _window_curves(win, check.trajectories, w)
        frames = win.frames_of(w)
        estimated = check.estimated[frames]
        measured = 1e3 * win.measured[frames]
        tau = win.arrival[frames] - check.platform.camera.latency + win.exposure / 2
        ax = axes[0, column]
        _flat(ax, check.platform)
        ax.plot(model[:, 0], model[:, 1], color="C0", label="model")
        ax.plot(measured[~estimated, 0], measured[~estimated, 1], ".", color="C1", label="measured")
        ax.plot(measured[estimated, 0], measured[estimated, 1], "o", mfc="none", color="C2",
                label="frames of the state estimate")
        ax.plot(model[0, 0], model[0, 1], "k^", label="estimated start")
        span = np.concatenate([model, measured])
        centre = (span.max(axis=0) + span.min(axis=0)) / 2
        half = max(float(np.max(span.max(axis=0) - span.min(axis=0))) / 2 * 1.15, 5.0)
        ax.set_xlim(centre[0] - half, centre[0] + half)
        ax.set_ylim(centre[1] - half, centre[1] + half)
        ax.set_aspect("equal")
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
        ax.set_title(f"({'ab'[column] if column < 2 else column}) from t = {win.start_time[w]:.2f} s: "
                     f"RMS {1e3 * check.rms[w]:.2f} mm")
        ax.legend(fontsize=7, loc="best")
        ax = axes[1, column]
        for axis, name in enumerate("xy"):
            ax.plot(t, model[:, axis], color=f"C{axis * 3}", label=f"{name} model")
            ax.plot(tau, measured[:, axis], ".", color=f"C{axis * 3 + 1}", label=f"{name} measured")
        ax.set_xlabel("time in the window (s)")
        ax.set_ylabel("position (mm)")
        ax.legend(fontsize=7, ncol=2)
        ax.grid(alpha=0.3)
    figure.suptitle(title or f"Model verification (thesis Fig. 3.4): {win.count} windows of {win.duration:.2f} s, "
                             f"overall RMS {1e3 * check.overall_rms:.2f} mm", fontsize=10)
    return figure


def plot_fit(result, *, count: int = 3) -> Figure:
    """Fitted model against the measurement on a few windows (positions over time) and the paths."""
    win = result.windows
    rms_window = np.array([np.sqrt(np.mean(np.sum(result.residuals_after[win.frames_of(w)] ** 2, axis=1)))
                           for w in range(win.count)])
    chosen = _chosen_windows(rms_window, 2) + [int(np.argmax(rms_window))]
    chosen = list(dict.fromkeys(chosen))[:count]
    figure = Figure(figsize=(12, 7.2), layout="constrained")
    axes = figure.subplots(2, len(chosen), squeeze=False)
    latency = result.fitted_platform.camera.latency
    from magman.identify.simulation import Variant, simulate_variants

    trajectories = simulate_variants(win.subset(chosen), [Variant(result.fitted_platform, result.states[chosen])])[0]
    sub = win.subset(chosen)
    for column, w in enumerate(chosen):
        frames = win.frames_of(w)
        t, model = _window_curves(sub, trajectories, column)
        measured = 1e3 * win.measured[frames]
        tau = win.arrival[frames] - latency + win.exposure / 2
        ax = axes[0, column]
        for axis, name in enumerate("xy"):
            ax.plot(t, model[:, axis], color=f"C{axis * 3}", label=f"{name} fitted model")
            ax.plot(tau, measured[:, axis], ".", color=f"C{axis * 3 + 1}", label=f"{name} measured")
        ax.set_title(f"window at {win.start_time[w]:.1f} s: RMS {1e3 * rms_window[w]:.2f} mm", fontsize=9)
        ax.set_xlabel("time in the window (s)")
        ax.set_ylabel("position (mm)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=2)
        ax = axes[1, column]
        _flat(ax, result.platform)
        ax.plot(model[:, 0], model[:, 1], color="C0", label="fitted model")
        ax.plot(measured[:, 0], measured[:, 1], ".", color="C1", label="measured")
        ax.set_aspect("equal")
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
        ax.legend(fontsize=7)
    figure.suptitle(f"Fit: {win.count} windows of {win.duration:.2f} s, RMS {1e3 * result.rms_before:.2f} mm with the "
                    f"configured parameters, {1e3 * result.rms_after:.2f} mm fitted", fontsize=10)
    return figure


def plot_residuals(result) -> Figure:
    """Residuals before and after the fit over the log, and their distribution."""
    win = result.windows
    t = win.start_time[win.window] + win.arrival
    figure = Figure(figsize=(11, 6.5), layout="constrained")
    axes = figure.subplots(2, 2, width_ratios=[3, 1])
    for row, (label, residuals) in enumerate((("configured parameters", result.residuals_before),
                                              ("fitted parameters", result.residuals_after))):
        ax = axes[row, 0]
        ax.plot(t, 1e3 * residuals[:, 0], ".", ms=2, label="x", color="C0")
        ax.plot(t, 1e3 * residuals[:, 1], ".", ms=2, label="y", color="C3")
        rms = 1e3 * np.sqrt(np.mean(np.sum(residuals**2, axis=1)))
        ax.set_title(f"model - measurement, {label} (start states fitted): RMS distance {rms:.2f} mm", fontsize=9)
        ax.set_xlabel("time in the log (s)")
        ax.set_ylabel("residual (mm)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, markerscale=4)
        ax = axes[row, 1]
        ax.hist(1e3 * residuals.ravel(), bins=60, color="C0" if row else "0.6")
        ax.set_xlabel("residual (mm)")
        ax.set_ylabel("frames")
    return figure


def plot_correlations(result) -> Figure:
    """The parameters' correlation matrix (from the Jacobian), annotated."""
    names = list(result.names)
    matrix = np.nan_to_num(result.correlation)
    figure = Figure(figsize=(1.2 * len(names) + 2.5, 1.0 * len(names) + 1.8), layout="constrained")
    ax = figure.subplots()
    image = ax.imshow(matrix, vmin=-1, vmax=1, cmap="RdBu_r")
    ax.set_xticks(range(len(names)), names, rotation=40, ha="right", fontsize=8)
    ax.set_yticks(range(len(names)), names, fontsize=8)
    for i in range(len(names)):
        for j in range(len(names)):
            ax.text(j, i, f"{matrix[i, j]:+.2f}", ha="center", va="center", fontsize=7,
                    color="white" if abs(matrix[i, j]) > 0.6 else "black")
    figure.colorbar(image, ax=ax, shrink=0.8, label="correlation")
    ax.set_title("Parameter correlations (|r| > 0.9: the log determines only a combination)", fontsize=9)
    return figure
