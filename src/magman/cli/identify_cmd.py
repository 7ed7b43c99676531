"""`magman verify` (the model against a measured run, thesis §3.7) and `magman identify` (fit the plant)."""

from __future__ import annotations

from pathlib import Path

import typer


from .groups import app
from .output import console, print_json
from .validation import checked


def _logs(runs: list[str], csv_files: list[Path], preset: str | None):
    from magman.identify import load_logs

    return load_logs(runs, csv_files, preset=preset)


@app.command("verify")
def verify_command(
    runs: list[str] = typer.Argument(None, help="Run folders (path, name or 'latest'); or use --csv."),
    csv_files: list[Path] = typer.Option([], "--csv", help="CSV log t,x,y,i0..i15 (repeatable)."),
    preset: str | None = typer.Option(None, "--preset", help="Platform (preset or TOML) instead of the run's own."),
    window: float = typer.Option(0.5, "--window", callback=checked("window"), help="Window length (s)."),
    estimate_frames: int = typer.Option(6, "--estimate-frames", callback=checked("estimate-frames"),
                                         help="Frames that estimate each window's start."),
    plot: Path | None = typer.Option(None, "--plot", help="Write thesis Fig. 3.4 for this log to a PNG."),
    json_output: bool = typer.Option(False, "--json", help="Print the per-window and overall errors as JSON."),
) -> None:
    """The model (config's plant parameters, logged currents) from estimated start states against the measurement."""
    from magman.identify import verify

    logs = _logs(runs or [], csv_files, preset)
    check = verify(logs, window=window, estimate_frames=estimate_frames)
    summary = check.summary()
    if plot is not None:
        from magman.viz.identify_figures import plot_verification

        plot.parent.mkdir(parents=True, exist_ok=True)
        plot_verification(check).savefig(plot, dpi=110)
        summary["plot"] = str(plot)
    if json_output:
        print_json(summary)
        return
    from rich.table import Table

    table = Table(title=f"model vs measurement: {summary['windows']} windows of {window:g} s")
    for column in ("start (s)", "RMS (mm)", "max (mm)", "at end (mm)"):
        table.add_column(column, justify="right")
    rows = summary["per_window"]
    shown = rows if len(rows) <= 12 else rows[:6] + rows[-6:]
    for row in shown:
        table.add_row(f"{row['start']:.2f}", f"{1e3 * row['rms']:.2f}", f"{1e3 * row['max']:.2f}",
                      f"{1e3 * row['final']:.2f}")
    console.print(table)
    if len(rows) > 12:
        console.print(f"({len(rows) - 12} windows not shown; --json lists all)")
    console.print(f"overall RMS {1e3 * summary['rms']:.2f} mm, median window {1e3 * summary['rms_median_window']:.2f} "
                  f"mm, largest {1e3 * summary['max']:.2f} mm")
    if plot is not None:
        console.print(f"figure: {plot}")


@app.command("identify")
def identify_command(
    runs: list[str] = typer.Argument(None, help="Run folders (path, name or 'latest'); or use --csv."),
    csv_files: list[Path] = typer.Option([], "--csv", help="CSV log t,x,y,i0..i15 (repeatable)."),
    preset: str | None = typer.Option(None, "--preset", help="Platform (preset or TOML) instead of the run's own."),
    fit: str = typer.Option(",".join(("viscous_drag", "rolling_resistance", "force_scale", "tilt_deg",
                                      "tilt_azimuth_deg", "latency")), "--fit",
                            help="Parameters: viscous_drag, rolling_resistance, force_scale, tilt_deg, "
                                 "tilt_azimuth_deg, latency, force_constant, field_a, field_b, coil_law."),
    window: float = typer.Option(0.5, "--window", callback=checked("window"),
                                 help="Window length (s) of the multiple shooting."),
    out: Path | None = typer.Option(None, "--out", help="Folder for the report (JSON, TOML, figures)."),
    json_output: bool = typer.Option(False, "--json", help="Print the result as JSON."),
) -> None:
    """Fit plant parameters to measured runs (multiple shooting), with standard deviations; changes no file."""
    from magman.identify import identify
    from magman.identify.report import parameter_rows, result_json, toml_snippet, write_report

    from magman.identify.parameters import resolve_fit

    names = [n for n in fit.split(",") if n.strip()]
    resolve_fit(names)  # a bad name before any log is read
    logs = _logs(runs or [], csv_files, preset)
    quiet = json_output

    def progress(text: str) -> None:
        if not quiet:
            console.print(f"[dim]{text}[/dim]")

    result = identify(logs, names, window=window, progress=progress)
    written = write_report(result, out) if out is not None else []
    if json_output:
        data = result_json(result)
        if written:
            data["files"] = [str(p) for p in written]
        print_json(data)
        return
    from rich.table import Table

    table = Table(title=f"identified on {result.windows.count} windows of {window:g} s ({result.seconds:.1f} s)")
    for column, justify in (("parameter", "left"), ("value", "right"), ("std", "right"), ("unit", "left"),
                            ("", "left")):
        table.add_column(column, justify=justify)
    for row in parameter_rows(result):
        table.add_row(*row)
    console.print(table)
    console.print(f"RMS model - measurement: {1e3 * result.rms_before:.2f} mm with the configured parameters, "
                  f"{1e3 * result.rms_after:.2f} mm fitted")
    if not result.converged:
        console.print(f"[red]the fit {result.message}[/red]")
    for name, info in result.diagnosis.items():
        if not info["determined"]:
            console.print(f"[yellow]{name} poorly determined: {info['reason']}[/yellow]")
    console.print("TOML for the platform file (nothing was changed):")
    print(toml_snippet(result))
    for path in written:
        console.print(str(path))
