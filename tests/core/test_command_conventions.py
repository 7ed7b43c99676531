"""Conventions every command shares: -h, --version, flags without a value, counts of numbers, 80 columns."""

import json

from magman.cli.main import main


def test_help_version_and_flags(capsys):
    assert main(["--version"]) == 0
    assert capsys.readouterr().out.startswith("magman ")
    assert main(["simulate", "free", "-h"]) == 0
    text = capsys.readouterr().out
    assert "--quaternion" in text and "<bool>" not in text and "<float" in text


def test_a_wrong_count_of_numbers_says_how_many(capsys):
    assert main(["simulate", "free", "--state", "0", "0", "0.1", "--duration", "1"]) == 2
    assert "needs 4 numbers X Y VX VY" in capsys.readouterr().err


def test_runs_list_never_cuts_a_folder_name_and_show_plots_into_the_run(tmp_path, capsys, monkeypatch):
    from magman.cli.output import console
    from magman.io import RunLog

    monkeypatch.setattr(console, "width", 80)
    import numpy as np

    with RunLog.create(tmp_path, name="a-rather-long-task-name-that-wraps") as log:
        log.channel("plant", ["t", "x", "y"]).extend(np.column_stack([np.arange(10.0), np.zeros(10), np.ones(10)]))
    assert main(["runs", "list", "--root", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "…" not in out and max(len(line) for line in out.splitlines()) <= 80
    folded = "".join(line.split("│")[1].strip() for line in out.splitlines() if line.startswith("│"))
    assert log.folder.name in folded
    assert main(["runs", "show", log.folder.name, "--root", str(tmp_path), "--plot", "--json"]) == 0
    shown = json.loads(capsys.readouterr().out)
    assert str(log.folder / "channels.png") in shown["figures"] and (log.folder / "channels.png").stat().st_size > 0
