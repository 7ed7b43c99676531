"""The live status line of ``magman run``: time, ball positions, coil activity, supervisor state.

A daemon thread reads the executor's board a few times a second and rewrites one line on stderr;
the real-time loop does not wait for it (it only reads floats the tick writes). On a terminal the
line is redrawn in place, after a one-line note that Ctrl-C is safe; when stderr is not a terminal
(a log file, a script) nothing is drawn.
"""

from __future__ import annotations

import math
import sys
import threading
from typing import Any

import numpy as np

REFRESH = 0.25
"""Seconds between two redraws."""


def status_line(session: Any, duration: float | None) -> str:
    """``t 3.2/30 s | ball 0 (12.3, -4.0) mm | coils 3 on, max 80 % | supervisor ok``.

    An allocation status other than "optimal" (``saturated``, ``slip-capped``, ...) shows before the supervisor.
    """
    start = getattr(session.loop, "start", math.nan)
    t = session.loop.now() if math.isfinite(start) else 0.0
    parts = [f"t {max(t, 0.0):5.1f}" + (f"/{duration:g} s" if duration else " s")]
    estimate = session.board.get("estimate")
    if estimate is not None:
        balls = np.asarray(estimate.positions, dtype=float)
        if np.all(np.isfinite(balls)):
            shown = ", ".join(f"({x * 1e3:+.1f}, {y * 1e3:+.1f})" for x, y in balls[:3])
            parts.append(f"ball{'s' if len(balls) > 1 else ''} {shown} mm")
        else:
            parts.append("ball not seen yet")
    excitation = session.board.get("excitation")
    if excitation is not None:
        u = np.asarray(excitation, dtype=float)
        on = int(np.count_nonzero(u > 0.01))
        parts.append(f"coils {on} on, max {100 * float(u.max(initial=0.0)):3.0f} %")
    status = session.board.get("allocation_status")
    if status not in (None, "optimal", "off"):  # e.g. "saturated", "slip-capped" (the no-slip cap binds)
        parts.append(f"allocation {status}")
    supervisor = session.supervisor
    parts.append(f"supervisor {'TRIPPED: ' + str(supervisor.cause) if supervisor.cause else 'ok'}")
    return " | ".join(parts)


class LiveStatus:
    """Context manager around ``session.run``: the Ctrl-C note, then the status line while it runs."""

    def __init__(self, session: Any, duration: float | None, stream=None):
        self.session = session
        self.duration = duration
        self.stream = stream if stream is not None else sys.stderr
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._drawn = 0

    def __enter__(self) -> LiveStatus:
        if getattr(self.stream, "isatty", lambda: False)():
            print("Ctrl-C stops the run safely: the coils go off, the run folder is kept.", file=self.stream)
            self._thread = threading.Thread(target=self._draw, name="magman-status", daemon=True)
            self._thread.start()
        return self

    def _draw(self) -> None:
        while not self._stop.wait(REFRESH):
            try:
                line = status_line(self.session, self.duration)
            except Exception:  # a board being rebuilt between ticks: skip one redraw
                continue
            width = 120
            self.stream.write("\r" + line[:width].ljust(self._drawn))
            self.stream.flush()
            self._drawn = len(line[:width])

    def __exit__(self, *exc: Any) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
            self.stream.write("\n")
            self.stream.flush()
