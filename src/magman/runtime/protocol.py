"""Framed binary protocol between the host and the coil-array driver board, and a CRC-16 to guard it.

Protocol ``magman-v1`` (all multi-byte fields little-endian, including the CRC)::

    command (host -> device)                     reply (device -> host)
    off  size  field                             off  size  field
    0    2     sync  A5 5A                       0    2     sync  5A A5
    2    1     kind  01 = set, 02 = all off      2    1     kind  81 = state
    3    2     sequence number (wraps at 2^16)   3    2     sequence number of the command answered
    5    1     coil count K (0 for all off)      5    1     status bits (STATUS_* below)
    6    2K    set-point per coil, uint16,       6    1     coil count K
               excitation u = value / 65535      7    2K    measured current per coil, int16, 0.1 mA
    6+2K 2     CRC-16/CCITT-FALSE of bytes       7+2K 2     CRC-16/CCITT-FALSE of bytes 2 .. 6+2K
               2 .. 5+2K (everything after sync)

With K = 16: 40-byte command, 41-byte reply. At 1 Mbit/s (USB CDC is faster still) a round trip takes
~0.8 ms on the wire, leaving room in the 3.7 ms period of a 270 Hz loop; at 115200 baud it would not fit
(7 ms), so the driver's default is 1 000 000 baud.

The device answers every valid command with one reply. A receiver hunts for the sync bytes, reads the
header, waits for the whole frame and checks the CRC; on a bad CRC or an impossible header it drops the
first sync byte and hunts again, so it resynchronizes after any garbage. While it waits for the rest of
a frame, it also looks for a complete valid frame starting later in what it holds: if there is one,
the frame it waited for was truncated (a byte lost on the line, a sender that restarted), and the
later frame is taken at once. So a short frame after a truncated long one, the 10-byte all-off after a
cut 40-byte command above all, is never held back waiting for bytes that may not come. Likewise a
complete frame is dropped when a complete valid frame starts inside it and ends after it: genuine
frames never overlap, so the first was cut and the next frame's bytes happened to complete it. (A complete
frame hidden inside the payload of a longer one would need the sync pair, a plausible header and a
matching CRC-16 by chance: about one in 65 536 of the rare payloads that contain a sync pair.)

Another firmware's protocol is a new subclass of :class:`CoilProtocol` (encode the command, decode the
reply, and for the emulator the reverse), nothing else in the driver changes.
"""

from __future__ import annotations

import struct
from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

STATUS_OVERCURRENT = 0x01
STATUS_OVERTEMPERATURE = 0x02
STATUS_WATCHDOG = 0x04
"""The device switched the coils off by itself since the previous reply (no valid command for 50 ms)."""
STATUS_BAD_FRAME = 0x08
"""The device received a frame with a bad CRC since the previous reply (a warning)."""
STATUS_SUPPLY = 0x10
STATUS_FAULT = 0x80
STATUS_ERROR_MASK = STATUS_OVERCURRENT | STATUS_OVERTEMPERATURE | STATUS_SUPPLY | STATUS_FAULT
"""Status bits that mean the device cannot be trusted to drive the coils: the supervisor stops on them."""

STATUS_NAMES = {
    STATUS_OVERCURRENT: "overcurrent",
    STATUS_OVERTEMPERATURE: "overtemperature",
    STATUS_WATCHDOG: "watchdog",
    STATUS_BAD_FRAME: "bad-frame",
    STATUS_SUPPLY: "supply",
    STATUS_FAULT: "fault",
}


def describe_status(status: int) -> str:
    """Status bits as text, e.g. ``"overcurrent|watchdog"`` (``"ok"`` when zero)."""
    names = [name for bit, name in STATUS_NAMES.items() if status & bit]
    unknown = status & ~sum(STATUS_NAMES)
    if unknown:
        names.append(f"0x{unknown:02x}")
    return "|".join(names) if names else "ok"


def _crc_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else (crc << 1)
        table.append(crc & 0xFFFF)
    return tuple(table)


_CRC_TABLE = _crc_table()


def crc16_ccitt_false(data: bytes | bytearray | memoryview, crc: int = 0xFFFF) -> int:
    """CRC-16/CCITT-FALSE: polynomial 0x1021, initial value 0xFFFF, no reflection, no final XOR.

    The standard check value: ``crc16_ccitt_false(b"123456789") == 0x29B1``.
    """
    table = _CRC_TABLE
    for byte in bytes(data):
        crc = ((crc << 8) & 0xFFFF) ^ table[(crc >> 8) ^ byte]
    return crc


@dataclass(frozen=True)
class Command:
    """A decoded command (device side)."""

    kind: int
    sequence: int
    setpoints: np.ndarray
    """(K,) excitations in [0, 1] (empty for all off)."""


@dataclass(frozen=True)
class Reply:
    """A decoded reply (host side)."""

    sequence: int
    status: int
    currents: np.ndarray
    """(K,) measured coil currents (A)."""


class FrameReceiver:
    """Incremental frame hunter: feed it bytes as they arrive, it returns the complete valid frames.

    A frame is ``sync + header + payload + CRC``; ``frame_length(header)`` gives the full length from the
    header bytes (or None for an impossible header). Bad frames are counted and skipped byte by byte.
    """

    def __init__(self, sync: bytes, header_size: int, frame_length, max_frame: int):
        self.sync = sync
        self.header_size = header_size
        self.frame_length = frame_length
        self.max_frame = max_frame
        self.buffer = bytearray()
        self.crc_errors = 0
        self.discarded_bytes = 0
        self.truncated_frames = 0
        """Frames abandoned because a complete valid frame started inside them (see the module docstring)."""

    def feed(self, data: bytes) -> list[bytes]:
        """Add received bytes; return the payloads (bytes after sync, without CRC) of complete valid frames."""
        self.buffer += data
        frames = []
        sync, buffer = self.sync, self.buffer
        while True:
            start = buffer.find(sync)
            if start < 0:
                # Keep a possible first half of a sync at the end.
                keep = 1 if buffer[-1:] == sync[:1] else 0
                self.discarded_bytes += len(buffer) - keep
                del buffer[: len(buffer) - keep]
                return frames
            if start:
                self.discarded_bytes += start
                del buffer[:start]
            if len(buffer) < len(sync) + self.header_size:
                return frames
            length = self.frame_length(bytes(buffer[len(sync): len(sync) + self.header_size]))
            if length is None or length > self.max_frame:
                self.discarded_bytes += 1
                del buffer[:1]
                continue
            if len(buffer) < length:
                later = self._complete_frame_after(1)
                if later is None:
                    return frames
                self.truncated_frames += 1
                self.discarded_bytes += later
                del buffer[:later]
                continue
            if not self._valid_at(0, length):
                self.crc_errors += 1
                self.discarded_bytes += 1
                del buffer[:1]
                continue
            overlapping = self._complete_frame_after(1, before=length, beyond=length)
            if overlapping is not None:
                # Two genuine frames never overlap: this one was cut, and the bytes that completed its
                # CRC belong to the frame that starts inside it.
                self.truncated_frames += 1
                self.discarded_bytes += overlapping
                del buffer[:overlapping]
                continue
            frames.append(bytes(buffer[len(sync): length - 2]))
            del buffer[:length]

    def _length_at(self, start: int) -> int | None:
        """Length of the frame whose sync starts at ``start`` (None: header incomplete or impossible)."""
        header_start = start + len(self.sync)
        if len(self.buffer) < header_start + self.header_size:
            return None
        length = self.frame_length(bytes(self.buffer[header_start: header_start + self.header_size]))
        return None if length is None or length > self.max_frame else length

    def _valid_at(self, start: int, length: int) -> bool:
        buffer = self.buffer
        (received_crc,) = struct.unpack_from("<H", buffer, start + length - 2)
        return crc16_ccitt_false(buffer[start + len(self.sync): start + length - 2]) == received_crc

    def _complete_frame_after(self, offset: int, before: int | None = None, beyond: int = 0) -> int | None:
        """Start of the first complete, valid frame at or after ``offset`` (and before ``before``) that ends
        after ``beyond``, or None."""
        buffer, sync = self.buffer, self.sync
        start = buffer.find(sync, offset, len(buffer) if before is None else before + len(sync) - 1)
        while start >= 0:
            length = self._length_at(start)
            end = start + length if length is not None else 0
            if length is not None and beyond < end <= len(buffer) and self._valid_at(start, length):
                return start
            start = buffer.find(sync, start + 1, len(buffer) if before is None else before + len(sync) - 1)
        return None


class CoilProtocol(ABC):
    """What a coil-driver firmware speaks. The driver and the emulator only use these methods."""

    name: str = "abstract"

    @abstractmethod
    def encode_command(self, sequence: int, excitations: np.ndarray) -> bytes:
        """Frame setting every coil's excitation (K,) in [0, 1]."""

    @abstractmethod
    def encode_all_off(self, sequence: int) -> bytes:
        """Frame switching every coil off."""

    @abstractmethod
    def reply_receiver(self) -> FrameReceiver:
        """A fresh host-side receiver of reply frames.

        Any object with ``feed(bytes) -> list[bytes]`` (complete, checked frame bodies) and a
        ``crc_errors`` count will do; :class:`FrameReceiver` covers sync + header + CRC framings.
        """

    @abstractmethod
    def decode_reply(self, frame: bytes) -> Reply | None:
        """A reply from a valid frame body (None if it is not a reply)."""

    # Device side, used by the emulator (and useful to a firmware author as the reference).
    @abstractmethod
    def command_receiver(self) -> FrameReceiver:
        """A fresh device-side receiver of command frames."""

    @abstractmethod
    def decode_command(self, frame: bytes) -> Command | None:
        """A command from a valid frame body (None if unknown)."""

    @abstractmethod
    def encode_reply(self, sequence: int, status: int, currents: np.ndarray) -> bytes:
        """Reply frame with measured currents (K,) in A."""

    def reply_size(self, coil_count: int) -> int:
        """Bytes of one reply (for timing budgets)."""
        return len(self.encode_reply(0, 0, np.zeros(coil_count)))


class MagmanProtocol(CoilProtocol):
    """Protocol ``magman-v1`` (see the module docstring for the frame layout)."""

    name = "magman-v1"
    COMMAND_SYNC = b"\xa5\x5a"
    REPLY_SYNC = b"\x5a\xa5"
    SET = 0x01
    ALL_OFF = 0x02
    STATE = 0x81
    MAX_COILS = 64
    SETPOINT_FULL_SCALE = 65535
    CURRENT_UNIT = 1e-4
    """A (0.1 mA per count of a reply's int16 current)."""

    def encode_command(self, sequence: int, excitations: np.ndarray) -> bytes:
        u = np.asarray(excitations, dtype=float)
        if u.ndim != 1 or len(u) > self.MAX_COILS:
            raise ValueError(f"excitations must be (K,) with K <= {self.MAX_COILS}, got shape {u.shape}")
        # NaN would be undefined on the wire: a non-finite request means "off" for that coil.
        u = np.where(np.isfinite(u), np.clip(u, 0.0, 1.0), 0.0)
        values = np.rint(u * self.SETPOINT_FULL_SCALE).astype("<u2")
        body = struct.pack("<BHB", self.SET, sequence & 0xFFFF, len(values)) + values.tobytes()
        return self.COMMAND_SYNC + body + struct.pack("<H", crc16_ccitt_false(body))

    def encode_all_off(self, sequence: int) -> bytes:
        body = struct.pack("<BHB", self.ALL_OFF, sequence & 0xFFFF, 0)
        return self.COMMAND_SYNC + body + struct.pack("<H", crc16_ccitt_false(body))

    def _command_length(self, header: bytes) -> int | None:
        kind, _, count = struct.unpack("<BHB", header)
        if kind not in (self.SET, self.ALL_OFF) or count > self.MAX_COILS or (kind == self.ALL_OFF and count):
            return None
        return 2 + 4 + 2 * count + 2

    def _reply_length(self, header: bytes) -> int | None:
        kind, _, _, count = struct.unpack("<BHBB", header)
        if kind != self.STATE or count > self.MAX_COILS:
            return None
        return 2 + 5 + 2 * count + 2

    def command_receiver(self) -> FrameReceiver:
        return FrameReceiver(self.COMMAND_SYNC, 4, self._command_length, 2 + 4 + 2 * self.MAX_COILS + 2)

    def reply_receiver(self) -> FrameReceiver:
        return FrameReceiver(self.REPLY_SYNC, 5, self._reply_length, 2 + 5 + 2 * self.MAX_COILS + 2)

    def decode_command(self, frame: bytes) -> Command | None:
        kind, sequence, count = struct.unpack_from("<BHB", frame)
        values = np.frombuffer(frame, dtype="<u2", count=count, offset=4)
        return Command(kind, sequence, values / self.SETPOINT_FULL_SCALE)

    def encode_reply(self, sequence: int, status: int, currents: np.ndarray) -> bytes:
        counts = np.clip(np.rint(np.asarray(currents, dtype=float) / self.CURRENT_UNIT), -32768, 32767)
        values = counts.astype("<i2")
        body = struct.pack("<BHBB", self.STATE, sequence & 0xFFFF, status & 0xFF, len(values)) + values.tobytes()
        return self.REPLY_SYNC + body + struct.pack("<H", crc16_ccitt_false(body))

    def decode_reply(self, frame: bytes) -> Reply | None:
        kind, sequence, status, count = struct.unpack_from("<BHBB", frame)
        if kind != self.STATE:
            return None
        values = np.frombuffer(frame, dtype="<i2", count=count, offset=5)
        return Reply(sequence, status, values * self.CURRENT_UNIT)


PROTOCOLS: dict[str, type[CoilProtocol]] = {MagmanProtocol.name: MagmanProtocol}
"""Known protocols by name (``--protocol`` of the emulator and driver)."""
