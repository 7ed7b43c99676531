"""Checks of the command line's numbers: finite and inside a documented range, before anything runs.

Typer parses ``--duration nan`` or ``--rate inf`` into perfectly good floats, and click's own
``min=``/``max=`` let NaN through (it compares false with every bound). So every number option of
every command gets a callback made here::

    duration: float = typer.Option(30.0, "--duration", callback=checked("duration"))

The callback refuses NaN and infinities (``--duration = nan: must be a finite number``) and values
outside the option's interval (``--rate = 0.27: Hz expected; 270? (allowed [1, 100000] Hz)``,
with the unit-slip hints of the platform ranges), as a :class:`~magman.errors.MagmanError`: one
line and exit status 2. The intervals are data (:data:`OPTION_RANGES`, by kind of quantity) so
that ``docs/reliability.md`` can list them and a test can keep every number option covered.

Ranges tied to the platform (the supervisor's region and timeouts against the bowl and the control
and camera periods) are checked where the platform is known: :meth:`SafetyLimits.checked
<magman.runtime.supervisor.SafetyLimits.checked>`. The memory and disk a simulation would need is
:func:`check_simulation_size`.
"""

from __future__ import annotations

import math
import os
import shutil
from pathlib import Path
from typing import Any, Callable

import typer

from magman.config.ranges import KILO, LENGTH_SLIPS, MILLI, Range
from magman.errors import MagmanError

OPTION_RANGES: dict[str, Range] = {
    "duration": Range(0.0, 3600.0, "s", low_open=True),
    "wall-duration": Range(0.0, 86400.0, "s", low_open=True),
    "time-step": Range(1e-6, 1.0, "s", expected="seconds", slips=MILLI),
    "rate": Range(1.0, 100000.0, "Hz", expected="Hz", slips=KILO, slip_below=10.0),
    "spin-wait": Range(0.0, 0.01, "s", expected="seconds", slips=MILLI),
    "reply-timeout": Range(0.0, 1.0, "s", low_open=True, expected="seconds", slips=MILLI),
    "frame-timeout": Range(1.0, 1000.0, "frame periods"),
    "region": Range(0.0, 2.0, "m", low_open=True, expected="metres", slips=LENGTH_SLIPS),
    "failure-rate": Range(0.0, 1.0, "", low_open=True),
    "position": Range(-2.0, 2.0, "m", expected="metres", slips=LENGTH_SLIPS),
    "velocity": Range(-100.0, 100.0, "m/s"),
    "spin": Range(-10000.0, 10000.0, "rad/s"),
    "seed": Range(0, 2**63 - 1),
    "excitation": Range(0.0, 1.0),
    "surface-radius": Range(0.005, 2.0, "m", expected="metres", slips=LENGTH_SLIPS),
    "rim-radius": Range(0.001, 100.0, "m", expected="metres", slips=LENGTH_SLIPS),
    "angle": Range(1.0, 90.0, "deg", high_open=True),
    "wall-mm": Range(0.2, 50.0, "mm"),
    "link-mm": Range(1.0, 1000.0, "mm"),
    "board-square": Range(1e-4, 1.0, "m", expected="metres", slips=LENGTH_SLIPS),
    "board-marker": Range(1e-5, 1.0, "m", expected="metres", slips=LENGTH_SLIPS),
    "dpi": Range(50.0, 4800.0, "dpi"),
    "speed": Range(0.0, 10.0, "m/s"),
    "pixel-noise": Range(0.0, 255.0, "8-bit units"),
    "frames": Range(1, 10000),
    "balls-per-image": Range(1, 16),
    "rendered-balls": Range(0, 4),
    "evaluated-balls": Range(1, 4),
    "angular-velocity": Range(-10000.0, 10000.0, "rad/s"),
    "window": Range(0.05, 60.0, "s", expected="seconds", slips=MILLI),
    "estimate-frames": Range(3, 1000),
    "port": Range(1, 65535),
}
"""The allowed interval of each kind of command-line number (``docs/reliability.md`` lists them)."""

CHECKED = "_magman_checked_kind"
"""Attribute by which a callback made here is recognised (the coverage test reads it)."""


def _text(value: float) -> str:
    return repr(value) if isinstance(value, int) else f"{value:g}"


def check_number(option: str, value: float, kind: str) -> float:
    """``value`` if it is finite and inside ``OPTION_RANGES[kind]``, else a one-line MagmanError."""
    bounds = OPTION_RANGES[kind]
    if isinstance(value, float) and not math.isfinite(value):
        raise MagmanError(f"{option} = {value}: must be a finite number")
    if value not in bounds:
        raise MagmanError(f"{option} = {_text(value)}: {bounds.complaint(value)}")
    return value


def checked(*kinds: str) -> Callable[..., Any]:
    """A typer callback checking an option against ``OPTION_RANGES[kind]``.

    One kind for a single value (None, an unset optional, passes); several for a tuple option, one
    kind per element (``--state X Y VX VY``: ``checked("position", "position", "velocity", "velocity")``).
    """
    for kind in kinds:
        if kind not in OPTION_RANGES:
            raise KeyError(kind)

    def callback(ctx: typer.Context, param: typer.CallbackParam, value: Any) -> Any:
        if value is None or ctx.resilient_parsing:
            return value
        option = max(param.opts, key=len) if param.opts else f"--{param.name}"
        if isinstance(value, (tuple, list)):
            if len(kinds) == 1:
                for item in value:
                    check_number(option, item, kinds[0])
            else:
                for item, kind in zip(value, kinds):
                    check_number(option, item, kind)
            return value
        return check_number(option, value, kinds[0])

    setattr(callback, CHECKED, kinds)
    return callback


# -- the size of a simulation ---------------------------------------------------------------------
def available_memory() -> int | None:
    """Bytes of memory the machine can still give (``MemAvailable``), or None where unknown."""
    try:
        with open("/proc/meminfo", encoding="ascii") as handle:
            for line in handle:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def free_disk(folder: Path) -> int | None:
    """Free bytes on the file system that holds ``folder`` (its nearest existing parent), or None."""
    folder = Path(folder).absolute()
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    try:
        return shutil.disk_usage(folder).free
    except OSError:
        return None


def _size(size: float) -> str:
    for unit in ("B", "kB", "MB", "GB", "TB"):
        if size < 1000 or unit == "TB":
            return f"{size:.3g} {unit}"
        size /= 1000
    return f"{size:.3g} TB"  # pragma: no cover


MEMORY_SHARE = 0.5
"""A simulation may plan to take at most this share of the memory still available."""


def check_simulation_size(what: str, *, memory: float, disk: float = 0.0, folder: Path | None = None,
                          available: int | None = None, free: int | None = None) -> None:
    """Refuse a run whose estimated memory (bytes) or disk (bytes, in ``folder``) exceeds what there is.

    The estimate goes into the message, with what is available, so the user can shorten the
    duration or lengthen the step; ``available``/``free`` override the machine's figures (tests).
    """
    available = available_memory() if available is None else available
    if available is not None and memory > MEMORY_SHARE * available:
        raise MagmanError(f"{what}: would need about {_size(memory)} of memory, more than half of the "
                          f"{_size(available)} available; shorten --duration or lengthen the step")
    if disk and folder is not None:
        free = free_disk(folder) if free is None else free
        if free is not None and disk > free:
            raise MagmanError(f"{what}: would write about {_size(disk)} to {folder}, which has "
                              f"{_size(free)} free; shorten --duration or choose another --out")


FREE_SAMPLE_BYTES = 8 * 48
"""Memory per sample of ``simulate free`` (state, 3-D position, energy, time, orientation and the
engine's working copies: about 48 float64 values)."""
CSV_VALUE_BYTES = 24
"""Characters per value in a CSV written with full precision (``repr`` of a float64 and a comma)."""


def free_motion_size(duration: float, dt: float, *, csv_columns: int = 0) -> tuple[float, float]:
    """(memory, disk) bytes of ``simulate free`` sampled every ``dt`` for ``duration`` seconds."""
    samples = duration / dt + 1
    return samples * FREE_SAMPLE_BYTES, samples * csv_columns * CSV_VALUE_BYTES


def loop_log_bytes(platform: Any, ball_count: int, duration: float) -> float:
    """Bytes of a closed-loop run's channels over ``duration`` s (``magman.loop.channels``, float64).

    Per control step a ``control`` row (t, 8 per ball, status, frame), a ``coils`` row (t, one per
    coil) and, with a simulated plant, a ``plant`` row (t, 6 per ball); per camera frame a
    ``camera`` row (arrival, time, sequence, 2 per ball).
    """
    coils = int(platform.coils.rows) * int(platform.coils.columns)
    per_step = (1 + 8 * ball_count + 2) + (1 + coils) + (1 + 6 * ball_count) + 4
    per_frame = 3 + 2 * ball_count
    values = duration * (platform.rates.control * per_step + platform.camera.rate * per_frame)
    return 8.0 * values
