"""Study plumbing (fast) and the issue's 100-seed targets (slow)."""

import json

import numpy as np
import pytest

import magman.config as config
from magman.cli.study_cmd import _mismatch, _parse_shard, merge_study
from magman.errors import MagmanError


def test_parse_plant_and_shard():
    mismatch = _mismatch("sync2", ["mass_scale=0.8", "b=0.12"])
    assert mismatch.mass_scale == 0.8 and mismatch.b == 0.12
    assert mismatch.drop == 0.02  # the several-ball scenarios' camera drops frames unless told otherwise
    with pytest.raises(MagmanError):
        _mismatch("sync2", ["colour=3"])
    with pytest.raises(MagmanError):
        _mismatch("sync2", ["mass_scale=heavy"])
    assert _parse_shard("1/4") == (1, 4)
    for bad in ("4/4", "x", "1/0"):
        with pytest.raises(MagmanError):
            _parse_shard(bad)


def test_merge_study_writes_table_summary_and_histograms(tmp_path):
    seeds = tmp_path / "seeds"
    seeds.mkdir()
    for seed, (ok, err, dist) in enumerate([(True, 2.5, 0.031), (False, None, 0.019), (True, 3.0, 0.045)]):
        record = {"seed": seed, "success": ok, "collisions": 0 if ok else 1, "min_distance": dist,
                  "sync_time": 4.0 if ok else None, "phase_error_deg": err, "coil_mean": 0.07,
                  "amplitude_m": [0.07, 0.072]}
        (seeds / f"sync2-{seed:05d}.json").write_text(json.dumps(record))
    rows, summary = merge_study(tmp_path, "sync2")
    assert summary["seeds"] == 3 and summary["success"] == 2 and summary["contact_free"] == 2
    assert summary["synchronized_15s"] == 2
    assert summary["min_distance_min"] == pytest.approx(0.019)
    assert (tmp_path / "sync2-histograms.png").stat().st_size > 1000
    table = (tmp_path / "sync2-table.csv").read_text().splitlines()
    assert len(table) == 4 and table[0].startswith("seed,success")


@pytest.mark.slow
@pytest.mark.parametrize("plant", [[], ["mass_scale=0.8"], ["mass_scale=1.2"], ["force_scale=0.8"],
                                   ["force_scale=1.2"]])
def test_several_ball_targets_100_seeds(plant):
    """The several-ball targets: sync2 and sync3 >= 95/100 synchronized within 15 s and held 60 s
    without contact; swap >= 99/100 without contact; nominal and with mass / force constant +-20 %
    in the plant."""
    from concurrent.futures import ProcessPoolExecutor

    from magman.cli.study_cmd import run_job

    jobs = [{"scenario": s, "preset": "filip2015-small-ball", "seed": seed, "plant": plant}
            for s in ("sync2", "sync3", "swap") for seed in range(100)]
    with ProcessPoolExecutor() as pool:
        results = list(pool.map(run_job, jobs))
    for scenario in ("sync2", "sync3"):
        assert sum(r["success"] for r in results if r["scenario"] == scenario) >= 95, scenario
    swap = [r for r in results if r["scenario"] == "swap"]
    assert sum(r["collisions"] == 0 for r in swap) >= 99
    assert np.all(np.isfinite([r["min_distance"] for r in results]))
    assert config.load("filip2015-small-ball").ball.mass == pytest.approx(0.039)
