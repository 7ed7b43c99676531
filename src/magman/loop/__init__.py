"""The control loop as a diagram: rate blocks, their wiring, the executors' common parts, scenarios.

Public API::

    from magman.loop import Block, Diagram, Scheduler, ClosedLoop, simulated_loop
    from magman.loop import CameraBlock, PlantBlock, EstimatorBlock, ControllerBlock, AllocatorBlock
    from magman.loop import control_blocks, StackOptions, LoopRecorder, PlantMismatch
    from magman.loop import SCENARIOS, run_scenario, build_task, parse_plant_options
"""

from .blocks import Block, Estimate, FunctionBlock, Measurement, exact_period, period_from_rate
from .camera import CameraBlock, VisionPipeline
from .components import AllocatorBlock, CentreHeights, ControllerBlock, EstimatorBlock, PlantBlock
from .diagram import Diagram
from .plant_options import PLANT_KEYS, parse_plant_options
from .recorder import LoopRecord, LoopRecorder
from .runner import ClosedLoop, PlantMismatch, simulated_camera, simulated_loop, simulated_plant
from .scenarios import SCENARIOS, ScenarioResult, Task, build_task, run_scenario, score
from .scheduler import Scheduler
from .stack import StackOptions, control_blocks, make_estimator

__all__ = [
    "PLANT_KEYS",
    "SCENARIOS",
    "AllocatorBlock",
    "Block",
    "CameraBlock",
    "CentreHeights",
    "ClosedLoop",
    "ControllerBlock",
    "Diagram",
    "Estimate",
    "EstimatorBlock",
    "FunctionBlock",
    "LoopRecord",
    "LoopRecorder",
    "Measurement",
    "PlantBlock",
    "PlantMismatch",
    "ScenarioResult",
    "Scheduler",
    "StackOptions",
    "Task",
    "VisionPipeline",
    "build_task",
    "control_blocks",
    "exact_period",
    "make_estimator",
    "parse_plant_options",
    "period_from_rate",
    "run_scenario",
    "score",
    "simulated_camera",
    "simulated_loop",
    "simulated_plant",
]
