"""Figures of the ball dynamics: the thesis's chapter-3 figures 3.2, 3.3 and 3.5, re-made with this model.

Initial conditions follow the thesis: r_c = 12.5 mm (coil radius), positions 7 r_c (on the rim)
and 3 r_c (on the flat), velocities in mm/s, Euler angles (pi/4, pi/4, pi/4).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from magman.dynamics import simulate

from .style import legend_above

R_C = 0.0125  # thesis "r_c": the coil radius


def _rim_circles(ax, platform, system) -> None:
    angle = np.linspace(0, 2 * np.pi, 300)
    flat = platform.surface.flat_radius * 1e3
    edge = system.ball_profiles[0].rho_max * 1e3
    ax.plot(flat * np.cos(angle), flat * np.sin(angle), "k:", lw=0.8, label=f"join R = {flat:.0f} mm")
    ax.plot(edge * np.cos(angle), edge * np.sin(angle), "k-", lw=0.8, label=f"rim edge {edge:.1f} mm")
    ax.set_aspect("equal")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")


def figure_3_2(platform) -> tuple[Figure, str]:
    """Responses to initial conditions: release on the rim at rest, and an oblique start on the flat."""
    cases = [
        ("release at x = 7 r_c, at rest", [[7 * R_C, 0.0, 0.0, 0.0, 0.0]], 2.0),
        ("x = 3 r_c, v = (200, 50) mm/s", [[3 * R_C, 0.0, 0.20, 0.05, 0.0]], 10.0),
    ]
    fig = Figure(figsize=(12, 10), layout="constrained")
    axes = fig.subplots(3, 2, sharex="col")
    notes = []
    for column, (label, start, duration) in enumerate(cases):
        result = simulate(platform, start, duration, model="euler", dt=2e-3)
        exact = simulate(platform, start, duration, model="exact", dt=2e-3)
        t = result.t
        ax = axes[0, column]
        ax.plot(t, exact.states[:, 0, 0] * 1e3, label="x")
        ax.plot(t, exact.states[:, 0, 1] * 1e3, label="y")
        ax.set_ylabel("position (mm)")
        ax.set_title(f"({'ab'[column]}) {label}", loc="right", fontsize=10)
        legend_above(ax, fontsize=8)
        ax = axes[1, column]
        angles = np.unwrap(result.euler_angles, axis=0)
        for k, name in enumerate(("phi", "theta", "psi")):
            ax.plot(t, angles[:, k], label=name)
        ax.set_ylabel("Euler angles ZXZ (rad)")
        ax.set_title(f"({'cd'[column]}) orientation (sympy Euler-angle model)", loc="right", fontsize=10)
        legend_above(ax, fontsize=8)
        ax = axes[2, column]
        ax.plot(t, exact.states[:, 0, 2] * 1e3, label="vx")
        ax.plot(t, exact.states[:, 0, 3] * 1e3, label="vy")
        ax.set_ylabel("velocity (mm/s)")
        spin_axis = ax.twinx()  # the spin is another quantity: its own axis, in its own colour
        spin_axis.plot(t, exact.states[:, 0, 4], color="C2", lw=0.9, label="spin s = omega . n")
        spin_axis.set_ylabel("spin s (rad/s)", color="C2")
        spin_axis.tick_params(axis="y", colors="C2")
        bottom, top = spin_axis.get_ylim()
        spin_axis.set_ylim(min(bottom, -1.0), max(top, 1.0))
        ax.plot([], [], color="C2", label="spin s (right axis)")
        ax.set_xlabel("t (s)")
        ax.set_title(f"({'ef'[column]}) velocities and spin", loc="right", fontsize=10)
        legend_above(ax, fontsize=8)
        gap = float(np.max(np.abs(result.states[..., :2] - exact.states[..., :2])))
        theta = result.euler_angles[:, 1]
        notes.append(f"{label}: theta in ({theta.min():.3f}, {theta.max():.3f}) rad, Euler vs exact model "
                     f"max position difference {gap:.1e} m")
    caption = (
        "Thesis Fig. 3.2 re-made: responses to initial conditions (ideal plant, no coil force). Left: the ball "
        "released at rest on the rim at 7 r_c = 87.5 mm oscillates radially through the centre, its spin s stays 0. "
        "Right: started at 3 r_c with v = (200, 50) mm/s it never passes the centre; the spin changes only on the rim. "
        "Positions and velocities from the exact five-state model; Euler angles from the thesis's ZXZ "
        "Lagrange-d'Alembert model derived with sympy, started at (pi/4, pi/4, pi/4). " + "; ".join(notes) + "."
    )
    return fig, caption


def figure_3_3(platform) -> tuple[Figure, str]:
    """Long-term undamped trajectory: a star-shaped curve around a circle it never enters."""
    start = [[3 * R_C, 0.0, 0.20, 0.05, 0.0]]
    result = simulate(platform, start, 30.0, model="exact", engine="fast", dt=1e-3)
    xy = result.states[:, 0, :2] * 1e3
    rho = np.hypot(xy[:, 0], xy[:, 1])
    fig = Figure(figsize=(12, 5.5), layout="constrained")
    ax_top, ax_rho = fig.subplots(1, 2)
    ax_top.plot(xy[:, 0], xy[:, 1], lw=0.4)
    _rim_circles(ax_top, platform, result.system)
    inner = rho.min()
    angle = np.linspace(0, 2 * np.pi, 200)
    ax_top.plot(inner * np.cos(angle), inner * np.sin(angle), "r--", lw=0.8, label=f"never crossed: {inner:.1f} mm")
    legend_above(ax_top, ncol=3, fontsize=8)
    ax_top.set_title("(a) top view, 30 s", loc="right", fontsize=10)
    ax_rho.plot(result.t, rho, lw=0.6)
    ax_rho.axhline(platform.surface.flat_radius * 1e3, color="k", ls=":", lw=0.8,
                   label=f"join R = {platform.surface.flat_radius * 1e3:g} mm")
    legend_above(ax_rho, fontsize=8)
    ax_rho.set_xlabel("t (s)")
    ax_rho.set_ylabel("rho (mm)")
    ax_rho.set_title("(b) distance from the axis", loc="right", fontsize=10)
    drift = float(np.ptp(result.energy[:, 0]) / result.energy[0, 0])
    caption = (
        "Thesis Fig. 3.3 re-made: 30 s of undamped motion from x = 3 r_c, v = (200, 50) mm/s (exact model, fast RK4 "
        f"engine at 1 ms). The top view is a star-shaped curve whose pattern rotates; the ball never enters the circle "
        f"of radius {inner:.1f} mm (angular momentum L is constant on the flat and restored after every rim pass). "
        f"Relative energy variation over the run: {drift:.1e}."
    )
    return fig, caption


def figure_3_5(platform) -> tuple[Figure, str]:
    """Exact vs simplified model, with initial spin 0 and +-10 pi rad/s."""
    spins = [0.0, 10 * np.pi, -10 * np.pi]
    fig = Figure(figsize=(12, 13), layout="constrained")
    axes = fig.subplots(3, 2)
    notes = []
    duration = 4.0
    simplified = simulate(platform, [[3 * R_C, 0.0, 0.20, 0.10, 0.0]], duration, model="simplified", dt=1e-3)
    for row, spin in enumerate(spins):
        exact = simulate(platform, [[3 * R_C, 0.0, 0.20, 0.10, spin]], duration, model="exact", dt=1e-3)
        ax = axes[row, 0]
        for k, name in enumerate("xy"):
            ax.plot(exact.t, exact.states[:, 0, k] * 1e3, label=f"{name} exact")
            ax.plot(simplified.t, simplified.states[:, 0, k] * 1e3, "--", label=f"{name} simplified")
        ax.set_xlabel("t (s)")
        ax.set_ylabel("position (mm)")
        label = "0" if spin == 0 else ("+10 pi" if spin > 0 else "-10 pi")
        ax.set_title(f"({'ace'[row]}) omega_z0 = {label} rad/s", loc="right", fontsize=10)
        legend_above(ax, fontsize=8)
        ax = axes[row, 1]
        ax.plot(exact.states[:, 0, 0] * 1e3, exact.states[:, 0, 1] * 1e3, lw=0.8, label="exact")
        ax.plot(simplified.states[:, 0, 0] * 1e3, simplified.states[:, 0, 1] * 1e3, "--", lw=0.8, label="simplified")
        _rim_circles(ax, platform, exact.system)
        legend_above(ax, fontsize=8)
        ax.set_title(f"({'bdf'[row]}) top view", loc="right", fontsize=10)
        gap = float(np.max(np.hypot(*(exact.states[:, 0, :2] - simplified.states[:, 0, :2]).T)))
        notes.append(f"omega_z0 = {label}: largest distance between the models {gap * 1e3:.2f} mm")
    caption = (
        "Thesis Fig. 3.5 re-made: exact five-state model vs the simplified model (s = 0, point of inertance 7/5 m) "
        "from x = 3 r_c, v = (200, 100) mm/s over 4 s. With no initial spin they differ by a fraction of a millimetre "
        "after the first oblique rim passes (the exact model acquires spin there); an initial spin of +10 pi rad/s "
        "makes the turns on the rim sharper and -10 pi rad/s smoother, and the trajectories part by centimetres. "
        + "; ".join(notes) + "."
    )
    return fig, caption


FIGURES = {"fig3_2": figure_3_2, "fig3_3": figure_3_3, "fig3_5": figure_3_5}


def write_thesis_ch3(platform, out: Path, progress=None) -> list[Path]:
    """Write fig3_2.png, fig3_3.png, fig3_5.png and a caption .txt next to each; returns the paths.

    ``progress(fraction)`` after each figure.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for index, (name, make) in enumerate(FIGURES.items()):
        fig, caption = make(platform)
        if progress is not None:
            progress((index + 1) / len(FIGURES))
        png = out / f"{name}.png"
        fig.savefig(png, dpi=110)
        text = out / f"{name}.txt"
        text.write_text(caption + "\n")
        written += [png, text]
    return written


def plot_free_motion(platform, result, title: str = "free motion") -> Figure:
    """One ball's free motion: the path over the bowl, x and y against t, speed and the spin."""
    from .style import legend_above

    xy = result.states[:, 0, :2] * 1e3
    t = result.t
    fig = Figure(figsize=(12, 6.2), layout="constrained")
    axes = fig.subplot_mosaic([["path", "position"], ["path", "speed"]], gridspec_kw={"width_ratios": [1.0, 1.4]})
    ax_path, ax_position, ax_speed = axes["path"], axes["position"], axes["speed"]
    ax_path.plot(xy[:, 0], xy[:, 1], lw=0.7, label="path")
    ax_path.plot(xy[0, 0], xy[0, 1], "o", ms=4, color="C0", label="start")
    _rim_circles(ax_path, platform, result.system)
    legend_above(ax_path, ncol=2)
    ax_position.plot(t, xy[:, 0], label="x")
    ax_position.plot(t, xy[:, 1], label="y")
    ax_position.set_ylabel("position (mm)")
    ax_position.grid(alpha=0.3)
    legend_above(ax_position)
    ax_speed.sharex(ax_position)
    ax_speed.plot(t, np.hypot(result.states[:, 0, 2], result.states[:, 0, 3]) * 1e3, label="|v|")
    ax_speed.set_ylabel("speed (mm/s)")
    ax_speed.set_xlabel("t (s)")
    ax_speed.grid(alpha=0.3)
    spin = ax_speed.twinx()
    spin.plot(t, result.states[:, 0, 4], color="C2", lw=0.8)
    spin.set_ylabel("spin s (rad/s)", color="C2")
    spin.tick_params(axis="y", colors="C2")
    ax_speed.plot([], [], color="C2", label="spin s (right axis)")
    legend_above(ax_speed)
    fig.suptitle(title, fontsize=10)
    return fig
