"""Validated, immutable description of a platform: coils, balls, surface, camera, rates, plant.

All values are SI (m, kg, s, A, N, Hz). Every model forbids unknown keys and is frozen, so a
platform object can be shared between blocks without anyone changing it behind their back.

Validation happens in three layers, each refusing with a one-line message that names the field:

1. Types: numbers are strict (a string "0.1" is a type error, an integer 1 is a fine float) and
   finite (NaN and infinities are refused in every float field, including matrix entries).
2. Ranges: every number lies in a documented interval of physically possible values
   (:mod:`magman.config.ranges`); a value outside that a unit slip explains gets the likely
   intended value in the message.
3. Consistency and plausibility (the ``model_validator`` methods and
   :mod:`magman.config.plausibility`): the sections must agree with each other, and a platform
   whose numbers are each possible but together implausible (coils beyond the bowl, a ball of
   the density of air, a coil that pulls with a thousand times the ball's weight) is refused
   with its likely cause. A platform that passes simulates to finite states; the property test
   of ``tests/config`` holds the models to that.
"""

from __future__ import annotations

import math
from functools import cached_property
from typing import Annotated, Literal

import numpy as np
from pydantic import AfterValidator, BaseModel, ConfigDict, Field, model_validator

from . import plausibility
from .ranges import MILLI, RADIANS, Finite, hertz, integer, length, real

Row3 = tuple[Finite, Finite, Finite]
Hertz = hertz(1, 1e5)
"""A rate: at least 1 Hz, at most 100 kHz; 0.27 (kHz typed) suggests 270."""
Fraction = real(0, 1, "")
"""A dimensionless coefficient in [0, 1]."""


def _one_line(text: str) -> str:
    if any(ord(c) < 32 or ord(c) == 127 for c in text):
        raise ValueError("must be one line of printable text")
    return text


class _Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


class CoilArray(_Frozen):
    """The planar coil array below the surface (physics.md §2-3)."""

    rows: integer(1, 64) = 4
    columns: integer(1, 64) = 4
    pitch: length(0.002, 0.5) = 0.025
    """Coil pitch = coil diameter d_c (m)."""
    height: length(0.001, 0.2) = 0.0145
    """Height d of the ball centre above the coil plane when the ball lies on the flat (m)."""
    force_constant: real(-math.inf, 0, "N m^5", high_open=True, expected="a negative (attractive) constant",
                         slips=(-1.0,)) = -1.85e-9
    """c in F = f(i)^2 c (p - c_k) / (|p - c_k|^2 + z^2)^3, N m^5, negative = attractive.

    Its plausible size depends on the height and the ball, so beyond the sign the platform checks
    the pull it implies (:func:`magman.config.plausibility.check_coil_pull`).
    """
    field_coefficients: tuple[real(0, 1e6, "", low_open=True), real(0, 1e6, "")] = (11.1, 13.6)
    """(a, b) in f(i)^2 = a i^2 - b |i|^3 (i in A)."""
    i_max: real(0, 100, "A", low_open=True, expected="amperes", slips=MILLI) = 0.42
    """Largest coil current (A); excitation u in [0, 1] maps to i = u i_max."""
    max_rate: Hertz = 300.0
    """Fastest rate at which the coil modules accept new set-points (Hz)."""

    @model_validator(mode="after")
    def _field_law_monotone(self) -> CoilArray:
        a, b = self.field_coefficients
        if b > 0 and self.i_max >= 2 * a / (3 * b):
            limit = 2 * a / (3 * b)
            # (milliamperes only if the value is far over: 0.6 A is a plausible current just too large)
            far_over = self.i_max > 10 * limit
            hint = plausibility.hint(self.i_max, MILLI, lambda i: i < limit, "amperes") if far_over else ""
            raise ValueError(
                f"i_max = {self.i_max}: must be < 2a/(3b) = {limit:.4g} A, "
                f"where f(i)^2 = a i^2 - b i^3 stops increasing{hint}"
            )
        return self

    @property
    def radius(self) -> float:
        """Coil radius r_c = pitch / 2 (m)."""
        return self.pitch / 2

    @property
    def count(self) -> int:
        """Number of coils K = rows * columns."""
        return self.rows * self.columns

    @property
    def weight_max(self) -> float:
        """w_max = f(i_max)^2, the weight of a fully excited coil."""
        a, b = self.field_coefficients
        return a * self.i_max**2 - b * self.i_max**3


class Ball(_Frozen):
    """A homogeneous steel ball."""

    mass: real(0, 10, "kg", low_open=True, expected="kilograms", slips=MILLI) = 0.110
    radius: length(0.0005, 0.1) = 0.015
    force_scale: real(0, 10, "", low_open=True) = 1.0
    """Multiplies the coil force constant (a smaller ball feels a weaker force)."""
    inertia_factor: real(0, 1, "", low_open=True) = 0.4
    """k in J = k m r^2 (2/5 for a homogeneous ball)."""
    color: Literal["blue", "red", "green", "yellow"] = "blue"


class Surface(_Frozen):
    """The printed support surface, a surface of revolution about the array's centre.

    ``bowl``: flat disc of radius ``flat_radius`` joined (C1) to a circular-arc rim of radius
    ``rim_radius`` up to ``build_radius``; the rim radius may instead be designed from
    ``alpha_max_deg`` (r_s = (r_build - R) / sin(alpha_max)).
    ``parabolic``: flat disc joined to z = a (rho - R)^2 with a = ``parabola_coefficient``.
    ``flat``: the original flat board with a vertical bumper at ``build_radius`` of height
    ``wall_height``.

    A rim must rise: one whose steepest slope stays below
    :data:`~magman.config.plausibility.MIN_RIM_SLOPE_DEG` holds no ball, and is nearly always a
    rim radius typed in millimetres.
    """

    kind: Literal["bowl", "parabolic", "flat"] = "bowl"
    flat_radius: length(0.005, 2) = 0.053
    rim_radius: length(0.001, 100) | None = None
    alpha_max_deg: real(1, 90, "deg", high_open=True, expected="degrees", slips=RADIANS) | None = None
    build_radius: length(0.005, 2) = 0.103
    parabola_coefficient: real(0, 1e4, "1/m", low_open=True) = 5.0
    """a in z = a (rho - R)^2 for the parabolic rim (1/m)."""
    wall_height: length(0.001, 1) = 0.02
    """Height of the vertical bumper of the ``flat`` surface (m)."""

    @model_validator(mode="after")
    def _consistent(self) -> Surface:
        if self.build_radius <= self.flat_radius:
            raise ValueError(
                f"build_radius = {self.build_radius}: must be larger than flat_radius = {self.flat_radius}"
            )
        if self.kind == "bowl":
            if self.rim_radius is None and self.alpha_max_deg is None:
                raise ValueError("rim_radius = None: a bowl needs rim_radius or alpha_max_deg")
            reach = self.build_radius - self.flat_radius
            if self.rim_radius is not None and self.rim_radius <= reach:
                raise ValueError(
                    f"rim_radius = {self.rim_radius}: must be > build_radius - flat_radius = {reach:.6g} m "
                    "for the arc to reach build_radius before it turns vertical"
                )
        plausibility.check_rim_rises(self)
        return self

    @property
    def rim_radius_design(self) -> float:
        """r_s actually used: the given rim radius, else the one designed from alpha_max."""
        if self.rim_radius is not None:
            return self.rim_radius
        assert self.alpha_max_deg is not None
        return (self.build_radius - self.flat_radius) / math.sin(math.radians(self.alpha_max_deg))


class Camera(_Frozen):
    """Pinhole camera with distortion in OpenCV conventions: x_cam = R x_world + t.

    Pixel centres sit at integer coordinates. ``K`` is 3x3, ``dist`` is (k1, k2, p1, p2, k3).
    """

    resolution: tuple[integer(16, 65536, "px"), integer(16, 65536, "px")] = (640, 480)
    K: tuple[Row3, Row3, Row3] = (
        (800.0, 0.0, 319.5),
        (0.0, 800.0, 239.5),
        (0.0, 0.0, 1.0),
    )
    dist: tuple[Finite, Finite, Finite, Finite, Finite] = (0.0, 0.0, 0.0, 0.0, 0.0)
    R: tuple[Row3, Row3, Row3] = (
        (1.0, 0.0, 0.0),
        (0.0, -1.0, 0.0),
        (0.0, 0.0, -1.0),
    )
    t: tuple[length(-10, 10), length(-10, 10), length(-10, 10)] = (0.0, 0.0, 0.385)
    rate: hertz(1, 1e4) = 45.0
    exposure: real(0, 1, "s", low_open=True, high_open=True, expected="seconds", slips=MILLI) = 0.0075
    latency: real(0, 1, "s", expected="seconds", slips=MILLI) = 0.0261
    """Time from the start of the exposure until the measurement is available (s)."""

    @model_validator(mode="after")
    def _proper_rotation(self) -> Camera:
        rot = np.asarray(self.R)
        # (entries beyond 1 cannot belong to a rotation; checking them first keeps R R' from overflowing)
        bounded = np.max(np.abs(rot)) <= 1 + 1e-6
        if not bounded or not np.allclose(rot @ rot.T, np.eye(3), atol=1e-6) or np.linalg.det(rot) < 0:
            raise ValueError(f"R = {self.R}: must be a rotation matrix (orthonormal, det +1)")
        k = np.asarray(self.K)
        if k[0, 0] <= 0 or k[1, 1] <= 0 or not np.allclose(k[2], (0, 0, 1)):
            raise ValueError(f"K = {self.K}: must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0")
        if self.exposure >= 1 / self.rate:
            raise ValueError(
                f"exposure = {self.exposure}: must be shorter than the frame period 1/rate = {1 / self.rate:.4g} s"
            )
        if self.t[2] <= 0:
            raise ValueError(
                f"t = {self.t}: the world origin (the bowl's centre) must lie in front of the camera, t[2] > 0 m"
            )
        return self

    @property
    def period(self) -> float:
        return 1.0 / self.rate


class Rates(_Frozen):
    """Loop rates. control must be an integer multiple of the camera rate, plant of control.

    The plant rate is the step of the simulated plant: below 100 Hz a step no longer resolves the
    ball's motion on the rim or near a coil.
    """

    control: Hertz = 270.0
    plant: hertz(100, 1e6) = 1080.0


class Plant(_Frozen):
    """Effects of the realistic plant (the ideal plant has all of them off).

    The thesis names these effects; of the values only the viscous drag b = 0.1 kg/s is its
    (rough) estimate, the others are plausible assumptions until identified on the platform
    (docs/physics.md §6b). See ``magman.dynamics`` for the models.
    """

    viscous_drag: real(0, 10, "kg/s", expected="kg/s", slips=MILLI) = 0.1
    """b in F = -b v (kg/s)."""
    rolling_resistance: real(0, 1, "", high_open=True) = 0.002
    """Rolling-resistance coefficient (dimensionless, force = coeff * normal load)."""
    pull_friction: real(0, 1, "", high_open=True) = 0.05
    """Extra rolling-resistance coefficient applied to the coils' downward pull."""
    eddy_damping: real(0, 10, "kg/s", expected="kg/s", slips=MILLI) = 0.0
    """Eddy-current damping, kg/s per unit of total excitation."""
    static_friction: real(0, 2, "", low_open=True) = 0.3
    """mu_s: the ball rolls while the friction it needs is at most mu_s times the normal load."""
    kinetic_friction: real(0, 2, "", low_open=True) = 0.25
    """mu_k <= mu_s: the Coulomb friction while the ball slides (docs/physics.md §6a)."""
    sliding: bool = True
    """The realistic plant lets the ball slide when friction runs out (the ideal plant only on request)."""
    tilt_deg: real(0, 10, "deg", high_open=True) = 0.2
    tilt_azimuth_deg: real(-360, 360, "deg") = 30.0
    unevenness: length(0, 0.005) = 0.0002
    """Amplitude of smooth height bumps of the surface (m)."""
    unevenness_wavelength: length(0.001, 10) = 0.08
    restitution: Fraction = 0.6
    attraction: real(0, 1, "N", expected="newtons", slips=MILLI) = 0.002
    """Peak mutual attraction force between touching balls (N)."""
    attraction_range: length(1e-5, 0.1) = 0.005
    """Gap over which the mutual attraction decays (m)."""
    seed: integer(0, 2**63 - 1) = 0

    @model_validator(mode="after")
    def _friction_order(self) -> Plant:
        if self.kinetic_friction > self.static_friction:
            raise ValueError(f"kinetic_friction = {self.kinetic_friction}: must be at most "
                             f"static_friction = {self.static_friction} (Coulomb friction: mu_k <= mu_s)")
        return self


class Allocation(_Frozen):
    """Settings of the force allocation that belong to the platform, not to one controller."""

    no_slip_cap: bool = True
    """Cap the requested force so the ball keeps rolling (status "slip-capped" when it binds;
    docs/actuation.md). At the presets' mu_s = 0.3 the coils stay below the limit on the flat, so it
    binds only where a manoeuvre meets a steep rim or a smoother surface."""
    no_slip_margin: real(0, 1, "", low_open=True) = 0.9
    """Fraction of min(mu_s, mu_k) N the cap allows: the kinetic limit, below which a ball that slid grips
    again; the rest covers model error (docs/physics.md §6a)."""


class Controller(_Frozen):
    """Which controller settings the one-ball scenarios use.

    ``gains``: ``tuned`` (default: the bandwidth-designed PIDs of the oscillation tasks, 10 rad/s
    cross axis, 6 rad/s along the axis of the reference tracking) or ``thesis`` (the thesis's
    Tab. 5.1 gains K_P 0.065 N/pitch, K_I 0.025, K_D 0.015, N 30, |F| <= 0.2 N, scaled by m / 110 g).
    ``oscillation``: ``energy`` (default: the energy pump of ``oscillate-natural``) or ``thesis``
    (the thesis's constant push sign(v) F_m, F_m = 0.025 N).

    The tuned gains are designed from bandwidths (rad/s; ``PIDGains.from_bandwidth``: the loop
    M s^2 + (b + K_D) s + K_P with that natural frequency): ``cross_bandwidth`` for the cross axis
    of the oscillation tasks (the thesis's gains are about 4 rad/s), ``along_bandwidth`` for the
    along-axis reference tracking of ``oscillate-reference``, ``tracking_bandwidth`` for the path
    tracker's two axes. Above about 20 rad/s the 26 ms camera latency leaves little phase margin.
    """

    gains: Literal["tuned", "thesis"] = "tuned"
    oscillation: Literal["energy", "thesis"] = "energy"
    cross_bandwidth: real(0.5, 50, "rad/s") = 10.0
    along_bandwidth: real(0.5, 50, "rad/s") = 6.0
    tracking_bandwidth: real(0.5, 50, "rad/s") = 10.0


class Platform(_Frozen):
    """A whole platform: what the controller and the simulator both need to know."""

    name: Annotated[str, Field(strict=True, max_length=200), AfterValidator(_one_line)] = "custom"
    description: Annotated[str, Field(strict=True, max_length=10_000)] = ""
    coils: CoilArray = CoilArray()
    balls: Annotated[tuple[Ball, ...], Field(min_length=1, max_length=16)] = (Ball(),)
    surface: Surface = Surface(rim_radius=0.1045, alpha_max_deg=28.5)
    camera: Camera = Camera()
    rates: Rates = Rates()
    plant: Plant = Plant()
    allocation: Allocation = Allocation()
    controller: Controller = Controller()

    @model_validator(mode="after")
    def _cross_checks(self) -> Platform:
        ratio = self.rates.control / self.camera.rate
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ValueError(
                f"rates.control = {self.rates.control}: must be an integer multiple of camera.rate = {self.camera.rate}"
            )
        ratio = self.rates.plant / self.rates.control
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ValueError(
                f"rates.plant = {self.rates.plant}: must be an integer multiple of rates.control = {self.rates.control}"
            )
        plausibility.check_coil_layout(self)
        plausibility.check_balls_fit(self)
        plausibility.check_ball_density(self)
        plausibility.check_coil_pull(self)
        plausibility.check_damping(self)
        plausibility.check_unevenness(self)
        return self

    @cached_property
    def coil_positions(self) -> np.ndarray:
        """(K, 2) coil centres in metres, row-major: k = row * columns + column, x along columns."""
        c = self.coils
        xs = (np.arange(c.columns) - (c.columns - 1) / 2) * c.pitch
        ys = (np.arange(c.rows) - (c.rows - 1) / 2) * c.pitch
        gx, gy = np.meshgrid(xs, ys)
        positions = np.column_stack([gx.ravel(), gy.ravel()])
        positions.setflags(write=False)
        return positions

    @property
    def ball(self) -> Ball:
        """The first ball (the one-ball tasks use it)."""
        return self.balls[0]

    def with_ball_count(self, count: int) -> Platform:
        """A copy with ``count`` balls: the configured ones, then copies of the last in new colours."""
        if count < 1:
            raise ValueError(f"count = {count}: must be >= 1")
        colors = ["blue", "red", "green", "yellow"]
        balls = list(self.balls[:count])
        while len(balls) < count:
            used = {b.color for b in balls}
            free = [c for c in colors if c not in used] or colors
            balls.append(self.balls[-1].model_copy(update={"color": free[0]}))
        return self.model_copy(update={"balls": tuple(balls)})

    @property
    def frames_per_control(self) -> int:
        """Control steps per camera frame."""
        return round(self.rates.control / self.camera.rate)

    @property
    def plant_steps_per_control(self) -> int:
        return round(self.rates.plant / self.rates.control)
