"""`magman coils profile|field|performance`: the coil force model, its force fields, and what it can do.

Excitation patterns for ``field``: ``--on 5,6 --u 0.8`` switches coils 5 and 6 (indices in the order of
``platform.coil_positions``: k = row * columns + column, row 0 at the lowest y, column 0 at the
lowest x) to u = 0.8; ``--pattern 0,0,0,0,0,1,1,0,...`` gives all K excitations (row-major, the same
order). Excitations are in [0, 1], i = u i_max.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import typer

from magman import config
from magman.actuation.coils import CoilModel
from magman.actuation.performance import (
    PATHS,
    THESIS_CLIMB_HEIGHT,
    THESIS_EXIT_SPEED,
    array_pass,
    best_pass,
    single_coil_profile,
)
from magman.errors import MagmanError

from .groups import coils_app
from .output import console, print_json, print_table
from .validation import checked

THESIS_PEAK_FORCE = 0.71
"""Peak force of one fully excited coil (N) at THESIS_PEAK_DISTANCE (physics.md §3)."""
THESIS_PEAK_DISTANCE = 0.0065
PROFILE_DISTANCES = (0.0, 0.0025, 0.005, 0.0065, 0.01, 0.0125, 0.015, 0.02, 0.025, 0.0375, 0.05)
DEFAULT_PATTERN_COILS = "5,6,9,10"


def _save(fig, path: Path) -> None:
    """Write a figure; a format matplotlib does not know is a user error (exit 2), not a traceback."""
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        fig.savefig(path, dpi=120)
    except ValueError as error:
        raise MagmanError(f"--plot {path}: {error}") from None


def _pattern(coil_count: int, on: str | None, level: float, pattern: str | None) -> np.ndarray:
    if on is not None and pattern is not None:
        raise MagmanError("--on and --pattern: give one of them")
    if not (0.0 <= level <= 1.0):
        raise MagmanError(f"--u = {level}: must be in [0, 1]")
    if pattern is not None:
        try:
            values = np.array([float(v) for v in pattern.replace(";", ",").split(",") if v.strip()], dtype=float)
        except ValueError:
            raise MagmanError(f"--pattern = {pattern!r}: must be {coil_count} comma-separated numbers") from None
        if values.shape != (coil_count,) or not np.all((values >= 0) & (values <= 1)):
            raise MagmanError(f"--pattern = {pattern!r}: must be {coil_count} excitations in [0, 1]")
        return values
    text = DEFAULT_PATTERN_COILS if on is None else on
    try:
        indices = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise MagmanError(f"--on = {text!r}: must be comma-separated coil indices 0..{coil_count - 1}") from None
    if not indices or any(not (0 <= k < coil_count) for k in indices):
        raise MagmanError(f"--on = {text!r}: coil indices must be in 0..{coil_count - 1}")
    u = np.zeros(coil_count)
    u[indices] = level
    return u


@coils_app.command("profile")
def profile_command(
    preset: str = typer.Option("filip2015", "--preset", "-p", help="Preset name or platform TOML file."),
    plot: Path = typer.Option(None, "--plot", help="Write thesis Fig. 1.2b: force of one coil vs distance (PNG)."),
    json_output: bool = typer.Option(False, "--json", help="Print SI values as JSON."),
) -> None:
    """Force of one fully excited coil against the ball's distance from its axis (thesis Fig. 1.2b)."""
    platform = config.load(preset)
    model = CoilModel.from_platform(platform)
    r = np.linspace(0.0, 3 * platform.coils.pitch, 60001)
    magnitude = single_coil_profile(platform, r)
    peak = int(np.argmax(magnitude))
    table = {f"{d * 1e3:g} mm": float(f)
             for d, f in zip(PROFILE_DISTANCES, single_coil_profile(platform, np.array(PROFILE_DISTANCES)))}
    summary = {
        "peak_force": float(magnitude[peak]),
        "peak_distance": float(r[peak]),
        "peak_distance_closed_form": model.height / np.sqrt(5.0),
        "height": model.height,
        "i_max": model.i_max,
        "w_max": model.w_max,
        "force_constant": platform.coils.force_constant,
        "force_at_distance": table,
        "thesis": {"peak_force": THESIS_PEAK_FORCE, "peak_distance": THESIS_PEAK_DISTANCE},
        "plot": None if plot is None else str(plot),
    }
    if plot is not None:
        from magman.viz.coil_plots import plot_coil_profile

        _save(plot_coil_profile(platform), plot)
    if json_output:
        print_json(summary)
        return
    print_table(
        f"one coil of {platform.name} at i_max (flat, d = {model.height * 1e3:g} mm)",
        [
            ("peak force", f"{summary['peak_force'] * 1e3:.0f}", "mN"),
            ("at distance", summary["peak_distance"] * 1e3, "mm"),
            ("closed form d / sqrt(5)", summary["peak_distance_closed_form"] * 1e3, "mm"),
            ("thesis / physics.md", f"{THESIS_PEAK_FORCE * 1e3:.0f} mN at {THESIS_PEAK_DISTANCE * 1e3:g} mm", "text"),
            ("w_max = f(i_max)^2", model.w_max, ""),
        ]
        + [(f"|F| at {k}", f"{v * 1e3:.1f}", "mN") for k, v in table.items()],
    )
    if plot is not None:
        console.print(f"plot written to {plot}")


@coils_app.command("field")
def field_command(
    preset: str = typer.Option("filip2015", "--preset", "-p", help="Preset name or platform TOML file."),
    on: str = typer.Option(None, "--on", help=f"Coils to switch on, e.g. 5,6 (default {DEFAULT_PATTERN_COILS})."),
    level: float = typer.Option(1.0, "--u", callback=checked("excitation"),
                                help="Excitation of the --on coils, in [0, 1]."),
    pattern: str = typer.Option(None, "--pattern", help="All K excitations, comma-separated, row-major."),
    plot: Path = typer.Option(None, "--plot", help="Write the force field: |F| map, streamlines, coils (PNG)."),
    json_output: bool = typer.Option(False, "--json", help="Print SI values as JSON."),
) -> None:
    """Force field on the flat for an excitation pattern.

    Coil k = row * columns + column (row 0 at the lowest y, column 0 at the lowest x), the order
    of platform.coil_positions; excitations u in [0, 1], i = u i_max. Example: --on 5,6 --u 0.8.
    """
    platform = config.load(preset)
    model = CoilModel.from_platform(platform)
    u = _pattern(model.coil_count, on, level, pattern)
    from magman.viz.coil_plots import force_field_grid, plot_force_field

    gx, gy, force = force_field_grid(platform, u, samples=201)
    magnitude = np.linalg.norm(force, axis=-1)
    inside = np.hypot(gx, gy) <= platform.surface.flat_radius
    masked = np.where(inside, magnitude, -1.0)
    peak = np.unravel_index(int(np.argmax(masked)), masked.shape)
    centre = model.force(np.zeros((1, 2)), model.weights_from_excitation(u))[0]
    summary = {
        "u": u,
        "current": u * model.i_max,
        "peak_force": float(magnitude[peak]),
        "peak_at": [float(gx[peak]), float(gy[peak])],
        "force_at_centre": centre,
        "total_excitation": float(u.sum()),
        "plot": None if plot is None else str(plot),
    }
    if plot is not None:
        on_text = ", ".join(f"{k}:{v:.2f}" for k, v in enumerate(u) if v > 0) or "all off"
        _save(plot_force_field(platform, u, title=f"force field, coils on {on_text}"), plot)
    if json_output:
        print_json(summary)
        return
    print_table(
        f"force field of {platform.name} on the flat",
        [
            ("coils on (index:u)", ", ".join(f"{k}:{v:.2f}" for k, v in enumerate(u) if v > 0) or "none", ""),
            ("largest |F| over the flat", f"{summary['peak_force'] * 1e3:.1f}", "mN"),
            ("at (x, y)", f"({gx[peak] * 1e3:.1f}, {gy[peak] * 1e3:.1f})", "mm"),
            ("F at the centre (x, y)", f"({centre[0] * 1e3:.1f}, {centre[1] * 1e3:.1f})", "mN"),
            ("total excitation", summary["total_excitation"], ""),
        ],
    )
    if plot is not None:
        console.print(f"plot written to {plot}")


@coils_app.command("performance")
def performance_command(
    preset: str = typer.Option("filip2015", "--preset", "-p", help="Preset name or platform TOML file."),
    path: str = typer.Option("all", "--path", help=f"One of {', '.join(PATHS)}, or all (the best is reported)."),
    plot: Path = typer.Option(None, "--plot",
                              help="Write the pass (path over the coils, speed) of the reported path (PNG)."),
    json_output: bool = typer.Option(False, "--json", help="Print SI values as JSON."),
) -> None:
    """Exit speed of a ball from rest over the optimally excited array, and the height it climbs (eqs. 2.4-2.5)."""
    if path != "all" and path not in PATHS:
        raise MagmanError(f"--path = {path!r}: must be one of {', '.join(PATHS)}, all")
    platform = config.load(preset)
    if path == "all":
        best, passes = best_pass(platform)
    else:
        best = array_pass(platform, path)
        passes = [best]
    summary = {
        **best.summary(),
        "paths": {p.path: p.summary() for p in passes},
        "ball_mass": platform.ball.mass,
        "thesis": {"exit_speed": THESIS_EXIT_SPEED, "climb_height": THESIS_CLIMB_HEIGHT},
        "plot": None if plot is None else str(plot),
    }
    if plot is not None:
        from magman.viz.coil_plots import plot_array_pass

        _save(plot_array_pass(platform, best), plot)
    if json_output:
        print_json(summary)
        return
    from .output import titled_table

    table = titled_table(f"ball of {platform.ball.mass * 1e3:g} g from rest over the optimally excited array "
                        f"({platform.name}): coils on while the ball approaches them")
    # exit speed, the same from the energy balance, climb height, exit speed from a start far behind, time
    for column in ("path", "coils", "exit speed (m/s)", "by energy (m/s)", "climb (mm)", "far start (m/s)", "time (s)"):
        table.add_column(column, justify="right", overflow="fold")  # a coil list wraps, it is never cut
    for p in passes:
        table.add_row(p.path, ",".join(map(str, p.coils)), f"{p.exit_speed:.3f}", f"{p.energy_speed:.3f}",
                      f"{p.climb_height * 1e3:.1f}", f"{p.speed_bound:.3f}", f"{p.duration:.3f}")
    console.print(table)
    console.print(f"best: {best.path} ({best.description}), from rest at the flat's edge "
                  f"({best.start[0] * 1e3:.1f}, {best.start[1] * 1e3:.1f}) mm: "
                  f"{best.exit_speed:.3f} m/s, climbs {best.climb_height * 1e3:.1f} mm; "
                  f"thesis eqs. 2.4-2.5: {THESIS_EXIT_SPEED} m/s, {THESIS_CLIMB_HEIGHT * 1e3:.0f} mm")
    if plot is not None:
        console.print(f"plot written to {plot}")
