"""The runtime commands, run in-process through the real entry point."""

import json

import numpy as np
import pytest
import scipy.io

from magman import config
from magman.cli.main import main
from magman.io import RunLog, list_runs, open_run


@pytest.fixture
def logged_run(tmp_path):
    with RunLog.create(tmp_path, name="logged", platform=config.load("filip2015"), meta={"task": "regulate"}) as log:
        log.channel("plant", ["t", "x", "y"]).extend(np.column_stack([np.arange(100) / 270, np.zeros(100),
                                                                      np.linspace(0, 0.01, 100)]))
        log.event(0.1, "fail-safe", "camera", cause="camera-timeout")
        log.write_metrics({"escaped": False})
    return log.folder


def test_runs_list_show_export(tmp_path, logged_run, capsys):
    assert main(["runs", "list", "--root", str(tmp_path), "--json"]) == 0
    listing = json.loads(capsys.readouterr().out)
    assert [r["name"] for r in listing] == ["logged"] and listing[0]["status"] == "finished"
    plot = tmp_path / "plot.png"
    assert main(["runs", "show", "logged", "--root", str(tmp_path), "--json", "--plot-to", str(plot)]) == 0
    shown = json.loads(capsys.readouterr().out)
    assert shown["channels"]["plant"]["rows"] == 100
    assert shown["channels"]["plant"]["rate_hz"] == pytest.approx(270.0)
    assert shown["events"][0]["cause"] == "camera-timeout" and plot.stat().st_size > 1000
    assert main(["runs", "show", str(logged_run)]) == 0  # the readable form, by path
    assert "camera" in capsys.readouterr().out
    assert main(["runs", "export", "logged", "--root", str(tmp_path), "--format", "mat",
                 "--out", str(tmp_path / "x.mat")]) == 0
    assert scipy.io.loadmat(tmp_path / "x.mat", squeeze_me=True, struct_as_record=False)["plant"].y[-1] == 0.01
    assert main(["runs", "export", "logged", "--root", str(tmp_path), "--format", "csv",
                 "--out", str(tmp_path / "csv")]) == 0
    assert (tmp_path / "csv" / "plant.csv").read_text().startswith("t,x,y\n")


def test_bad_input_is_one_line_and_status_2(tmp_path, logged_run, capsys):
    assert main(["runs", "show", "nothing-like-it", "--root", str(tmp_path)]) == 2
    assert main(["runs", "export", "logged", "--root", str(tmp_path), "--format", "xls"]) == 2
    assert main(["run", "--coils", "usb:3", "--out", str(tmp_path)]) == 2
    assert main(["run", "--task", "juggle", "--out", str(tmp_path)]) == 2
    assert main(["run", "--coils", "serial:/dev/no-such-port", "--duration", "1", "--out", str(tmp_path)]) == 2
    errors = capsys.readouterr().err.strip().splitlines()
    assert len(errors) == 5 and all(line.startswith("error: ") for line in errors)
    assert "no-such-port" in errors[-1]


def test_replay_reproduces_a_simulated_run_and_compares_another_estimator(tmp_path, capsys):
    from magman.loop.scenarios import run_scenario

    platform = config.load("filip2015")
    with RunLog.create(tmp_path, name="regulate", platform=platform,
                       meta={"scenario": "regulate", "seed": 2, "estimator": "delay"}) as log:
        run_scenario("regulate", platform, duration=1.0, seed=2, log=log, estimator="delay")
    assert main(["replay", str(log.folder), "--json"]) == 0
    same = json.loads(capsys.readouterr().out)
    # Same estimator, controller and measurements: the logged loop is reproduced exactly.
    assert same["ticks"] == 270 and same["frames"] > 30
    assert same["estimate_difference_rms"] < 1e-12 and same["force_difference_rms"] < 1e-12
    assert same["replay_position_error_rms"] == pytest.approx(same["logged_position_error_rms"])
    assert main(["replay", str(log.folder), "--estimator", "observer", "--json"]) == 0
    other = json.loads(capsys.readouterr().out)
    assert other["estimate_difference_rms"] > 1e-5
    assert np.isfinite(other["replay_position_error_rms"])
    replays = [r for r in list_runs(tmp_path) if r.name.startswith("replay-")]
    assert len(replays) == 2
    replayed = open_run(replays[0].folder)
    assert replayed.meta["replay_of"] == str(log.folder) and "control" in replayed.channels


@pytest.mark.slow  # the serial variant below covers the same chain in the default suite
def test_magman_run_against_the_simulator_on_the_wall_clock(tmp_path, capsys):
    # A generous camera timeout: on a loaded test machine the wall-clock loop may stall; that fault is
    # tested in test_supervisor.py, here the point is the whole chain and its run folder.
    code = main(["run", "--task", "regulate", "--coils", "sim", "--camera", "sim", "--duration", "0.6",
                 "--frame-timeout", "1000", "--out", str(tmp_path), "--json", "--seed", "1"])
    metrics = json.loads(capsys.readouterr().out)
    assert code == 0 and metrics["fail_safe"] is None and metrics["final_all_off_ok"]
    run = open_run(metrics["run_folder"])
    assert run.meta["scenario"] == "regulate" and run.meta["mode"] == "wall-clock"
    ticks = metrics["timing_ticks"]
    assert ticks + metrics["timing_missed"] == round(0.6 * 270)
    for name in ("control", "coils", "driver", "timing"):
        assert len(run.channels[name]["t"]) == ticks
    assert len(run.channels["plant"]["t"]) == ticks + 1  # the initial state first, as in a simulation
    assert len(run.channels["camera"]["arrival"]) >= 1
    assert "escaped" in metrics and (run.folder / "summary.png").exists()


def test_magman_run_with_the_serial_driver_on_the_emulated_board(tmp_path, capsys):
    from magman.runtime.emulator import EmulatedDevice

    with EmulatedDevice(16, trace=tmp_path / "trace.jsonl", time_constant=0.001) as device:
        code = main(["run", "--task", "regulate", "--coils", f"serial:{device.port}", "--camera", "sim",
                     "--duration", "0.6", "--frame-timeout", "1000", "--rate", "45", "--reply-timeout", "0.022",
                     "--out", str(tmp_path / "runs"), "--json", "--seed", "1"])
        trace = device.trace()
    metrics = json.loads(capsys.readouterr().out)
    assert code == 0 and metrics["fail_safe"] is None and metrics["final_all_off_ok"]
    run = open_run(metrics["run_folder"])
    driver, coils = run.channels["driver"], run.channels["coils"]
    assert np.all(driver["ok"] == 1.0) and len(driver["t"]) == metrics["timing_ticks"]
    # The board measured what the allocator asked for: a reply comes a fraction of the coils' 1 ms lag
    # after its command, so it shows the current settled on the previous command (22 ms at 45 Hz).
    commanded = np.column_stack([coils[f"u{k}"] for k in range(16)]) * 0.42
    measured = np.column_stack([driver[f"i{k}"] for k in range(16)])
    assert np.max(commanded) > 0.05
    assert np.all((measured >= -1e-4) & (measured <= 0.42 + 1e-4))
    assert np.corrcoef(commanded[:-1].ravel(), measured[1:].ravel())[0, 1] > 0.9
    assert trace[-1]["kind"] == "coils-off"


def test_rate_option_is_checked(tmp_path, capsys):
    from magman.cli.runtime_cmd import with_control_rate

    platform = config.load("filip2015")
    faster = with_control_rate(platform, 315.0, serial=False)
    assert faster.rates.control == 315.0 and faster.rates.plant % 315.0 == 0
    assert main(["run", "--rate", "400", "--coils", "serial:/dev/null", "--out", str(tmp_path)]) == 2
    assert main(["run", "--rate", "100", "--out", str(tmp_path)]) == 2  # not a multiple of the 45 Hz camera
    errors = capsys.readouterr().err
    assert "max_rate" in errors and "camera.rate" in errors


def test_several_balls_run_on_the_wall_clock_and_replay_exactly(tmp_path, capsys):
    # Two balls at 210 Hz against the simulator, supervised and logged; the replay of the logged frames
    # through the same control stack gives the logged estimates and forces again.
    assert main(["run", "--task", "sync2", "--duration", "2", "--frame-timeout", "1000", "--out", str(tmp_path),
                 "--json"]) == 0
    run = json.loads(capsys.readouterr().out)
    assert run["ball_count"] == 2 and run["fail_safe"] is None and run["final_all_off_ok"]
    assert run["collisions"] == 0 and "phase_error_deg" in run
    logged = open_run(run["run_folder"])
    assert {"x_est0", "x_est1", "frame", "status"} <= set(logged.channels["control"])
    assert {"x0", "y1"} <= set(logged.channels["camera"]) and {"x1", "z1"} <= set(logged.channels["plant"])
    assert main(["replay", run["run_folder"], "--json"]) == 0
    replayed = json.loads(capsys.readouterr().out)
    assert replayed["ball_count"] == 2 and replayed["ticks"] == len(logged.channels["control"]["t"])
    assert replayed["estimate_difference_max"] <= 1e-9
    assert replayed["force_difference_rms"] <= 1e-9
    # 'latest' is the run itself again, not the replay just written
    assert main(["replay", "latest", "--root", str(tmp_path), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["replay_of"] == run["run_folder"]


def test_a_serial_run_refuses_more_coils_than_the_protocol_carries_before_anything_starts(tmp_path, capsys):
    platform = config.load("filip2015")
    big = config.replace(platform, coils={"rows": 9, "columns": 8, "pitch": 0.011})
    path = tmp_path / "big.toml"
    path.write_text(config.to_toml(big))
    assert main(["run", "--preset", str(path), "--coils", "serial:/dev/no-such-port", "--out", str(tmp_path / "runs"),
                 "--duration", "1"]) == 2
    error = capsys.readouterr().err.strip().splitlines()
    assert len(error) == 1 and "72 coils" in error[0]
    assert not (tmp_path / "runs").exists() or not any((tmp_path / "runs").iterdir())
