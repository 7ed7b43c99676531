"""Discrete events of the ball motion: the compiled event buffer and the :class:`PlantEvent` it turns into.

The fixed-step kernels cannot build Python objects, so each episode appends rows of
``EVENT_FIELDS`` floats to its slice of a preallocated buffer (:func:`record_event`):

    t, kind code, ball, other ball (or -1), detail

with the kind codes ``EVENT_*`` below and the detail the impact speed (collision), the escape
speed (escaped), the radial speed (wall), the friction demand / mu_s (slip: reported; slide: the
ball starts sliding) or the speed at which a sliding ball grips again (grip). An episode that
fills its ``MAX_EVENTS`` rows keeps counting, so the count tells how many were lost.
:func:`events_from_buffer` decodes the buffer on the Python side; both directions of the format
live in this module so that a new kind of event
is one code, one branch in the decoder and the calls that record it.

:class:`EventLog` groups what a fixed-step run reports per episode besides its states (the event
buffer, the counts, the contacts and the closest approach), so that the kernels take one argument
for it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from .exact import jit

EVENT_ESCAPED, EVENT_COLLISION, EVENT_WALL, EVENT_SLIP, EVENT_SLIDE, EVENT_GRIP = 1.0, 2.0, 3.0, 4.0, 5.0, 6.0
EVENT_NAMES = {EVENT_ESCAPED: "escaped", EVENT_COLLISION: "collision", EVENT_WALL: "wall", EVENT_SLIP: "slip",
               EVENT_SLIDE: "slide", EVENT_GRIP: "grip"}
EVENT_FIELDS = 5  # t, kind, ball, other ball (or -1), detail
MAX_EVENTS = 256  # rows per episode


class EventLog(NamedTuple):
    """Per-episode results of a fixed-step run other than the states (all written by the kernels)."""

    events: np.ndarray  # (E, MAX_EVENTS, EVENT_FIELDS) event rows
    event_count: np.ndarray  # (E,) int64: events recorded (also those beyond the buffer)
    contacts: np.ndarray  # (E,) int64: ball-ball contacts begun
    min_distance: np.ndarray  # (E,) smallest centre distance seen between two balls (inf for one ball)


@jit
def record_event(log, e, t, kind_code, b, other, detail):
    """Append the row (t, kind, ball, other, detail) to episode e's events (counted even when full)."""
    events, event_count = log.events, log.event_count
    n = event_count[e]
    if n < events.shape[1]:
        events[e, n, 0] = t
        events[e, n, 1] = kind_code
        events[e, n, 2] = b
        events[e, n, 3] = other
        events[e, n, 4] = detail
    event_count[e] = n + 1


@dataclass(frozen=True)
class PlantEvent:
    """Something discrete that happened to a ball: kind "escaped", "collision", "wall", "slip", "slide", "grip"."""

    t: float
    kind: str
    ball: int
    detail: dict = field(default_factory=dict)


def events_from_buffer(buffer, counts, ball_of) -> list[PlantEvent]:
    """The events of ``buffer`` (E, M, EVENT_FIELDS) with ``counts`` (E,) rows each, sorted by time.

    ``ball_of(e, b)`` maps ball b of episode e to the caller's ball number (episodes of one ball
    each, or one episode of all balls).
    """
    events = []
    for e in range(buffer.shape[0]):
        for row in buffer[e, : min(int(counts[e]), buffer.shape[1])]:
            kind = EVENT_NAMES[float(row[1])]
            ball = ball_of(e, int(row[2]))
            if kind == "collision":
                detail = {"other": ball_of(e, int(row[3])), "closing_speed": float(row[4])}
            elif kind == "escaped":
                detail = {"speed": float(row[4])}
            elif kind in ("slip", "slide"):
                detail = {"ratio": float(row[4])}
            elif kind == "grip":
                detail = {"speed": float(row[4])}
            else:
                detail = {"radial_speed": float(row[4])}
            events.append(PlantEvent(float(row[0]), kind, ball, detail))
    events.sort(key=lambda ev: ev.t)
    return events


def slip_events(t, slip_ratio, start_slipping=None) -> list[PlantEvent]:
    """A "slip" event whenever a ball's friction demand rises above mu_s (ratio crosses 1).

    ``slip_ratio`` (N, B) at the times ``t`` (N,); ``start_slipping`` (B,) the flags before t[0].
    """
    slipping = np.asarray(slip_ratio) > 1.0
    previous = (np.zeros(slipping.shape[1], dtype=bool) if start_slipping is None
                else np.asarray(start_slipping, dtype=bool))
    rising = slipping & ~np.concatenate([previous[None], slipping[:-1]], axis=0)
    return [PlantEvent(float(t[n]), "slip", int(b), {"ratio": float(slip_ratio[n, b])})
            for n, b in zip(*np.nonzero(rising))]
