"""The several-ball targets through the study specs of studies/ (slow: 1500 episodes, hours on two cores).

sync2 and sync3 >= 95 of 100 synchronized within 15 s and held 60 s without contact, swap >= 99 of
100 without contact; nominal and with the plant's mass / force constant +-20 % (docs/multiball.md).
"""

from __future__ import annotations

from pathlib import Path

import pytest

from magman.studies import StudyFolder, load_spec, run_study
from magman.studies.report import StudyData

STUDIES = Path(__file__).resolve().parents[2] / "studies"


@pytest.mark.slow
@pytest.mark.parametrize("name, target", [("sync2", 95), ("sync3", 95), ("swap", 99)])
def test_several_ball_targets_100_seeds(tmp_path, name, target):
    path = STUDIES / f"{name}.toml"
    spec = load_spec(path)
    outcome = run_study(spec, path.read_text(), tmp_path / name)
    assert outcome.errors == 0
    cells = StudyData(StudyFolder.existing(tmp_path / name)).cells()
    assert [c.episodes for c in cells] == [100] * 5
    for cell in cells:
        assert cell.passed >= target, cell.label
