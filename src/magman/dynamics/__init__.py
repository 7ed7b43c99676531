"""Ball dynamics: the exact singularity-free rolling model, the simplified and thesis models, the plant.

Public API::

    from magman.dynamics import simulate, PlantSimulator, PlantEvent, SimulationResult, STATE_SIZE
"""

from .exact import STATE_SIZE
from .plant import PlantSimulator
from .simulate import PlantEvent, SimulationResult, simulate

__all__ = ["STATE_SIZE", "PlantEvent", "PlantSimulator", "SimulationResult", "simulate"]
