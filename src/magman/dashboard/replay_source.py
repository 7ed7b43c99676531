"""A logged run as the page's state source: the same snapshots as the live loop, at any time of the run.

:class:`ReplaySource` reads a run folder (``magman.io.open_run``) once and answers
``snapshot(t)`` from its channels (``control``: estimates, desired forces, allocation status, frame;
``coils``: excitations; ``camera``: the newest frame delivered by ``t``; ``plant``: the true state, when
the run had a simulated plant; ``timing``: the loop's lateness, wall-clock runs). :class:`Playback`
moves the time on at a chosen speed in its own thread (in the server's process) and publishes the live
loop's snapshots into a :class:`~magman.dashboard.buffer.StateBuffer`; a seek publishes at once, also when
paused.
"""

from __future__ import annotations

import math
import threading
import time
from typing import Any

import numpy as np

from magman.loop.channels import ball_column, ball_count_of, status_name

#: Snapshots per second during playback.
PLAYBACK_RATE = 30.0


class ReplaySource:
    """Snapshots of a logged run (SI units, the live loop's message format)."""

    def __init__(self, run: Any):
        self.run = run
        channels = run.channels
        if "control" not in channels or len(channels["control"].get("t", ())) == 0:
            raise ValueError(f"{run.folder}: no control channel to replay")
        self.control = channels["control"]
        self.coils = channels.get("coils")
        self.camera = channels.get("camera")
        self.plant = channels.get("plant")
        self.timing = channels.get("timing")
        self.ball_count = ball_count_of(self.control)
        self.t = np.asarray(self.control["t"], dtype=float)
        self.start, self.end = float(self.t[0]), float(self.t[-1])
        self.events = [e for e in run.events if e.get("kind") not in ("start",)]
        self.fault = next((e for e in run.events if e.get("kind") == "fail-safe"), None)

    @staticmethod
    def _index(times: np.ndarray, t: float) -> int:
        """Index of the last row at or before ``t`` (0 before the first)."""
        return max(0, int(np.searchsorted(times, t, side="right")) - 1)

    def snapshot(self, t: float) -> dict[str, Any]:
        B = self.ball_count
        t = min(max(float(t), self.start), self.end)
        c, i = self.control, self._index(self.t, t)
        column = lambda name, b: float(c[ball_column(name, b, B)][i])  # noqa: E731
        state: dict[str, Any] = {
            "t": float(self.t[i]),
            "est": [[column("x_est", b), column("y_est", b), column("vx_est", b), column("vy_est", b)]
                    for b in range(B)],
            "force": [[column("fx_desired", b), column("fy_desired", b)] for b in range(B)],
            "alloc": status_name(c["status"][i]),
            "frame": int(c["frame"][i]),
            "innovation": math.nan,
            "lateness": math.nan,
            "u": [],
            "meas": [],
        }
        if self.coils is not None:
            k = self._index(np.asarray(self.coils["t"]), t)
            state["u"] = [float(self.coils[name][k]) for name in self.coils if name.startswith("u")]
        if self.camera is not None and len(self.camera["arrival"]):
            k = self._index(np.asarray(self.camera["arrival"]), t)
            if self.camera["arrival"][k] <= t:
                state["meas"] = [[float(self.camera[ball_column("x", b, B)][k]),
                                  float(self.camera[ball_column("y", b, B)][k])] for b in range(B)]
                age = t - float(self.camera["time"][k])
                distances = [math.hypot(mx - (e[0] - e[2] * age), my - (e[1] - e[3] * age))
                             for e in state["est"] for mx, my in state["meas"]]
                finite = [d for d in distances if math.isfinite(d)]
                state["innovation"] = min(finite) if B == 1 and finite else (max(finite) if finite else math.nan)
        if self.plant is not None and len(self.plant["t"]):
            k = self._index(np.asarray(self.plant["t"]), t)
            state["plant"] = [[float(self.plant[ball_column(q, b, B)][k]) for q in ("x", "y", "vx", "vy")]
                              for b in range(B)]
        if self.timing is not None and len(self.timing["t"]):
            k = self._index(np.asarray(self.timing["t"]), t)
            state["lateness"] = float(self.timing["lateness"][k])
        if self.fault is not None and t >= float(self.fault.get("t", math.inf)):
            state["tripped"] = True
        return state


class Playback:
    """Plays a :class:`ReplaySource` into a buffer: play, pause, speed, seek (thread-safe)."""

    def __init__(self, source: ReplaySource, buffer: Any):
        self.source = source
        self.buffer = buffer
        self.speed = 1.0
        self.playing = False
        self.position = source.start
        self.epoch = 0
        """Counts seeks: the page clears its trails and charts when it changes."""
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="magman-playback", daemon=True)

    def start(self) -> Playback:
        self.publish()
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1.0)

    def status(self) -> dict[str, Any]:
        return {"playing": self.playing, "speed": self.speed, "position": self.position,
                "start": self.source.start, "end": self.source.end, "epoch": self.epoch}

    def publish(self) -> None:
        state = self.source.snapshot(self.position)
        state["replay"] = self.status()
        self.buffer.publish(state)

    def play(self, playing: bool = True) -> None:
        with self._lock:
            if playing and self.position >= self.source.end:
                self.position = self.source.start
                self.epoch += 1
            self.playing = bool(playing)
        self.publish()

    def set_speed(self, speed: float) -> None:
        if not (math.isfinite(speed) and 0.05 <= speed <= 20):
            raise ValueError(f"speed = {speed}: must be between 0.05 and 20")
        self.speed = float(speed)

    def seek(self, t: float) -> None:
        if not math.isfinite(t):
            raise ValueError(f"time = {t}: must be a number")
        with self._lock:
            self.position = min(max(float(t), self.source.start), self.source.end)
            self.epoch += 1
        self.publish()

    def _run(self) -> None:
        period = 1.0 / PLAYBACK_RATE
        last = time.monotonic()
        while not self._stop.wait(period):
            now = time.monotonic()
            elapsed, last = now - last, now
            if not self.playing:
                continue
            with self._lock:
                self.position = min(self.position + elapsed * self.speed, self.source.end)
                if self.position >= self.source.end:
                    self.playing = False
            self.publish()
