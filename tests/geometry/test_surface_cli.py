import json

import numpy as np
import pytest
import trimesh

from magman import config
from magman.cli.main import main


def _json(capsys, argv):
    capsys.readouterr()
    status = main(argv)
    return status, json.loads(capsys.readouterr().out)


def test_design_json_keys_and_thesis_figures(capsys, tmp_path):
    plot = tmp_path / "fig" / "surface.png"
    status, data = _json(capsys, ["surface", "design", "--json", "--plot", str(plot)])
    assert status == 0
    for key in ("R", "r_s", "r_build", "alpha_max_deg", "v_max", "h_max", "table"):
        assert key in data
    assert data["R"] == pytest.approx(0.053) and data["r_s"] == pytest.approx(0.1045)
    assert data["r_build"] == pytest.approx(0.103)
    assert round(data["v_max"] * 100, 1) == 42.2
    assert abs(data["alpha_max_deg"] - 28.5) < 0.1
    row = next(r for r in data["table"] if r["alpha_max_deg"] == 28.5)
    assert row["r_s"] == pytest.approx(0.1045, abs=0.5e-3)
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_design_from_lengths_and_from_angle(capsys):
    status, data = _json(capsys, ["surface", "design", "--json", "--R", "0.05", "--rs", "0.12", "--rbuild", "0.1"])
    assert status == 0
    assert data["alpha_max_deg"] == pytest.approx(np.degrees(np.arcsin(0.05 / 0.12)))
    status, data = _json(capsys, ["surface", "design", "--json", "--alpha", "30"])
    assert status == 0 and data["r_s"] == pytest.approx(0.1) and data["alpha_max_deg"] == pytest.approx(30)


def test_design_readable_output(capsys):
    assert main(["surface", "design"]) == 0
    out = capsys.readouterr().out
    assert "v_max" in out and "104.5" in out and "42.2" in out


@pytest.mark.parametrize(
    "argv",
    [
        ["surface", "design", "--R", "-0.05"],
        ["surface", "design", "--alpha", "90"],
        ["surface", "design", "--alpha", "95"],
        ["surface", "design", "--rs", "0.03"],
        ["surface", "design", "--R", "53"],
        ["surface", "design", "--rs", "0.1", "--alpha", "30"],
        ["surface", "design", "--angles", "20,abc"],
        ["surface", "design", "--preset", "nonexistent"],
        ["surface", "check", "nonexistent"],
        ["surface", "export", "--out", "OUT", "--wall", "0"],
        ["surface", "export", "--out", "OUT", "--wall", "-1"],
        ["surface", "export", "--out", "OUT", "--build-volume", "230,225"],
        ["surface", "export", "--out", "OUT", "--pegs", "sideways"],
    ],
)
def test_bad_input_exits_2_with_one_line(capsys, tmp_path, argv):
    argv = [str(tmp_path / "out") if a == "OUT" else a for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err and len(err.splitlines()) == 1 and "Traceback" not in err


def test_check_passes_for_the_thesis_bowl_and_fails_a_steep_one(capsys, tmp_path):
    status, data = _json(capsys, ["surface", "check", "--json"])
    assert status == 0 and data["ok"]
    names = {c["check"] for c in data["checks"]}
    assert {"slip limit", "ball 0 vs rim curvature", "build volume (footprint)"} <= names
    # r_s = 50 mm / sin(60 deg). (Given as rim_radius: to_toml drops rim_radius = None and the
    # loader then falls back to the default 0.1045 instead of designing r_s from alpha_max.)
    steep = config.replace(config.load("filip2015"), surface={"rim_radius": 0.05 / np.sin(np.radians(60.0))})
    path = tmp_path / "steep.toml"
    path.write_text(config.to_toml(steep))
    status, data = _json(capsys, ["surface", "check", str(path), "--json"])
    assert status == 1 and not data["ok"]
    slip = next(c for c in data["checks"] if c["check"] == "slip limit")
    assert slip["status"] == "fail" and slip["value"] == pytest.approx(60.0)
    status, data = _json(capsys, ["surface", "check", "--json", "--build-volume", "200,200,205"])
    assert status == 1
    assert next(c for c in data["checks"] if c["check"] == "build volume (footprint)")["status"] == "fail"
    assert main(["surface", "check"]) == 0
    assert "slip limit" in capsys.readouterr().out


def test_export_writes_watertight_binary_stl_in_mm(capsys, tmp_path):
    status, data = _json(capsys, ["surface", "export", "--out", str(tmp_path), "--json", "--wall", "3"])
    assert status == 0 and data["fits"]
    shell = data["parts"]["surface_shell"]
    assert shell["fits_build_volume"] and shell["watertight"] and shell["winding_consistent"]
    assert 80 <= shell["max_overhang_deg"] <= 90
    mesh = trimesh.load(tmp_path / "surface_shell.stl")
    assert mesh.is_watertight and mesh.volume > 0
    # millimetres: the 3 mm wall ends at R + (r_s + t) sin(alpha_max) ~ 104.4 mm
    assert mesh.extents[0] == pytest.approx(2 * (53 + 107.5 * 50 / 104.5), abs=0.05)
    assert np.allclose(shell["extents_mm"], mesh.extents, atol=1e-3)
    assert (tmp_path / "link.stl").read_bytes()[:5] != b"solid"  # binary, not ASCII STL
    status, data = _json(capsys, ["surface", "export", "--out", str(tmp_path), "--json",
                                  "--build-volume", "150,150,100"])
    assert status == 1 and not data["parts"]["surface_shell"]["fits_build_volume"]
    assert main(["surface", "export", "--out", str(tmp_path)]) == 0
    assert "largest overhang" in capsys.readouterr().out
