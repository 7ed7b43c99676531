"""The control stack of a task: association, one estimator per ball, task controller, barrier, allocator.

One builder for every ball count B >= 1 and every executor: ``magman simulate`` (exact clock),
``magman run`` (wall clock) and ``magman replay`` (a logged run) all call :func:`control_blocks`,
so the controller side of a run is the same wherever it runs. The blocks are, in order::

    estimator   EstimatorBlock: one estimator per ball (+ DetectionAssociator for B > 1)
    controller  ControllerBlock: the task's controller
    allocator   AllocatorBlock: coupled allocation for all balls, with the pair barrier for B > 1
    [estimator_NAME ...]  watched estimators (fed the same signals, drive nothing)

:class:`StackOptions` holds the choices a scenario makes (which estimator, the allocation lead,
whether the allocation knows each ball's centre height, the barrier's rate).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from magman.errors import MagmanError

from .blocks import period_from_rate
from .components import AllocatorBlock, CentreHeights, ControllerBlock, EstimatorBlock

ESTIMATORS = ("adaptive", "delay", "observer", "reset")
#: The one-ball scenarios' estimator: the latency bank (delay-compensated members for 0 to 1.5 extra
#: frames). An unknown extra frame of camera delay otherwise lags the along-axis estimate by v x 22 ms
#: and the allocation computes the coil forces for a ball 5 mm away (cross RMS 1.4-2.0 mm instead of
#: 0.7); the bank costs about twice one delay-compensated estimator (~55 vs ~26 us per step).
DEFAULT_ESTIMATOR = "adaptive"


@dataclass(frozen=True)
class StackOptions:
    """How a task's control stack is put together.

    Attributes
    ----------
    estimator : str
        One of :data:`ESTIMATORS` (every ball gets its own).
    lead : float
        Allocation lead in control periods (see :class:`~magman.loop.components.AllocatorBlock`).
    rim_heights : bool
        Tell the allocation each ball's centre height on the surface (:class:`CentreHeights`);
        False: the flat's d for every ball (the thesis's model).
    barrier_rate : float or None
        lam (1/s) of the pair barrier between balls (several balls only); None: no barrier.
    association_gate : float
        Gate (m) of the detection association (several balls only).
    estimator_order : str
        ``predict-correct`` or ``correct-predict`` (see :class:`~magman.loop.components.EstimatorBlock`).
    gains, cross_bandwidth, along_bandwidth, tracking_bandwidth : str, float or None
        The controllers' gains: a value replaces the platform's ``[controller]`` setting of the
        same name (:class:`magman.config.models.Controller`) for this run; None keeps it.
    """

    estimator: str = DEFAULT_ESTIMATOR
    lead: float = 0.5
    rim_heights: bool = False
    barrier_rate: float | None = None
    association_gate: float = 0.02
    estimator_order: str = "predict-correct"
    gains: str | None = None
    cross_bandwidth: float | None = None
    along_bandwidth: float | None = None
    tracking_bandwidth: float | None = None


def make_estimator(name: str, platform, ball: int = 0, period: float | None = None):
    """The estimator called ``name`` for ball ``ball`` of the nominal platform.

    ``adaptive``: :class:`~magman.estimation.LatencyAdaptiveEstimator` (latency bank); ``delay``:
    :class:`~magman.estimation.DelayCompensatedEstimator` with the nominal latency; ``observer``,
    ``reset``: the thesis's estimators (one ball only).
    """
    from magman import estimation

    if name == "adaptive":
        return estimation.LatencyAdaptiveEstimator(platform, period, ball_index=ball)
    if name == "delay":
        return estimation.DelayCompensatedEstimator(platform, period, ball_index=ball)
    if name in ("observer", "reset"):
        if ball != 0:
            raise MagmanError(f"estimator = {name!r}: the thesis's estimators handle one ball (use adaptive or delay)")
        cls = estimation.PredictionObserver if name == "observer" else estimation.ResetModelEstimator
        return cls(platform) if period is None else cls(platform, period)
    raise MagmanError(f"estimator = {name!r}: allowed {', '.join(ESTIMATORS)}")


def control_blocks(platform, controller, *, ball_count: int | None = None, options: StackOptions | None = None,
                   initial_positions=None, watched: dict | None = None, period=None) -> list:
    """The estimator, controller and allocator blocks for ``controller`` on the nominal ``platform``.

    ``ball_count`` defaults to the platform's ball count; ``initial_positions`` (B, 2) starts the
    estimators at known positions (a simulation that placed the balls), else they start at the
    first frame that shows every ball. ``watched``: extra estimators by name (one ball), recorded
    in channels ``estimate_NAME``.
    """
    from magman.actuation import Allocator

    options = options or StackOptions()
    B = int(ball_count if ball_count is not None else len(platform.balls))
    if B < 1:
        raise MagmanError(f"ball_count = {B}: must be >= 1")
    if len(platform.balls) != B:
        platform = platform.with_ball_count(B)
    period = period_from_rate(platform.rates.control) if period is None else period
    estimators = [make_estimator(options.estimator, platform, b) for b in range(B)] if B > 1 else \
        [make_estimator(options.estimator, platform)]
    associator = None
    if B > 1:
        from magman.estimation.association import DetectionAssociator

        associator = DetectionAssociator(B, gate=options.association_gate)
    barrier = None
    if B > 1 and options.barrier_rate is not None:
        from magman.control.barrier import PairBarrier

        barrier = PairBarrier(platform, B, rate=options.barrier_rate)
    heights = CentreHeights(platform) if options.rim_heights else None
    blocks = [
        EstimatorBlock(estimators, period, associator=associator, initial_positions=initial_positions,
                       order=options.estimator_order),
        ControllerBlock(controller, period, ball_count=B),
        AllocatorBlock(Allocator(platform, B, reuse_results=True, no_slip=platform.allocation.no_slip_cap), period,
                       lead=options.lead, heights=heights,
                       barrier=barrier),
    ]
    blocks[1:1] = [EstimatorBlock(other, period, name=f"estimator_{name}", output=f"estimate_{name}")
                   for name, other in (watched or {}).items()]
    return blocks


def initial_positions_of(states) -> np.ndarray:
    """(B, 2) positions of (B, 5) or (5,) initial states."""
    return np.atleast_2d(np.asarray(states, dtype=float))[:, :2].copy()
