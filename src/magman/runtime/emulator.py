"""A coil-driver board emulator on a pseudo-terminal, speaking the same protocol as the firmware.

Run it as a process of its own (as the real board is)::

    python -m magman.runtime.emulator --coils 16            # prints the pty path to connect to
    python -m magman.runtime.emulator --fd 5 --trace t.jsonl --drop-every 7

or from Python with :class:`EmulatedDevice` (creates the pty, starts the process, cleans up).

The emulated board: K coil channels whose currents follow the set-point i_max u with a first-order lag
(time constant ``--time-constant``, L/R of the coil) plus measurement noise; a watchdog that switches every
coil off when no valid command arrived for ``--watchdog`` seconds (50 ms) and reports STATUS_WATCHDOG in
the next reply; a CRC error sets STATUS_BAD_FRAME. Fault injection for tests of the host side:

    --drop-every N         do not answer every N-th command (it is still applied)
    --drop-after N         from the N-th command on, apply commands but never answer (broken return line)
    --corrupt-every N      answer every N-th command with a wrong CRC
    --error-after N        from the N-th command on, report --error-status (default overcurrent)
    --silent-after N       from the N-th command on, ignore everything (a hung firmware; watchdog still on)

``--trace FILE`` writes one JSON line per state change with ``time.monotonic()`` stamps (the same clock in
every process on Linux), so tests can check *when* the device switched its coils off.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import select
import signal
import subprocess
import sys
import time
import tty
from pathlib import Path
from typing import Any

import numpy as np

from .protocol import (
    PROTOCOLS,
    STATUS_BAD_FRAME,
    STATUS_OVERCURRENT,
    STATUS_WATCHDOG,
    CoilProtocol,
)


class DeviceModel:
    """The board's state machine, independent of the transport (so it is testable without a pty)."""

    def __init__(self, protocol: CoilProtocol, coil_count: int, *, i_max: float = 0.42,
                 time_constant: float = 0.002, noise: float = 0.0, watchdog: float = 0.05,
                 drop_every: int = 0, drop_after: int = 0, corrupt_every: int = 0, error_after: int = 0,
                 error_status: int = STATUS_OVERCURRENT, silent_after: int = 0, seed: int = 0,
                 trace: Any = None):
        self.protocol = protocol
        self.receiver = protocol.command_receiver()
        self.coil_count = coil_count
        self.i_max = i_max
        self.time_constant = time_constant
        self.noise = noise
        self.watchdog = watchdog
        self.drop_every = drop_every
        self.drop_after = drop_after
        self.corrupt_every = corrupt_every
        self.error_after = error_after
        self.error_status = error_status
        self.silent_after = silent_after
        self.rng = np.random.default_rng(seed)
        self.trace = trace
        self.setpoints = np.zeros(coil_count)
        self.currents = np.zeros(coil_count)
        self.current_time = time.monotonic()
        self.last_valid = self.current_time
        self.commands = 0
        self.sticky_status = 0
        self.coils_on = False

    def _record(self, now: float, kind: str, **fields: Any) -> None:
        if self.trace is not None:
            self.trace.write(json.dumps({"time": now, "kind": kind, **fields}) + "\n")

    def _settle(self, now: float) -> None:
        """Advance the coil currents to ``now`` (exact solution of the first-order lag)."""
        dt = max(now - self.current_time, 0.0)
        target = self.setpoints * self.i_max
        decay = math.exp(-dt / self.time_constant) if self.time_constant > 0 else 0.0
        self.currents = target + (self.currents - target) * decay
        self.current_time = now

    def _switch(self, now: float, setpoints: np.ndarray, reason: str, sequence: int | None = None) -> None:
        self._settle(now)
        self.setpoints = setpoints
        on = bool(np.any(setpoints > 0))
        if on != self.coils_on or reason != "command":
            self._record(now, "coils-on" if on else "coils-off", reason=reason, sequence=sequence,
                         max_setpoint=float(np.max(setpoints, initial=0.0)))
        self.coils_on = on

    def check_watchdog(self, now: float) -> None:
        if self.coils_on and now - self.last_valid > self.watchdog:
            self._switch(now, np.zeros(self.coil_count), "watchdog")
            self.sticky_status |= STATUS_WATCHDOG

    def next_deadline(self) -> float | None:
        """When the watchdog would fire (None while the coils are off)."""
        return self.last_valid + self.watchdog if self.coils_on else None

    def receive(self, data: bytes, now: float) -> list[bytes]:
        """Process received bytes; return the reply frames to send."""
        if self.silent_after and self.commands >= self.silent_after:
            return []
        errors_before = self.receiver.crc_errors
        bodies = self.receiver.feed(data)
        if self.receiver.crc_errors != errors_before:
            self.sticky_status |= STATUS_BAD_FRAME
            self._record(now, "bad-frame", count=self.receiver.crc_errors - errors_before)
        replies = []
        for body in bodies:
            command = self.protocol.decode_command(body)
            if command is None:
                continue
            self.commands += 1
            if self.silent_after and self.commands >= self.silent_after:
                self._record(now, "silent", command=self.commands)
                return replies
            self.last_valid = now
            if command.kind == getattr(self.protocol, "ALL_OFF", None) or len(command.setpoints) == 0:
                self._switch(now, np.zeros(self.coil_count), "all-off", command.sequence)
            else:
                setpoints = np.zeros(self.coil_count)
                count = min(len(command.setpoints), self.coil_count)
                setpoints[:count] = command.setpoints[:count]
                self._switch(now, setpoints, "command", command.sequence)
            self._settle(now)
            status = self.sticky_status
            self.sticky_status = 0
            if self.error_after and self.commands >= self.error_after:
                status |= self.error_status
            measured = self.currents + (self.rng.normal(0.0, self.noise, self.coil_count) if self.noise else 0.0)
            if (self.drop_every and self.commands % self.drop_every == 0) or (
                    self.drop_after and self.commands >= self.drop_after):
                self._record(now, "dropped-reply", sequence=command.sequence)
                continue
            frame = bytearray(self.protocol.encode_reply(command.sequence, status, measured))
            if self.corrupt_every and self.commands % self.corrupt_every == 0:
                frame[-1] ^= 0xFF
                self._record(now, "corrupted-reply", sequence=command.sequence)
            replies.append(bytes(frame))
        return replies


def serve(fd: int, device: DeviceModel, *, stop: list[bool]) -> None:
    """Serve the protocol on file descriptor ``fd`` (a pty master) until ``stop[0]`` becomes true."""
    while not stop[0]:
        deadline = device.next_deadline()
        now = time.monotonic()
        timeout = 0.05 if deadline is None else min(max(deadline - now, 0.0) + 1e-4, 0.05)
        try:
            ready, _, _ = select.select([fd], [], [], timeout)
        except InterruptedError:
            continue
        now = time.monotonic()
        if ready:
            try:
                data = os.read(fd, 4096)
            except OSError:
                # EIO: nobody holds the pty's other side at the moment; keep the watchdog running.
                data = b""
                time.sleep(0.001)
            if data:
                for frame in device.receive(data, now):
                    os.write(fd, frame)
        device.check_watchdog(time.monotonic())


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m magman.runtime.emulator", description=__doc__.split("\n")[0])
    parser.add_argument("--fd", type=int, help="serve on this inherited pty master fd (else make a pty)")
    parser.add_argument("--coils", type=int, default=16)
    parser.add_argument("--protocol", default="magman-v1", choices=sorted(PROTOCOLS))
    parser.add_argument("--i-max", type=float, default=0.42)
    parser.add_argument("--time-constant", type=float, default=0.002)
    parser.add_argument("--noise", type=float, default=0.0, help="current measurement noise std (A)")
    parser.add_argument("--watchdog", type=float, default=0.05)
    parser.add_argument("--drop-every", type=int, default=0)
    parser.add_argument("--drop-after", type=int, default=0)
    parser.add_argument("--corrupt-every", type=int, default=0)
    parser.add_argument("--error-after", type=int, default=0)
    parser.add_argument("--error-status", type=lambda s: int(s, 0), default=STATUS_OVERCURRENT)
    parser.add_argument("--silent-after", type=int, default=0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--trace", type=Path)
    args = parser.parse_args(argv)

    trace = open(args.trace, "a", buffering=1) if args.trace else None
    device = DeviceModel(PROTOCOLS[args.protocol](), args.coils, i_max=args.i_max,
                         time_constant=args.time_constant, noise=args.noise, watchdog=args.watchdog,
                         drop_every=args.drop_every, drop_after=args.drop_after, corrupt_every=args.corrupt_every,
                         error_after=args.error_after, error_status=args.error_status,
                         silent_after=args.silent_after, seed=args.seed, trace=trace)
    if args.fd is not None:
        fd = args.fd
    else:
        fd, slave = os.openpty()
        tty.setraw(slave)
        print(os.ttyname(slave), flush=True)
    stop = [False]

    def _stop(signum, frame):
        stop[0] = True

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    device._record(time.monotonic(), "ready", coils=args.coils)
    try:
        serve(fd, device, stop=stop)
    finally:
        device._switch(time.monotonic(), np.zeros(device.coil_count), "shutdown")
        if trace is not None:
            trace.close()
    return 0


class EmulatedDevice:
    """Start the emulator in its own process on a fresh pty; ``port`` is the path to open.

    >>> with EmulatedDevice(coils=16, drop_every=5) as device:        # doctest: +SKIP
    ...     driver = SerialCoilDriver(device.port, 16).open()

    ``trace()`` returns the device's state changes (a list of dicts with ``time`` in ``time.monotonic()``
    seconds); ``options`` are the emulator's command-line options with ``_`` for ``-``.
    """

    def __init__(self, coils: int = 16, *, trace: str | Path | None = None, **options: Any):
        self.coils = coils
        self.options = options
        self.trace_path = Path(trace) if trace else None
        self.process: subprocess.Popen | None = None
        self.port: str = ""
        self._slave: int | None = None

    def start(self) -> EmulatedDevice:
        master, slave = os.openpty()
        tty.setraw(slave)
        self._slave = slave  # held open so the pty stays up while the driver reconnects
        self.port = os.ttyname(slave)
        command = [sys.executable, "-m", "magman.runtime.emulator", "--fd", str(master), "--coils", str(self.coils)]
        if self.trace_path is not None:
            command += ["--trace", str(self.trace_path)]
        for key, value in self.options.items():
            command += [f"--{key.replace('_', '-')}", str(value)]
        self.process = subprocess.Popen(command, pass_fds=(master,), stdin=subprocess.DEVNULL)
        os.close(master)
        if self.trace_path is not None:
            self._wait_for("ready", timeout=20.0)
        return self

    def _wait_for(self, kind: str, timeout: float) -> None:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if any(entry["kind"] == kind for entry in self.trace()):
                return
            if self.process is not None and self.process.poll() is not None:
                raise RuntimeError(f"emulator exited with status {self.process.returncode}")
            time.sleep(0.01)
        raise TimeoutError(f"emulator did not report {kind!r} within {timeout} s")

    def trace(self) -> list[dict[str, Any]]:
        if self.trace_path is None or not self.trace_path.exists():
            return []
        entries = []
        for line in self.trace_path.read_text().splitlines():
            try:
                entries.append(json.loads(line))
            except json.JSONDecodeError:
                continue
        return entries

    def stop(self) -> None:
        if self.process is not None and self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
            try:
                self.process.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        self.process = None
        if self._slave is not None:
            os.close(self._slave)
            self._slave = None

    def __enter__(self) -> EmulatedDevice:
        return self.start()

    def __exit__(self, *exc: Any) -> None:
        self.stop()


if __name__ == "__main__":
    sys.exit(main())
