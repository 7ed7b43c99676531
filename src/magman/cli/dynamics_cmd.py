"""`magman simulate free` (free motion of one ball) and `magman figures thesis-ch3`."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import typer

from magman import config
from magman.errors import MagmanError

from .groups import figures_app, simulate_app
from .output import console, print_json, print_table


@simulate_app.command("free")
def free(
    state: tuple[float, float, float, float] = typer.Option(..., "--state", help="Initial X Y VX VY (m, m/s)."),
    duration: float = typer.Option(..., "--duration", help="Simulated time (s)."),
    preset: str = typer.Option("filip2015", "--preset", help="Preset name or platform TOML file."),
    spin: float = typer.Option(0.0, "--spin", help="Initial spin s about the surface normal (rad/s)."),
    model: str = typer.Option("exact", "--model", help="exact | simplified | euler."),
    plant: str = typer.Option("ideal", "--plant", help="ideal | realistic."),
    engine: str = typer.Option("accurate", "--engine", help="accurate (adaptive, events) | fast (fixed-step RK4)."),
    dt: float = typer.Option(None, "--dt", help="Sample period (s), default 1 / rates.plant."),
    out: Path = typer.Option(None, "--out", help="CSV file: t,x,y,z,vx,vy,s,energy (SI)."),
    quaternion: bool = typer.Option(False, "--quaternion", help="Add the orientation qw,qx,qy,qz to the CSV."),
    json_output: bool = typer.Option(False, "--json", help="Print the summary as JSON."),
) -> None:
    """Free motion of one ball on the surface, coils off."""
    from magman.dynamics import simulate

    platform = config.load(preset)
    if not np.isfinite(duration) or duration <= 0 or duration > 3600:
        raise MagmanError(f"--duration {duration}: must be in (0, 3600] s")
    start = np.array([[*state, spin]], dtype=float)
    result = simulate(platform, start, duration, model=model, plant=plant, engine=engine, dt=dt)
    if out is not None:
        _write_csv(out, result, quaternion)
    summary = result.summary()
    summary["preset"] = platform.name
    summary["initial_state"] = start[0]
    if out is not None:
        summary["csv"] = str(out)
    if json_output:
        print_json(summary)
        return
    final = result.states[-1, 0]
    z = float(result.positions3[-1, 0, 2])
    rows = [
        ("model / plant / engine", f"{model} / {plant} / {engine}", ""),
        ("samples", len(result.t), ""),
        ("final x, y, z", f"{final[0]:.5f}, {final[1]:.5f}, {z:.5f}", "m"),
        ("final vx, vy", f"{final[2]:.4f}, {final[3]:.4f}", "m/s"),
        ("final spin s", float(final[4]), "rad/s"),
        ("energy start / end", f"{result.energy[0, 0]:.6g} / {result.energy[-1, 0]:.6g}", "J"),
        ("escaped",
         f"{bool(result.escaped[0])}" + (f" at t = {result.escape_time[0]:.4f} s" if result.escaped[0] else ""), ""),
        ("max slip ratio (demand / mu_s)", float(result.max_slip_ratio[0]), ""),
    ]
    if out is not None:
        rows.append(("CSV", str(out), ""))
    print_table("free motion", rows)


def _write_csv(path: Path, result, quaternion: bool) -> None:
    path = Path(path)
    if path.parent and not path.parent.exists():
        raise MagmanError(f"--out {path}: folder {path.parent} does not exist")
    points = result.positions3[:, 0]
    columns = ["t", "x", "y", "z", "vx", "vy", "s", "energy"]
    data = [result.t, points[:, 0], points[:, 1], points[:, 2], *result.states[:, 0, 2:5].T, result.energy[:, 0]]
    if quaternion:
        q = result.quaternions()[:, 0]
        columns += ["qw", "qx", "qy", "qz"]
        data += list(q.T)
    table = np.column_stack(data)
    with path.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(columns)
        for row in table:
            writer.writerow([repr(float(v)) for v in row])


@figures_app.command("thesis-ch3")
def thesis_ch3(
    out: Path = typer.Option(..., "--out", help="Folder for the PNG files and their captions."),
    preset: str = typer.Option("filip2015", "--preset", help="Preset name or platform TOML file."),
    json_output: bool = typer.Option(False, "--json", help="Print the written files as JSON."),
) -> None:
    """Thesis Figs. 3.2 (responses), 3.3 (star-shaped path), 3.4 (verification), 3.5 (exact vs simplified)."""
    from magman.viz.dynamics_figures import write_thesis_ch3

    platform = config.load(preset)
    from magman.viz.thesis_results import write_ch3

    written = write_thesis_ch3(platform, out) + write_ch3(platform, out)
    if json_output:
        print_json({"files": [str(p) for p in written]})
    else:
        for path in written:
            console.print(str(path))
