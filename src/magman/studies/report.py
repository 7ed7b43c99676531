"""The report of a study folder: success per grid cell with Wilson intervals, distributions, trends, worst cases.

Works on a partial study (whatever rows are there). Output: ``REPORT/report.md`` with PNG
figures next to it. Numbers for people are in display units (mm, mm/s, ms, deg); the Parquet
rows stay SI.

* **Success per cell**: k of n episodes passed every criterion, with the 95 % Wilson score
  interval (``scipy.stats.binomtest(...).proportion_ci(method="wilson")``), which stays inside
  [0, 1] and keeps its coverage at k = 0 or k = n, where the normal approximation gives a zero
  width.
* **Distributions**: histogram of each report metric over all episodes, criterion bounds and the
  contact distance (several balls) drawn as lines.
* **Trends**: each report metric (and the success rate) against each swept parameter; grid
  parameters per value (median and quartiles, success with its interval), drawn parameters as
  points (success in quantile bins).
* **Worst cases**: failures first, then by the ranking metric, each with the ``magman simulate``
  command that re-runs it alone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from magman.quantities import METRICS

from .episodes import episode, simulate_command
from .metrics import COUNTS, contact_limit, display, label
from .spec import StudySpec
from .store import StudyFolder

BOOLEAN_METRICS = ("escaped", "success")


def wilson_interval(successes: int, trials: int, confidence: float = 0.95) -> tuple[float, float]:
    """The Wilson score interval of a binomial proportion (NaN, NaN for no trials)."""
    if trials <= 0:
        return math.nan, math.nan
    from scipy.stats import binomtest

    interval = binomtest(int(successes), int(trials)).proportion_ci(confidence, method="wilson")
    return float(interval.low), float(interval.high)


@dataclass
class CellSummary:
    cell: int
    label: str
    episodes: int
    passed: int
    errors: int
    low: float
    high: float

    @property
    def rate(self) -> float:
        return self.passed / self.episodes if self.episodes else math.nan


def format_value(name: str, value) -> str:
    """A parameter or metric value for people: display unit, sensible digits."""
    if isinstance(value, str):
        return value
    if isinstance(value, bool) or value is None:
        return str(value).lower()
    unit, factor = display(name)
    if not math.isfinite(float(value)):
        return "-"
    shown = float(value) * factor
    text = f"{shown:.0f}" if name in COUNTS else f"{shown:.4g}"
    if unit == "x":
        return f"x{text}"
    return f"{text} {unit}" if unit else text


def short(name: str) -> str:
    return name.split(".", 1)[1] if name.startswith(("plant.", "stack.")) else name


def cell_label(spec: StudySpec, cell: int) -> str:
    values = spec.cells[cell]
    parts = [values["label"]] if values.get("label") else []
    grid_keys = set(spec.grid.plant) | set(spec.grid.stack)
    if parts:  # a labelled case: its label, then the grid values
        values = {"plant": {k: v for k, v in values["plant"].items() if k in grid_keys},
                  "stack": {k: v for k, v in values["stack"].items() if k in grid_keys}}
    parts += [f"{key} {format_value('plant.' + key, v)}" for key, v in values["plant"].items()]
    parts += [f"{key} {format_value('stack.' + key, v)}" for key, v in values["stack"].items()]
    return ", ".join(parts) or "nominal"


def report_metrics(spec: StudySpec, columns) -> list[str]:
    chosen = list(spec.report.metrics) or [c.metric for c in spec.criteria]
    out = []
    for name in chosen:
        if name in columns and name not in BOOLEAN_METRICS and name not in out:
            out.append(name)
    return out


def worse_direction(spec: StudySpec, metric: str) -> str:
    """``high`` if larger values of ``metric`` are worse, else ``low``: the spec's ``worst_is``, then a
    criterion with a min bound only (low is worse), then the metric schema's ``worse`` (high for
    errors and times, low for clearances such as ``min_distance``)."""
    if spec.report.worst == metric and spec.report.worst_is:
        return spec.report.worst_is
    for criterion in spec.criteria:
        if criterion.metric == metric and criterion.min is not None and criterion.max is None:
            return "low"
    known = METRICS.get(metric)
    return known.worse if known is not None else "high"


def ranking(spec: StudySpec) -> tuple[str | None, str]:
    """(metric, "high"|"low" is worse) that orders the worst cases."""
    if spec.report.worst is not None:
        return spec.report.worst, worse_direction(spec, spec.report.worst)
    for criterion in spec.criteria:
        if criterion.min is not None or criterion.max is not None:
            return criterion.metric, worse_direction(spec, criterion.metric)
    chosen = [m for m in spec.report.metrics if m not in BOOLEAN_METRICS]
    return (chosen[0], worse_direction(spec, chosen[0])) if chosen else (None, "high")


class StudyData:
    """The rows of a study folder as numpy columns."""

    def __init__(self, folder: StudyFolder):
        self.folder = folder
        self.spec = folder.spec()
        table = folder.table()
        self.count = 0 if table is None else table.num_rows
        self.columns: dict[str, np.ndarray] = {}
        if table is not None:
            table = table.sort_by([("cell", "ascending"), ("seed_index", "ascending")])
            for name in table.column_names:
                column = table.column(name)
                values = column.to_numpy(zero_copy_only=False)
                self.columns[name] = values

    def __getitem__(self, name: str) -> np.ndarray:
        return self.columns[name]

    def numeric(self, name: str) -> np.ndarray:
        values = self.columns[name]
        try:
            return np.asarray(values, dtype=float)
        except (TypeError, ValueError):
            return np.array([np.nan if v is None else float(v) for v in values])

    def cells(self) -> list[CellSummary]:
        out = []
        cell = self.numeric("cell").astype(int) if self.count else np.zeros(0, int)
        passed = np.asarray(self.columns.get("passed", np.zeros(0)), dtype=bool)
        errors = np.array([bool(e) for e in self.columns.get("error", [])], dtype=bool)
        for index in range(len(self.spec.cells)):
            mine = cell == index
            n, k = int(mine.sum()), int(passed[mine].sum()) if self.count else 0
            low, high = wilson_interval(k, n)
            out.append(CellSummary(index, cell_label(self.spec, index), n, k,
                                   int(errors[mine].sum()) if self.count else 0, low, high))
        return out


# --------------------------------------------------------------------------- figures
def _limits(spec: StudySpec, metric: str) -> list[tuple[float, str]]:
    """Lines worth drawing on a metric's axis (SI): criterion bounds, the contact distance."""
    lines = []
    for criterion in spec.criteria:
        if criterion.metric == metric:
            if criterion.min is not None:
                lines.append((criterion.min, f"criterion min {format_value(metric, criterion.min)}"))
            if criterion.max is not None:
                lines.append((criterion.max, f"criterion max {format_value(metric, criterion.max)}"))
    if spec.scenario in ("sync2", "sync3") and metric in ("sync_time", "phase_error_max_deg"):
        from magman.loop.multiball_metrics import PHASE_TOLERANCE_DEG, SYNC_DEADLINE

        lines.append((SYNC_DEADLINE, f"deadline ({SYNC_DEADLINE:g} s)") if metric == "sync_time"
                     else (PHASE_TOLERANCE_DEG, f"tolerance ({PHASE_TOLERANCE_DEG:g} deg)"))
    if metric == "min_distance":
        from magman import config
        from magman.loop.scenarios import get_scenario

        platform = get_scenario(spec.scenario).prepare(config.load(spec.preset_name))
        lines.append(contact_limit(platform))
    return lines


def _integer_axis(axis) -> None:
    from matplotlib.ticker import MaxNLocator

    axis.set_major_locator(MaxNLocator(integer=True))


def distributions_figure(data: StudyData, metrics: list[str]):
    import matplotlib.pyplot as plt

    columns = min(3, len(metrics))
    rows = math.ceil(len(metrics) / columns)
    fig, axes = plt.subplots(rows, columns, figsize=(4.2 * columns, 3.2 * rows), squeeze=False)
    for ax, metric in zip(axes.flat, metrics):
        unit, factor = display(metric)
        values = data.numeric(metric)
        finite = values[np.isfinite(values)] * factor
        missing = int((~np.isfinite(values)).sum())
        limits = _limits(data.spec, metric)
        constant = bool(finite.size) and not limits and finite.min() == finite.max()
        if constant:
            # one value in every episode: a bar of width zero says less than the words
            ax.text(0.5, 0.5, f"every episode: {finite[0]:.4g} {unit}".rstrip(), transform=ax.transAxes,
                    ha="center", va="center", fontsize=10)
        elif finite.size:
            if metric in COUNTS:
                edges = np.arange(np.floor(finite.min()) - 0.5, np.ceil(finite.max()) + 1.5)
            else:
                span = [finite.min(), finite.max()] + [v * factor for v, _ in limits]
                edges = np.histogram_bin_edges(finite, bins=min(40, max(8, int(np.sqrt(finite.size)) + 1)),
                                               range=(min(span), max(span)) if max(span) > min(span) else None)
            ax.hist(finite, bins=edges, color="tab:blue", alpha=0.8)
        for value, text in limits:
            ax.axvline(value * factor, color="tab:red", linestyle="--", linewidth=1.2, label=text)
        if limits:
            ax.legend(fontsize=7, loc="best")
        title = metric + (f" ({missing} without a value)" if missing else "")
        ax.set_title(title, fontsize=9)
        ax.set_xlabel(label(metric))
        ax.set_ylabel("episodes")
        _integer_axis(ax.yaxis)
        if constant:
            ax.set_xticks([])
            ax.yaxis.set_visible(False)
    for ax in list(axes.flat)[len(metrics):]:
        ax.set_visible(False)
    fig.suptitle(f"{data.spec.name}: distributions over {data.count} episodes", fontsize=10)
    fig.tight_layout()
    return fig


def _bins(values: np.ndarray, count: int = 8) -> list[np.ndarray]:
    """Masks of quantile bins of a drawn parameter."""
    edges = np.unique(np.quantile(values, np.linspace(0, 1, count + 1)))
    index = np.clip(np.searchsorted(edges, values, side="right") - 1, 0, len(edges) - 2)
    return [mask for mask in (index == i for i in range(len(edges) - 1)) if mask.any()]


def trend_figure(data: StudyData, parameter: str, metrics: list[str]):
    """Success rate and each metric against one swept parameter (the other parameters pooled)."""
    import matplotlib.pyplot as plt

    unit, factor = display(parameter)
    raw = data.columns[parameter]
    categorical = raw.dtype.kind in "OUSb"
    passed = np.asarray(data["passed"], dtype=bool)
    grid = parameter.startswith("stack.") or short(parameter) in data.spec.grid.plant
    panels = 1 + len(metrics)
    fig, axes = plt.subplots(1, panels, figsize=(3.8 * panels, 3.4), squeeze=False)
    axes = axes[0]
    if categorical or grid:
        levels = list(dict.fromkeys(raw.tolist()))
        try:
            levels.sort()
        except TypeError:
            pass
        masks = [raw == level for level in levels]
        if categorical:
            x = np.arange(len(levels), dtype=float)
            ticks = [str(level) for level in levels]
        else:
            x = np.array([float(level) * factor for level in levels])
            ticks = None
    else:
        values = data.numeric(parameter)
        masks = _bins(values)
        x = np.array([np.median(values[m]) * factor for m in masks])
        ticks = None
    k = np.array([int(passed[m].sum()) for m in masks])
    n = np.array([int(m.sum()) for m in masks])
    intervals = np.array([wilson_interval(a, b) for a, b in zip(k, n)])
    rate = np.where(n > 0, k / np.maximum(n, 1), np.nan)
    ax = axes[0]
    ax.errorbar(x, 100 * rate, yerr=100 * np.abs(intervals.T - rate), fmt="o-", capsize=3, color="tab:green")
    ax.set_ylim(-3, 103)
    ax.set_ylabel("passed (%), 95 % Wilson interval")
    ax.set_title("success" + ("" if grid or categorical else " (quantile bins)"), fontsize=9)
    for xi, ni in zip(x, n):
        ax.annotate(f"n={ni}", (xi, 2), fontsize=7, ha="center", color="0.35")
    for ax_metric, metric in zip(axes[1:], metrics):
        m_unit, m_factor = display(metric)
        y = data.numeric(metric) * m_factor
        xs = data.numeric(parameter) * factor if not categorical else None
        if grid or categorical:
            med = [np.nanmedian(y[m]) if np.isfinite(y[m]).any() else np.nan for m in masks]
            q1 = [np.nanpercentile(y[m], 25) if np.isfinite(y[m]).any() else np.nan for m in masks]
            q3 = [np.nanpercentile(y[m], 75) if np.isfinite(y[m]).any() else np.nan for m in masks]
            rng = np.random.default_rng(0)
            spread = 0.02 * (np.ptp(x) if np.ptp(x) > 0 else 1.0)
            for xi, m in zip(x, masks):
                ax_metric.plot(xi + rng.uniform(-spread, spread, int(m.sum())), y[m], ".", color="0.6", alpha=0.5,
                               markersize=3)
            ax_metric.errorbar(x, med, yerr=[np.subtract(med, q1), np.subtract(q3, med)], fmt="o-", capsize=3,
                               color="tab:blue", label="median, quartiles")
        else:
            ax_metric.plot(xs, y, ".", color="tab:blue", alpha=0.5, markersize=3)
        for value, text in _limits(data.spec, metric):
            ax_metric.axhline(value * m_factor, color="tab:red", linestyle="--", linewidth=1.2, label=text)
        ax_metric.set_ylabel(label(metric))
        ax_metric.set_title(metric, fontsize=9)
        if ax_metric.get_legend_handles_labels()[0]:
            ax_metric.legend(fontsize=7, loc="best")
    for ax in axes:
        ax.set_xlabel(f"{short(parameter)} ({unit})" if unit and unit != "x" else
                      f"{short(parameter)}" + (" (factor)" if unit == "x" else ""))
        if ticks is not None:
            ax.set_xticks(x, ticks)
    fig.suptitle(f"{data.spec.name}: against {short(parameter)}", fontsize=10)
    fig.tight_layout()
    return fig


def cells_figure(data: StudyData, cells: list[CellSummary]):
    """Success rate per cell with its Wilson interval (studies of several cells)."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 0.9 + 0.32 * len(cells)))
    y = np.arange(len(cells))
    rate = np.array([c.rate for c in cells])
    low = np.array([c.low for c in cells])
    high = np.array([c.high for c in cells])
    ax.errorbar(100 * rate, y, xerr=[100 * (rate - low), 100 * (high - rate)], fmt="o", capsize=3,
                color="tab:green")
    ax.set_yticks(y, [f"{c.label}  ({c.passed}/{c.episodes})" for c in cells], fontsize=8)
    ax.invert_yaxis()
    ax.set_xlim(-2, 102)
    ax.set_xlabel("episodes passed (%), 95 % Wilson interval")
    ax.set_title(f"{data.spec.name}: success per cell", fontsize=10)
    fig.tight_layout()
    return fig


# --------------------------------------------------------------------------- Markdown
def worst_cases(data: StudyData) -> list[dict]:
    if not data.count:
        return []
    metric, worse = ranking(data.spec)
    passed = np.asarray(data["passed"], dtype=bool)
    value = data.numeric(metric) if metric in data.columns else np.full(data.count, np.nan)
    badness = np.where(np.isfinite(value), value if worse == "high" else -value, np.inf)
    order = np.lexsort((-badness, passed))  # failures first, then the worst metric
    out = []
    for i in order[:data.spec.report.worst_count]:
        cell, index = int(data["cell"][i]), int(data["seed_index"][i])
        item = episode(data.spec, cell, index)
        out.append({"cell": cell, "index": index, "seed": item.seed, "passed": bool(passed[i]),
                    "metric": metric, "value": value[i], "command": simulate_command(data.spec, item),
                    "error": str(data.columns.get("error", [""] * data.count)[i] or "")})
    return out


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return lines


def _tables(header: list[str], rows: list[list[str]], width: int = 80) -> list[str]:
    """Markdown tables of at most ``width`` characters a line: the first column repeated, the others split."""
    def line_width(columns):
        return max(len("| " + " | ".join(r[c] for c in columns) + " |") for r in [header, *rows])

    groups, current = [], []
    for column in range(1, len(header)):
        if current and line_width([0, *current, column]) > width:
            groups.append(current)
            current = []
        current.append(column)
    if current:
        groups.append(current)
    lines: list[str] = []
    for group in groups:
        if lines:
            lines.append("")
        lines += _table([header[0], *(header[c] for c in group)], [[r[0], *(r[c] for c in group)] for r in rows])
    return lines


def write_report(root: Path, out: Path | None = None) -> Path:
    """Write the report of study folder ``root`` into ``out`` (default ``root/report``); returns report.md."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder = StudyFolder.existing(root)
    data = StudyData(folder)
    spec = data.spec
    out = Path(out) if out is not None else Path(root) / "report"
    out.mkdir(parents=True, exist_ok=True)
    cells = data.cells()
    planned = spec.seed_count() * len(spec.cells)
    lines = [f"# Study {spec.name}", ""]
    if spec.description:
        lines += [spec.description, ""]
    lines += [f"- scenario `{spec.scenario}`, preset `{spec.preset_name}`, {spec.scenario_duration:g} s per episode",
              f"- success: {spec.criteria_text()}",
              f"- episodes: {data.count} of {planned} planned ({len(spec.cells)} cells x {spec.seed_count()} seeds)"
              + (" - partial" if data.count < planned else ""),
              f"- spec hash `{spec.spec_hash()}`"]
    if data.count:
        versions = sorted(set(map(str, data["magman_version"])))
        commits = sorted({str(c)[:12] or "unknown" for c in data["git_commit"]})
        wall = data.numeric("wall_time")
        lines += [f"- magman {', '.join(versions)}; commits {', '.join(commits)}",
                  f"- episode wall time: median {np.median(wall):.2f} s, total {wall.sum() / 3600:.2f} h"]
        errors = int(sum(bool(e) for e in data["error"]))
        if errors:
            lines.append(f"- {errors} episodes raised an error (counted as failed; see worst cases)")
    lines += ["", "## Success per cell (95 % Wilson interval)", ""]
    rows = [[c.label, str(c.episodes), str(c.passed),
             "-" if not c.episodes else f"{100 * c.rate:.1f} %",
             "-" if not c.episodes else f"{100 * c.low:.1f}-{100 * c.high:.1f} %"] for c in cells]
    lines += _table(["cell", "n", "passed", "rate", "95 % interval"], rows)
    figures: list[tuple[str, str]] = []
    if data.count:
        metrics = report_metrics(spec, data.columns)
        if len(cells) > 1:
            figures.append(("success per cell", _save(cells_figure(data, cells), out / "cells.png", plt)))
        if metrics:
            figures.append(("distributions", _save(distributions_figure(data, metrics), out / "distributions.png",
                                                   plt)))
        for parameter in spec.swept:
            if parameter in data.columns:
                name = f"trend-{short(parameter)}.png"
                figures.append((f"against {short(parameter)}",
                                _save(trend_figure(data, parameter, metrics), out / name, plt)))
        if metrics:
            lines += ["", "## Metrics per cell (median, worst)", ""]
            metric_rows = []
            cell_column = data.numeric("cell").astype(int)
            for c in cells:
                mine = cell_column == c.cell
                row = [c.label]
                for metric in metrics:
                    v = data.numeric(metric)[mine]
                    v = v[np.isfinite(v)]
                    if not v.size:
                        row.append("-")
                        continue
                    worst = v.max() if worse_direction(spec, metric) == "high" else v.min()
                    row.append(f"{format_value(metric, float(np.median(v)))} / {format_value(metric, float(worst))}")
                metric_rows.append(row)
            lines += _tables(["cell", *metrics], metric_rows)
    for title, name in figures:
        lines += ["", f"## {title[0].upper() + title[1:]}", "", f"![{title}]({name})"]
    worst = worst_cases(data)
    if worst:
        metric = worst[0]["metric"]
        lines += ["", f"## Worst cases (failures first, then by {metric})", ""]
        for case in worst:
            state = "passed" if case["passed"] else "FAILED"
            value = format_value(metric, case["value"]) if metric else "-"
            lines.append(f"- cell {case['cell']} ({cell_label(spec, case['cell'])}), seed index {case['index']}: "
                         f"{state}, {metric} {value}" + (f", error: {case['error']}" if case["error"] else ""))
            lines += ["", "  ```", f"  {case['command']}", "  ```", ""]
    path = out / "report.md"
    path.write_text("\n".join(lines).rstrip() + "\n")
    return path


def _save(fig, path: Path, plt) -> str:
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path.name
