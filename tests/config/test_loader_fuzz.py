"""Fuzz test (hypothesis) of the platform file loader: whatever the bytes, a Platform or one ConfigError line."""

from pathlib import Path

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from magman import config
from magman.config.loader import MAX_FILE_BYTES
from magman.errors import ConfigError

PRESET = (Path(config.__file__).parent / "presets" / "filip2015.toml").read_bytes()

EDITS = st.lists(st.tuples(st.sampled_from(["delete", "insert", "replace"]), st.integers(0, 10**6),
                           st.binary(min_size=1, max_size=12)), min_size=1, max_size=6)


def _edit(data, edits):
    data = bytearray(data)
    for kind, where, chunk in edits:
        at = where % (len(data) + 1)
        if kind == "delete":
            del data[at: at + len(chunk)]
        elif kind == "insert":
            data[at:at] = chunk
        else:
            data[at: at + len(chunk)] = chunk
    return bytes(data)


def _load(tmp_path, data):
    path = tmp_path / "platform.toml"
    path.write_bytes(data)
    try:
        platform = config.load(path)
    except ConfigError as error:
        message = str(error)
        assert message and "\n" not in message and len(message) < 2000
        return None
    assert platform.coils.rows >= 1
    return platform


FUZZ = settings(max_examples=150, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.function_scoped_fixture])


@FUZZ
@given(EDITS)
def test_edited_preset_files_load_or_give_one_line(tmp_path, edits):
    _load(tmp_path, _edit(PRESET, edits))


@FUZZ
@given(st.one_of(st.binary(max_size=400), st.text(max_size=400).map(str.encode)))
def test_arbitrary_bytes_load_or_give_one_line(tmp_path, data):
    _load(tmp_path, data)  # (an empty or comment-only file is the default platform)


def test_the_preset_itself_loads(tmp_path):
    assert len(PRESET) < MAX_FILE_BYTES and _load(tmp_path, PRESET) is not None
