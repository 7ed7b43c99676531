"""Shared memory between the loop's process and the dashboard's server process.

:class:`SnapshotRing`: the loop's snapshots, a fixed number of fixed-size slots written round and round.
The loop (the tap) is the only writer and never waits: it marks the slot it writes as busy (sequence
-1), fills it with plain float64 numbers and an ASCII status, then stamps the slot with its sequence
number and raises the written count. A full ring overwrites its oldest slot (drop-oldest). A reader
copies a slot and compares the slot's sequence number before and after the copy: if it is not the one
it expected, the slot was being overwritten while it copied and the snapshot counts as missed. (Plain
aligned 8-byte stores, in program order: what x86-64 and the memory model of CPython's own stores give.)

The ring's header also holds the **coil switch**: "all coils off" is one integer the server process
sets and :class:`~magman.dashboard.tap.CoilGate` reads at every tick, so it takes effect in the first
tick after the request with no message in between.

:class:`FrameSlot`: the newest real camera image (``magman run --camera ... --dashboard``), copied in
by the capture thread at most :data:`~magman.dashboard.frames.FRAME_RATE` times per second, read the
same way (sequence before and after).

The loop's process creates both (``create``) and removes them (``unlink``); the server attaches by name.
"""

from __future__ import annotations

import math
import sys
import time
from multiprocessing import shared_memory
from typing import Any

import numpy as np

#: Slots of the ring (512 snapshots: 9.5 s at 54 per second).
RING_SLOTS = 512
#: Bytes of the allocation status text in a slot.
STATUS_BYTES = 24
_HEADER = 8  # int64: written, slots, slot bytes, coils, balls, coil switch, (2 spare)
_WRITTEN, _SLOTS, _SLOT_BYTES, _COILS, _BALLS, _SWITCH = range(6)
# float64 fields of a slot, then the per-coil and per-ball blocks (see _Layout)
_T, _FRAME, _INNOVATION, _LATENESS, _COILS_OFF, _TRIPPED, _N_COILS, _N_EST, _N_MEAS, _N_FORCE, _N_PLANT, _N_REF = \
    range(12)
_FIXED = 12


class _Layout:
    """Offsets (in float64 numbers) of one slot's blocks for ``coils`` coils and ``balls`` balls."""

    def __init__(self, coils: int, balls: int):
        self.coils, self.balls = coils, balls
        self.u = _FIXED
        self.position = self.u + coils
        self.velocity = self.position + 2 * balls
        self.meas = self.velocity + 2 * balls
        self.force = self.meas + 2 * balls
        self.plant = self.force + 2 * balls
        self.ref = self.plant + 4 * balls
        self.floats = self.ref + 2 * balls
        self.slot_bytes = 8 * (1 + self.floats) + STATUS_BYTES


def _attach(name: str) -> shared_memory.SharedMemory:
    """The memory ``name``, not registered with this process's resource tracker: only its creator removes it
    (before Python 3.13 an attaching process's tracker would remove it when that process ends)."""
    if sys.version_info >= (3, 13):
        return shared_memory.SharedMemory(name=name, track=False)
    from multiprocessing import resource_tracker

    register = resource_tracker.register
    resource_tracker.register = lambda name, rtype: None
    try:
        return shared_memory.SharedMemory(name=name)
    finally:
        resource_tracker.register = register


def _pairs(values: list, start: int, count: int) -> list[list[float]]:
    return [values[start + 2 * i:start + 2 * i + 2] for i in range(count)]


class SnapshotRing:
    """The loop's snapshots in shared memory (see the module). ``create`` in the loop's process, ``attach``
    in the server's; ``write`` is the loop's, ``since`` / ``latest`` the reader's."""

    def __init__(self, memory: shared_memory.SharedMemory, owner: bool):
        self.memory = memory
        self.owner = owner
        self._header = np.ndarray((_HEADER,), np.int64, memory.buf)
        self.slots = int(self._header[_SLOTS])
        self.layout = _Layout(int(self._header[_COILS]), int(self._header[_BALLS]))
        slot_bytes = int(self._header[_SLOT_BYTES])
        base = 8 * _HEADER
        self._sequences = np.ndarray((self.slots,), np.int64, memory.buf, base, (slot_bytes,))
        self._rows = np.ndarray((self.slots, self.layout.floats), np.float64, memory.buf, base + 8,
                                (slot_bytes, 8))
        self._texts = np.ndarray((self.slots, STATUS_BYTES), np.uint8, memory.buf,
                                 base + 8 + 8 * self.layout.floats, (slot_bytes, 1))
        self.switch = memory.buf[8 * _SWITCH:8 * _SWITCH + 8].cast("q")
        """The coil switch: ``switch[0]`` non-zero holds every coil off (see :class:`CoilGate`)."""
        self._status_codes: dict[str, np.ndarray] = {}

    @classmethod
    def create(cls, coils: int, balls: int, slots: int = RING_SLOTS) -> SnapshotRing:
        if coils < 1 or balls < 1 or slots < 2:
            raise ValueError(f"ring of {slots} slots for {coils} coils and {balls} balls")
        layout = _Layout(coils, balls)
        memory = shared_memory.SharedMemory(create=True, size=8 * _HEADER + slots * layout.slot_bytes)
        header = np.ndarray((_HEADER,), np.int64, memory.buf)
        header[:] = 0
        header[[_SLOTS, _SLOT_BYTES, _COILS, _BALLS]] = slots, layout.slot_bytes, coils, balls
        del header
        ring = cls(memory, owner=True)
        ring._sequences[:] = -1
        return ring

    @classmethod
    def attach(cls, name: str) -> SnapshotRing:
        return cls(_attach(name), owner=False)

    @property
    def name(self) -> str:
        return self.memory.name

    @property
    def coils_off(self) -> bool:
        return bool(self.switch[0])

    @coils_off.setter
    def coils_off(self, off: bool) -> None:
        self.switch[0] = 1 if off else 0

    # -- the writer (the loop's tap) -------------------------------------------------------------------------
    def fits(self, coils: int, balls: int) -> bool:
        return coils <= self.layout.coils and balls <= self.layout.balls

    def write(self, t: float, *, frame: int, innovation: float, lateness: float, coils_off: bool, tripped: bool,
              status: str, excitation: Any, positions: Any, velocities: Any, measurements: Any, force: Any,
              plant: Any, reference: Any) -> None:
        """One snapshot (numpy arrays as the loop has them: (B, 2) positions, (C,) excitation, (B, >=4) plant
        or None, (B, 2) reference or None). Never waits; overwrites the oldest slot when the ring is full.
        About ten slice copies into the slot: ~10 us, every ``decimation`` ticks."""
        layout = self.layout
        written = int(self._header[_WRITTEN])
        slot = written % self.slots
        self._sequences[slot] = -1
        row = self._rows[slot]
        n_coils, n_est, n_meas = len(excitation), len(positions), len(measurements)
        n_force = len(force)
        row[:_FIXED] = (t, frame, innovation, lateness, coils_off, tripped, n_coils, n_est, n_meas, n_force,
                        0 if plant is None else len(plant), -1 if reference is None else len(reference))
        row[layout.u:layout.u + n_coils] = excitation
        row[layout.position:layout.position + 2 * n_est] = positions.reshape(-1)
        row[layout.velocity:layout.velocity + 2 * n_est] = velocities.reshape(-1)
        if n_meas:
            row[layout.meas:layout.meas + 2 * n_meas] = measurements.reshape(-1)
        if n_force:
            row[layout.force:layout.force + 2 * n_force] = np.reshape(force, -1)
        if plant is not None:
            row[layout.plant:layout.plant + 4 * len(plant)] = plant[:, :4].reshape(-1)
        if reference is not None:
            row[layout.ref:layout.ref + 2 * len(reference)] = reference.reshape(-1)
        code = self._status_codes.get(status)
        if code is None:
            code = self._status_codes[status] = np.frombuffer(
                status.encode("ascii", "replace")[:STATUS_BYTES].ljust(STATUS_BYTES, b"\0"), np.uint8)
        self._texts[slot] = code
        self._sequences[slot] = written
        self._header[_WRITTEN] = written + 1

    # -- the reader (the server) -----------------------------------------------------------------------------
    @property
    def last_sequence(self) -> int:
        """Sequence number of the newest snapshot (-1 before the first)."""
        return int(self._header[_WRITTEN]) - 1

    def since(self, sequence: int, limit: int | None = None) -> tuple[list[dict], int, int]:
        """Snapshots numbered after ``sequence`` (oldest first, at most the newest ``limit``), as
        :meth:`~magman.dashboard.buffer.StateBuffer.since`: ``(items, newest, missed)``."""
        newest = self.last_sequence
        if newest <= sequence:
            return [], newest, 0
        start = max(sequence + 1, newest - self.slots + 2, 0)  # the slot after the newest may be in writing
        if limit is not None:
            start = max(start, newest - limit + 1)
        items = []
        for number in range(start, newest + 1):
            item = self._read(number)
            if item is not None:
                items.append(item)
        return items, newest, newest - sequence - len(items)

    def latest(self) -> dict | None:
        items, _, _ = self.since(self.last_sequence - 1)
        return items[-1] if items else None

    def _read(self, number: int) -> dict | None:
        slot = number % self.slots
        if self._sequences[slot] != number:
            return None
        values = self._rows[slot].tolist()
        text = self._texts[slot].tobytes()
        if self._sequences[slot] != number:  # overwritten while copied
            return None
        layout = self.layout
        n_coils, n_est, n_meas, n_force, n_plant, n_ref = (int(v) for v in values[_N_COILS:_N_REF + 1])
        position, velocity = _pairs(values, layout.position, n_est), _pairs(values, layout.velocity, n_est)
        state: dict[str, Any] = {
            "t": values[_T],
            "est": [p + v for p, v in zip(position, velocity)],
            "meas": _pairs(values, layout.meas, n_meas),
            "frame": int(values[_FRAME]),
            "u": values[layout.u:layout.u + n_coils],
            "force": _pairs(values, layout.force, n_force),
            "alloc": text.rstrip(b"\0").decode("ascii", "replace"),
            "innovation": values[_INNOVATION],
            "lateness": values[_LATENESS],
            "coils_off": bool(values[_COILS_OFF]),
            "tripped": bool(values[_TRIPPED]),
        }
        if n_plant:
            state["plant"] = [values[layout.plant + 4 * i:layout.plant + 4 * i + 4] for i in range(n_plant)]
        state["ref"] = _pairs(values, layout.ref, n_ref) if n_ref > 0 else None
        return state

    def close(self) -> None:
        """Let go of the memory (and remove it, in the process that created it)."""
        self.switch.release()
        del self._header, self._sequences, self._rows, self._texts, self._status_codes
        self.memory.close()
        if self.owner:
            self.memory.unlink()


_NONE, _BUSY = -1, -2  # a frame slot's sequence before the first image, and while one is copied in


class FrameSlot:
    """The newest real camera image in shared memory (BGR or grey, up to ``capacity`` bytes)."""

    def __init__(self, memory: shared_memory.SharedMemory, owner: bool, rate: float):
        self.memory = memory
        self.owner = owner
        self.rate = float(rate)
        self._header = np.ndarray((4,), np.int64, memory.buf)  # sequence, height, width, channels
        self.capacity = memory.size - 32
        self._made = -math.inf
        self._count = 0
        self.too_large: tuple[int, ...] | None = None
        """The shape of an image that did not fit (it is not shown)."""

    @classmethod
    def create(cls, resolution: tuple[int, int], rate: float) -> FrameSlot:
        width, height = resolution
        size = 32 + max(3 * int(width) * int(height), 3 * 1920 * 1080)
        memory = shared_memory.SharedMemory(create=True, size=size)
        slot = cls(memory, owner=True, rate=rate)
        slot._header[:] = (_NONE, 0, 0, 0)
        return slot

    @classmethod
    def attach(cls, name: str) -> FrameSlot:
        return cls(_attach(name), owner=False, rate=0.0)

    @property
    def name(self) -> str:
        return self.memory.name

    def put(self, image: np.ndarray) -> None:
        """Copy ``image`` in, unless one was copied less than 1 / rate s ago (called for every frame)."""
        now = time.monotonic()
        if now - self._made < 1.0 / self.rate:
            return
        self._made = now
        image = np.ascontiguousarray(image, dtype=np.uint8)
        if image.nbytes > self.capacity:
            self.too_large = image.shape
            return
        header = self._header
        header[0] = _BUSY
        height, width = image.shape[:2]
        header[1:] = height, width, 1 if image.ndim == 2 else image.shape[2]
        self.memory.buf[32:32 + image.nbytes] = image.reshape(-1)
        self._count += 1
        header[0] = self._count

    @property
    def image(self) -> np.ndarray | None:
        """A copy of the newest image (None before the first, or when it was being overwritten three times)."""
        for _ in range(3):
            sequence = int(self._header[0])
            if sequence == _NONE:
                return None
            if sequence == _BUSY:
                time.sleep(0.001)
                continue
            height, width, channels = (int(v) for v in self._header[1:])
            data = np.frombuffer(self.memory.buf, np.uint8, height * width * channels, 32).copy()
            if int(self._header[0]) == sequence:
                return data.reshape((height, width) if channels == 1 else (height, width, channels))
        return None

    def close(self) -> None:
        del self._header
        self.memory.close()
        if self.owner:
            self.memory.unlink()
