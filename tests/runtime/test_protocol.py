import numpy as np
import pytest

from magman.runtime.protocol import (
    STATUS_OVERCURRENT,
    STATUS_WATCHDOG,
    MagmanProtocol,
    crc16_ccitt_false,
    describe_status,
)


def test_crc_matches_the_standard_check_value():
    assert crc16_ccitt_false(b"123456789") == 0x29B1
    assert crc16_ccitt_false(b"") == 0xFFFF
    # Bitwise reference implementation (no table) on random data.
    rng = np.random.default_rng(0)
    for _ in range(20):
        data = rng.integers(0, 256, rng.integers(1, 60)).astype(np.uint8).tobytes()
        crc = 0xFFFF
        for byte in data:
            crc ^= byte << 8
            for _ in range(8):
                crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
        assert crc16_ccitt_false(data) == crc


def test_command_layout_and_round_trip():
    protocol = MagmanProtocol()
    u = np.linspace(0.0, 1.0, 16)
    frame = protocol.encode_command(0x1234, u)
    assert len(frame) == 2 + 4 + 32 + 2
    assert frame[:2] == b"\xa5\x5a" and frame[2] == 0x01 and frame[3:5] == b"\x34\x12" and frame[5] == 16
    assert int.from_bytes(frame[-2:], "little") == crc16_ccitt_false(frame[2:-2])
    (body,) = protocol.command_receiver().feed(frame)
    command = protocol.decode_command(body)
    assert command.sequence == 0x1234
    np.testing.assert_allclose(command.setpoints, u, atol=0.5 / 65535)


def test_non_finite_and_out_of_range_setpoints_go_off_or_clip():
    protocol = MagmanProtocol()
    frame = protocol.encode_command(1, np.array([np.nan, np.inf, -0.5, 1.7]))
    command = protocol.decode_command(protocol.command_receiver().feed(frame)[0])
    assert command.setpoints.tolist() == [0.0, 0.0, 0.0, 1.0]


def test_reply_round_trip_and_resolution():
    protocol = MagmanProtocol()
    currents = np.array([0.0, 0.1234, 0.42, -0.05])
    frame = protocol.encode_reply(7, STATUS_WATCHDOG, currents)
    reply = protocol.decode_reply(protocol.reply_receiver().feed(frame)[0])
    assert reply.sequence == 7 and reply.status == STATUS_WATCHDOG
    np.testing.assert_allclose(reply.currents, currents, atol=0.5e-4)


def test_bad_crc_is_rejected_and_the_receiver_resyncs_after_garbage():
    protocol = MagmanProtocol()
    receiver = protocol.reply_receiver()
    good = [protocol.encode_reply(k, 0, np.full(16, 0.01 * k)) for k in range(3)]
    corrupted = bytearray(good[1])
    corrupted[10] ^= 0x40
    garbage = bytes([0x5A, 0xA5, 0x81, 0xFF]) + bytes(range(200, 256)) + b"\x5a"
    stream = garbage + good[0] + bytes(corrupted) + b"\x00\x5a" + good[2]
    # Deliver in awkward pieces: frames split across reads must still be found.
    bodies = []
    for start in range(0, len(stream), 7):
        bodies += receiver.feed(stream[start:start + 7])
    sequences = [protocol.decode_reply(b).sequence for b in bodies]
    assert sequences == [0, 2]
    assert receiver.crc_errors >= 1
    # Every single-bit flip after the sync bytes (header, payload, CRC) is caught.
    for bit in range(8 * (len(good[0]) - 2)):
        flipped = bytearray(good[0])
        flipped[2 + bit // 8] ^= 1 << (bit % 8)
        assert protocol.reply_receiver().feed(bytes(flipped)) == []


def test_status_text():
    assert describe_status(0) == "ok"
    assert describe_status(STATUS_OVERCURRENT | STATUS_WATCHDOG) == "overcurrent|watchdog"


@pytest.mark.parametrize("count", [0, 1, 16, 64])
def test_any_coil_count_up_to_64(count):
    protocol = MagmanProtocol()
    frame = protocol.encode_command(3, np.full(count, 0.25))
    assert len(protocol.command_receiver().feed(frame)) == 1


def test_crc_agrees_with_the_standard_library_crc_hqx():
    # binascii.crc_hqx is the same polynomial without reflection; with initial value 0xFFFF it is
    # CRC-16/CCITT-FALSE: a second, independent implementation.
    import binascii

    rng = np.random.default_rng(5)
    for size in (1, 2, 7, 38, 137):
        data = rng.integers(0, 256, size).astype(np.uint8).tobytes()
        assert crc16_ccitt_false(data) == binascii.crc_hqx(data, 0xFFFF)
