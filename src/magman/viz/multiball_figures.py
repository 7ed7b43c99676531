"""Figures of multi-ball runs and studies: trajectories, phase error and distance, histograms."""

from __future__ import annotations

import numpy as np

COLORS = ("tab:blue", "tab:red", "tab:green", "tab:orange")


def run_figure(run):
    """Summary of one run: paths in the plane, pair distance over time, phase error samples."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from magman.loop.multiball_metrics import pair_distances, phase_error_samples

    fig, axes = plt.subplots(1, 3, figsize=(14, 4.3))
    p = run.states[:, :, :2]
    ax = axes[0]
    for b in range(p.shape[1]):
        ax.plot(p[:, b, 0] * 1e3, p[:, b, 1] * 1e3, lw=0.6, color=COLORS[b % 4], label=f"ball {b}")
        ax.plot(p[0, b, 0] * 1e3, p[0, b, 1] * 1e3, "o", color=COLORS[b % 4])
    flat = run.platform.surface.flat_radius * 1e3
    ax.add_patch(plt.Circle((0, 0), flat, fill=False, ls="--", color="0.5"))
    ax.set_aspect("equal")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_title(f"{run.scenario}, seed {run.seed}")
    ax.legend(fontsize=7)
    ax = axes[1]
    d = pair_distances(p)
    for k in range(d.shape[1]):
        ax.plot(run.t, d[:, k] * 1e3, lw=0.7)
    contact = sum(b.radius for b in run.platform.balls[:2])
    ax.axhline(contact * 1e3, color="k", ls=":", label="contact")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("pair distance (mm)")
    ax.legend(fontsize=7)
    ax = axes[2]
    if run.scenario != "swap":
        axial = np.einsum("nbi,bi->nb", p, run.axes)
        times, errors = phase_error_samples(run.t, axial, run.lags)
        ax.plot(times, np.degrees(errors), ".", ms=3)
        ax.axhspan(-10, 10, color="0.9")
        st = run.metrics.get("sync_time")
        if st is not None and np.isfinite(st):
            ax.axvline(st, color="g", ls="--", label=f"synchronized {st:.1f} s")
            ax.legend(fontsize=7)
        ax.set_ylabel("phase error (deg)")
    else:
        ax.plot(run.t, np.mean(run.excitation, axis=1), lw=0.7)
        ax.set_ylabel("mean coil excitation")
    ax.set_xlabel("t (s)")
    fig.tight_layout()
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
