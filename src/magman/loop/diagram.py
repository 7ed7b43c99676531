"""A diagram: rate blocks in execution order, their periods on one base tick, and their wiring.

The diagram is what the three executors share (:class:`~magman.loop.scheduler.Scheduler` on the
exact simulated clock, :class:`~magman.runtime.session.WallClockExecutor` on the wall clock and
:class:`~magman.runtime.replay.ReplayExecutor` on a logged run's ticks): the blocks are given to it,
never built inside, so a plant, a camera or a controller of one's own plugs in by being a
:class:`~magman.loop.blocks.Block` with the right signal names.

Checks made when a diagram is built (each a ``ValueError`` naming the block and the signal):

* names are unique, and every period is an integer multiple of the base period (the gcd of the
  periods, or the executor's tick when one is imposed, e.g. the wall-clock control rate);
* every input is produced by some block, and at tick 0 (where every block is due, in order) it is
  already on the board: produced by an earlier block or given an initial value;
* no two blocks write the same signal (a signal has one producer).

``print(diagram.describe())`` lists the blocks with their rates and wiring.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from fractions import Fraction
from typing import Any

from .blocks import Block, exact_period

#: Hyperperiods (in ticks) up to this size get a precomputed firing table; beyond it every block's
#: due test is a modulo per tick (same result, a little slower).
MAX_TABLE_TICKS = 100_000


def fraction_gcd(a: Fraction, b: Fraction) -> Fraction:
    """Greatest common divisor of two positive fractions: gcd(p/q, r/s) = gcd(ps, rq) / (qs)."""
    return Fraction(math.gcd(a.numerator * b.denominator, b.numerator * a.denominator), a.denominator * b.denominator)


class Diagram:
    """Blocks in execution order on a common base tick, with their wiring checked.

    Parameters
    ----------
    blocks : iterable of Block
        In execution order for ticks where several are due.
    initial_signals : mapping, optional
        Signals on the board before the first tick, besides each block's ``initial_outputs()``.
    base_period : Fraction or float, optional
        The tick; default the gcd of the block periods. Every period must be a multiple of it.
    """

    def __init__(self, blocks: Iterable[Block], initial_signals: Mapping[str, Any] | None = None, base_period=None):
        self.blocks: tuple[Block, ...] = tuple(blocks)
        if not self.blocks:
            raise ValueError("diagram: need at least one block")
        names = [b.name for b in self.blocks]
        if len(set(names)) != len(names):
            raise ValueError(f"diagram: block names must be unique, got {names}")
        periods = [exact_period(b.period) for b in self.blocks]
        if base_period is None:
            base = periods[0]
            for p in periods[1:]:
                base = fraction_gcd(base, p)
        else:
            base = exact_period(base_period)
        self.base_period: Fraction = base
        self.ticks_per_step: dict[str, int] = {}
        for block, period in zip(self.blocks, periods):
            ratio = period / base
            if ratio.denominator != 1:
                raise ValueError(
                    f"{block.name}: period {float(period):.6g} s ({1 / float(period):.6g} Hz) is not an integer "
                    f"multiple of the tick {float(base):.6g} s ({1 / float(base):.6g} Hz)"
                )
            self.ticks_per_step[block.name] = int(ratio)
        self.initial_signals = dict(initial_signals or {})
        self._check_wiring()
        self._build_table()

    # --- construction ---------------------------------------------------------------------------------
    def _check_wiring(self) -> None:
        producer: dict[str, str] = {}
        for block in self.blocks:
            for name in block.outputs:
                if name in producer:
                    raise ValueError(f"{block.name}: output {name!r} is already produced by {producer[name]}")
                producer[name] = block.name
        self.producers = producer
        available = set(self.initial_signals)
        for block in self.blocks:
            available |= set(block.initial_outputs())
        produced_anywhere = available | set(producer)
        for block in self.blocks:
            missing = [name for name in block.inputs if name not in available]
            if missing:
                never = [m for m in missing if m not in produced_anywhere]
                if never:
                    raise ValueError(f"{block.name}: input {never[0]!r} is not wired: produced by no block")
                raise ValueError(
                    f"{block.name}: input {missing[0]!r} comes from a later block ({producer[missing[0]]}) and has no "
                    "initial value (give the producing block initial_outputs() or pass initial_signals)"
                )
            available |= set(block.outputs)

    def _build_table(self) -> None:
        hyper = 1
        for n in self.ticks_per_step.values():
            hyper = hyper * n // math.gcd(hyper, n)
        self.hyperperiod = hyper
        if hyper <= MAX_TABLE_TICKS:
            self.table: list[tuple[Block, ...]] | None = [
                tuple(b for b in self.blocks if phase % self.ticks_per_step[b.name] == 0) for phase in range(hyper)
            ]
        else:
            self.table = None

    # --- queries --------------------------------------------------------------------------------------
    def block(self, name: str) -> Block:
        for block in self.blocks:
            if block.name == name:
                return block
        raise KeyError(f"diagram: no block {name!r} (have {', '.join(b.name for b in self.blocks)})")

    def producer(self, signal: str) -> Block | None:
        """The block that writes ``signal`` (None for an initial signal or an unknown one)."""
        name = self.producers.get(signal)
        return None if name is None else self.block(name)

    def due(self, tick: int) -> tuple[Block, ...]:
        """The blocks that step at a tick, in execution order."""
        if self.table is not None:
            return self.table[tick % self.hyperperiod]
        return tuple(b for b in self.blocks if tick % self.ticks_per_step[b.name] == 0)

    def initial_board(self) -> dict[str, Any]:
        """The signal board before the first tick."""
        board = dict(self.initial_signals)
        for block in self.blocks:
            board.update(block.initial_outputs())
        return board

    def reset(self) -> None:
        for block in self.blocks:
            block.reset()

    def describe(self) -> str:
        """Blocks in execution order with their rates, inputs and outputs (and who feeds each input)."""
        lines = [f"diagram: {len(self.blocks)} blocks, tick {float(self.base_period) * 1e3:.4g} ms "
                 f"({1 / float(self.base_period):.6g} Hz)"]
        width = max(len(b.name) for b in self.blocks)
        for block in self.blocks:
            rate = 1 / float(exact_period(block.period))
            wired = ", ".join(f"{s} <- {self.producers.get(s, 'initial')}" for s in block.inputs) or "-"
            lines.append(f"  {block.name:<{width}}  {rate:8.6g} Hz  {type(block).__name__}")
            lines.append(f"  {'':<{width}}    in:  {wired}")
            lines.append(f"  {'':<{width}}    out: {', '.join(block.outputs) or '-'}")
        return "\n".join(lines)

    def __repr__(self) -> str:
        return f"Diagram({', '.join(b.name for b in self.blocks)})"
