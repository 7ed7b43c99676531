"""Ball dynamics: the exact singularity-free rolling model, the simplified and thesis models, the plant.

Public API::

    from magman.dynamics import simulate, PlantSimulator, PlantEvent, SimulationResult, STATE_SIZE

Where each piece lives, from the bottom up:

* ``exact``: the rolling model of one ball as scalar numba kernels, the packed parameter indices;
  ``system`` packs a platform into those arrays; ``effects`` what the realistic plant adds.
* ``events``: the compiled event buffer and :class:`PlantEvent`.
* ``episode``: the general RK4 step of one episode (several balls, join / rim / wall events,
  impacts), the diagnostics (energy, load, slip ratio) of a state.
* ``column_step``: the lean SIMD step of many identical lone balls held as columns.
* ``fast``: the fixed-step batch engine (episodes, lone balls, lean lone balls) on those steps.
* ``accurate``: the adaptive engine (scipy's DOP853 with terminal events) on the episode's
  right-hand side.
* ``plant_layout``: the packed arenas of :class:`PlantSimulator` and the compiled advance;
  ``plant``: :class:`PlantSimulator` itself.
* ``orientation``: drawing the balls' rotation; ``results``: :class:`SimulationResult`;
  ``euler_sympy``: the thesis's Euler-angle model; ``simulate``: :func:`simulate`, which picks the
  engine and the model.
"""

from .exact import STATE_SIZE
from .plant import PlantSimulator
from .simulate import PlantEvent, SimulationResult, simulate

__all__ = ["STATE_SIZE", "PlantEvent", "PlantSimulator", "SimulationResult", "simulate"]
