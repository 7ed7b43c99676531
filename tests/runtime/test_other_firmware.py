"""Another firmware's protocol is one small class: the real driver and the emulated board both use it."""

import os
import struct
import threading
import tty

import numpy as np

from magman.runtime import SerialCoilDriver
from magman.runtime.emulator import DeviceModel, serve
from magman.runtime.protocol import Command, CoilProtocol, Reply, crc16_ccitt_false


class EightBitProtocol(CoilProtocol):
    """A made-up older firmware: one sync byte, 8-bit sequence and set-points, currents in mA (uint16),
    CRC big-endian."""

    name = "eight-bit"
    SYNC_COMMAND, SYNC_REPLY = b"\xc3", b"\x3c"

    def _frame(self, sync, body):
        return sync + body + struct.pack(">H", crc16_ccitt_false(body))

    def encode_command(self, sequence, excitations):
        u = np.clip(np.nan_to_num(np.asarray(excitations, dtype=float)), 0, 1)
        return self._frame(self.SYNC_COMMAND,
                           bytes([sequence & 0xFF, len(u)]) + np.rint(u * 255).astype(np.uint8).tobytes())

    def encode_all_off(self, sequence):
        return self.encode_command(sequence, np.zeros(0))

    def command_receiver(self):
        return _BigEndianCrcReceiver(self.SYNC_COMMAND, 1)

    def reply_receiver(self):
        return _BigEndianCrcReceiver(self.SYNC_REPLY, 2, status=True)

    def decode_command(self, frame):
        sequence, count = frame[0], frame[1]
        return Command(1, sequence, np.frombuffer(frame, np.uint8, count, 2) / 255.0)

    def encode_reply(self, sequence, status, currents):
        milliamps = np.clip(np.rint(np.asarray(currents) * 1000), 0, 65535).astype(">u2")
        return self._frame(self.SYNC_REPLY,
                           bytes([sequence & 0xFF, status & 0xFF, len(milliamps)]) + milliamps.tobytes())

    def decode_reply(self, frame):
        sequence, status, count = frame[0], frame[1], frame[2]
        return Reply(sequence, status, np.frombuffer(frame, ">u2", count, 3) / 1000.0)


class _BigEndianCrcReceiver:
    """Sync byte, [sequence, (status,) count], items, CRC-16 big-endian: the same hunt-and-check idea."""

    def __init__(self, sync, item, status=False):
        self.sync, self.item, self.header = sync, item, 3 if status else 2
        self.buffer, self.crc_errors = bytearray(), 0

    def feed(self, data):
        self.buffer += data
        bodies = []
        while True:
            start = self.buffer.find(self.sync)
            if start < 0:
                self.buffer.clear()
                return bodies
            del self.buffer[:start]
            if len(self.buffer) < 1 + self.header:
                return bodies
            count = self.buffer[self.header]
            length = 1 + self.header + self.item * count + 2
            if len(self.buffer) < length:
                return bodies
            body = bytes(self.buffer[1:length - 2])
            if crc16_ccitt_false(body) == int.from_bytes(self.buffer[length - 2:length], "big"):
                bodies.append(body)
                del self.buffer[:length]
            else:
                self.crc_errors += 1
                del self.buffer[:1]


def test_the_real_driver_and_board_model_speak_another_protocol():
    protocol = EightBitProtocol()
    master, slave = os.openpty()
    tty.setraw(slave)
    device = DeviceModel(protocol, 4, i_max=0.42, time_constant=0.0)
    stop = [False]
    thread = threading.Thread(target=serve, args=(master, device), kwargs={"stop": stop}, daemon=True)
    thread.start()
    try:
        driver = SerialCoilDriver(os.ttyname(slave), 4, protocol=protocol, reply_timeout=0.5).open()
        reply = driver.send(np.array([0.0, 0.5, 1.0, 0.25]))
        assert reply.ok and reply.sequence == 1
        np.testing.assert_allclose(reply.currents, np.array([0.0, 0.5, 1.0, 0.25]) * 0.42, atol=2e-3)
        assert driver.all_off().ok and not device.coils_on
        driver.close()
    finally:
        stop[0] = True
        thread.join(timeout=2)
        os.close(master)
        os.close(slave)
