"""The two ends of the link between the loop's process and the dashboard's server process.

The loop's process holds a :class:`LoopLink`: the shared memory (:class:`~magman.dashboard.shared.SnapshotRing`,
and a :class:`~magman.dashboard.shared.FrameSlot` for a real camera) and one end of a duplex pipe. A
thread of its own (``magman-dashboard-link``) waits on the pipe, and when the page asks for something it
hands it to the loop *host* (:class:`~magman.dashboard.live.RunHost` for ``magman run``,
:class:`~magman.dashboard.live.LiveHost` for the runs started from the page): the host builds what is
asked (a regulator, a checked path, gains) in that thread and the loop's tap applies it between two
ticks. While no page asks, the thread sleeps in the pipe's read and costs the loop nothing; while it
builds something (a path's check takes milliseconds) it shares the interpreter lock with the loop, so the
link lowers the interpreter's switch interval to :data:`SWITCH_INTERVAL` for as long as it handles the
request (the longest the loop thread then waits for the lock) and puts it back after: kept low all the
time, it makes the loop's process hand the lock between its threads more often, at a cost to every step.

The server's process holds a :class:`LoopClient`: the same shared memory attached by name, the other end
of the pipe, and a reader thread that matches replies to requests and keeps the host's newest
session description.

Messages (tuples, pickled by the pipe):

server -> loop
    ``("listening", port, token)`` once the page is served, or ``("failed", message)``;
    ``("command", number, name, args)``.
loop -> server
    ``("reply", number, error or None)``; ``("session", description)`` whenever the host's session
    changes (running, ended, task, choice, run folder, planned path, gains, platform, camera);
    ``("shutdown",)``.

When the server's process ends for any reason, the loop side reads the end of the pipe and says so
(``on_lost``); the loop itself goes on (without a page). When the loop's process ends, the server side
reads the end of the pipe and the server stops.
"""

from __future__ import annotations

import asyncio
import itertools
import sys
import threading
from concurrent.futures import Future
from dataclasses import dataclass
from typing import Any

from magman.errors import MagmanError

#: Interpreter switch interval (s; Python's default 5 ms) while the link thread carries out a request.
#: Building a change (a path and its reachability check, a new controller) is Python that holds the
#: interpreter lock for up to tens of milliseconds; at 0.1 ms the loop thread waits at most that long
#: for the lock. Only while a request is handled: a short interval all the time makes every thread
#: of the loop's process hand the lock over more often, which costs each control step 10-20 %.
SWITCH_INTERVAL = 0.0001


@dataclass
class RemoteEnd:
    """What the server's process needs to attach (picklable: names and a pipe end)."""

    connection: Any
    ring: str | None
    frames: str | None


class LoopLink:
    """The loop process's end (see the module). ``host`` answers ``command(name, args)`` and ``describe()``.

    ``ring``: the snapshot ring for ``(coils, balls)`` (None: a replay, nothing to watch); ``frames``:
    the camera resolution when real frames are to be shown.
    """

    def __init__(self, *, coils: int | None = None, balls: int | None = None,
                 frames: tuple[int, int] | None = None, on_lost: Any = None):
        import multiprocessing

        from .frames import FRAME_RATE
        from .shared import FrameSlot, SnapshotRing

        self.ring = SnapshotRing.create(coils, balls) if coils is not None else None
        self.frames = FrameSlot.create(frames, FRAME_RATE) if frames is not None else None
        self.connection, self._remote = multiprocessing.get_context("spawn").Pipe(duplex=True)
        self.host: Any = None
        self.on_lost = on_lost
        self.listening: tuple | None = None
        self.failure: str | None = None
        self.lost = threading.Event()
        """Set when the server's end of the pipe closed."""
        self.closing = False
        self._ready = threading.Event()
        self._send_lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._switch_interval: float | None = None

    def remote(self) -> RemoteEnd:
        return RemoteEnd(self._remote, None if self.ring is None else self.ring.name,
                         None if self.frames is None else self.frames.name)

    def release_remote(self) -> None:
        """Close this process's copy of the server's pipe end (once the server process has it), so that
        the end of the server's process is seen here."""
        self._remote.close()

    def start(self) -> LoopLink:
        self._switch_interval = sys.getswitchinterval()
        self._thread = threading.Thread(target=self._serve, name="magman-dashboard-link", daemon=True)
        self._thread.start()
        return self

    def wait_listening(self, timeout: float) -> tuple:
        """``(port, token)`` once the server listens (MagmanError if it failed or ended)."""
        self._ready.wait(timeout)
        if self.listening is None:
            raise MagmanError(self.failure or f"dashboard: the server did not start within {timeout:g} s")
        return self.listening

    def send(self, message: tuple) -> bool:
        with self._send_lock:
            try:
                self.connection.send(message)
                return True
            except (OSError, ValueError, BrokenPipeError):
                return False

    def push_session(self) -> None:
        """Tell the server the host's session (from any thread of this process)."""
        if self.host is not None:
            self.send(("session", self.host.describe()))

    def _serve(self) -> None:
        connection = self.connection
        while True:
            try:
                message = connection.recv()
            except (EOFError, OSError):
                break
            kind = message[0]
            if kind == "command":
                _, number, name, args = message
                sys.setswitchinterval(min(SWITCH_INTERVAL, self._switch_interval))
                try:
                    if self.host is None:
                        raise MagmanError(f"{name}: nothing to steer here")
                    self.host.command(str(name), dict(args))
                    error = None
                except (MagmanError, ValueError, KeyError, TypeError) as failure:
                    error = f"missing {failure}" if isinstance(failure, KeyError) else str(failure)
                except Exception as failure:  # the host's own bug: the page is told, this thread goes on
                    error = f"{type(failure).__name__}: {failure}"
                finally:
                    sys.setswitchinterval(self._switch_interval)
                self.send(("reply", number, error))
                self.push_session()
            elif kind == "listening":
                self.listening = tuple(message[1:])
                self.push_session()
                self._ready.set()
            elif kind == "failed":
                self.failure = str(message[1])
                self._ready.set()
        self.lost.set()
        self._ready.set()
        if not self.closing and self.on_lost is not None:
            self.on_lost()

    def close(self) -> None:
        """Ask the server to stop (if it still runs); then free the shared memory (after the server
        process has ended: :meth:`~magman.dashboard.process.DashboardServer.stop`)."""
        self.closing = True
        self.send(("shutdown",))

    def free(self) -> None:
        if self._switch_interval is not None:
            sys.setswitchinterval(self._switch_interval)
            self._switch_interval = None
        for part in (self.ring, self.frames):
            if part is not None:
                part.close()
        self.ring = self.frames = None
        try:
            self.connection.close()
        except OSError:
            pass


class LoopClient:
    """The server process's end (see the module): the ring and frames attached, requests and replies."""

    def __init__(self, end: RemoteEnd, on_session: Any = None, on_closed: Any = None):
        from .shared import FrameSlot, SnapshotRing

        self.connection = end.connection
        self.ring = SnapshotRing.attach(end.ring) if end.ring else None
        self.frames = FrameSlot.attach(end.frames) if end.frames else None
        self.session: dict[str, Any] = {}
        self.on_session = on_session
        self.on_closed = on_closed
        self.closed = threading.Event()
        self._numbers = itertools.count(1)
        self._waiting: dict[int, Future] = {}
        self._send_lock = threading.Lock()
        self._thread: threading.Thread | None = None

    def start(self) -> LoopClient:
        self._thread = threading.Thread(target=self._read, name="magman-dashboard-client", daemon=True)
        self._thread.start()
        return self

    def send(self, message: tuple) -> None:
        with self._send_lock:
            self.connection.send(message)

    def set_coils_off(self, off: bool) -> None:
        """"All coils off": straight into the shared switch the loop's gate reads every tick."""
        self.ring.coils_off = off

    async def request(self, name: str, args: dict, timeout: float) -> None:
        """Ask the loop's host; raises MagmanError with its answer when refused."""
        if self.closed.is_set():
            raise MagmanError(f"{name}: the loop's process is gone")
        number = next(self._numbers)
        future: Future = Future()
        self._waiting[number] = future
        try:
            self.send(("command", number, name, args))
            error = await asyncio.wait_for(asyncio.wrap_future(future), timeout)
        except asyncio.TimeoutError:
            raise MagmanError(f"{name}: the loop did not answer within {timeout:g} s") from None
        except OSError:
            raise MagmanError(f"{name}: the loop's process is gone") from None
        finally:
            self._waiting.pop(number, None)
        if error is not None:
            raise MagmanError(error)

    def _read(self) -> None:
        while True:
            try:
                message = self.connection.recv()
            except (EOFError, OSError):
                break
            kind = message[0]
            if kind == "reply":
                future = self._waiting.get(message[1])
                if future is not None and not future.done():
                    future.set_result(message[2])
            elif kind == "session":
                self.session = message[1]
                if self.on_session is not None:
                    self.on_session(self.session)
            elif kind == "shutdown":
                break
        self.closed.set()
        for future in list(self._waiting.values()):
            if not future.done():
                future.set_result("the loop's process is gone")
        if self.on_closed is not None:
            self.on_closed()

    def close(self) -> None:
        try:
            self.connection.close()
        except OSError:
            pass
        for part in (self.ring, self.frames):
            if part is not None:
                part.close()
        self.ring = self.frames = None
