"""The closed loop: rate blocks, the exact-clock multirate scheduler, the camera in the loop, scenarios.

Public API::

    from magman.loop import Block, Scheduler, CameraBlock, ClosedLoop, PlantMismatch
    from magman.loop import SCENARIOS, run_scenario, parse_plant_options
"""

from .blocks import Block, Estimate, FunctionBlock, Measurement, exact_period, period_from_rate
from .camera import CameraBlock, VisionPipeline
from .components import AllocatorBlock, ControllerBlock, EstimatorBlock, PlantBlock
from .plant_options import PLANT_KEYS, parse_plant_options
from .runner import ClosedLoop, LoopRecord, PlantMismatch
from .scenarios import SCENARIOS, ScenarioResult, Task, build_task, run_scenario, score
from .scheduler import Scheduler

__all__ = [
    "PLANT_KEYS",
    "SCENARIOS",
    "AllocatorBlock",
    "Block",
    "CameraBlock",
    "ClosedLoop",
    "ControllerBlock",
    "Estimate",
    "EstimatorBlock",
    "FunctionBlock",
    "LoopRecord",
    "Measurement",
    "PlantBlock",
    "PlantMismatch",
    "ScenarioResult",
    "Scheduler",
    "Task",
    "VisionPipeline",
    "build_task",
    "exact_period",
    "parse_plant_options",
    "period_from_rate",
    "run_scenario",
    "score",
]
