"""PlantSimulator: the simulated platform, the interface through which the closed loop drives the balls.

The closed loop holds the coil weights constant over each control period and calls
``advance(duration, weights)``; the plant takes fixed internal steps of ``dt`` with the fast
RK4 kernel (the same one as ``simulate(engine="fast")``), keeps the balls' states, and reports
what happened as :class:`PlantEvent` objects: "escaped" (a ball left the rim; its state is frozen
from then on, never NaN), "collision" (two balls came into contact), "wall" (a bounce on the
bumper of a flat board), "slip" (the friction the rolling constraint demands rose above mu_s
times the normal load), and on a plant that slides (the realistic one by default) "slide" (the
ball starts sliding) and "grip" (it rolls again).
"""

from __future__ import annotations

import math

import numpy as np

from magman.errors import MagmanError

from .episode import Episode, episode_diagnostics
from .events import PlantEvent, events_from_buffer
from .plant_layout import PlantArenas, advance_plant_packed, output_fields, plant_fields
from .orientation import angular_velocity
from .results import centre_points
from .sliding import SLIDE_PHASE, SLIDE_WORK, SLIDE_WX, SLIDE_WZ, sliding_energy
from .system import PackedSystem, validate_states

# attributes of PlantSimulator that are views of its packed fields (attribute -> field)
_FIELD_ATTRIBUTES = {"_w": "w", "_states": "states", "_active": "active", "_ball": "ball", "_touching": "touching",
                     "_slipping": "slipping", "_states_out": "states_out", "_slip_out": "slip_out",
                     "_load_out": "load_out", "_event_buffer": "events", "_event_count": "event_count",
                     "_slide": "slide", "_slide_out": "slide_out"}


class PlantSimulator:
    """B balls on the platform, advanced in fixed steps under held coil weights.

    Parameters
    ----------
    platform : magman.config.Platform (ball properties from ``platform.with_ball_count(B)``)
    initial_states : (B, 5) rows (x, y, vx, vy, s), SI
    model : "exact" or "simplified"
    plant : "realistic" (``platform.plant`` effects) or "ideal"
    dt : internal step (default 1 / platform.rates.plant)
    seed : seed of the unevenness; None (default) keeps ``platform.plant.seed`` (0 in the presets)
    sliding : None (default): the realistic plant slides as ``platform.plant.sliding`` says, the ideal
        one never; True / False switch sliding on or off for either plant
    """

    def __init__(self, platform, initial_states, *, model: str = "exact", plant: str = "realistic",
                 dt: float | None = None,
                 seed: int | None = None, sliding: bool | None = None):
        if model not in ("exact", "simplified"):
            raise MagmanError(f"model = {model!r}: the plant simulator runs 'exact' or 'simplified'")
        states = np.array(initial_states, dtype=float)
        count = 1 if states.ndim == 1 else states.shape[0]
        if seed is not None and seed != platform.plant.seed:
            platform = platform.model_copy(update={"plant": platform.plant.model_copy(update={"seed": int(seed)})})
        self.platform = platform
        if model != "exact" and sliding:
            raise MagmanError(f"model = {model!r}: sliding (physics.md §6a) is simulated with the exact model only")
        self.system = PackedSystem.build(platform, count, plant=plant, model=model,
                                         sliding=sliding if model == "exact" else False)
        states = validate_states(self.system, states)
        if model == "simplified":
            states[:, 4] = 0.0
        self.dt = 1.0 / platform.rates.plant if dt is None else float(dt)
        if not (np.isfinite(self.dt) and self.dt > 0):
            raise MagmanError(f"dt = {dt}: must be a positive number of seconds")
        self._coil_count = self.system.coils.shape[0]
        self.t = 0.0
        self.contacts = 0
        self.min_distance = float("inf")
        self.events: list[PlantEvent] = []
        self._eddy = self.system.effects.eddy_damping != 0.0
        # Everything advance() hands to the compiled kernel lives in three arenas (float, int, bool),
        # built here and reused: advance allocates nothing in the steady state (only the list of
        # events, when there are some) and passes five arrays.
        self._fields = plant_fields(self.system, states)
        self._capacity = 0
        self._held_duration, self._held_steps = math.nan, 0
        self._reserve(max(1, round(1.0 / (platform.rates.control * self.dt))))

    def _reserve(self, steps: int) -> None:
        """Per-step output buffers for ``steps`` steps (grown, never shrunk); the arenas are rebuilt
        around them, every other field keeps its contents."""
        if steps <= self._capacity:
            return
        self._fields.update(output_fields(self._fields["states"].shape[1], steps))
        self._pack()
        self._capacity = steps
        self._last_step = 0

    def _pack(self) -> None:
        """Copy every field into new arenas and make the fields (and the attributes) views of them."""
        arenas = PlantArenas(self._fields)
        self._fields = arenas.fields()
        self._floats, self._ints, self._flags, self._table = arenas.floats, arenas.ints, arenas.flags, arenas.table
        for attribute, name in _FIELD_ATTRIBUTES.items():
            setattr(self, attribute, self._fields[name])

    def __getstate__(self) -> dict:
        # the views would be copied apart from their arenas: keep the fields, carve again on load
        state = self.__dict__.copy()
        for name in ("_floats", "_ints", "_flags", "_table", *_FIELD_ATTRIBUTES):
            del state[name]
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._pack()

    @property
    def ball_count(self) -> int:
        return self._states.shape[1]

    @property
    def states(self) -> np.ndarray:
        return self._states[0].copy()

    @property
    def positions3(self) -> np.ndarray:
        return centre_points(self.system, self._states[0])

    @property
    def escaped(self) -> np.ndarray:
        return ~self._active[0].copy()

    def energy(self) -> np.ndarray:
        """Mechanical energy of each ball (J), the whole angular velocity of a sliding ball included."""
        p = self.system.profiles
        model = Episode(self._ball[0], p.kind, p.par, p.table, self.system.effects.bumps, self.system.env(),
                        self.system.coils, np.zeros((1, self._coil_count)), 0)
        energy = episode_diagnostics(self._states[0], model, self._active[0])[0]
        for b in np.nonzero(self.sliding)[0]:
            energy[b] = sliding_energy(self._states[0], self._slide[0], int(b), model)
        return energy

    @property
    def sliding(self) -> np.ndarray:
        """(B,) bool: the ball slides now."""
        return self._slide[0, :, SLIDE_PHASE] > 0.5

    @property
    def last_sliding(self) -> np.ndarray:
        """(B,) bool: the ball slid at the end of the last advance (as ``sliding``)."""
        return self._slide_out[self._last_step, 0, :, SLIDE_PHASE] > 0.5

    @property
    def omega(self) -> np.ndarray:
        """(B, 3) angular velocity (rad/s, world frame): the integrated one while sliding, else the rolling one."""
        omega = angular_velocity(self.system, self._states[0])
        sliding = self.sliding
        omega[sliding] = self._slide[0, sliding, SLIDE_WX : SLIDE_WZ + 1]
        return omega

    @property
    def friction_work(self) -> np.ndarray:
        """(B,) work of the kinetic friction over all sliding phases so far (J, <= 0)."""
        return self._slide[0, :, SLIDE_WORK].copy()

    @property
    def last_slip_ratio(self) -> np.ndarray:
        """(B,) friction demand / (mu_s N.n) at the end of the last advance (0 before the first)."""
        return self._slip_out[self._last_step, 0].copy()

    @property
    def last_normal_load(self) -> np.ndarray:
        """(B,) normal load N.n (N) at the end of the last advance (0 before the first)."""
        return self._load_out[self._last_step, 0].copy()

    def advance(self, duration: float, weights) -> list[PlantEvent]:
        """Hold coil weights ``weights`` (K,) for ``duration`` s; returns the events of this interval.

        The duration is rounded to whole internal steps (at least one). Non-finite weights are
        treated as coils off (negative ones too: a weight is f(i)^2 >= 0).
        """
        w = weights
        if not (type(w) is np.ndarray and w.dtype == np.float64 and w.shape == (self._coil_count,)
                and w.flags.c_contiguous
                and w.flags.writeable):
            # anything else (lists, (1, K), views, read-only arrays): one contiguous copy, so that the
            # kernel sees a single array type and compiles once
            w = np.array(weights, dtype=float).reshape(-1)
            if w.shape != (self._coil_count,):
                raise MagmanError(f"weights has shape {np.shape(weights)}: must be ({self._coil_count},)")
        if duration == self._held_duration:  # the loop advances by the same control period every time
            steps = self._held_steps
        else:
            steps = max(1, round(float(duration) / self.dt))
            self._reserve(steps)
            self._held_duration, self._held_steps = duration, steps
        eddy_drag = 0.0
        if self._eddy:
            # eddy damping follows the excitations sum(u) (numpy; off in the presets)
            clean = np.clip(np.nan_to_num(w, nan=0.0, posinf=0.0, neginf=0.0), 0.0, None)
            eddy_drag = self.system.effects.eddy_damping * self.system.excitation_sum(clean)
        event_count, contacts, closest = advance_plant_packed(w, self._floats, self._ints, self._flags, self._table,
                                                              eddy_drag, self.t, self.dt, steps)
        self._last_step = steps
        self.t = self.t + steps * self.dt
        if contacts:
            self.contacts += contacts
        self.min_distance = min(self.min_distance, closest)
        if not event_count:
            return []
        events = events_from_buffer(self._event_buffer, self._event_count, lambda e, b: b)
        self.events.extend(events)
        return events
