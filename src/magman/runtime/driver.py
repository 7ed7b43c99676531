"""Coil-array drivers: one interface for the simulated plant and for the real board on a serial link.

A driver takes the excitations u (K,) in [0, 1] chosen by the allocator (order of
``platform.coil_positions``) and returns what the coils did: measured currents and a status. It never
raises on a bad set-point (non-finite values mean "off"); link failures raise :class:`LinkError`, and
missing or erroneous replies come back as a :class:`DriverReply` with ``ok = False`` so that the
supervisor decides what to do.
"""

from __future__ import annotations

import math
import os
import select
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from magman.errors import MagmanError

from .protocol import STATUS_ERROR_MASK, CoilProtocol, MagmanProtocol, describe_status


class LinkError(MagmanError, RuntimeError):
    """The link to the coil driver is broken (no such port, port vanished, write failed).

    A :class:`~magman.errors.MagmanError`: a wrong ``--coils serial:PORT`` is one line for the user.
    """


@dataclass
class DriverReply:
    """What the coils report after a set-point was sent."""

    ok: bool
    """A reply to this command arrived and its status has no error bits."""
    currents: np.ndarray
    """(K,) measured coil currents (A); NaN when no reply arrived."""
    status: int
    """Device status bits (see :mod:`magman.runtime.protocol`); -1 when no reply arrived."""
    sequence: int
    round_trip: float
    """Seconds from writing the command to decoding its reply (NaN without a reply)."""
    error: str = ""
    """Empty when ok, else why not ("timeout", "status overcurrent", ...)."""


class CoilDriver(ABC):
    """The coil array seen by the control loop.

    ``open()``; then ``send(u)`` once per control period; ``all_off()`` at any time (never raises);
    ``close()`` switches the coils off first. Also a context manager.
    """

    coil_count: int

    def open(self) -> CoilDriver:
        return self

    @abstractmethod
    def send(self, excitations: np.ndarray) -> DriverReply:
        """Apply excitations (K,) in [0, 1] and return the measured state."""

    @abstractmethod
    def all_off(self) -> DriverReply:
        """Switch every coil off now (best effort: returns a reply with ok=False rather than raising)."""

    def close(self) -> None:
        """Switch the coils off and release the device."""
        self.all_off()

    def link_counts(self) -> dict[str, int]:
        """What the link saw that a reply cannot tell (a serial driver: rejected frames, late replies)."""
        return {}

    def __enter__(self) -> CoilDriver:
        return self.open()

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def _safe_excitations(self, excitations: np.ndarray) -> np.ndarray:
        u = np.asarray(excitations, dtype=float).reshape(-1)
        if len(u) != self.coil_count:
            raise ValueError(f"excitations: expected {self.coil_count} values, got {len(u)}")
        return np.where(np.isfinite(u), np.clip(u, 0.0, 1.0), 0.0)


class SimulatedCoilDriver(CoilDriver):
    """Coils driving a simulated plant on the wall clock (a ``PlantSimulator`` or a callback).

    At each ``send`` the plant is first advanced by the wall time elapsed since the previous call with the
    previous weights held (zero-order hold, as the real coils would), then the new weights apply. The
    measured currents are i = u i_max (the coil modules' current loop is much faster than the period).

    Parameters
    ----------
    platform : the platform (coil count, i_max, force law for u -> w).
    plant : object with ``advance(duration, weights)`` (``PlantSimulator``), or a callable
        ``plant(duration, weights)``; None simulates the coils only.
    clock : time source (s), ``time.monotonic`` by default; a test may pass a fake one.
    max_step : longest wall-time gap advanced in one call (s); a longer stall (debugger, overload) is
        clipped, so the plant falls behind the wall clock instead of taking one huge step.
    """

    def __init__(self, platform: Any, plant: Any = None, *, clock: Callable[[], float] = time.monotonic,
                 max_step: float = 0.1):
        from magman.actuation.coils import CoilModel

        self.platform = platform
        self.coils = CoilModel.from_platform(platform)
        self.coil_count = len(self.coils.positions)
        self.i_max = float(platform.coils.i_max)
        self.clock = clock
        self.max_step = float(max_step)
        if plant is None or hasattr(plant, "advance"):
            self._advance = None if plant is None else plant.advance
        elif callable(plant):
            self._advance = plant
        else:
            raise TypeError("plant must have advance(duration, weights) or be callable(duration, weights)")
        self.plant = plant
        step = getattr(plant, "dt", None)
        self._step = float(step) if step else None
        self._advanced = 0.0
        self.weights = np.zeros(self.coil_count)
        self.excitations = np.zeros(self.coil_count)
        self._last = None
        self._sequence = 0
        self.simulated_time = 0.0

    def open(self) -> SimulatedCoilDriver:
        self._last = self.clock()
        return self

    def _catch_up(self) -> None:
        now = self.clock()
        if self._last is None:
            self._last = now
            return
        elapsed = min(now - self._last, self.max_step)
        self._last = now
        if elapsed <= 0:
            return
        self.simulated_time += elapsed
        if self._advance is None:
            return
        if self._step is None:
            self._advance(elapsed, self.weights)
            self._advanced = self.simulated_time
            return
        # The plant integrates whole fixed steps: advance by as many as fit, carry the remainder, so the
        # plant stays locked to the wall clock (within one step) however the calls are spaced.
        steps = math.floor((self.simulated_time - self._advanced) / self._step + 1e-9)
        if steps >= 1:
            self._advance(steps * self._step, self.weights)
            self._advanced += steps * self._step

    def _apply(self, u: np.ndarray) -> DriverReply:
        start = self.clock()
        self._catch_up()
        self.excitations[:] = u
        self.weights[:] = self.coils.weights_from_excitation(u)
        self._sequence = (self._sequence + 1) & 0xFFFF
        return DriverReply(True, u * self.i_max, 0, self._sequence, self.clock() - start)

    def restart_clock(self) -> None:
        """Forget the wall time since the last call (set-up pauses are not plant time)."""
        self._last = self.clock()

    def sync(self) -> None:
        """Advance the plant to the present wall-clock moment with the weights held since the last send."""
        self._catch_up()

    def send(self, excitations: np.ndarray) -> DriverReply:
        return self._apply(self._safe_excitations(excitations))

    def all_off(self) -> DriverReply:
        return self._apply(np.zeros(self.coil_count))


class SerialCoilDriver(CoilDriver):
    """The coil-driver board on a serial port (pyserial), speaking a :class:`CoilProtocol`.

    Each ``send`` writes one command and waits up to ``reply_timeout`` for the reply carrying the same
    sequence number (older, late replies are discarded). The board must hear from us at least every 50 ms
    or its watchdog switches the coils off, so a loop at >= 20 Hz keeps it alive.

    Parameters
    ----------
    port : device path (``/dev/ttyACM0``, a pty from the emulator, ...) or an already open serial object.
    coil_count : K, the number of coils the board drives.
    protocol : the firmware's protocol (default ``magman-v1``).
    baudrate : line rate; irrelevant on USB CDC and ptys, 1 Mbit/s default for a real UART.
    reply_timeout : seconds to wait for a reply (default 2.5 ms, leaves room in a 3.7 ms period).
    """

    def __init__(self, port: Any, coil_count: int, *, protocol: CoilProtocol | None = None,
                 baudrate: int = 1_000_000, reply_timeout: float = 0.0025):
        self.port = port
        self.coil_count = int(coil_count)
        self.protocol = protocol or MagmanProtocol()
        self.baudrate = int(baudrate)
        self.reply_timeout = float(reply_timeout)
        self._serial: Any = None
        self._receiver = self.protocol.reply_receiver()
        self._sequence = 0
        self.replies = 0
        self.timeouts = 0
        self.late_replies = 0
        """Replies that arrived after their command's timeout (found while waiting for a later one)."""
        self.last_write = math.nan
        """``time.monotonic()`` when the latest command had been handed to the port."""

    @property
    def is_open(self) -> bool:
        return self._serial is not None

    def open(self) -> SerialCoilDriver:
        if self._serial is not None:
            return self
        if isinstance(self.port, (str, os.PathLike)):
            import serial

            try:
                self._serial = serial.Serial(os.fspath(self.port), self.baudrate, timeout=0, write_timeout=0.05,
                                             exclusive=True)
            except (serial.SerialException, OSError, ValueError) as error:
                raise LinkError(f"cannot open {self.port}: {error}") from None
        else:
            self._serial = self.port
        self._receiver = self.protocol.reply_receiver()
        return self

    def close(self) -> None:
        if self._serial is None:
            return
        try:
            self.all_off()
        finally:
            try:
                self._serial.close()
            finally:
                self._serial = None

    def send(self, excitations: np.ndarray) -> DriverReply:
        u = self._safe_excitations(excitations)
        return self._transact(lambda sequence: self.protocol.encode_command(sequence, u), all_off=False)

    def all_off(self) -> DriverReply:
        if self._serial is None:
            return DriverReply(False, np.full(self.coil_count, math.nan), -1, self._sequence, math.nan, "not open")
        try:
            return self._transact(self.protocol.encode_all_off, all_off=True)
        except LinkError as error:
            return DriverReply(False, np.full(self.coil_count, math.nan), -1, self._sequence, math.nan, str(error))

    def _transact(self, encode: Callable[[int], bytes], *, all_off: bool) -> DriverReply:
        if self._serial is None:
            raise LinkError("serial driver is not open")
        self._sequence = (self._sequence + 1) & 0xFFFF
        sequence = self._sequence
        frame = encode(sequence)
        serial_port = self._serial
        start = time.monotonic()
        try:
            serial_port.write(frame)
        except Exception as error:  # pyserial raises SerialException/SerialTimeoutException/OSError
            raise LinkError(f"write to {self.port} failed: {error}") from None
        self.last_write = time.monotonic()
        deadline = start + self.reply_timeout
        fd = serial_port.fileno()
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                self.timeouts += 1
                return DriverReply(False, np.full(self.coil_count, math.nan), -1, sequence, math.nan, "timeout")
            try:
                ready, _, _ = select.select([fd], [], [], remaining)
                if not ready:
                    continue
                data = serial_port.read(serial_port.in_waiting or 1)
            except Exception as error:
                raise LinkError(f"read from {self.port} failed: {error}") from None
            for body in self._receiver.feed(data):
                reply = self.protocol.decode_reply(body)
                if reply is None:
                    continue
                if reply.sequence != sequence:
                    self.late_replies += 1
                    continue  # a late answer to an earlier command
                self.replies += 1
                round_trip = time.monotonic() - start
                currents = np.full(self.coil_count, math.nan)
                count = min(len(reply.currents), self.coil_count)
                currents[:count] = reply.currents[:count]
                if len(reply.currents) != self.coil_count and not all_off:
                    return DriverReply(False, currents, reply.status, sequence, round_trip,
                                       f"device reports {len(reply.currents)} coils, expected {self.coil_count}")
                if reply.status & STATUS_ERROR_MASK and not all_off:
                    # (an answered all-off is a confirmed all-off, whatever else the board reports)
                    return DriverReply(False, currents, reply.status, sequence, round_trip,
                                       f"status {describe_status(reply.status)}")
                return DriverReply(True, currents, reply.status, sequence, round_trip)

    @property
    def crc_errors(self) -> int:
        """Reply frames rejected for a bad CRC so far (since open)."""
        return self._receiver.crc_errors

    def link_counts(self) -> dict[str, int]:
        return {"crc": int(self._receiver.crc_errors), "late": int(self.late_replies),
                "discarded_bytes": int(getattr(self._receiver, "discarded_bytes", 0))}


def parse_coils_spec(spec: str) -> tuple[str, str | None]:
    """``"sim"`` -> ("sim", None); ``"serial:/dev/ttyACM0"`` -> ("serial", "/dev/ttyACM0")."""
    if spec == "sim":
        return "sim", None
    if spec.startswith("serial:") and len(spec) > len("serial:"):
        return "serial", spec[len("serial:"):]
    raise MagmanError(f"coils = {spec!r}: use 'sim' or 'serial:PORT' (e.g. serial:/dev/ttyACM0)")
