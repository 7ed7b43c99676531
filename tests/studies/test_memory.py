"""The driver's memory stays flat with the study's size (slow: 100 000 synthetic episodes through the real
driver and study folder; the episodes' own work is replaced, the planning, batching and writing are not)."""

from __future__ import annotations

import json
import tracemalloc

import pytest

from magman.studies import StudyFolder, run_study


def synthetic_batch(spec_text: str, pairs):
    """Rows shaped like an oscillate-natural episode's (30 columns), no simulation."""
    spec_hash = json.loads(spec_text)["name"]
    rows = []
    for cell, index in pairs:
        row = {"key": (cell << 32) | index, "cell": cell, "seed_index": index, "seed": index * 7919,
               "plant.mass_scale": 0.9 + 0.2 * cell, "plant.latency": 0.03, "passed": index % 17 != 0,
               "error": "", "wall_time": 0.5, "magman_version": "0.1.0", "git_commit": "0" * 40, "host": "h",
               "pid": 1, "spec_hash": spec_hash,
               "command": f"magman simulate oscillate-natural --preset filip2015 --duration 0.4 --seed {index}"}
        row.update({f"metric_{k}": float(index + k) for k in range(16)})
        rows.append(row)
    return rows


@pytest.mark.slow
def test_driver_memory_is_flat_over_100000_episodes(tmp_path, tiny_spec):
    spec, text = tiny_spec
    peaks = {}
    for seeds in (5_000, 50_000):  # two cells: 10 000 and 100 000 episodes
        tracemalloc.start()
        outcome = run_study(spec, text, tmp_path / str(seeds), local=0, seeds=seeds, worker=synthetic_batch)
        peaks[seeds] = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        assert outcome.ran == 2 * seeds
        assert len(StudyFolder.existing(tmp_path / str(seeds)).done_keys()) == 2 * seeds
    print(f"driver peak: {peaks[5_000] / 1e6:.1f} MB (10 000 episodes), {peaks[50_000] / 1e6:.1f} MB (100 000)")
    assert peaks[50_000] < 1.5 * peaks[5_000]
