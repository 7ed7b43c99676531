"""`magman simulate free` (free motion of one ball) and `magman figures thesis-ch3`."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import typer

from magman import config
from magman.errors import MagmanError

from .groups import figures_app, simulate_app
from .number_lists import fixed_count
from .output import console, print_json, print_table, print_written
from .validation import checked


@simulate_app.command("free")
def free(
    state: tuple[float, float, float, float] = typer.Option(..., "--state", callback=checked(
                                                                "position", "position", "velocity", "velocity"),
                                                            help="Initial X Y VX VY (m, m/s).",
                                                            parser=fixed_count(4, "X Y VX VY (m, m/s)")),
    duration: float = typer.Option(..., "--duration", callback=checked("duration"), help="Simulated time (s)."),
    preset: str = typer.Option("filip2015", "--preset", help="Preset name or platform TOML file."),
    spin: float = typer.Option(0.0, "--spin", callback=checked("spin"),
                               help="Initial spin s about the surface normal (rad/s)."),
    model: str = typer.Option("exact", "--model", help="exact | simplified | euler."),
    plant: str = typer.Option("ideal", "--plant", help="ideal | realistic."),
    engine: str = typer.Option("accurate", "--engine", help="accurate (adaptive, events) | fast (fixed-step RK4)."),
    dt: float = typer.Option(None, "--dt", callback=checked("time-step"),
                             help="Sample period (s), default 1 / rates.plant."),
    omega: tuple[float, float, float] | None = typer.Option(
        None, "--omega", callback=checked("angular-velocity"),
        help="Initial angular velocity WX WY WZ (rad/s, world frame); default the "
        "rolling one. One that makes the contact point move starts the ball sliding.", show_default=False),
    sliding: bool = typer.Option(None, "--sliding/--no-sliding",
                                 help="Let the ball slide when friction runs out (default: on for the realistic "
                                      "plant, off for the ideal one).", show_default=False),
    out: Path = typer.Option(None, "--out", help="CSV file: t,x,y,z,vx,vy,s,energy,sliding (SI; sliding 0/1)."),
    quaternion: bool = typer.Option(False, "--quaternion", help="Add the orientation qw,qx,qy,qz to the CSV."),
    plot: Path = typer.Option(None, "--plot", help="Also write the path, position and speed figure here (PNG)."),
    root: Path = typer.Option(None, "--root", help="Folder of run folders (default $MAGMAN_RUNS or ./runs)."),
    json_output: bool = typer.Option(False, "--json", help="Print the summary as JSON."),
) -> None:
    """Free motion of one ball on the surface, coils off. Writes a run folder (plant channel, summary.png)."""
    from magman.dynamics import simulate

    platform = config.load(preset)
    from .validation import check_simulation_size, free_motion_size

    step = dt if dt is not None else 1.0 / platform.rates.plant
    memory, disk = free_motion_size(duration, step, csv_columns=0 if out is None else 12)
    check_simulation_size(f"simulate free for {duration:g} s every {step:g} s", memory=memory, disk=disk,
                          folder=None if out is None else Path(out).parent)
    start = np.array([[*state, spin]], dtype=float)
    initial_omega = None if omega is None or omega[0] is None else np.array([omega], dtype=float)
    result = simulate(platform, start, duration, model=model, plant=plant, engine=engine, dt=dt, sliding=sliding,
                      omega=initial_omega)
    if out is not None:
        _write_csv(out, result, quaternion)
    summary = result.summary()
    summary["preset"] = platform.name
    summary["initial_state"] = start[0]
    if out is not None:
        summary["csv"] = str(out)
    summary["run_folder"] = str(_save_run(root, platform, result, summary, plot))
    if plot is not None:
        summary["plot"] = str(plot)
    if json_output:
        print_json(summary)
        return
    final = result.states[-1, 0]
    z = float(result.positions3[-1, 0, 2])
    rows = [
        ("model / plant / engine", f"{model} / {plant} / {engine}", "text"),
        ("samples", len(result.t), "count"),
        ("final x, y, z", f"{final[0] * 1e3:.2f}, {final[1] * 1e3:.2f}, {z * 1e3:.2f}", "mm"),
        ("final vx, vy", f"{final[2] * 1e3:.1f}, {final[3] * 1e3:.1f}", "mm/s"),
        ("final spin s", float(final[4]), "rad/s"),
        ("energy start / end", f"{result.energy[0, 0]:.6g} / {result.energy[-1, 0]:.6g}", "J"),
        ("escaped",
         ("yes" if result.escaped[0] else "no") + (f" at t = {result.escape_time[0]:.3f} s" if result.escaped[0]
                                                   else ""), "yes/no"),
        ("max slip ratio (demand / mu_s)", float(result.max_slip_ratio[0]), ""),
        ("sliding (time, slides / grips)", f"{1e3 * float(summary['sliding_time'][0]):.1f} ms, "
         f"{sum(e.kind == 'slide' for e in result.events)} / {sum(e.kind == 'grip' for e in result.events)}", ""),
        ("friction work while sliding", f"{1e3 * float(result.friction_work[-1, 0]):.4g}", "mJ"),
    ]
    if out is not None:
        rows.append(("CSV (SI)", str(out), "path"))
    print_table("free motion", rows)
    console.print(f"run folder: {summary['run_folder']}")
    if plot is not None:
        console.print(f"plot written to {plot}")


def _save_run(root, platform, result, summary: dict, plot: Path | None) -> Path:
    """The free motion's run folder: a ``plant`` channel (SI), metrics.json, summary.png (and --plot)."""
    from magman.io import RunLog
    from magman.viz.dynamics_figures import plot_free_motion

    points = result.positions3[:, 0]
    meta = {"scenario": "free", "model": result.model, "plant": result.plant, "engine": result.engine,
            "initial_state": summary["initial_state"]}
    with RunLog.create(root, name="free", platform=platform, meta=meta) as log:
        columns = ("t", "x", "y", "vx", "vy", "s", "z", "energy")
        data = np.column_stack([result.t, *result.states[:, 0, :].T, points[:, 2], result.energy[:, 0]])
        log.channel("plant", columns).extend(data)
        log.write_metrics({k: v for k, v in summary.items() if k not in ("events", "final_states")})
        figure = plot_free_motion(platform, result, title=f"free motion on {platform.name} ({result.model} model)")
        log.save_figure(figure, "summary")
        if plot is not None:
            plot.parent.mkdir(parents=True, exist_ok=True)
            figure.savefig(plot, dpi=120)
        return log.folder


def _write_csv(path: Path, result, quaternion: bool) -> None:
    path = Path(path)
    if path.parent and not path.parent.exists():
        raise MagmanError(f"--out {path}: folder {path.parent} does not exist")
    points = result.positions3[:, 0]
    columns = ["t", "x", "y", "z", "vx", "vy", "s", "energy", "sliding"]
    data = [result.t, points[:, 0], points[:, 1], points[:, 2], *result.states[:, 0, 2:5].T, result.energy[:, 0],
            result.sliding[:, 0].astype(float)]
    if quaternion:
        q = result.quaternions()[:, 0]
        columns += ["qw", "qx", "qy", "qz"]
        data += list(q.T)
    table = np.column_stack(data)
    with path.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(columns)
        for row in table:
            writer.writerow([repr(float(v)) if c != "sliding" else str(int(v)) for c, v in zip(columns, row)])


@figures_app.command("thesis-ch3")
def thesis_ch3(
    out: Path = typer.Option(..., "--out", help="Folder for the PNG files and their captions."),
    preset: str = typer.Option("filip2015", "--preset", help="Preset name or platform TOML file."),
    json_output: bool = typer.Option(False, "--json", help="Print the written files as JSON."),
) -> None:
    """Thesis Figs. 3.2 (responses), 3.3 (star-shaped path), 3.4 (verification), 3.5 (exact vs simplified)."""
    from magman.viz.dynamics_figures import write_thesis_ch3
    from magman.viz.thesis_results import write_ch3

    from .progress import progress_bar

    platform = config.load(preset)
    with progress_bar("thesis chapter 3 figures") as report:
        written = write_thesis_ch3(platform, out, progress=report) + write_ch3(platform, out)
    print_written(written, json_output)


@figures_app.command("sliding")
def sliding_figure(
    out: Path = typer.Option(..., "--out", help="Folder for the PNG file and its caption."),
    preset: str = typer.Option("filip2015", "--preset", help="Preset name or platform TOML file."),
    json_output: bool = typer.Option(False, "--json", help="Print the written files as JSON."),
) -> None:
    """A slide-then-roll trajectory: the level-plane closed form, a slide up the rim, the energy budget."""
    from magman.viz.sliding_figures import write_sliding

    platform = config.load(preset)
    written = write_sliding(platform, out)
    print_written(written, json_output)
