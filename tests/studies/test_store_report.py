"""The study folder (whole files, no duplicates, refusal of another spec) and the report, on written rows."""

from __future__ import annotations

import math

import numpy as np
import pytest

from magman.errors import MagmanError
from magman.studies import StudyFolder, episode
from magman.studies.report import worse_direction, wilson_interval, write_report


def _rows(spec, pairs, rng):
    rows = []
    for cell, index in pairs:
        item = episode(spec, cell, index)
        cross = float(rng.uniform(0.0005, 0.0025))
        rows.append({"key": item.key, "cell": cell, "seed_index": index, "seed": item.seed,
                     "plant.mass_scale": item.plant["mass_scale"], "plant.latency": item.plant["latency"],
                     "escaped": False, "cross_rms": cross, "passed": cross <= 0.002, "error": "",
                     "wall_time": 0.1, "magman_version": "0.1.0", "git_commit": "abc", "host": "h", "pid": 1,
                     "spec_hash": spec.spec_hash()})
    return rows


def test_wilson_interval_is_the_score_interval():
    def closed_form(k, n, z=1.959963984540054):
        p = k / n
        centre = (p + z * z / (2 * n)) / (1 + z * z / n)
        half = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
        return centre - half, centre + half

    for k, n in [(0, 10), (10, 10), (95, 100), (3, 7)]:
        assert wilson_interval(k, n) == pytest.approx(closed_form(k, n), abs=1e-9)
    assert all(math.isnan(v) for v in wilson_interval(0, 0))


def test_parts_merge_without_duplicates_and_another_spec_is_refused(tmp_path, tiny_spec):
    spec, text = tiny_spec
    folder = StudyFolder.for_spec(tmp_path / "s", spec, text)
    rng = np.random.default_rng(0)
    folder.append(_rows(spec, [(0, 0), (1, 0)], rng))
    folder.append(_rows(spec, [(0, 1)], rng))
    parts = {p.name: p.read_bytes() for p in folder.results.glob("part-*.parquet")}
    merged = folder.merge()
    assert merged is not None and folder.done_keys() == {0, 1 << 32, 1}
    assert not list(folder.results.glob("part-*.parquet"))
    # a kill between writing the merged file and deleting its parts: the parts must not count twice
    for name, data in parts.items():
        (folder.results / name).write_bytes(data)
    folder.append(_rows(spec, [(1, 1)], rng))
    assert folder.table().num_rows == 4 and len(folder.done_keys()) == 4
    other = spec.model_copy(update={"entropy": 99})
    with pytest.raises(MagmanError, match="not this spec"):
        StudyFolder.for_spec(tmp_path / "s", other, text)
    (tmp_path / "busy").mkdir()
    (tmp_path / "busy" / "notes.txt").write_text("mine")
    with pytest.raises(MagmanError, match="not a study folder"):
        StudyFolder.for_spec(tmp_path / "busy", spec, text)


def test_report_of_a_partial_study(tmp_path, tiny_spec):
    spec, text = tiny_spec
    folder = StudyFolder.for_spec(tmp_path / "s", spec, text)
    folder.append(_rows(spec, [(0, 0), (1, 0), (0, 1), (1, 1), (0, 2)], np.random.default_rng(3)))
    path = write_report(tmp_path / "s", tmp_path / "report")
    text = path.read_text()
    assert "episodes: 5 of 6 planned" in text and "partial" in text
    assert "| mass_scale x0.9 | 3 |" in text and "| mass_scale x1.1 | 2 |" in text
    assert text.count("magman simulate oscillate-natural") == 5
    for name in ("cells.png", "distributions.png", "trend-mass_scale.png", "trend-latency.png"):
        assert (tmp_path / "report" / name).stat().st_size > 5000
    assert max(len(line) for line in text.splitlines() if line.startswith("|")) <= 80


def test_worst_is_the_low_end_for_clearances_and_the_high_end_for_errors(tiny_spec):
    spec, _ = tiny_spec
    assert worse_direction(spec, "cross_rms") == "high"  # the spec's max bound
    assert worse_direction(spec, "sync_time") == "high"  # the schema: a time
    assert worse_direction(spec, "min_distance") == "low"  # the schema: a clearance
    assert worse_direction(spec, "held_time") == "low"
    assert worse_direction(spec, "a_column_of_my_own") == "high"
    chosen = spec.model_copy(update={"report": spec.report.model_copy(update={"worst": "min_distance",
                                                                             "worst_is": "high"})})
    assert worse_direction(chosen, "min_distance") == "high"  # the spec's own choice wins
