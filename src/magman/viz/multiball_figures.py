"""Figures of multi-ball runs and studies: trajectories, phase error and distance, histograms."""

from __future__ import annotations

import numpy as np

COLORS = ("tab:blue", "tab:red", "tab:green", "tab:orange")


def run_figure(run):
    """Summary of one run: paths in the plane, pair distances, phase error (sync) and the coils over time."""
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle

    from magman.io.plots import coil_heat_map
    from magman.loop.multiball_metrics import PHASE_TOLERANCE_DEG, pair_distances, phase_error_samples
    from magman.quantities import metric_summary

    from .style import legend_above

    fig = Figure(figsize=(14, 8.2), layout="constrained")
    axes = fig.subplot_mosaic([["path", "distance"], ["path", "phase"], ["coils", "coils"]],
                              gridspec_kw={"width_ratios": [1.0, 1.6], "height_ratios": [1.0, 1.0, 0.9]})
    p = run.states[:, :, :2]
    ax = axes["path"]
    for b in range(p.shape[1]):
        ax.plot(p[:, b, 0] * 1e3, p[:, b, 1] * 1e3, lw=0.6, color=COLORS[b % 4], label=f"ball {b}")
        ax.plot(p[0, b, 0] * 1e3, p[0, b, 1] * 1e3, "o", color=COLORS[b % 4])
    flat = run.platform.surface.flat_radius * 1e3
    ax.add_patch(Circle((0, 0), flat, fill=False, ls="--", color="0.5", label=f"flat R = {flat:g} mm"))
    ax.plot([], [], "o", color="0.3", label="starts")
    ax.set_aspect("equal")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    legend_above(ax, ncol=3)
    ax = axes["distance"]
    d = pair_distances(p)
    for k in range(d.shape[1]):
        ax.plot(run.t, d[:, k] * 1e3, lw=0.7, label=f"pair {k}" if d.shape[1] > 1 else "centre distance")
    contact = sum(b.radius for b in run.platform.balls[:2])
    ax.axhline(contact * 1e3, color="k", ls=":", label=f"contact ({contact * 1e3:g} mm)")
    ax.set_ylim(0, None)
    ax.set_ylabel("pair distance (mm)")
    ax.grid(alpha=0.3)
    legend_above(ax, ncol=4)
    ax = axes["phase"]
    ax.sharex(axes["distance"])
    if run.scenario != "swap":
        axial = np.einsum("nbi,bi->nb", p, run.axes)
        times, errors = phase_error_samples(run.t, axial, run.lags)
        band = PHASE_TOLERANCE_DEG
        ax.axhspan(-band, band, color="0.9", label=f"tolerance +-{band:g} deg")
        ax.plot(times, np.degrees(errors), ".", ms=4, label="phase error samples")
        st = run.metrics.get("sync_time")
        if st is not None and np.isfinite(st):
            ax.axvline(st, color="g", ls="--", label=f"synchronized at {st:.2f} s")
        ax.set_ylabel("phase error (deg)")
    else:
        ax.plot(run.t, np.linalg.norm(p - run.start[::-1][None], axis=-1).max(axis=1) * 1e3, lw=0.7,
                label="largest distance from the goal")
        ax.set_ylabel("distance to goal (mm)")
    ax.set_xlabel("t (s)")
    ax.grid(alpha=0.3)
    legend_above(ax, ncol=3)
    excitation = np.asarray(run.excitation, dtype=float)
    if excitation.ndim == 2 and excitation.size:
        coil_heat_map(fig, axes["coils"], run.t, excitation * 100.0)
    axes["coils"].set_xlabel("t (s)")
    fig.suptitle(f"{run.scenario}, seed {run.seed}\n{metric_summary(run.metrics, width=150)}", fontsize=9)
    return fig


def study_histograms(rows: list[dict], title: str = ""):
    """Histograms of phase error (after synchronizing) and minimum distance over seeds."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    phase = np.array([r.get("phase_error_deg", np.nan) for r in rows], dtype=float)
    dist = np.array([r.get("min_distance", np.nan) for r in rows], dtype=float) * 1e3
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    good = phase[np.isfinite(phase)]
    axes[0].hist(good, bins=20, color="tab:blue")
    axes[0].axvline(10, color="k", ls=":")
    axes[0].set_xlabel("phase error after synchronizing, RMS (deg)")
    axes[0].set_ylabel("seeds")
    axes[0].set_title(f"{len(good)} of {len(phase)} seeds synchronized")
    axes[1].hist(dist[np.isfinite(dist)], bins=20, color="tab:red")
    axes[1].set_xlabel("minimum centre distance (mm)")
    axes[1].set_title(title)
    fig.tight_layout()
    return fig
