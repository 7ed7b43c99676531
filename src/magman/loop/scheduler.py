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
the next tick. Nothing here knows about wall-clock time: the runtime engineer's real-time loop
steps the same blocks against hardware.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping
from fractions import Fraction
from typing import Any

from .blocks import Block, exact_period

#: Hyperperiods (in ticks) up to this size get a precomputed firing table; beyond it every block's
#: due test is a modulo per tick (same result, a little slower).
MAX_TABLE_TICKS = 100_000

Recorder = Callable[[float, Block, Mapping[str, Any]], None]


def _gcd(a: Fraction, b: Fraction) -> Fraction:
    """Greatest common divisor of two positive fractions: gcd(p/q, r/s) = gcd(ps, rq) / (qs)."""
    return Fraction(math.gcd(a.numerator * b.denominator, b.numerator * a.denominator), a.denominator * b.denominator)


class Scheduler:
    """Steps rate blocks on an exact integer tick clock.

    Parameters
    ----------
    blocks : sequence of Block
        In execution order for ticks where several are due. Names must be unique.
    initial_signals : mapping, optional
        Extra signals put on the board before the first tick (besides each block's
        ``initial_outputs()``).
    base_period : Fraction or float, optional
        The tick length; default the gcd of the block periods. Every block period must be an
        integer multiple of it.

    Attributes
    ----------
    tick : int
        Number of ticks done; the next tick to execute.
    signals : dict
        The signal board (last published value of every signal).
    """

    def __init__(self, blocks: Iterable[Block], initial_signals: Mapping[str, Any] | None = None, base_period=None):
        self.blocks: tuple[Block, ...] = tuple(blocks)
        if not self.blocks:
            raise ValueError("blocks: need at least one block")
        names = [b.name for b in self.blocks]
        if len(set(names)) != len(names):
            raise ValueError(f"blocks: names must be unique, got {names}")
        periods = [exact_period(b.period) for b in self.blocks]
        if base_period is None:
            base = periods[0]
            for p in periods[1:]:
                base = _gcd(base, p)
        else:
            base = exact_period(base_period)
        self.base_period: Fraction = base
        self.ticks_per_step: dict[str, int] = {}
        for block, period in zip(self.blocks, periods):
            ratio = period / base
            if ratio.denominator != 1:
                raise ValueError(f"{block.name}.period = {period}: not an integer multiple of the base period {base}")
            self.ticks_per_step[block.name] = int(ratio)
        self._initial_signals = dict(initial_signals or {})
        self._recorders: dict[str, list[Recorder]] = {}
        self._build_table()
        self._check_wiring()
        self.reset()

    # --- construction helpers -------------------------------------------------------------------
    def _build_table(self) -> None:
        counts = list(self.ticks_per_step.values())
        hyper = 1
        for n in counts:
            hyper = hyper * n // math.gcd(hyper, n)
        self.hyperperiod = hyper
        if hyper <= MAX_TABLE_TICKS:
            self._table: list[tuple[Block, ...]] | None = [
                tuple(b for b in self.blocks if phase % self.ticks_per_step[b.name] == 0) for phase in range(hyper)
            ]
        else:
            self._table = None

    def _check_wiring(self) -> None:
        available = set(self._initial_signals)
        for block in self.blocks:
            available |= set(block.initial_outputs())
        produced_anywhere = set(available)
        for block in self.blocks:
            produced_anywhere |= set(block.outputs)
        # At tick 0 every block is due, in order: inputs must be on the board by then.
        for block in self.blocks:
            missing = [name for name in block.inputs if name not in available]
            if missing:
                never = [m for m in missing if m not in produced_anywhere]
                if never:
                    raise ValueError(f"{block.name}: inputs {never} are produced by no block")
                raise ValueError(
                    f"{block.name}: inputs {missing} come from later blocks and have no initial value "
                    "(give the producing block initial_outputs() or pass initial_signals)"
                )
            available |= set(block.outputs)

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
        for block in self.blocks:
            block.reset()
        self.signals: dict[str, Any] = dict(self._initial_signals)
        for block in self.blocks:
            self.signals.update(block.initial_outputs())

    def due(self, tick: int) -> tuple[Block, ...]:
        """The blocks that step at a tick, in execution order."""
        if self._table is not None:
            return self._table[tick % self.hyperperiod]
        return tuple(b for b in self.blocks if tick % self.ticks_per_step[b.name] == 0)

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
