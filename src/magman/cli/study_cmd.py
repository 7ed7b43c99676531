"""``magman study check|run|report``: Monte-Carlo studies and parameter sweeps of any scenario (docs/studies.md)."""

from __future__ import annotations

from pathlib import Path

import typer

from magman.errors import MagmanError

from .groups import study_app
from .output import console, print_json


def _spec(path: Path):
    from magman.studies import load_spec

    spec = load_spec(path)
    return spec, path.read_text()


def _cells_table(title: str, cells) -> None:
    from rich.table import Table

    table = Table(title=title)
    table.add_column("cell")
    for name in ("n", "passed", "rate", "95 % Wilson"):
        table.add_column(name, justify="right")
    for c in cells:
        table.add_row(c.label, str(c.episodes), str(c.passed), "-" if not c.episodes else f"{100 * c.rate:.1f} %",
                      "-" if not c.episodes else f"{100 * c.low:.1f}-{100 * c.high:.1f} %")
    console.print(table)


def _cells_json(cells) -> list[dict]:
    return [{"cell": c.label, "episodes": c.episodes, "passed": c.passed, "wilson_low": c.low,
             "wilson_high": c.high} for c in cells]


@study_app.command("check")
def check_command(
    spec_file: Path = typer.Argument(..., help="Study spec (TOML), e.g. studies/sync2-nominal.toml."),
    seeds: int | None = typer.Option(None, "--seeds", help="Seeds per cell instead of the spec's count."),
) -> None:
    """Validate a spec and show its plan (cells, seeds, the first episode's command); runs nothing."""
    from magman.studies import episode, simulate_command

    spec, _ = _spec(spec_file)
    count = spec.seed_count(seeds)
    console.print(f"{spec.name}: {spec.scenario} on {spec.preset_name}, {spec.scenario_duration:g} s per episode, "
                  f"{len(spec.cells)} cells x {count} seeds = {len(spec.cells) * count} episodes")
    console.print(f"success: {spec.criteria_text()}")
    console.print(f"first episode: {simulate_command(spec, episode(spec, 0, 0))}", soft_wrap=True)


@study_app.command("run")
def run_command(
    spec_file: Path = typer.Argument(..., help="Study spec (TOML), e.g. studies/oscillate-natural.toml."),
    local: int | None = typer.Option(None, "--local",
                                     help="Worker processes of a local Dask cluster (default: one per core); "
                                          "0 runs serially in this process."),
    scheduler: str | None = typer.Option(None, "--scheduler", help="Address of a Dask scheduler (tcp://HOST:8786)."),
    seeds: int | None = typer.Option(None, "--seeds", help="Seeds per cell instead of the spec's count."),
    out: Path | None = typer.Option(None, "--out", help="Study folder (default study-NAME); continued if it "
                                                        "holds the same spec."),
    json_output: bool = typer.Option(False, "--json", help="Print the outcome as JSON."),
) -> None:
    """Run (or continue) a study: batches on Dask, one Parquet row per episode, a progress bar."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, \
        TimeRemainingColumn

    from magman.studies import StudyFolder, run_study
    from magman.studies.report import StudyData

    if local is not None and scheduler is not None:
        raise MagmanError("--local and --scheduler: give one of them")
    if local is not None and local < 0:
        raise MagmanError(f"--local {local}: must be >= 0")
    spec, text = _spec(spec_file)
    out = out or Path(f"study-{spec.name}")
    StudyFolder.for_spec(out, spec, text)  # another study's folder is refused before anything starts
    columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
               TextColumn("{task.fields[rate]}"), TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn())
    with Progress(*columns, console=console, transient=json_output, disable=json_output) as bar:
        task = bar.add_task(spec.name, total=None, rate="")

        def progress(done: int, total: int) -> None:
            if bar.tasks[0].total is None:  # the episodes of earlier sessions do not count into the rate
                bar.reset(task, total=total, completed=done, rate="")
                return
            speed = bar.tasks[0].speed
            bar.update(task, completed=done, total=total, rate=f"{speed:.2f} ep/s" if speed else "")

        try:
            outcome = run_study(spec, text, out, local=local, scheduler=scheduler, seeds=seeds, progress=progress)
        except Exception as error:
            if type(error).__name__ == "KilledWorker":
                raise MagmanError(f"a batch killed several workers in turn ({error}); the rows so far are in {out}; "
                                  "run the same command to continue") from None
            raise
    data = StudyData(StudyFolder.existing(out))
    cells = data.cells()
    if json_output:
        print_json({"out": str(out), "total": outcome.total, "already": outcome.already, "ran": outcome.ran,
                    "errors": outcome.errors, "wall_s": outcome.wall, "episode_s": outcome.episode_seconds,
                    "workers": outcome.workers, "batches": outcome.batches,
                    "cells": _cells_json(cells)})
        return
    _cells_table(f"{spec.name}: {data.count} episodes ({outcome.ran} now, {outcome.already} before)", cells)
    if outcome.errors:
        console.print(f"{outcome.errors} episodes raised an error (see the report)")
    console.print(f"study folder: {out}; report: magman study report {out}")


@study_app.command("report")
def report_command(
    folder: Path = typer.Argument(..., help="Study folder (of magman study run; may be partial)."),
    out: Path | None = typer.Option(None, "--out", help="Report folder (default FOLDER/report)."),
    json_output: bool = typer.Option(False, "--json", help="Print the cells and the report's path as JSON."),
) -> None:
    """Success per cell with 95 % Wilson intervals, distributions, trends, worst cases: Markdown + PNG."""
    from magman.studies import StudyFolder
    from magman.studies.report import StudyData, write_report

    path = write_report(folder, out)
    data = StudyData(StudyFolder.existing(folder))
    cells = data.cells()
    if json_output:
        print_json({"report": str(path), "episodes": data.count,
                    "cells": _cells_json(cells)})
        return
    _cells_table(f"{data.spec.name}: {data.count} episodes", cells)
    console.print(f"report: {path}")
