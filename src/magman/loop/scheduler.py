"""Multirate scheduler with an exact fake clock.

The clock counts integer ticks of the base period ``T0 = gcd(T_1, ..., T_n)`` of the blocks'
periods (exact fractions). Block ``b`` with period ``T_b = n_b T0`` steps at every tick ``k``
with ``k mod n_b == 0``, at time ``t_k = k T0`` computed as an exact rational turned into the
nearest float, so ``t`` after a million ticks is as exact as after one: no float accumulation.

At a tick, the blocks due step in the order given (the diagram order). A block reads the
signal board as it is at that moment: signals from blocks earlier in the order are fresh,
signals from later blocks are those of their previous step (a one-step delay that is part of
the loop, e.g. the force applied over the last control period reaching the estimator). For
the simulated loop the order is camera, estimator, controller, allocator, plant: the plant
block steps last and publishes the state at the end of its period, which the camera samples at
the next tick. This is the exact-clock executor of a :class:`~magman.loop.diagram.Diagram`; the
wall-clock executor (``magman.runtime.session``) and the replay executor (``magman.runtime.replay``)
step the same diagrams against hardware or a logged run.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping
from fractions import Fraction
from typing import Any

from .blocks import Block
from .diagram import Diagram

Recorder = Callable[[float, Block, Mapping[str, Any]], None]


class Scheduler:
    """Steps rate blocks on an exact integer tick clock.

    Parameters
    ----------
    blocks : Diagram, or a sequence of Block
        The diagram to run (a sequence is made into one, with ``initial_signals`` and
        ``base_period`` passed on: see :class:`~magman.loop.diagram.Diagram`).

    Attributes
    ----------
    tick : int
        Number of ticks done; the next tick to execute.
    signals : dict
        The signal board (last published value of every signal).
    """

    def __init__(self, blocks: Diagram | Iterable[Block], initial_signals: Mapping[str, Any] | None = None,
                 base_period=None):
        if isinstance(blocks, Diagram):
            if initial_signals is not None or base_period is not None:
                raise ValueError("initial_signals and base_period belong to the Diagram")
            diagram = blocks
        else:
            diagram = Diagram(blocks, initial_signals, base_period)
        self.diagram = diagram
        self.blocks: tuple[Block, ...] = diagram.blocks
        self.base_period: Fraction = diagram.base_period
        self.ticks_per_step = diagram.ticks_per_step
        self.hyperperiod = diagram.hyperperiod
        self._table = diagram.table
        self._recorders: dict[str, list[Recorder]] = {}
        self.reset()

    # --- clock --------------------------------------------------------------------------------------
    @property
    def t(self) -> float:
        """Time of the next tick (s)."""
        return self.time_of(self.tick)

    def time_of(self, tick: int) -> float:
        """Exact time of a tick, rounded once to a float: tick * T0."""
        return tick * self.base_period.numerator / self.base_period.denominator

    def ticks_for(self, duration: float | Fraction) -> int:
        """Number of ticks whose times fall in [t, t + duration): ceil(duration / T0)."""
        if isinstance(duration, Fraction):
            ratio = duration / self.base_period
        else:
            duration = float(duration)
            if not math.isfinite(duration) or duration < 0:
                raise ValueError(f"duration = {duration}: must be finite and >= 0")
            ratio = Fraction(duration).limit_denominator(10**12) / self.base_period
        # A ratio within 1e-9 of an integer is that integer (durations like 30.0 are exact).
        nearest = round(ratio)
        if abs(ratio - nearest) < Fraction(1, 10**9):
            return int(nearest)
        return math.ceil(ratio)

    # --- running ------------------------------------------------------------------------------------
    def add_recorder(self, block_name: str, recorder: Recorder) -> None:
        """Call ``recorder(t, block, outputs)`` after every step of the named block."""
        if block_name not in self.ticks_per_step:
            raise ValueError(f"block_name = {block_name!r}: no such block (have {list(self.ticks_per_step)})")
        self._recorders.setdefault(block_name, []).append(recorder)

    def reset(self) -> None:
        """Clock to zero, every block reset, the board refilled with the initial signals."""
        self.tick = 0
        self.diagram.reset()
        self.signals: dict[str, Any] = self.diagram.initial_board()

    def due(self, tick: int) -> tuple[Block, ...]:
        """The blocks that step at a tick, in execution order."""
        return self.diagram.due(tick)

    def run_ticks(self, count: int, stop: Callable[[Mapping[str, Any]], bool] | None = None) -> int:
        """Execute ``count`` ticks (or until ``stop(signals)`` is true after a tick); returns ticks done."""
        board = self.signals
        numerator, denominator = self.base_period.numerator, self.base_period.denominator
        # The dispatch plan of this call: per phase of the hyperperiod, (step, block, recorders) of the
        # blocks due, looked up once here rather than per block and tick (``step`` is read now, so a
        # block's step may be replaced between calls, as the benchmarks do).
        if self._table is not None:
            entries = {b.name: (b.step, b, tuple(self._recorders.get(b.name, ()))) for b in self.blocks}
            plan = [tuple(entries[b.name] for b in phase) for phase in self._table]
        else:
            plan = None
        hyper = self.hyperperiod
        done = 0
        tick = self.tick
        for _ in range(int(count)):
            t = tick * numerator / denominator
            if plan is not None:
                due = plan[tick % hyper]
            else:
                due = [(b.step, b, tuple(self._recorders.get(b.name, ()))) for b in self.due(tick)]
            for step, block, hooks in due:
                outputs = step(t, board)
                if outputs:
                    board.update(outputs)
                for hook in hooks:
                    hook(t, block, outputs)
            tick += 1
            self.tick = tick
            done += 1
            if stop is not None and stop(board):
                break
        return done

    def run(self, duration: float | Fraction, stop: Callable[[Mapping[str, Any]], bool] | None = None) -> int:
        """Execute the ticks in [t, t + duration); returns the number of ticks done."""
        return self.run_ticks(self.ticks_for(duration), stop=stop)
