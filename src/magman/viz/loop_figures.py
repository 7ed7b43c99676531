"""Closed-loop figures: the summary of one run and the thesis chapter-5 figures (5.3, 5.5)."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure


def _flat_circle(ax, radius_mm: float, **style) -> None:
    angle = np.linspace(0, 2 * np.pi, 200)
    ax.plot(radius_mm * np.cos(angle), radius_mm * np.sin(angle), **style)


def plot_run_summary(record, platform, *, title: str = "", reference=None, metrics=None) -> Figure:
    """Four panels of one run: x, y vs t; the path in the plane; speed; coil excitation.

    Parameters
    ----------
    record : magman.loop.runner.LoopRecord
    platform : Platform (for the flat radius and the rim)
    reference : (N, 2) array, optional
        Reference positions at the plant sample times (tracking scenarios).
    metrics : dict, optional
        Printed in the title block.
    """
    plant = record.channels["plant"]
    control = record.channels["control"]
    coils = record.channels["coils"]
    camera = record.channels["camera"]
    t = plant["t"]
    fig = Figure(figsize=(12, 8), layout="constrained")
    axes = fig.subplots(2, 2)
    ax_time, ax_plane = axes[0]
    ax_speed, ax_coils = axes[1]

    ax_time.plot(t, plant["x"] * 1e3, label="x (true)", lw=1.0)
    ax_time.plot(t, plant["y"] * 1e3, label="y (true)", lw=1.0)
    ax_time.plot(camera["arrival"], camera["x"] * 1e3, ".", ms=2, label="x measured (at arrival)")
    if reference is not None:
        ax_time.plot(t, reference[:, 0] * 1e3, "k--", lw=0.7, label="x ref")
        ax_time.plot(t, reference[:, 1] * 1e3, "k:", lw=0.7, label="y ref")
    ax_time.set_xlabel("t (s)")
    ax_time.set_ylabel("position (mm)")
    ax_time.legend(fontsize=7, loc="upper right")
    ax_time.grid(alpha=0.3)

    flat = platform.surface.flat_radius * 1e3
    rim = platform.surface.build_radius * 1e3
    _flat_circle(ax_plane, flat, color="grey", lw=0.8, ls="--")
    _flat_circle(ax_plane, rim, color="grey", lw=0.8)
    ax_plane.plot(plant["x"] * 1e3, plant["y"] * 1e3, lw=0.8, label="true path")
    if reference is not None:
        ax_plane.plot(reference[:, 0] * 1e3, reference[:, 1] * 1e3, "k--", lw=0.7, label="reference")
    coil_xy = platform.coil_positions * 1e3
    ax_plane.plot(coil_xy[:, 0], coil_xy[:, 1], "s", color="orange", ms=4, alpha=0.5, label="coils")
    ax_plane.set_aspect("equal")
    ax_plane.set_xlabel("x (mm)")
    ax_plane.set_ylabel("y (mm)")
    ax_plane.legend(fontsize=7, loc="upper right")

    speed = np.hypot(plant["vx"], plant["vy"])
    ax_speed.plot(t, speed * 1e2, lw=0.8, label="|v| true")
    ax_speed.plot(control["t"], np.hypot(control["vx_est"], control["vy_est"]) * 1e2, lw=0.6, alpha=0.7, label="|v| estimated")
    ax_speed.set_xlabel("t (s)")
    ax_speed.set_ylabel("speed (cm/s)")
    ax_speed.grid(alpha=0.3)
    ax_speed.legend(fontsize=7, loc="upper right")

    u = np.column_stack([coils[name] for name in coils if name != "t"]) if len(coils) > 1 else np.zeros((0, 0))
    if u.size:
        ax_coils.plot(coils["t"], u.mean(axis=1), lw=0.8, label="mean excitation")
        ax_coils.plot(coils["t"], u.max(axis=1), lw=0.5, alpha=0.7, label="max excitation")
    force = np.hypot(control["fx_desired"], control["fy_desired"])
    twin = ax_coils.twinx()
    twin.plot(control["t"], force * 1e3, color="k", lw=0.4, alpha=0.5)
    twin.set_ylabel("|F desired| (mN)")
    ax_coils.set_ylim(0, 1.05)
    ax_coils.set_xlabel("t (s)")
    ax_coils.set_ylabel("excitation u")
    ax_coils.legend(fontsize=7, loc="upper left")

    text = title
    if metrics:
        shown = [f"{k} = {v:.4g}" if isinstance(v, float) else f"{k} = {v}" for k, v in metrics.items()
                 if isinstance(v, (int, float, bool)) and k in SUMMARY_KEYS]
        text = f"{title}\n" + ", ".join(shown)
    fig.suptitle(text, fontsize=9)
    return fig


#: Metrics printed in the summary figure's title.
SUMMARY_KEYS = ("escaped", "steady_time", "speed_mean", "speed_std", "cross_rms", "track_rms", "apex_error",
                "coil_mean", "coil_max")
