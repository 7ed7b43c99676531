"""Files that cannot be platforms end in one `error:` line and exit status 2 through the real command line."""

import pathlib

import pytest

from magman import config
from magman.cli.main import main


def write_bytes(path, data: bytes):
    path.write_bytes(data)
    return path


def write(path, text: str):
    return write_bytes(path, text.encode("utf-8"))


def check(capsys, *argv) -> tuple[int, str]:
    """Return code and stderr of `magman <argv>`; stderr must be exactly one `error:` line if it fails."""
    capsys.readouterr()
    code = main([str(a) for a in argv])
    err = capsys.readouterr().err
    if code == 2:
        lines = err.splitlines()
        assert len(lines) == 1 and lines[0].startswith("error: "), err
        assert "Traceback" not in err
    return code, err.strip()


CASES = {
    "not-utf8": (lambda p: write_bytes(p, b"[coils]\npitch = 0.025 # \xe9t\xe9\n"), "not UTF-8 text (byte 0xe9"),
    "latin1-bom": (lambda p: write_bytes(p, b"\xff\xfe[\x00c\x00"), "not UTF-8 text (byte 0xff at offset 0)"),
    "not-toml": (lambda p: write(p, "[coils\npitch = 0.025\n"), "not valid TOML ("),
    "json": (lambda p: write(p, '{"coils": {"pitch": 0.025}}\n'), "not valid TOML ("),
    "binary": (lambda p: write_bytes(p, bytes(range(256)) * 4), "not UTF-8 text"),
    "deep-arrays": (lambda p: write(p, "x = " + "[" * 5000 + "]" * 5000 + "\n"), "nested too deeply to parse"),
    "deep-inline": (lambda p: write(p, "x = " + "{a = " * 600 + "1" + "}" * 600 + "\n"), "nested too deeply to parse"),
    "deep-dotted": (lambda p: write(p, "a." * 3000 + "b = 1\n"), "nests tables and arrays more than 8 levels deep"),
    "deep-tables": (lambda p: write(p, "[" + ".".join(["t"] * 40) + "]\nx = 1\n"), "more than 8 levels deep"),
    "nested-arrays": (lambda p: write(p, "[camera]\nK = " + "[" * 20 + "1.0" + "]" * 20 + "\n"), "camera.K"),
    "huge-array": (lambda p: write(p, "[camera]\ndist = [" + ", ".join(["0.0"] * 100_000) + "]\n"),
                   "camera.dist is an array of 100000 items"),
    "huge-file": (lambda p: write(p, "# " + "x" * (2 << 20) + "\n"), "too large for a platform file"),
    "long-integer": (lambda p: write(p, "[coils]\nrows = " + "9" * 5000 + "\n"), "not valid TOML (Exceeds the limit"),
    "huge-integer": (lambda p: write(p, "[coils]\nrows = 9223372036854775807\n"), "coils.rows = 9223372036854775807"),
    "infinite-mass": (lambda p: write(p, "[[balls]]\nmass = inf\n"), "balls[0].mass = inf: must be a finite number"),
    "nan-drag": (lambda p: write(p, "[plant]\nviscous_drag = nan\n"),
                 "plant.viscous_drag = nan: must be a finite number"),
    "pitch-in-mm": (lambda p: write(p, "[coils]\npitch = 25\n"), "coils.pitch = 25: metres expected; 0.025?"),
    "string-number": (lambda p: write(p, '[coils]\npitch = "0.025"\n'), "coils.pitch = '0.025': must be a number"),
    "unknown-key": (lambda p: write(p, "[coils]\npitchh = 0.025\n"),
                    "coils.pitchh = 0.025: unknown key (allowed: rows"),
    "long-string": (lambda p: write(p, 'name = "' + "n" * 100_000 + '"\n'), "name = 'nnnnn"),
    "control-character": (lambda p: write(p, 'name = "a\\u0007b"\n'), "must be one line of printable text"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_config_check_refuses_a_bad_file_in_one_line(tmp_path, capsys, case):
    make, expected = CASES[case]
    path = make(tmp_path / f"{case}.toml")
    code, err = check(capsys, "config", "check", path)
    assert code == 2
    assert expected in err
    assert len(err) < 400


def test_a_directory_a_missing_file_and_a_device(tmp_path, capsys):
    folder = tmp_path / "platform.toml"
    folder.mkdir()
    for directory in (folder, tmp_path):
        expected = f"error: config = '{directory}': is a directory, not a platform file"
        assert check(capsys, "config", "check", directory) == (2, expected)
    missing = tmp_path / "missing.toml"
    assert check(capsys, "config", "check", missing) == (2, f"error: config = '{missing}': no such file")
    if pathlib.Path("/dev/zero").exists():  # would never end if read
        assert check(capsys, "config", "check", "/dev/zero") == (2, "error: config = '/dev/zero': not a regular file")


def test_an_unreadable_file(tmp_path, capsys, monkeypatch):
    path = write(tmp_path / "locked.toml", "")

    def refuse(*args, **kwargs):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(pathlib.Path, "open", refuse)
    expected = f"error: config = '{path}': cannot be read (Permission denied)"
    assert check(capsys, "config", "check", path) == (2, expected)


def test_a_file_name_with_a_newline_stays_one_line(tmp_path, capsys):
    path = write(tmp_path / "two\nlines.toml", "[coils]\npitch = 25\n")
    code, err = check(capsys, "config", "check", path)
    assert code == 2 and "two\\nlines.toml" in err


def test_good_files_still_pass(tmp_path, capsys):
    for name in config.preset_names():
        path = write(tmp_path / f"{name}.toml", config.to_toml(config.load(name)))
        assert check(capsys, "config", "check", path)[0] == 0
    # A UTF-8 byte-order mark, an empty file (all defaults) and non-ASCII text are fine.
    good = [
        write_bytes(tmp_path / "bom.toml", b"\xef\xbb\xbf[coils]\npitch = 0.025\n"),
        write(tmp_path / "empty.toml", ""),
        write(tmp_path / "utf8.toml", 'description = "Kugel, 15 mm, Ø 30 mm"\n'),
    ]
    for path in good:
        assert check(capsys, "config", "check", path)[0] == 0


def test_other_commands_taking_a_platform_file_refuse_the_same_way(tmp_path, capsys):
    bad = write(tmp_path / "pitch.toml", "[coils]\npitch = 25\n")
    code, err = check(capsys, "config", "show", bad)
    assert code == 2 and "coils.pitch = 25: metres expected; 0.025?" in err
    # Before, this platform simulated to nan with exit status 0.
    argv = ["simulate", "free", "--preset", bad, "--state", "0.01", "0", "0", "0", "--duration", "0.1"]
    code, err = check(capsys, *argv)
    assert code == 2 and "coils.pitch = 25" in err


def test_read_toml_file_applies_the_same_guards(tmp_path):
    from magman.config.loader import read_toml_file
    from magman.errors import ConfigError

    assert read_toml_file(write(tmp_path / "camera.toml", "rate = 45.0\n")) == {"rate": 45.0}
    for case in ("not-utf8", "deep-arrays", "huge-array"):
        make, expected = CASES[case]
        with pytest.raises(ConfigError) as info:
            read_toml_file(make(tmp_path / f"{case}.toml"))
        assert expected in str(info.value)
    with pytest.raises(ConfigError, match="is a directory"):
        read_toml_file(tmp_path)
