"""Run logs detect their own corruption: checksums per block, row counts against meta.json, killed runs,
and readers that refuse (or flag) damaged rows instead of returning them."""

import os
import signal
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from magman.cli.main import main
from magman.errors import MagmanError
from magman.io import RunLog, list_runs, open_run
from magman.io.runlog import INDEX_ENTRY

ROWS = 300
BLOCK = 64


def _finished_run(root, *, checksums=True, rows=ROWS):
    with RunLog.create(root, name="intact", background_flush=False, checksums=checksums) as log:
        plant = log.channel("plant", ["t", "x", "y"], buffer_rows=BLOCK)
        for i in range(rows):
            plant.append([i * 0.01, np.sin(i), np.cos(i)])
        log.channel("coils", ["t", "u0"]).extend(np.column_stack([np.arange(10) * 0.1, np.ones(10)]))
        log.event(0.0, "start", "hello")
        log.event(1.0, "note", "middle")
        log.event(2.0, "stop", "done")
    return log.folder


def _original(rows=ROWS):
    i = np.arange(rows)
    return np.column_stack([i * 0.01, np.sin(i), np.cos(i)])


def test_an_intact_run_reads_back_exactly_with_its_index(tmp_path):
    folder = _finished_run(tmp_path)
    run = open_run(folder)
    assert run.damage == [] and run.status == "finished"
    np.testing.assert_array_equal(run.table("plant")[1], _original())
    index = (folder / "channels" / "plant.crc").read_bytes()
    entries = [INDEX_ENTRY.unpack_from(index, k) for k in range(0, len(index), INDEX_ENTRY.size)]
    assert sum(count for _, count, _ in entries) == ROWS and entries[0][0] == 0


def test_bytes_appended_to_a_finished_run_are_refused_with_channel_and_time(tmp_path, capsys):
    folder = _finished_run(tmp_path)
    with open(folder / "channels" / "plant.f64", "ab") as handle:
        handle.write(np.full(6, 1e189).tobytes())  # two whole records that the run never wrote
    with pytest.raises(MagmanError, match=r"plant: rows 300-301 \(between t = 2.9900 s and the end\)"):
        open_run(folder)
    run = open_run(folder, damaged="flag")
    np.testing.assert_array_equal(run.table("plant")[1], _original())  # the appended rows are not returned
    assert run.damaged and [d.channel for d in run.damage] == ["plant"]

    assert main(["runs", "export", str(folder), "--out", str(tmp_path / "csv")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "plant: rows 300-301" in err and "t = 2.9900 s" in err
    assert not (tmp_path / "csv").exists()
    assert main(["replay", str(folder)]) == 2
    assert "plant: rows 300-301" in capsys.readouterr().err
    assert main(["runs", "show", str(folder), "--json"]) == 0
    assert '"reason": "rows without a checksum' in capsys.readouterr().out


def test_a_flipped_byte_is_found_in_its_block(tmp_path):
    folder = _finished_run(tmp_path)
    path = folder / "channels" / "plant.f64"
    data = bytearray(path.read_bytes())
    data[24 * 100 + 13] ^= 0x40  # row 100, in the block of rows 64-127
    path.write_bytes(bytes(data))
    with pytest.raises(MagmanError, match=r"plant: rows 64-127 \(between t = 0.6300 s and t = 1.2800 s\): checksum"):
        open_run(folder)
    run = open_run(folder, damaged="flag")
    kept = run.table("plant")[1]
    expected = np.delete(_original(), np.s_[64:128], axis=0)
    np.testing.assert_array_equal(kept, expected)


def test_a_truncated_channel_and_a_wrong_row_count_are_found(tmp_path):
    folder = _finished_run(tmp_path)
    path = folder / "channels" / "plant.f64"
    path.write_bytes(path.read_bytes()[: 24 * 250])
    run = open_run(folder, damaged="flag")
    reasons = {d.reason.split(" (")[0] for d in run.damage}
    assert "block of 64 rows cut short" in reasons and "rows missing" in reasons
    assert len(run.channels["plant"]["t"]) == 192  # the three complete blocks before the cut


def test_a_damaged_event_line_is_flagged_with_its_neighbours_times(tmp_path):
    folder = _finished_run(tmp_path)
    path = folder / "events.jsonl"
    lines = path.read_text().splitlines()
    lines[1] = lines[1][:10] + "\x00garbage"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(MagmanError, match=r"events: line 1 \(between t = 0.0000 s and t = 2.0000 s\)"):
        open_run(folder)


def test_logs_without_checksums_still_read(tmp_path):
    folder = _finished_run(tmp_path, checksums=False)
    assert not (folder / "channels" / "plant.crc").exists()
    np.testing.assert_array_equal(open_run(folder).table("plant")[1], _original())


KILLED_WRITER = """
import sys, time
import numpy as np
from magman.io import RunLog
log = RunLog.create(sys.argv[1], name="victim")
channel = log.channel("c", ["t"])
for i in range(100):
    channel.append([i * 1.0])
log.flush()
print(log.folder, flush=True)
time.sleep(60)
"""


def test_a_run_whose_process_died_is_killed_not_running(tmp_path):
    process = subprocess.Popen([sys.executable, "-c", KILLED_WRITER, str(tmp_path)], stdout=subprocess.PIPE, text=True)
    try:
        folder = process.stdout.readline().strip()
        assert open_run(folder).status == "running"
        assert list_runs(tmp_path)[0].status == "running"
    finally:
        os.kill(process.pid, signal.SIGKILL)
        process.wait(timeout=10)
    run = open_run(folder)
    assert run.status == "killed" and list_runs(tmp_path)[0].status == "killed"
    assert run.channels["c"]["t"].tolist() == [float(i) for i in range(100)] and not run.damaged


def test_an_interrupted_log_records_its_stop_event(tmp_path):
    with pytest.raises(KeyboardInterrupt):
        with RunLog.create(tmp_path, name="stopped") as log:
            raise KeyboardInterrupt("SIGTERM")
    run = open_run(log.folder)
    assert run.status == "interrupted"
    assert [e["kind"] for e in run.events] == ["stop"] and run.events[0]["cause"] == "signal"


# -- fuzz: whatever happens to the files, the reader returns only rows the run wrote -----------------------
MUTATION = st.one_of(
    st.tuples(st.just("flip"), st.sampled_from(["plant.f64", "plant.crc", "coils.f64", "coils.crc"]),
              st.integers(0, 10**6), st.integers(1, 255)),
    st.tuples(st.just("truncate"), st.sampled_from(["plant.f64", "plant.crc", "coils.f64"]),
              st.integers(0, 10**6), st.just(0)),
    st.tuples(st.just("append"), st.sampled_from(["plant.f64", "plant.crc", "coils.f64"]),
              st.binary(min_size=1, max_size=100), st.just(0)),
)


def _apply(folder, mutation):
    kind, name, where, value = mutation
    path = folder / "channels" / name
    data = bytearray(path.read_bytes())
    if kind == "flip" and data:
        data[where % len(data)] ^= value
    elif kind == "truncate":
        del data[where % (len(data) + 1):]
    elif kind == "append":
        data += where
    path.write_bytes(bytes(data))


@settings(max_examples=60, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(st.lists(MUTATION, min_size=1, max_size=3))
def test_fuzz_damaged_files_never_return_rows_the_run_did_not_write(tmp_path_factory, mutations):
    folder = _finished_run(tmp_path_factory.mktemp("fuzz"))
    for mutation in mutations:
        _apply(folder, mutation)
    try:
        strict = open_run(folder)
    except MagmanError as error:
        assert "\n" not in str(error)
        strict = None
    run = open_run(folder, damaged="flag")
    original = {tuple(row) for row in _original()}
    kept = run.table("plant")[1]
    assert all(tuple(row) in original for row in kept)  # nothing invented, nothing altered
    assert np.all(np.diff(kept[:, 0]) > 0)  # in the order written
    if strict is not None:  # accepted as intact: then it is exactly what was written
        np.testing.assert_array_equal(strict.table("plant")[1], _original())
        np.testing.assert_array_equal(strict.channels["coils"]["t"], np.arange(10) * 0.1)
