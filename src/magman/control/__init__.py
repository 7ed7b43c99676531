"""Control: PID and the one-ball task controllers the loop's controller block calls.

Every task controller has ``update(t, position (2,), velocity (2,)) -> force (2,) N`` and
``reset()``: the desired horizontal force on the ball, which the allocator turns into coil
currents. Gains are constructor arguments (SI; ``PIDGains.thesis`` is the thesis's Tab. 5.1).
"""

from .apex import ApexController
from .energy import climb_height, exit_speed_for_apex, radial_period, speed_for_height, turning_radius
from .gains import PIDGains
from .oscillation import THESIS_PUMP_FORCE, THESIS_SPEED, AxisFrame, NaturalOscillation, ReferenceOscillation
from .pid import PID
from .regulation import PositionRegulator, limit_norm
from .trajectory import (
    FigureEight,
    Path,
    PolarPath,
    Reachability,
    TrajectoryTracker,
    check_reachable,
    circle,
    figure_eight,
    force_usage,
    orbit_period,
    rim_path,
)

__all__ = [
    "PID",
    "THESIS_PUMP_FORCE",
    "THESIS_SPEED",
    "ApexController",
    "AxisFrame",
    "FigureEight",
    "NaturalOscillation",
    "PIDGains",
    "Path",
    "PolarPath",
    "PositionRegulator",
    "Reachability",
    "ReferenceOscillation",
    "TrajectoryTracker",
    "check_reachable",
    "circle",
    "climb_height",
    "exit_speed_for_apex",
    "figure_eight",
    "force_usage",
    "limit_norm",
    "orbit_period",
    "radial_period",
    "rim_path",
    "speed_for_height",
    "turning_radius",
]
