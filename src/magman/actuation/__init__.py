"""Actuation: coil force model and force allocation (desired force -> coil excitations)."""

from .coils import CoilModel, current_for_weight, field, field_weight

__all__ = ["CoilModel", "current_for_weight", "field", "field_weight"]
