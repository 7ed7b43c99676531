"""The sliding phase on the command line: simulate free --omega / --sliding, surface check's slide onset, the figure."""

from __future__ import annotations

import csv
import json
import math

import pytest

from magman.cli.main import main


def _json(capsys, argv):
    capsys.readouterr()
    status = main(argv)
    return status, json.loads(capsys.readouterr().out)


def test_simulate_free_starts_a_slide_and_writes_the_phase(capsys, tmp_path):
    out = tmp_path / "free.csv"
    argv = ["simulate", "free", "--preset", "flat", "--state", "0", "0", "0.3", "0", "--duration", "0.06",
            "--omega", "0", "0", "0", "--sliding", "--out", str(out), "--json"]
    status, data = _json(capsys, argv)
    assert status == 0
    grips = [e for e in data["events"] if e["kind"] == "grip"]
    assert len(grips) == 1 and grips[0]["t"] == pytest.approx(2 * 0.3 / (7 * 0.25 * 9.81), abs=1e-9)
    rows = list(csv.DictReader(out.open()))
    assert list(rows[0]) == ["t", "x", "y", "z", "vx", "vy", "s", "energy", "sliding"]
    phases = [(float(r["t"]), r["sliding"]) for r in rows]
    assert all(p == "1" for t, p in phases if t < grips[0]["t"]) and all(p == "0" for t, p in phases
                                                                          if t > grips[0]["t"])
    # the ideal plant does not slide unless asked: a sliding start is refused in one line, exit 2
    argv = ["simulate", "free", "--preset", "flat", "--state", "0", "0", "0.3", "0", "--duration", "0.06",
            "--omega", "0", "0", "0"]
    assert main(argv) == 2
    assert "needs sliding on" in capsys.readouterr().err


def test_surface_check_flags_the_first_bowl_by_its_slide_onset(capsys):
    status, data = _json(capsys, ["surface", "check", "--json"])
    onset = {c["check"]: c for c in data["checks"]}
    assert onset["slide onset on the rim"]["status"] == "pass"
    coil = onset["coil force at slide onset"]
    assert coil["status"] == "pass" and coil["value"] < coil["limit"]
    status, data = _json(capsys, ["surface", "check", "--rs", "0.05", "--json"])
    assert status == 1
    rim = next(c for c in data["checks"] if c["check"] == "slide onset on the rim")
    assert rim["status"] == "fail"
    assert rim["value"] == pytest.approx(math.degrees(math.atan(3.5 * 0.3)), abs=0.05)
    assert "slides from rho = 78.3 mm" in rim["detail"]


def test_figures_sliding_writes_the_figure(tmp_path, capsys):
    status, data = _json(capsys, ["figures", "sliding", "--out", str(tmp_path), "--json"])
    assert status == 0
    png = tmp_path / "slide_then_roll.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    caption = (tmp_path / "slide_then_roll.txt").read_text()
    assert "closed form 34.9498 ms" in caption and "grip at 34.9498 ms" in caption
