"""``--stack key=value`` options: the controller side's choices (:class:`~magman.loop.stack.StackOptions`).

The counterpart of :mod:`magman.loop.plant_options` for the control stack: ``magman simulate``
and the studies (:mod:`magman.studies`) read the same items the same way, so a study's episode
re-runs alone with the command its report prints.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import replace

from magman import config
from magman.errors import MagmanError

from .stack import ESTIMATORS, StackOptions

ORDERS = ("predict-correct", "correct-predict")
#: key -> (lower bound, upper bound, inclusive lower, meaning) of the numeric keys
NUMERIC_KEYS: dict[str, tuple[float, float, bool, str]] = {
    "lead": (0.0, 10.0, True, "allocation lead in control periods"),
    "barrier_rate": (0.0, 1000.0, False, "rate lam of the pair barrier (1/s), or none"),
    "association_gate": (0.0, 1.0, False, "gate of the detection association (m)"),
    "cross_bandwidth": (0.5, 50.0, True, "cross-axis loop of the oscillation tasks (rad/s)"),
    "along_bandwidth": (0.5, 50.0, True, "along-axis loop of oscillate-reference (rad/s)"),
    "tracking_bandwidth": (0.5, 50.0, True, "the path tracker's loops (rad/s)"),
}
CHOICE_KEYS: dict[str, tuple[str, ...]] = {
    "estimator": ESTIMATORS,
    "estimator_order": ORDERS,
    "rim_heights": ("true", "false"),
    "gains": ("tuned", "thesis"),
}
STACK_KEYS = (*CHOICE_KEYS, *NUMERIC_KEYS)
#: The keys that stand for the platform's [controller] settings (the controllers' gains).
CONTROLLER_KEYS = ("gains", "cross_bandwidth", "along_bandwidth", "tracking_bandwidth")


def stack_value(key: str, text: str):
    """The value of one ``key=text`` item, checked; raises :class:`MagmanError` naming what is allowed."""
    text = str(text).strip()
    if key in CHOICE_KEYS:
        allowed = CHOICE_KEYS[key]
        if text.lower() not in allowed:
            raise MagmanError(f"--stack {key} = {text!r}: allowed {', '.join(allowed)}")
        return text.lower() == "true" if key == "rim_heights" else text.lower()
    if key not in NUMERIC_KEYS:
        raise MagmanError(f"--stack {key} = {text!r}: unknown key (allowed: {', '.join(STACK_KEYS)})")
    low, high, inclusive, meaning = NUMERIC_KEYS[key]
    if key == "barrier_rate" and text.lower() == "none":
        return None
    try:
        value = float(text)
    except ValueError:
        raise MagmanError(f"--stack {key} = {text!r}: not a number ({meaning})") from None
    below = value < low if inclusive else value <= low
    if not math.isfinite(value) or below or value > high:
        bracket = "[" if inclusive else "("
        raise MagmanError(f"--stack {key} = {text}: must be in {bracket}{low:g}, {high:g}] ({meaning})")
    return value


def parse_stack_options(items: Iterable[str], base: StackOptions | None = None) -> StackOptions:
    """Turn ``["estimator=delay", "lead=0.5"]`` into the :class:`StackOptions` ``base`` changed by them."""
    changes: dict[str, object] = {}
    for item in items:
        key, sep, text = str(item).partition("=")
        key = key.strip()
        if not sep or not key:
            raise MagmanError(f"--stack {item!r}: expected key=value (keys: {', '.join(STACK_KEYS)})")
        changes[key] = stack_value(key, text)
    return replace(base or StackOptions(), **changes)


def with_controller_options(platform, options: StackOptions):
    """``platform`` with the [controller] settings that ``options`` gives (the same platform if none)."""
    changes = {key: getattr(options, key) for key in CONTROLLER_KEYS if getattr(options, key) is not None}
    return config.replace(platform, controller=changes) if changes else platform
