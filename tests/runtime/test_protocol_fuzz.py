"""Fuzz tests (hypothesis) of the frame receivers and decoders of the board protocol."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from magman.runtime.protocol import MagmanProtocol, crc16_ccitt_false

PROTOCOL = MagmanProtocol()
FUZZ = settings(max_examples=150, deadline=None, derandomize=True)


def _chunks(data, cuts):
    points = sorted({c % (len(data) + 1) for c in cuts})
    pieces, start = [], 0
    for point in points:
        pieces.append(data[start:point])
        start = point
    pieces.append(data[start:])
    return pieces



@FUZZ
@given(st.binary(max_size=600), st.lists(st.integers(0, 10**6), max_size=8))
def test_any_bytes_give_only_checked_frames_and_never_raise(data, cuts):
    for receiver, decode in ((PROTOCOL.reply_receiver(), PROTOCOL.decode_reply),
                             (PROTOCOL.command_receiver(), PROTOCOL.decode_command)):
        for piece in _chunks(data, cuts):
            for body in receiver.feed(piece):
                # every frame handed out is complete, its CRC matches, and it decodes
                sync = receiver.sync
                position = data.find(sync + body)
                assert position >= 0
                crc = int.from_bytes(data[position + len(sync) + len(body): position + len(sync) + len(body) + 2],
                                     "little")
                assert crc16_ccitt_false(body) == crc
                assert decode(body) is not None or decode is PROTOCOL.decode_reply
        assert len(receiver.buffer) <= receiver.max_frame + len(piece if data else b"")


GARBAGE = st.binary(max_size=40).map(lambda b: bytes(x for x in b if x != MagmanProtocol.COMMAND_SYNC[0]))
COMMANDS = st.one_of(
    st.builds(lambda seq, u: PROTOCOL.encode_command(seq, np.array(u)), st.integers(0, 65535),
              st.lists(st.floats(0, 1), min_size=0, max_size=64)),
    st.builds(PROTOCOL.encode_all_off, st.integers(0, 65535)),
)


@FUZZ
@given(st.lists(st.tuples(GARBAGE, COMMANDS), min_size=1, max_size=6), st.lists(st.integers(0, 10**6), max_size=6))
def test_every_valid_frame_between_garbage_is_found_in_order(parts, cuts):
    stream = b"".join(garbage + frame for garbage, frame in parts)
    receiver = PROTOCOL.command_receiver()
    found = [body for piece in _chunks(stream, cuts) for body in receiver.feed(piece)]
    assert found == [frame[2:-2] for _, frame in parts]


@FUZZ
@given(COMMANDS, st.integers(1, 200), COMMANDS)
def test_a_frame_after_a_truncated_one_is_never_held_back(first, keep, second):
    cut = first[: min(keep, len(first) - 1)]
    receiver = PROTOCOL.command_receiver()
    found = receiver.feed(cut + second)
    assert found and found[-1] == second[2:-2]
