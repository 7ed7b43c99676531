"""`magman simulate SCENARIO` and `magman demo`: run folders, JSON, one-line errors."""

import json

import pytest

from magman.cli.main import main
from magman.loop.plant_options import parse_plant_options
from magman.errors import MagmanError


def test_simulate_writes_a_complete_run_folder(tmp_path, capsys):
    # 0.5 s ends before regulate's 3 s settle time: the run folder is complete, but the run cannot be
    # scored (track_rms is NaN), so the command says why and exits 1
    assert main(["simulate", "regulate", "--duration", "0.5", "--seed", "3", "--out", str(tmp_path), "--json",
                 "--plant", "mass_scale=1.1", "--plant", "noise=0.0005"]) == 1
    captured = capsys.readouterr()
    assert "track_rms NaN" in captured.err and "settle time (3 s)" in captured.err
    metrics = json.loads(captured.out)
    for key in ("escaped", "track_rms", "coil_mean", "coil_max", "run_folder"):
        assert key in metrics
    (folder,) = tmp_path.iterdir()
    names = {p.name for p in folder.iterdir()}
    assert {"config.toml", "meta.json", "metrics.json", "summary.png", "channels", "events.jsonl"} <= names
    channels = {p.name for p in (folder / "channels").iterdir()}
    assert {"plant.f64", "control.f64", "coils.f64", "camera.f64", "reference.f64"} <= channels
    meta = json.loads((folder / "meta.json").read_text())
    assert meta["plant_mismatch"]["mass_scale"] == 1.1 and meta["seed"] == 3

    from magman.io import open_run

    run = open_run(folder)
    assert run.channels["plant"]["t"][-1] == pytest.approx(0.5)
    assert len(run.channels["control"]["t"]) == 135  # 0.5 s at 270 Hz


@pytest.mark.parametrize(
    "option, message",
    [("foo=1", "unknown key"), ("b=-1", "must be in"), ("mass_scale=abc", "not a number"), ("b", "key=value"),
     ("plant=perfect", "allowed"), ("latency=0.001", "exposure")],
)
def test_bad_plant_options_give_one_line_and_status_2(option, message, tmp_path, capsys):
    assert main(["simulate", "oscillate-natural", "--duration", "0.2", "--out", str(tmp_path), "--plant", option]) == 2
    error = capsys.readouterr().err.strip()
    assert message in error and "\n" not in error and error.startswith("error:")


def test_plant_options_parse_every_key():
    mismatch = parse_plant_options(["mass_scale=0.8", "force_scale=1.2", "b=0.15", "tilt_deg=0.5", "latency=0.05",
                                    "noise=0", "drop=0.1", "timestamped=1", "plant=ideal"])
    assert (mismatch.mass_scale, mismatch.force_scale, mismatch.b, mismatch.tilt_deg) == (0.8, 1.2, 0.15, 0.5)
    assert (mismatch.latency, mismatch.noise, mismatch.drop, mismatch.timestamped, mismatch.plant) == (
        0.05, 0.0, 0.1, True, "ideal")
    with pytest.raises(MagmanError):
        parse_plant_options(["tilt_deg=10"])


def test_demo_prints_the_metrics_table(tmp_path, capsys):
    # 1 s is too short to reach a steady oscillation: the table is printed, then exit 1 with the reason
    assert main(["demo", "--duration", "1.0", "--out", str(tmp_path)]) == 1
    captured = capsys.readouterr()
    out = captured.out
    assert "oscillate-natural" in out and "coil_mean" in out and "escaped" in out
    assert "mm/s" in out and "%" in out  # display units from the metric schema
    assert "steady_time NaN" in captured.err
