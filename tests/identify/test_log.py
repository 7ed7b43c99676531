"""CSV logs: the format of the issue, round trip, and one-line errors naming the row and the column."""

from __future__ import annotations

import numpy as np
import pytest

from magman import config
from magman.cli.main import main
from magman.identify import LogError, MeasuredLog, read_csv, write_csv
from magman.identify.parameters import apply, current_values, resolve_fit
from magman.errors import MagmanError


@pytest.fixture(scope="module")
def platform():
    return config.load("filip2015")


def _log(platform, ticks=60):
    t = np.arange(ticks) / 270.0
    currents = np.zeros((ticks, 16))
    currents[10:30, 5] = 0.3
    frames = np.arange(5, ticks, 6)
    positions = np.column_stack([0.01 + 0.001 * np.arange(len(frames)), -0.02 + 0.0 * frames])
    return MeasuredLog(platform, t, currents, t[frames], positions)


def test_csv_round_trip(tmp_path, platform):
    log = _log(platform)
    path = write_csv(log, tmp_path / "log.csv")
    header = path.read_text().splitlines()[0]
    assert header == "t,x,y," + ",".join(f"i{k}" for k in range(16))
    back = read_csv(path, platform)
    assert np.allclose(back.t, log.t, rtol=0, atol=1e-12)
    assert np.array_equal(back.currents, log.currents)
    assert np.array_equal(back.arrival, log.arrival)
    assert np.array_equal(back.positions, log.positions)


@pytest.mark.parametrize(("row", "column", "value", "message"), [
    (4, "x", "abc", "row 4, column x: 'abc' is not a number"),
    (5, "i3", "", "row 5, column i3: empty"),
    (6, "i7", "50", "row 6, column i7: 50.0 A exceeds"),
    (7, "t", "0.0", "row 7, column t: 0.0 s does not increase"),
    (8, "y", "", "row 8, column y: empty while the other coordinate is given"),
    (7, "x", "25", "row 7, column x: (25.0"),
    (3, "i0", "nan", "row 3, column i0: 'nan' is not finite"),
])
def test_bad_csv_names_row_and_column(tmp_path, platform, row, column, value, message):
    path = write_csv(_log(platform), tmp_path / "log.csv")
    lines = path.read_text().splitlines()
    header = lines[0].split(",")
    fields = lines[row - 1].split(",")
    fields[header.index(column)] = value
    if column == "y" and value == "":
        fields[header.index("x")] = "0.01"
    lines[row - 1] = ",".join(fields)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(LogError, match=message.replace("(", r"\(")):
        read_csv(path, platform)


def test_bad_header_and_short_rows(tmp_path, platform):
    path = tmp_path / "bad.csv"
    path.write_text("t,x,y,i0\n0,0,0,0\n")
    with pytest.raises(LogError, match="row 1 \\(header\\): missing column 'i1'"):
        read_csv(path, platform)
    good = write_csv(_log(platform), tmp_path / "log.csv").read_text().splitlines()
    good[3] = good[3].rsplit(",", 1)[0]
    path.write_text("\n".join(good) + "\n")
    with pytest.raises(LogError, match="row 4: 18 fields, expected 19"):
        read_csv(path, platform)


def test_cli_bad_csv_is_one_line_exit_2(tmp_path, platform, capsys):
    path = write_csv(_log(platform), tmp_path / "log.csv")
    lines = path.read_text().splitlines()
    lines[2] = lines[2].replace(lines[2].split(",")[0], "oops", 1)
    path.write_text("\n".join(lines) + "\n")
    for command in ("verify", "identify"):
        assert main([command, "--csv", str(path)]) == 2
        err = capsys.readouterr().err.strip()
        assert err.count("\n") == 0 and "row 3, column t" in err
    assert main(["identify", "--csv", str(path), "--fit", "mass"]) == 2
    assert "unknown parameter" in capsys.readouterr().err


def test_parameters_apply_and_tilt_components(platform):
    names = resolve_fit(["tilt_deg", "viscous_drag", "latency"])
    assert names == ("tilt_x", "tilt_y", "viscous_drag", "latency")
    changed = apply(platform, ["tilt_x", "tilt_y", "viscous_drag"], [0.0, -0.3, 0.15])
    assert changed.plant.tilt_deg == pytest.approx(0.3)
    assert changed.plant.tilt_azimuth_deg == pytest.approx(-90.0)
    assert current_values(changed, ("tilt_x", "tilt_y")) == pytest.approx([0.0, -0.3], abs=1e-12)
    with pytest.raises(MagmanError):
        resolve_fit([""])


def test_missed_ticks_hold_the_previous_currents(tmp_path, platform):
    log = _log(platform)
    keep = np.ones(len(log.t), dtype=bool)
    keep[[12, 13, 40]] = False  # ticks a loaded wall clock skipped
    gappy = MeasuredLog(platform, log.t[keep], log.currents[keep], log.arrival, log.positions)
    back = read_csv(write_csv(gappy, tmp_path / "gappy.csv"), platform)
    assert np.allclose(back.t, log.t, atol=1e-12)
    expected = log.currents.copy()
    expected[[12, 13]] = log.currents[11]
    expected[40] = log.currents[39]
    assert np.array_equal(back.currents, expected)
