"""Command-line numbers: every number option is checked (finite, in its range) before anything runs;
exit statuses mean one thing each and no traceback reaches the user."""

import math
import os
import types
import typing

import pytest
import typer

from magman.cli import validation
from magman.cli.groups import app
from magman.cli.main import INTERNAL_ERROR, _register, main

_register()

EXCLUDED = {"study"}
"""Commands rewritten by the Dask studies (their options are checked there)."""


def _number_options():
    """(command words, option, annotation, callback) of every number option of every command."""
    found = []

    def walk(command, words):
        subcommands = getattr(command, "commands", None)
        if subcommands:
            for name, sub in subcommands.items():
                if (words + [name])[0] not in EXCLUDED:
                    walk(sub, words + [name])
            return
        for param in command.params:
            annotation = param.type_descriptor.annotation
            args = [a for a in typing.get_args(annotation) if a is not type(None)]
            base = args[0] if isinstance(annotation, types.UnionType) and len(args) == 1 else annotation
            numeric = base in (int, float) or (typing.get_origin(base) is tuple
                                               and set(typing.get_args(base)) <= {int, float})
            if numeric and param.opts:
                has_out = any("--out" in p.opts for p in command.params)
                found.append((words, max(param.opts, key=len), base, param.callback, has_out))

    walk(typer.main.get_command(app), [])
    return found


NUMBER_OPTIONS = _number_options()


def test_every_number_option_has_a_checked_range():
    assert len(NUMBER_OPTIONS) >= 30
    unchecked = [" ".join(words) + " " + option for words, option, _, callback, _ in NUMBER_OPTIONS
                 if not hasattr(callback, validation.CHECKED)]
    assert unchecked == []


def test_the_documented_table_is_the_code_s():
    text = open(os.path.join(os.path.dirname(__file__), "..", "..", "docs", "reliability.md")).read()
    for kind, bounds in validation.OPTION_RANGES.items():
        assert f"| {kind} | {bounds.text()} |" in text, kind
    for _, option, *_ in NUMBER_OPTIONS:
        assert f"`{option}`" in text, option


def _bad_values(base):
    if base is int:
        return ["-1000000000000000000000"]
    return ["nan", "inf", "-inf"]


@pytest.mark.parametrize(("words", "option", "base", "has_out"), [(w, o, b, h) for w, o, b, _, h in NUMBER_OPTIONS],
                         ids=[" ".join(w) + " " + o for w, o, *_ in NUMBER_OPTIONS])
def test_non_finite_and_out_of_range_values_are_one_line_and_exit_2(words, option, base, has_out, capsys, tmp_path):
    width = len(typing.get_args(base)) if typing.get_origin(base) is tuple else 1
    for bad in _bad_values(base):
        values = [bad] + ["0"] * (width - 1)
        code = main([*words, option, *values, *(["--out", str(tmp_path / "out")] if has_out else [])])
        captured = capsys.readouterr()
        lines = [line for line in captured.err.splitlines() if line.strip()]
        assert code == 2, (words, option, bad, captured.err)
        assert len(lines) == 1 and lines[0].startswith("error: ") and option in lines[0], captured.err
        assert "Traceback" not in captured.err
    assert not (tmp_path / "out").exists()  # refused before anything was written


def test_messages_name_the_range_and_a_unit_slip():
    with pytest.raises(Exception, match=r"--rate = 0.27: Hz expected; 270\? \(allowed \[1, 100000\] Hz\)"):
        validation.check_number("--rate", 0.27, "rate")
    with pytest.raises(Exception, match=r"--duration = nan: must be a finite number"):
        validation.check_number("--duration", math.nan, "duration")
    assert validation.check_number("--u", 1, "excitation") == 1


def test_a_simulation_larger_than_the_machine_is_refused_with_the_estimate(capsys, tmp_path):
    code = main(["simulate", "free", "--state", "0.01", "0", "0", "0", "--duration", "3600", "--dt", "1e-6"])
    err = capsys.readouterr().err
    assert code == 2 and "would need about" in err and "TB of memory" in err
    with pytest.raises(Exception, match=r"would write about 1 GB to .* which has 1 MB free"):
        validation.check_simulation_size("x", memory=0, disk=1e9, folder=tmp_path, available=10**12, free=10**6)
    with pytest.raises(Exception, match="would need about 1 GB of memory"):
        validation.check_simulation_size("x", memory=1e9, available=10**9)
    validation.check_simulation_size("x", memory=1e6, disk=1e6, folder=tmp_path)  # fits


def test_an_unexpected_error_prints_one_line_and_the_report(monkeypatch, capsys, tmp_path):
    from magman import config

    monkeypatch.setenv("MAGMAN_CACHE", str(tmp_path / "cache"))

    def broken(*args, **kwargs):
        raise ZeroDivisionError("a bug deep inside")

    monkeypatch.setattr(config, "load", broken)
    code = main(["config", "show"])
    err = capsys.readouterr().err
    assert code == INTERNAL_ERROR == 3
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("internal error: ZeroDivisionError: a bug deep inside")
    report = lines[0].split("full report in ")[1]
    text = open(report).read()
    assert "Traceback" in text and "config show" in text and "ZeroDivisionError" in text
    assert os.stat(report).st_mode & 0o777 == 0o600


def test_an_environment_refusal_is_bad_input(capsys, tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("x")
    code = main(["simulate", "regulate", "--duration", "0.1", "--out", str(blocker / "runs")])
    err = capsys.readouterr().err
    assert code == 2 and err.startswith("error: ") and len(err.strip().splitlines()) == 1
