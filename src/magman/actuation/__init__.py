"""Actuation: coil force model and force allocation (desired force -> coil excitations)."""

from .allocation import (
    STATUSES,
    AllocationResult,
    Allocator,
    LinearForceConstraints,
    ReferenceProblem,
    allocate,
    peak_coil_force,
)
from .coils import CoilModel, current_for_weight, field, field_weight

__all__ = [
    "STATUSES",
    "AllocationResult",
    "Allocator",
    "CoilModel",
    "LinearForceConstraints",
    "ReferenceProblem",
    "allocate",
    "current_for_weight",
    "field",
    "field_weight",
    "peak_coil_force",
]
