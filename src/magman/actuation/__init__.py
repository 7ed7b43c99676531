"""Actuation: coil force model and force allocation (desired force -> coil excitations).

``solve_box_qp`` is the allocation's box-constrained least-squares solver on plain arrays.
"""

from .allocation import (
    STATUSES,
    AllocationResult,
    Allocator,
    LinearForceConstraints,
    ReferenceProblem,
    allocate,
    peak_coil_force,
)
from .box_qp import BoxQPSolution, solve_box_qp
from .coils import CoilModel, current_for_weight, field, field_weight

__all__ = [
    "STATUSES",
    "AllocationResult",
    "Allocator",
    "BoxQPSolution",
    "CoilModel",
    "LinearForceConstraints",
    "ReferenceProblem",
    "allocate",
    "current_for_weight",
    "field",
    "field_weight",
    "peak_coil_force",
    "solve_box_qp",
]
