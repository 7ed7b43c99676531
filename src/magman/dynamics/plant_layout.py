"""The plant's packed buffers: what ``PlantSimulator.advance`` hands to the compiled kernel, and that kernel.

numba unboxes every array argument on every call (~0.15-0.3 us apiece), which for a plant step of
one ball (four RK4 steps, a few microseconds) would cost more than the work. So every buffer the
advance touches lives in one of three flat *arenas*, one per dtype (float, int, bool), declared
here as :class:`magman.packing.PackedLayout` fields by name; their shapes depend on the plant
(balls, coils, profile table, steps per call), so each :class:`PlantArenas` builds its layouts and
the kernel finds a field through the stacked ``table`` (offset and dimensions per field) with
``packing.field1`` ... ``field4``. :func:`advance_plant_packed` is then a call of five arrays and
four scalars.

The field names, their arena and their order are the ``*_FIELDS`` tuples below; the kernel's row
numbers are derived from them, so adding a field is one name here and one array in
:func:`plant_fields` (the sliding rows ``slide`` and their per-step copy ``slide_out`` were
added that way); nothing outside this module knows where a field lives. Each field the kernel
takes out of an arena is a reshaped view, about 0.1 us of every advance (the reshape and the
reference counts): a new quantity goes into an existing field's rows where it can (the sliding
phase, angular velocity and friction work are all one row of ``slide_out``).
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np

from magman.packing import PackedLayout, field1, field2, field3, field4

from . import exact as ex
from .events import EVENT_FIELDS, EVENT_SLIP, MAX_EVENTS, EventLog, record_event
from .exact import STATE_SIZE, jit
from .fast import Batch, Saved, Schedule, general_lone_chunk, run_fixed_step_serial
from .sliding import SLIDE_SIZE

FLOAT_FIELDS = ("w", "env_coils_on", "env_coils_off", "states", "min_distance", "events", "ball", "par", "table",
                "bumps", "coils", "slide", "states_out", "energy_out", "slip_out", "load_out", "slide_out")
INT_FIELDS = ("event_count", "contacts", "kind")
FLAG_FIELDS = ("active", "touching", "slipping")
ARENAS = ((FLOAT_FIELDS, np.float64), (INT_FIELDS, np.int64), (FLAG_FIELDS, np.bool_))
# sized by the steps of one advance
OUTPUT_FIELDS = ("states_out", "energy_out", "slip_out", "load_out", "slide_out")

# the kernel's row of each field in the stacked table (float fields, then int, then bool)
_ROW = {name: row for row, name in enumerate(FLOAT_FIELDS + INT_FIELDS + FLAG_FIELDS)}


def _rows(*names: str) -> tuple[int, ...]:
    return tuple(_ROW[name] for name in names)


_W, _ENV_ON, _ENV_OFF, _STATES, _MIN_DISTANCE, _EVENTS = _rows("w", "env_coils_on", "env_coils_off", "states",
                                                               "min_distance", "events")
_BALL, _PAR, _TABLE, _BUMPS, _COILS, _SLIDE = _rows("ball", "par", "table", "bumps", "coils", "slide")
_STATES_OUT, _ENERGY_OUT, _SLIP_OUT, _LOAD_OUT, _SLIDE_OUT = _rows("states_out", "energy_out", "slip_out",
                                                                    "load_out", "slide_out")
_EVENT_COUNT, _CONTACTS, _KIND = _rows("event_count", "contacts", "kind")
_ACTIVE, _TOUCHING, _SLIPPING = _rows("active", "touching", "slipping")

def plant_fields(system, states: np.ndarray) -> dict[str, np.ndarray]:
    """Every field but the per-step outputs, for a plant of ``system`` started at ``states`` (B, STATE_SIZE)."""
    count = states.shape[0]
    coil_count = system.coils.shape[0]
    profiles = system.profiles
    return {
        "w": np.zeros((1, coil_count)),
        "env_coils_on": system.env(0.0, np.ones(coil_count)),
        "env_coils_off": system.env(0.0, np.zeros(coil_count)),
        "states": states.reshape(1, count, STATE_SIZE),
        "min_distance": np.full(1, np.inf),
        "events": np.zeros((1, MAX_EVENTS, EVENT_FIELDS)),
        "ball": system.ball.reshape(1, count, ex.BALL_SIZE),
        "par": profiles.par, "table": profiles.table, "bumps": system.effects.bumps, "coils": system.coils,
        "slide": np.zeros((1, count, SLIDE_SIZE)),
        "event_count": np.zeros(1, dtype=np.int64), "contacts": np.zeros(1, dtype=np.int64), "kind": profiles.kind,
        "active": np.ones((1, count), dtype=np.bool_),
        "touching": np.zeros((1, count, count), dtype=np.bool_),
        "slipping": np.zeros(count, dtype=np.bool_),
    }


def output_fields(count: int, steps: int) -> dict[str, np.ndarray]:
    """The per-step outputs for advances of up to ``steps`` steps (every step and the start are saved)."""
    slots = steps + 1
    return {"states_out": np.zeros((slots, 1, count, STATE_SIZE)), "energy_out": np.zeros((slots, 1, count)),
            "slip_out": np.zeros((slots, 1, count)), "load_out": np.zeros((slots, 1, count)),
            "slide_out": np.zeros((slots, 1, count, SLIDE_SIZE))}


class PlantArenas:
    """The three arenas holding ``fields`` (copied in) and a view of each field into them.

    ``floats``, ``ints``, ``flags``: the arenas; ``table``: the three layouts' tables stacked (the
    kernel's field rows); ``views``: a namespace of the fields as arrays of their own shapes,
    writing through to the arenas; ``layouts``: the three :class:`PackedLayout`.
    """

    def __init__(self, fields: dict[str, np.ndarray]):
        missing = set(_ROW) - set(fields)
        if missing:
            raise KeyError(f"plant arenas: fields {sorted(missing)} missing")
        arenas, layouts, views = [], [], {}
        for names, dtype in ARENAS:
            layout = PackedLayout.from_fields(f"plant {np.dtype(dtype).name} fields",
                                              {name: np.shape(fields[name]) for name in names}, dtype)
            arena, field_views = layout.pack({name: fields[name] for name in names})
            arenas.append(arena)
            layouts.append(layout)
            views.update(vars(field_views))
        self.floats, self.ints, self.flags = arenas
        self.layouts = tuple(layouts)
        self.table = np.ascontiguousarray(np.concatenate([layout.table for layout in layouts]))
        self.views = SimpleNamespace(**views)

    def fields(self) -> dict[str, np.ndarray]:
        """The field views by name (for carving new arenas from them)."""
        return dict(vars(self.views))


@jit
def advance_plant_packed(weights, floats, ints, flags, table, eddy_drag, t0, dt, n_steps):
    """One ``PlantSimulator.advance`` in one compiled call: the fast engine over n_steps under held weights.

    ``floats``, ``ints``, ``flags``, ``table``: a :class:`PlantArenas`. ``weights`` (K,) as given
    (non-finite entries and negative ones count as coils off) are copied into field ``w`` (1, K);
    the environment is ``env_coils_on`` (its drag raised by ``eddy_drag``) if any weight is non-zero,
    else ``env_coils_off``. The states advance in place; every step is saved (the slip check needs
    each step). A "slip" event (EVENT_SLIP, detail = ratio) is added whenever a ball's friction
    demand rises above mu_s; field ``slipping`` (B,) carries the flags from call to call. The event
    count, contacts and closest approach are reset here and returned: (event count, contacts, min distance).
    """
    w_buffer = field2(floats, table, _W)
    coils_on = False
    for j in range(weights.shape[0]):
        w = weights[j]
        if not (w > 0.0 and w < math.inf):
            w = 0.0
        w_buffer[0, j] = w
        coils_on = coils_on or w != 0.0
    log = EventLog(field3(floats, table, _EVENTS), field1(ints, table, _EVENT_COUNT), field1(ints, table, _CONTACTS),
                   field1(floats, table, _MIN_DISTANCE))
    log.event_count[0] = 0
    log.contacts[0] = 0
    log.min_distance[0] = math.inf
    env = field1(floats, table, _ENV_ON) if coils_on else field1(floats, table, _ENV_OFF)
    base_drag = env[ex.ENV_DRAG]
    if coils_on:
        env[ex.ENV_DRAG] = base_drag + eddy_drag
    states = field3(floats, table, _STATES)
    active = field2(flags, table, _ACTIVE)
    schedule = Schedule(t0, dt, n_steps, 1, True)
    batch = Batch(field3(floats, table, _BALL), field1(ints, table, _KIND), field2(floats, table, _PAR),
                  field3(floats, table, _TABLE), field2(floats, table, _BUMPS), env, field2(floats, table, _COILS),
                  w_buffer, field3(floats, table, _SLIDE))
    saved = Saved(field4(floats, table, _STATES_OUT), field3(floats, table, _ENERGY_OUT),
                  field3(floats, table, _SLIP_OUT), field3(floats, table, _LOAD_OUT),
                  field4(floats, table, _SLIDE_OUT))
    count = states.shape[1]
    # One ball: the chunk kernel itself (the batch entry point run_lone_balls rebuilds its namedtuples
    # from plain tuples, ~70 ns per step more here). Several: the batch entry point, not the episode
    # kernel run_episode: called from here (and so, probably, inlined into this function by LLVM) it
    # made the one-ball path ~30 % slower (measured with 4 steps per call).
    if count == 1:
        general_lone_chunk(states, active, schedule, batch, saved, log, 0, 1)
    else:
        run_fixed_step_serial(states, active, field3(flags, table, _TOUCHING), schedule, batch, saved, log)
    env[ex.ENV_DRAG] = base_drag
    slipping = field1(flags, table, _SLIPPING)
    slip_out = saved.slip
    for n in range(1, n_steps + 1):
        for b in range(count):
            now = slip_out[n, 0, b] > 1.0
            if now and not slipping[b]:
                record_event(log, 0, t0 + n * dt, EVENT_SLIP, b, -1, slip_out[n, 0, b])
            slipping[b] = now
    return log.event_count[0], log.contacts[0], log.min_distance[0]
