"""Fuzz test of the identification CSV reader: a damaged file is refused in one line, never half-read.

A valid log ``t,x,y,i0..i15`` is written and then damaged the ways files get damaged: a cell
replaced by arbitrary text, the file cut at an arbitrary byte, arbitrary bytes spliced in. The
reader must either return a log whose every number is finite and whose times increase, or raise
:class:`LogError` with a message naming the file (and, for a damaged row, its row); any other
exception is a defect.
"""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from magman import config
from magman.identify.log import LogError, csv_columns, read_csv

PLATFORM = config.load("filip2015")
COILS = PLATFORM.coils.count


def _valid_text(rows: int = 6) -> str:
    lines = [",".join(csv_columns(COILS))]
    for n in range(rows):
        t = n / PLATFORM.rates.control
        measured = n % 2 == 0  # a camera frame every other tick: empty x, y in between
        x, y = (f"{0.01 + 1e-4 * n:.6f}", f"{-0.005:.6f}") if measured else ("", "")
        currents = [f"{0.1 * ((n + k) % 5):.3f}" for k in range(COILS)]
        lines.append(",".join([f"{t:.9f}", x, y, *currents]))
    return "\n".join(lines) + "\n"


VALID = _valid_text()


def _check(path, name: str) -> None:
    try:
        log = read_csv(path, PLATFORM)
    except LogError as error:
        message = str(error)
        assert name in message and "\n" not in message, message
        return
    assert np.all(np.isfinite(log.t)) and np.all(np.diff(log.t) > 0)
    assert np.all(np.isfinite(log.currents)) and np.all(np.isfinite(log.positions))
    assert log.currents.shape[1] == COILS and len(log.positions) >= 2


def test_the_valid_log_reads():
    import tempfile
    from pathlib import Path

    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "log.csv"
        path.write_text(VALID)
        log = read_csv(path, PLATFORM)
    assert len(log.t) == 6 and len(log.positions) == 3


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(row=st.integers(0, 6), column=st.integers(0, 2 + COILS), text=st.text(max_size=12))
def test_a_cell_replaced_by_any_text_is_read_or_refused(tmp_path, row, column, text):
    lines = VALID.splitlines()
    cells = lines[row].split(",")
    cells[column] = text.replace("\n", " ").replace("\r", " ")
    lines[row] = ",".join(cells)
    path = tmp_path / "cell.csv"
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    _check(path, "cell.csv")


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(cut=st.integers(0, len(VALID.encode())), junk=st.binary(max_size=24), splice=st.booleans())
def test_a_cut_or_spliced_file_is_read_or_refused(tmp_path, cut, junk, splice):
    data = VALID.encode()
    damaged = data[:cut] + junk + (data[cut:] if splice else b"")
    path = tmp_path / "bytes.csv"
    path.write_bytes(damaged)
    _check(path, "bytes.csv")
