"""Colour classes of the balls: hue and saturation thresholds (thesis §4.1), in OpenCV's HSV units.

OpenCV 8-bit HSV: hue H in [0, 180) (degrees / 2), saturation S and value V in [0, 255]. A
class accepts a pixel when its hue lies in [hue_low, hue_high] (wrapping through 0 when
hue_low > hue_high, as red does), S >= saturation_min and V >= value_min. A white plastic
surface has S near 0, so saturated paint separates from it easily; mixing a ball colour with a
neutral background keeps the hue, which the sub-pixel edge search relies on.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from magman.errors import MagmanError


@dataclass(frozen=True)
class ColorClass:
    """Thresholds of one ball colour (OpenCV HSV units)."""

    name: str
    hue_low: float
    hue_high: float
    saturation_min: float = 90.0
    value_min: float = 40.0

    def mask(self, hsv: NDArray[np.uint8]) -> NDArray[np.uint8]:
        """Binary mask (0/255) of an HSV image."""
        lo_s, lo_v = int(self.saturation_min), int(self.value_min)
        if self.hue_low <= self.hue_high:
            return cv2.inRange(hsv, (int(self.hue_low), lo_s, lo_v), (int(self.hue_high), 255, 255))
        upper = cv2.inRange(hsv, (int(self.hue_low), lo_s, lo_v), (180, 255, 255))
        lower = cv2.inRange(hsv, (0, lo_s, lo_v), (int(self.hue_high), 255, 255))
        return cv2.bitwise_or(upper, lower)

    def with_thresholds(self, saturation_min: float | None = None, value_min: float | None = None) -> ColorClass:
        return replace(
            self,
            saturation_min=self.saturation_min if saturation_min is None else float(saturation_min),
            value_min=self.value_min if value_min is None else float(value_min),
        )

    @property
    def hue_range(self) -> tuple[float, float]:
        return float(self.hue_low), float(self.hue_high)


DEFAULT_COLORS: dict[str, ColorClass] = {
    "blue": ColorClass("blue", 95, 130),
    "red": ColorClass("red", 170, 10),
    "green": ColorClass("green", 40, 85),
    "yellow": ColorClass("yellow", 18, 36),
}

PRESETS: dict[str, dict[str, ColorClass]] = {
    "default": DEFAULT_COLORS,
    # Dim or strongly lit scenes: accept paler paint and darker pixels.
    "permissive": {name: c.with_thresholds(60, 25) for name, c in DEFAULT_COLORS.items()},
    # Cluttered or coloured backgrounds: only strongly saturated, well-lit paint.
    "strict": {name: c.with_thresholds(140, 70) for name, c in DEFAULT_COLORS.items()},
}


THRESHOLD_KEYS = {"hue_low": 180, "hue_high": 180, "saturation_min": 255, "value_min": 255}
"""The keys of one colour in a thresholds file, and their largest values (OpenCV HSV units)."""


def load_thresholds(path: str | Path) -> dict[str, ColorClass]:
    """The colour classes of a thresholds file (``colors.toml``, as the dashboard's calibration wizard writes
    it): one table per colour with :data:`THRESHOLD_KEYS`; colours it does not name keep the defaults."""
    import tomllib

    path = Path(path)
    try:
        tables = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as error:
        raise MagmanError(f"{path}: cannot read colour thresholds ({error})") from None
    found = dict(DEFAULT_COLORS)
    for name, table in tables.items():
        if not isinstance(table, dict) or set(table) != set(THRESHOLD_KEYS):
            raise MagmanError(f"{path}: [{name}] needs exactly {', '.join(THRESHOLD_KEYS)}")
        for key, top in THRESHOLD_KEYS.items():
            value = table[key]
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 <= value <= top:
                raise MagmanError(f"{path}: [{name}] {key} = {value!r}: must be a number between 0 and {top}")
        found[name] = ColorClass(name, *(float(table[key]) for key in THRESHOLD_KEYS))
    return found


def color_table(preset: str = "default") -> dict[str, ColorClass]:
    """The classes of a threshold preset (:data:`PRESETS`) or of a thresholds file (a path ending in .toml)."""
    if preset in PRESETS:
        return PRESETS[preset]
    if str(preset).endswith(".toml"):
        return load_thresholds(preset)
    raise MagmanError(f"colour thresholds {preset!r}: unknown (known: {', '.join(PRESETS)}, or a colors.toml)")


def color_classes(names: list[str] | tuple[str, ...] | None = None, preset: str = "default") -> list[ColorClass]:
    """The classes of ``names`` (all four when None) from ``preset`` (see :func:`color_table`); MagmanError
    for unknown names."""
    table = color_table(preset)
    names = list(table) if names is None else list(names)
    unknown = [n for n in names if n not in table]
    if unknown:
        raise MagmanError(f"color = {unknown[0]!r}: unknown (known: {', '.join(table)})")
    return [table[n] for n in names]


LUT_BITS = 5
"""Colour lookup tables index each channel by its top LUT_BITS bits (32^3 cells, 32 kB)."""

LUT_SHIFT = 8 - LUT_BITS
"""A channel value's table index is ``value >> LUT_SHIFT``.

The numba kernels that index the tables (:mod:`magman.vision.coarse`, :mod:`magman.vision.refine`)
freeze this value when they compile, and their on-disk cache does not notice a change made here:
after changing LUT_BITS, delete the package's ``__pycache__`` so that they recompile.
"""


def _cell_centres(bits: int = LUT_BITS) -> NDArray[np.uint8]:
    levels = (np.arange(2**bits) * 2 ** (8 - bits) + 2 ** (7 - bits)).astype(np.uint8)
    b, g, r = np.meshgrid(levels, levels, levels, indexing="ij")
    return np.stack([b, g, r], axis=-1).reshape(1, -1, 3)


def hue_lut(color: ColorClass, bits: int = LUT_BITS) -> NDArray[np.uint8]:
    """(2^bits,)*3 table indexed [b >> s, g >> s, r >> s]: 1 where the cell's hue is in the class's range.

    Used by the sub-pixel refinement, which needs the hue only (its membership is the chroma).
    """
    hsv = cv2.cvtColor(_cell_centres(bits), cv2.COLOR_BGR2HSV).reshape(-1, 3)
    hue = hsv[:, 0].astype(float)
    if color.hue_low <= color.hue_high:
        inside = (hue >= color.hue_low) & (hue <= color.hue_high)
    else:
        inside = (hue >= color.hue_low) | (hue <= color.hue_high)
    n = 2**bits
    return inside.astype(np.uint8).reshape(n, n, n)


def class_lut(color: ColorClass, bits: int = LUT_BITS) -> NDArray[np.uint8]:
    """Like :func:`hue_lut` with the saturation and value thresholds too (the coarse classifier)."""
    hsv = cv2.cvtColor(_cell_centres(bits), cv2.COLOR_BGR2HSV)
    n = 2**bits
    return (color.mask(hsv).reshape(-1) > 0).astype(np.uint8).reshape(n, n, n)
