"""The study results kept in the repository (``studies/results/``) still describe the code.

Each committed study's worst episode (by its report's ranking metric) is run again alone, the way
its report line says, and must give the same verdict and its metric within 2 %: a change to the
plant, the controllers or the metrics that moves these results means the studies are run again
(``magman study run studies/NAME.toml --out studies/results/NAME``) and their docs updated.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from magman.studies import StudyFolder, episode, load_spec
from magman.studies.report import worse_direction
from magman.studies.worker import run_episode

RESULTS = Path(__file__).resolve().parents[2] / "studies" / "results"
STUDIES = sorted(path.name for path in RESULTS.iterdir() if (path / "study.json").exists())


def _study(name: str):
    """The study as a test parameter: a several-ball episode (75 s of two or three balls) is slow."""
    from magman.loop.scenarios import get_scenario

    several = get_scenario(load_spec(RESULTS / name / "spec.toml").scenario).ball_count > 1
    return pytest.param(name, marks=pytest.mark.slow) if several else name


def test_the_robustness_studies_are_kept():
    assert {"robust-oscillate-natural", "robust-track-circle", "robust-apex", "swap-110g", "sync2-110g",
            "sync3-110g"} <= set(STUDIES)


@pytest.mark.parametrize("name", [_study(name) for name in STUDIES])
def test_worst_committed_episode_reruns_to_its_row(name):
    spec = load_spec(RESULTS / name / "spec.toml")
    assert spec.spec_hash() == load_spec(RESULTS.parent / f"{name}.toml").spec_hash()  # the spec file it came from
    rank = spec.report.worst or spec.criteria[0].metric
    rows = StudyFolder.existing(RESULTS / name).table().to_pylist()
    assert len(rows) == spec.seed_count() * len(spec.cells)
    finite = [r for r in rows if isinstance(r.get(rank), float) and math.isfinite(r[rank])]
    worst = (min if worse_direction(spec, rank) == "low" else max)(finite, key=lambda r: r[rank])
    again = run_episode(spec, episode(spec, worst["cell"], worst["seed_index"]))
    assert again["seed"] == worst["seed"] and again["command"] == worst["command"]
    assert again[rank] == pytest.approx(worst[rank], rel=0.02), (name, worst["seed"])
    assert again["passed"] == worst["passed"]
