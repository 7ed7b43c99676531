"""Validated, immutable description of a platform: coils, balls, surface, camera, rates, plant.

All values are SI (m, kg, s, A, N, Hz). Every model forbids unknown keys and is frozen, so a
platform object can be shared between blocks without anyone changing it behind their back.
"""

from __future__ import annotations

import math
from functools import cached_property
from typing import Annotated, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

# Numbers are strict (a string "0.1" is a type error, an integer 1 is a fine float); arrays may be
# TOML lists, so the models themselves are lax about tuple containers.
Real = Annotated[float, Field(strict=True)]
PositiveFloat = Annotated[float, Field(gt=0, strict=True)]
NonNegativeFloat = Annotated[float, Field(ge=0, strict=True)]
Count = Annotated[int, Field(strict=True)]
Row3 = tuple[Real, Real, Real]


class _Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


class CoilArray(_Frozen):
    """The planar coil array below the surface (physics.md §2-3)."""

    rows: Annotated[int, Field(ge=1, le=64, strict=True)] = 4
    columns: Annotated[int, Field(ge=1, le=64, strict=True)] = 4
    pitch: PositiveFloat = 0.025
    """Coil pitch = coil diameter d_c (m)."""
    height: PositiveFloat = 0.0145
    """Height d of the ball centre above the coil plane when the ball lies on the flat (m)."""
    force_constant: Annotated[float, Field(lt=0, strict=True)] = -1.85e-9
    """c in F = f(i)^2 c (p - c_k) / (|p - c_k|^2 + z^2)^3, N m^5, negative = attractive."""
    field_coefficients: tuple[PositiveFloat, NonNegativeFloat] = (11.1, 13.6)
    """(a, b) in f(i)^2 = a i^2 - b |i|^3 (i in A)."""
    i_max: PositiveFloat = 0.42
    """Largest coil current (A); excitation u in [0, 1] maps to i = u i_max."""
    max_rate: PositiveFloat = 300.0
    """Fastest rate at which the coil modules accept new set-points (Hz)."""

    @model_validator(mode="after")
    def _field_law_monotone(self) -> CoilArray:
        a, b = self.field_coefficients
        if b > 0 and self.i_max >= 2 * a / (3 * b):
            raise ValueError(
                f"i_max = {self.i_max}: must be < 2a/(3b) = {2 * a / (3 * b):.4g} A, "
                "where f(i)^2 = a i^2 - b i^3 stops increasing"
            )
        return self

    @property
    def radius(self) -> float:
        """Coil radius r_c = pitch / 2 (m)."""
        return self.pitch / 2


class Ball(_Frozen):
    """A homogeneous steel ball."""

    mass: PositiveFloat = 0.110
    radius: PositiveFloat = 0.015
    force_scale: PositiveFloat = 1.0
    """Multiplies the coil force constant (a smaller ball feels a weaker force)."""
    inertia_factor: Annotated[float, Field(gt=0, le=1, strict=True)] = 0.4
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
    """

    kind: Literal["bowl", "parabolic", "flat"] = "bowl"
    flat_radius: PositiveFloat = 0.053
    rim_radius: PositiveFloat | None = None
    alpha_max_deg: Annotated[float, Field(gt=0, lt=90, strict=True)] | None = None
    build_radius: PositiveFloat = 0.103
    parabola_coefficient: PositiveFloat = 5.0
    """a in z = a (rho - R)^2 for the parabolic rim (1/m)."""
    wall_height: PositiveFloat = 0.02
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
            if self.rim_radius is not None and self.rim_radius < reach:
                raise ValueError(
                    f"rim_radius = {self.rim_radius}: must be >= build_radius - flat_radius = {reach:.6g} m "
                    "for the arc to reach build_radius"
                )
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

    resolution: tuple[Annotated[int, Field(ge=16, strict=True)], Annotated[int, Field(ge=16, strict=True)]] = (640, 480)
    K: tuple[Row3, Row3, Row3] = (
        (800.0, 0.0, 319.5),
        (0.0, 800.0, 239.5),
        (0.0, 0.0, 1.0),
    )
    dist: tuple[Real, Real, Real, Real, Real] = (0.0, 0.0, 0.0, 0.0, 0.0)
    R: tuple[Row3, Row3, Row3] = (
        (1.0, 0.0, 0.0),
        (0.0, -1.0, 0.0),
        (0.0, 0.0, -1.0),
    )
    t: Row3 = (0.0, 0.0, 0.385)
    rate: PositiveFloat = 45.0
    exposure: PositiveFloat = 0.0075
    latency: NonNegativeFloat = 0.0261
    """Time from the start of the exposure until the measurement is available (s)."""

    @model_validator(mode="after")
    def _proper_rotation(self) -> Camera:
        rot = np.asarray(self.R)
        if not np.allclose(rot @ rot.T, np.eye(3), atol=1e-6) or np.linalg.det(rot) < 0:
            raise ValueError(f"R = {self.R}: must be a rotation matrix (orthonormal, det +1)")
        k = np.asarray(self.K)
        if k[0, 0] <= 0 or k[1, 1] <= 0 or not np.allclose(k[2], (0, 0, 1)):
            raise ValueError(f"K = {self.K}: must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0")
        if self.exposure >= 1 / self.rate:
            raise ValueError(f"exposure = {self.exposure}: must be shorter than the frame period 1/rate = {1 / self.rate:.4g} s")
        return self

    @property
    def period(self) -> float:
        return 1.0 / self.rate


class Rates(_Frozen):
    """Loop rates. control must be an integer multiple of the camera rate, plant of control."""

    control: PositiveFloat = 270.0
    plant: PositiveFloat = 1080.0


class Plant(_Frozen):
    """Effects of the realistic plant (the ideal plant has all of them off).

    The thesis names these effects; of the values only the viscous drag b = 0.1 kg/s is its
    (rough) estimate, the others are plausible assumptions until identified on the platform
    (docs/physics.md §6b). See ``magman.dynamics`` for the models.
    """

    viscous_drag: NonNegativeFloat = 0.1
    """b in F = -b v (kg/s)."""
    rolling_resistance: NonNegativeFloat = 0.002
    """Rolling-resistance coefficient (dimensionless, force = coeff * normal load)."""
    pull_friction: NonNegativeFloat = 0.05
    """Extra rolling-resistance coefficient applied to the coils' downward pull."""
    eddy_damping: NonNegativeFloat = 0.0
    """Eddy-current damping, kg/s per unit of total excitation."""
    static_friction: PositiveFloat = 0.3
    """mu_s for the slip check."""
    tilt_deg: Annotated[float, Field(ge=0, lt=10, strict=True)] = 0.2
    tilt_azimuth_deg: Real = 30.0
    unevenness: NonNegativeFloat = 0.0002
    """Amplitude of smooth height bumps of the surface (m)."""
    unevenness_wavelength: PositiveFloat = 0.08
    restitution: Annotated[float, Field(ge=0, le=1, strict=True)] = 0.6
    attraction: NonNegativeFloat = 0.002
    """Peak mutual attraction force between touching balls (N)."""
    attraction_range: PositiveFloat = 0.005
    """Gap over which the mutual attraction decays (m)."""
    seed: Annotated[int, Field(ge=0, strict=True)] = 0


class Platform(_Frozen):
    """A whole platform: what the controller and the simulator both need to know."""

    name: Annotated[str, Field(strict=True)] = "custom"
    description: Annotated[str, Field(strict=True)] = ""
    coils: CoilArray = CoilArray()
    balls: Annotated[tuple[Ball, ...], Field(min_length=1, max_length=16)] = (Ball(),)
    surface: Surface = Surface(rim_radius=0.1045, alpha_max_deg=28.5)
    camera: Camera = Camera()
    rates: Rates = Rates()
    plant: Plant = Plant()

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
        surface = self.surface
        for index, ball in enumerate(self.balls):
            if surface.kind == "bowl" and ball.radius >= surface.rim_radius_design:
                raise ValueError(
                    f"balls[{index}].radius = {ball.radius}: must be smaller than the rim radius "
                    f"{surface.rim_radius_design:.6g} m (the centre surface would form a cusp)"
                )
            if surface.kind == "parabolic" and 2 * surface.parabola_coefficient * ball.radius >= 1:
                raise ValueError(
                    f"balls[{index}].radius = {ball.radius}: must be smaller than the rim's smallest curvature "
                    f"radius 1/(2a) = {1 / (2 * surface.parabola_coefficient):.6g} m"
                )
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
