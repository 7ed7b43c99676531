"""The run-log channels of a control loop: their columns and conventions, defined once.

Every executor (exact clock, wall clock, replay) records through
:class:`~magman.loop.recorder.LoopRecorder`, which writes these channels, so a run of
``magman simulate``, ``magman run`` and ``magman replay`` reads the same way. Per-ball columns
carry the ball's index as a suffix when there are several balls (``x_est0``, ``x_est1``, ...) and
none for one ball (``x_est``), so one-ball logs keep their plain names.

``control``  t, per ball (x_est, y_est, vx_est, vy_est, fx_desired, fy_desired, fx_applied,
             fy_applied), status, frame: one row per control step. ``status`` is the allocation
             status code (:func:`status_code`; -1 = coils off because there was no estimate yet);
             ``frame`` the sequence number of the newest camera measurement the step had seen
             (-1: none), so a replay feeds every step exactly the frame the live loop had.
``coils``    t, u0 .. u{K-1}: the excitations commanded at each control step.
``camera``   arrival, time, sequence, then x, y per detection slot (NaN where fewer balls were
             found): one row per delivered frame; rows are in the order the camera gave them
             (ball order with identities, detection order otherwise).
``plant``    t, per ball (x, y, vx, vy, s, z, sliding): the true state, simulated plants only, at the
             time the plant reports (end of the control period on the exact clock); ``sliding`` 1
             while the ball slides (physics.md §6a), 0 while it rolls.
``barrier``  t, active: several balls only, whether the pair barrier shaped the allocation.
"""

from __future__ import annotations

#: Column of ``control`` rows: per-ball quantities.
CONTROL_BALL_COLUMNS = ("x_est", "y_est", "vx_est", "vy_est", "fx_desired", "fy_desired", "fx_applied", "fy_applied")
PLANT_BALL_COLUMNS = ("x", "y", "vx", "vy", "s", "z", "sliding")
ESTIMATE_BALL_COLUMNS = ("x_est", "y_est", "vx_est", "vy_est")
DETECTION_COLUMNS = ("x", "y")
#: ``status`` when the allocator did not run (no estimate yet, or the loop switched the coils off).
STATUS_OFF = -1

_STATUS_CODES: dict[str, int] = {"off": STATUS_OFF}


def status_code(status: str) -> int:
    """A small integer per allocation status (``STATUSES.index``; ``off`` is -1, an unknown one 99)."""
    code = _STATUS_CODES.get(status)
    if code is None:
        from magman.actuation.allocation import STATUSES

        code = _STATUS_CODES[status] = STATUSES.index(status) if status in STATUSES else 99
    return code


def status_name(code: float) -> str:
    """The allocation status of a logged code (inverse of :func:`status_code`)."""
    from magman.actuation.allocation import STATUSES

    code = int(code)
    if code == STATUS_OFF:
        return "off"
    return STATUSES[code] if 0 <= code < len(STATUSES) else "unknown"


def per_ball(names: tuple[str, ...], ball_count: int) -> tuple[str, ...]:
    """``names`` for every ball: plain for one ball, suffixed with the ball index for several."""
    if ball_count == 1:
        return tuple(names)
    return tuple(f"{name}{b}" for b in range(ball_count) for name in names)


def control_columns(ball_count: int) -> tuple[str, ...]:
    return ("t", *per_ball(CONTROL_BALL_COLUMNS, ball_count), "status", "frame")


def coil_columns(coil_count: int) -> tuple[str, ...]:
    return ("t", *(f"u{k}" for k in range(coil_count)))


def camera_columns(ball_count: int) -> tuple[str, ...]:
    return ("arrival", "time", "sequence", *per_ball(DETECTION_COLUMNS, ball_count))


def plant_columns(ball_count: int) -> tuple[str, ...]:
    return ("t", *per_ball(PLANT_BALL_COLUMNS, ball_count))


def estimate_columns(ball_count: int) -> tuple[str, ...]:
    return ("t", *per_ball(ESTIMATE_BALL_COLUMNS, ball_count))


BARRIER_COLUMNS = ("t", "active")


def ball_count_of(columns) -> int:
    """How many balls a ``control`` or ``plant`` channel's columns describe."""
    columns = list(columns)
    if "x_est" in columns or "x" in columns:
        return 1
    return sum(1 for c in columns if c.startswith("x_est") and c[5:].isdigit()) or sum(
        1 for c in columns if c.startswith("x") and c[1:].isdigit())


def ball_column(name: str, ball: int, ball_count: int) -> str:
    """The column of quantity ``name`` of ``ball`` (``x_est`` or ``x_est1``)."""
    return name if ball_count == 1 else f"{name}{ball}"
