"""Seeded studies of the several-ball scenarios: ``magman study sync2|sync3|swap``.

A study is a set of independent seeded jobs. Each job's inputs are its command-line arguments
and its output is one JSON file ``<out>/seeds/<scenario>-<seed>.json``; finished seeds are
skipped, so a study resumes after an interruption, and ``--shard i/n`` runs the seeds with
seed % n == i, so n machines can share a study folder (or their folders can be copied together);
``--merge-only`` then builds the table (CSV), the summary and the histograms from whatever seed
files are there.
"""

from __future__ import annotations

import csv
import json
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np
import typer

from magman.errors import MagmanError

from .groups import study_app
from .output import console, print_json, print_table, to_json

DEFAULT_PRESET = "filip2015-small-ball"


def _mismatch(scenario: str, items: list[str] | None):
    """The plant side of a study's runs: the scenario's default changed by ``--plant key=value`` items."""
    from magman.loop.plant_options import parse_plant_options
    from magman.loop.scenarios import get_scenario

    return parse_plant_options(items or [], get_scenario(scenario).mismatch)


def run_job(job: dict) -> dict:
    """One seeded run (a study's unit of work, picklable in and out): returns the metrics."""
    from magman import config
    from magman.loop.scenarios import run_scenario

    result = run_scenario(job["scenario"], config.load(job["preset"]), seed=job["seed"], duration=job.get("duration"),
                          mismatch=_mismatch(job["scenario"], job.get("plant")))
    metrics = dict(result.metrics)
    metrics["preset"] = job["preset"]
    metrics["plant"] = list(job.get("plant") or [])
    out = job.get("out")
    if out:
        path = Path(out) / "seeds" / f"{job['scenario']}-{job['seed']:05d}.json"
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp")
        tmp.write_text(to_json(metrics))
        tmp.replace(path)  # a killed job never leaves a half-written seed file
    return metrics


def _parse_shard(shard: str | None) -> tuple[int, int]:
    if not shard:
        return 0, 1
    try:
        i, n = (int(x) for x in shard.split("/"))
    except ValueError:
        raise MagmanError(f"--shard {shard!r}: expected i/n, e.g. 0/4") from None
    if not (n >= 1 and 0 <= i < n):
        raise MagmanError(f"--shard {shard!r}: need 0 <= i < n")
    return i, n


def merge_study(out: Path, scenario: str) -> tuple[list[dict], dict]:
    """Read every seed file of a study folder, write table.csv, summary.json and histograms.png."""
    files = sorted((out / "seeds").glob(f"{scenario}-*.json"))
    rows = [json.loads(f.read_text()) for f in files]
    if not rows:
        raise MagmanError(f"{out}: no seed files of {scenario} to merge")
    columns = ["seed", "success", "collisions", "min_distance", "sync_time", "phase_error_deg", "phase_error_max_deg",
               "held_time", "coil_mean", "escaped", "final_error"]
    columns = [c for c in columns if any(c in r for r in rows)]
    with open(out / f"{scenario}-table.csv", "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(columns + ["amplitude_m"])
        for r in rows:
            writer.writerow([r.get(c) for c in columns]
                            + [" ".join(f"{a:.4f}" for a in r.get("amplitude_m") or [] if a is not None)])
    def values(key):
        return np.array([np.nan if r.get(key) is None else float(r[key]) for r in rows])
    summary = {
        "scenario": scenario,
        "seeds": len(rows),
        "success": int(sum(bool(r.get("success")) for r in rows)),
        "contact_free": int(sum(r.get("collisions", 1) == 0 for r in rows)),
        "min_distance_min": float(np.nanmin(values("min_distance"))),
        "coil_mean": float(np.nanmean(values("coil_mean"))),
    }
    if scenario != "swap":
        st = values("sync_time")
        summary.update(
            synchronized_15s=int(np.sum(st <= 15.0)),
            sync_time_median=float(np.nanmedian(st)) if np.isfinite(st).any() else None,
            phase_error_median_deg=(float(np.nanmedian(values("phase_error_deg")))
                                    if np.isfinite(values("phase_error_deg")).any() else None),
        )
    (out / f"{scenario}-summary.json").write_text(to_json(summary))
    import matplotlib.pyplot as plt

    from magman.viz.multiball_figures import study_histograms

    fig = study_histograms(rows, title=f"{scenario}: {summary['success']}/{len(rows)} succeeded")
    fig.savefig(out / f"{scenario}-histograms.png", dpi=110)
    plt.close(fig)
    return rows, summary


def _study(scenario: str, seeds: int, first_seed: int, workers: int, out: Path, shard: str | None, merge_only: bool,
           preset: str, duration: float | None, plant: list[str] | None, as_json: bool) -> None:
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn, TimeRemainingColumn

    _mismatch(scenario, plant)  # a bad --plant item is refused before anything runs
    out.mkdir(parents=True, exist_ok=True)
    if not merge_only:
        if seeds < 1:
            raise MagmanError(f"--seeds {seeds}: must be >= 1")
        index, count = _parse_shard(shard)
        todo = [s for s in range(first_seed, first_seed + seeds) if s % count == index
                and not (out / "seeds" / f"{scenario}-{s:05d}.json").exists()]
        jobs = [{"scenario": scenario, "preset": preset, "seed": s, "duration": duration, "plant": list(plant or []),
                 "out": str(out)} for s in todo]
        columns = ("[progress.description]{task.description}", BarColumn(), MofNCompleteColumn(),
                   TimeElapsedColumn(), TimeRemainingColumn())
        with Progress(*columns, console=console, transient=as_json) as progress:
            task = progress.add_task(f"{scenario} seeds", total=len(jobs))
            if workers <= 1:
                for job in jobs:
                    run_job(job)
                    progress.advance(task)
            else:
                with ProcessPoolExecutor(max_workers=workers) as pool:
                    futures = [pool.submit(run_job, job) for job in jobs]
                    for future in as_completed(futures):
                        future.result()
                        progress.advance(task)
    rows, summary = merge_study(out, scenario)
    if as_json:
        print_json(summary)
        return
    _print_seed_table(scenario, rows)
    print_table(f"study {scenario}: {out}", [(k, v, "") for k, v in summary.items()])


def _print_seed_table(scenario: str, rows: list[dict]) -> None:
    """The per-seed table (the CSV's main columns) for people."""
    from rich.table import Table

    keys = ["seed", "success", "collisions", "min_distance"]
    keys += ["final_error"] if scenario == "swap" else ["sync_time", "phase_error_deg", "held_time"]
    keys.append("coil_mean")
    table = Table(title=f"{scenario}: {len(rows)} seeds")
    for key in keys:
        table.add_column(key, justify="right")
    for r in rows:
        table.add_row(*("-" if r.get(k) is None else f"{r[k]:.4g}" if isinstance(r[k], float) else str(r[k])
                        for k in keys))
    console.print(table)


def _register(scenario: str) -> None:
    @study_app.command(scenario, help=f"Seeded study of {scenario}: table, summary, histograms.")
    def study_command(
        seeds: int = typer.Option(100, "--seeds", help="Number of seeds."),
        first_seed: int = typer.Option(0, "--first-seed", help="First seed."),
        workers: int = typer.Option(1, "--workers", help="Parallel worker processes."),
        out: Path = typer.Option(Path(f"study-{scenario}"), "--out", help="Study folder (seed files, table, figures)."),
        shard: str = typer.Option(None, "--shard", help="Run only seeds with seed % n == i (i/n)."),
        merge_only: bool = typer.Option(False, "--merge-only", help="Only merge the seed files in --out."),
        preset: str = typer.Option(DEFAULT_PRESET, "--preset", help="Platform preset."),
        duration: float = typer.Option(None, "--duration", help="Simulated time per seed (s)."),
        plant: list[str] = typer.Option(None, "--plant", help="Plant-only change key=value (as for magman simulate)."),
        as_json: bool = typer.Option(False, "--json", help="Print the summary as JSON."),
    ) -> None:
        _study(scenario, seeds, first_seed, workers, out, shard, merge_only, preset, duration, plant, as_json)


for _name in ("sync2", "sync3", "swap"):
    _register(_name)
