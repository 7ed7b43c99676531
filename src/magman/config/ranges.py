"""Plausible ranges of the platform's numbers, and the unit slips that put a number outside them.

A platform file is typed by hand, so its commonest mistakes are not wrong types but wrong units:
millimetres where metres are expected, grams for kilograms, milliamperes for amperes, radians for
degrees. Such a number is still a positive float and would pass a bare ``> 0``; the simulation then
integrates a 25 m coil pitch and prints nan. So every number of a platform carries a
:class:`Range`: an interval of values that are physically possible for this kind of platform
(wide, so that other builds and deliberate model mismatches still fit, but narrow enough that a
factor of 1000 leaves it), its unit, and the unit slips worth suggesting. A value outside the
range is refused with the interval, and when one of the slips would bring it inside, with the
likely intended value::

    coils.pitch = 25: metres expected; 0.025? (allowed [0.002, 0.5] m)

NaN and infinities are refused before any range check (``allow_inf_nan=False``): a NaN compares
false with every bound, so without that rule it would slip through a check written as
``not value < low``, and it can never be a physical value anyway.

The ranges are data, not code in validators: :func:`field_ranges` lists them by dotted field name,
``docs/reliability.md`` prints the same table, and a test keeps the two equal.
"""

from __future__ import annotations

import math
import typing
from dataclasses import dataclass
from typing import Annotated, Any

from pydantic import AfterValidator, BaseModel, Field
from pydantic_core import PydanticCustomError

LENGTH_SLIPS = (1e-3,)
"""Millimetres typed where metres are expected. (Centimetres are not guessed: a factor of 100 next
to one of 1000 would make most suggestions ambiguous, 2.5 could be 2.5 mm or 2.5 cm.)"""
MILLI = (1e-3,)
"""Grams for kilograms, milliamperes for amperes, milliseconds for seconds, millinewtons for newtons."""
KILO = (1e3,)
"""Kilohertz typed where hertz are expected (0.27 for 270 Hz)."""
RADIANS = (180.0 / math.pi,)
"""Radians typed where degrees are expected."""


@dataclass(frozen=True)
class Range:
    """An interval ``[low, high]`` (either end may be open) of plausible values, with its unit.

    Used as a pydantic after-validator: it returns the value when it lies inside and otherwise raises
    an ``out_of_range`` error whose text names the interval and, if multiplying the value by one of
    ``slips`` lands inside, the value the user probably meant (``expected`` names the unit in words).
    """

    low: float
    high: float
    unit: str = ""
    low_open: bool = False
    high_open: bool = False
    expected: str = ""
    slips: tuple[float, ...] = ()
    slip_below: float = math.inf
    """Guess slips only for values of magnitude below this (a rate typed in kHz is a small number)."""

    def __contains__(self, value: float) -> bool:
        if not math.isfinite(value):
            return False
        above = value > self.low if self.low_open else value >= self.low
        below = value < self.high if self.high_open else value <= self.high
        return above and below

    def text(self) -> str:
        """The interval as written in messages and in the documentation, e.g. ``(0, 10] kg``."""
        low, high = _number_text(self.low), _number_text(self.high)
        if self.low == -math.inf:
            interval = f"{'<' if self.high_open else '<='} {high}"
        else:
            interval = f"{'(' if self.low_open else '['}{low}, {high}{')' if self.high_open else ']'}"
        return f"{interval} {self.unit}".rstrip()

    def guess(self, value: float) -> float | None:
        """The value a unit slip would have produced, if one of the slips explains ``value``."""
        if not abs(value) < self.slip_below:
            return None
        return guess_slip(value, self.slips, lambda candidate: candidate in self)

    def complaint(self, value: float) -> str:
        guess = self.guess(value)
        if guess is not None:
            return f"{self.expected} expected; {guess:.4g}? (allowed {self.text()})"
        text = f"must be {'' if self.low == -math.inf else 'in '}{self.text()}"
        # Outside on the side a slip would come from: say the unit, even if no guess fits.
        too_large = value > self.high and any(factor < 1 for factor in self.slips)
        too_small = 0 < value < min(self.low, self.slip_below) and any(factor > 1 for factor in self.slips)
        return f"{text}; {self.expected} expected" if self.expected and (too_large or too_small) else text

    def __call__(self, value: Any) -> Any:
        if value in self:
            return value
        # (the message goes in as context: a template would read braces in it as placeholders)
        raise PydanticCustomError("out_of_range", "{reason}", {"reason": self.complaint(value)})


def _number_text(value: float) -> str:
    return str(value) if isinstance(value, int) else f"{value:g}"


def guess_slip(value: float, slips: tuple[float, ...], plausible) -> float | None:
    """``value * factor`` for the first factor of ``slips`` for which ``plausible`` holds, else None."""
    if not math.isfinite(value) or value == 0:
        return None
    for factor in slips:
        candidate = value * factor
        if math.isfinite(candidate) and plausible(candidate):
            return candidate
    return None


def slip_hint(value: float, slips: tuple[float, ...], plausible, expected: str) -> str:
    """``"; metres expected, 0.025?"`` when a slip explains ``value``, else ``""`` (for cross-checks)."""
    guess = guess_slip(value, slips, plausible)
    return "" if guess is None else f"; {expected} expected, {guess:.4g}?"


def _number(kind: type, bounds: Range | None) -> Any:
    # Strict: a string "0.1" is a type error, an integer 1 is a fine float, True is not a number.
    metadata: list[Any] = [Field(strict=True, allow_inf_nan=False) if kind is float else Field(strict=True)]
    if bounds is not None:
        metadata.append(AfterValidator(bounds))
    return Annotated[(kind, *metadata)]


def real(low: float, high: float, unit: str = "", *, low_open: bool = False, high_open: bool = False,
         expected: str = "", slips: tuple[float, ...] = (), slip_below: float = math.inf) -> Any:
    """A finite float field constrained to a :class:`Range`."""
    return _number(float, Range(low, high, unit, low_open, high_open, expected, slips, slip_below))


def hertz(low: float, high: float) -> Any:
    """A rate in Hz; a value below 10 that kHz would explain gets the rate in Hz suggested."""
    return real(low, high, "Hz", expected="Hz", slips=KILO, slip_below=10)


def integer(low: int, high: int, unit: str = "") -> Any:
    """A strict int field constrained to a closed :class:`Range`."""
    return _number(int, Range(low, high, unit))


Finite = _number(float, None)
"""A finite float with no range of its own (matrix entries checked as a whole by their model)."""


def length(low: float, high: float, **options: Any) -> Any:
    """A length in metres; millimetres or centimetres are suggested when they explain a value."""
    return real(low, high, "m", expected="metres", slips=LENGTH_SLIPS, **options)


def field_ranges(model: type[BaseModel], prefix: str = "") -> dict[str, Range]:
    """Every :class:`Range` of ``model`` and its sub-models, by dotted field name.

    Tuple items are named ``field[i]``; the items of a variable-length tuple of models (``balls``)
    are named ``field[]``. This is the table ``docs/reliability.md`` documents.
    """
    table: dict[str, Range] = {}
    for name, info in model.model_fields.items():
        dotted = f"{prefix}{name}"
        for validator in info.metadata:
            if isinstance(getattr(validator, "func", None), Range):
                table[dotted] = validator.func
        table.update(_annotation_ranges(info.annotation, dotted))
    return table


def field_range(model: type[BaseModel], name: str) -> Range:
    """The :class:`Range` of one field of ``model`` (a cross-check's hint must respect it too)."""
    return field_ranges(model)[name]


def _annotation_ranges(annotation: Any, dotted: str) -> dict[str, Range]:
    table: dict[str, Range] = {}
    origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    if origin is Annotated:
        for extra in annotation.__metadata__:
            if isinstance(getattr(extra, "func", None), Range):
                table[dotted] = extra.func
        return {**table, **_annotation_ranges(args[0], dotted)}
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return field_ranges(annotation, f"{dotted}.")
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            return _annotation_ranges(args[0], f"{dotted}[]")
        for index, item in enumerate(args):
            table.update(_annotation_ranges(item, f"{dotted}[{index}]"))
        return table
    for item in args:  # X | None
        table.update(_annotation_ranges(item, dotted))
    return table
