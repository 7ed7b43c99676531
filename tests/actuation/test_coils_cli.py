"""`magman coils profile|field|performance`: JSON, plots, one-line errors with exit status 2."""

import json

import numpy as np
import pytest

from magman.cli.main import main

PNG = b"\x89PNG\r\n\x1a\n"


def _json(capsys, argv):
    capsys.readouterr()
    status = main(argv)
    return status, json.loads(capsys.readouterr().out)


def test_profile_json_and_plot(capsys, tmp_path):
    plot = tmp_path / "figs" / "profile.png"
    status, data = _json(capsys, ["coils", "profile", "--json", "--plot", str(plot)])
    assert status == 0
    assert data["peak_force"] == pytest.approx(0.71, abs=0.005)
    assert data["peak_distance"] == pytest.approx(0.0065, abs=1e-4)
    assert data["peak_distance_closed_form"] == pytest.approx(0.0145 / np.sqrt(5))
    assert data["force_at_distance"]["0 mm"] == 0.0
    assert plot.read_bytes()[:8] == PNG


def test_profile_readable_output(capsys):
    assert main(["coils", "profile"]) == 0
    out = capsys.readouterr().out
    assert "peak force" in out and "710 mN" in out  # display units: mN (JSON stays N)


def test_field_with_coils_on_and_with_a_pattern(capsys, tmp_path):
    plot = tmp_path / "field.png"
    status, data = _json(capsys, ["coils", "field", "--on", "5,6", "--u", "0.5", "--json", "--plot", str(plot)])
    assert status == 0
    u = np.array(data["u"])
    assert u[5] == u[6] == 0.5 and u.sum() == 1.0
    assert data["current"][5] == pytest.approx(0.21)
    assert plot.read_bytes()[:8] == PNG
    pattern = ",".join(["0"] * 15 + ["1"])
    status, data = _json(capsys, ["coils", "field", "--pattern", pattern, "--json"])
    assert status == 0
    # One corner coil (15, at (+37.5, +37.5) mm): the strongest pull is 6.5 mm from it.
    assert data["peak_force"] == pytest.approx(0.71, abs=0.02)
    assert np.hypot(*(np.array(data["peak_at"]) - 0.0375)) == pytest.approx(0.0065, abs=0.001)
    # The centre is pulled towards the corner coil.
    assert data["force_at_centre"][0] > 0 and data["force_at_centre"][1] > 0


def test_performance_json_and_plot(capsys, tmp_path):
    plot = tmp_path / "pass.png"
    status, data = _json(capsys, ["coils", "performance", "--json", "--plot", str(plot)])
    assert status == 0
    assert 0.65 <= data["exit_speed"] <= 0.75
    assert data["climb_height"] == pytest.approx(7 * data["exit_speed"] ** 2 / (10 * 9.80665), rel=1e-3)
    assert data["path"] == "row" and set(data["paths"]) == {"row", "centre", "diagonal"}
    assert data["thesis"] == {"exit_speed": 0.75, "climb_height": 0.04}
    assert plot.read_bytes()[:8] == PNG
    status, data = _json(capsys, ["coils", "performance", "--path", "centre", "--json"])
    assert status == 0 and data["path"] == "centre" and list(data["paths"]) == ["centre"]


def test_performance_readable_output(capsys):
    assert main(["coils", "performance", "--path", "row"]) == 0
    out = capsys.readouterr().out
    assert "exit speed" in out and "0.75" in out


@pytest.mark.parametrize(
    "argv",
    [
        ["coils", "field", "--on", "16"],
        ["coils", "field", "--on", "a,b"],
        ["coils", "field", "--u", "1.5"],
        ["coils", "field", "--pattern", "1,0"],
        ["coils", "field", "--pattern", ",".join(["2"] * 16)],
        ["coils", "field", "--on", "1", "--pattern", ",".join(["0"] * 16)],
        ["coils", "performance", "--path", "spiral"],
        ["coils", "profile", "--preset", "no-such-preset"],
        ["coils", "profile", "--plot", "figure.nosuchformat"],
    ],
)
def test_bad_input_gives_one_line_and_exit_status_2(capsys, tmp_path, monkeypatch, argv):
    monkeypatch.chdir(tmp_path)
    capsys.readouterr()
    assert main(argv) == 2
    captured = capsys.readouterr()
    assert "Traceback" not in captured.err
    assert captured.err.strip().count("\n") == 0 and captured.err.startswith("error:")
