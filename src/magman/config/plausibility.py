"""Plausibility of a platform as a whole: numbers that are each possible but together implausible.

Each field's own range (:mod:`magman.config.ranges`) catches a unit slip that leaves the field's
interval. A slip can also stay inside it: a coil pitch of 0.25 m is a possible coil, but not under a
bowl of 0.1 m radius; a mass of 0.00011 kg is a possible ball, but not one of 15 mm radius. Those
mistakes show only against the other sections, so these checks compare them, and each message
names the field most likely wrong, why, and where a unit slip explains it, the intended value.

The checks are physical statements, with generous margins, about a platform of this kind:

* the coil array lies under the surface: no coil centre beyond the edge of the surface, at least
  one coil under the flat region (where the coil law was identified), and no coil wider than the
  whole bowl (:func:`check_coil_layout`); coils under the rim are allowed, larger arrays do that;
* a ball fits on the surface and rolls on it without its centre surface folding into a cusp
  (:func:`check_balls_fit`);
* a ball's mass and radius give a density of a solid (:data:`DENSITY_RANGE`), which catches grams
  for kilograms and a mistyped radius (:func:`check_ball_density`);
* one fully excited coil pulls a ball with between a thousandth and a thousand times its weight
  (:data:`PULL_TO_WEIGHT_RANGE`), which catches a force constant in N mm^5 or a wrong height
  (:func:`check_coil_pull`);
* the damping does not stop a ball within one plant step (:func:`check_damping`);
* the surface bumps of the realistic plant are gentle and wider than the ball
  (:func:`check_unevenness`);
* a rim rises at least :data:`MIN_RIM_SLOPE_DEG` (:func:`check_rim_rises`).

They raise ``ValueError`` from inside the models' validators, so the loader turns them into the
same one-line ``ConfigError`` as every other problem. :func:`check_serial_coil_count` is not part
of validation: a platform may have more coils than one serial frame carries as long as nobody runs
it on a serial board, so the run command calls it before a serial run starts.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from magman.errors import ConfigError

from .ranges import LENGTH_SLIPS, MILLI, Range, field_range, guess_slip, slip_hint

if TYPE_CHECKING:
    from .models import Ball, Platform, Surface

GRAVITY = 9.81
DENSITY_RANGE = (50.0, 1e5)
"""kg/m^3 of a ball: from a hollow shell to ten times steel (``--plant mass_scale`` goes up to 10)."""
STEEL_DENSITY = 7850.0
PULL_TO_WEIGHT_RANGE = (1e-3, 1e3)
"""Peak pull of one fully excited coil on a ball, in units of the ball's weight (thesis: 0.66)."""
FORCE_CONSTANT_SLIPS = (1e-15, 1e-10, 1e15, 1e10)
"""N mm^5 or N cm^5 typed where N m^5 is expected, and the reverse."""
MIN_RIM_SLOPE_DEG = 1.0
"""A rim whose steepest slope stays below this holds no ball (it would rise 0.4 mm over 50 mm)."""
MAX_BUMP_SLOPE = 0.1
"""Steepest slope of the realistic plant's surface bumps (about 6 deg; the presets have 0.022)."""
BUMP_WAVELENGTH_SPREAD = 0.7
"""The shortest bump is this fraction of ``unevenness_wavelength`` (see dynamics.effects)."""
MAX_DECAY_PER_STEP = 1.0
"""Largest (drag / inertance) * plant step: beyond it the drag stops a ball within one step."""


def hint(value: float, slips: tuple[float, ...], plausible, expected: str, within: Range | None = None) -> str:
    """``"; <expected> expected, <guess>?"`` if a unit slip of ``value`` makes it plausible, else ``""``.

    ``within`` is the field's own range: a guess outside it would only trade one refusal for another.
    """
    return slip_hint(value, slips, lambda v: (within is None or v in within) and plausible(v), expected)


def _fmt(value: float) -> str:
    return f"{value:.4g}"


def check_rim_rises(surface: Surface) -> None:
    """A bowl's or parabola's rim must reach a slope of at least :data:`MIN_RIM_SLOPE_DEG` at its edge."""
    reach = surface.build_radius - surface.flat_radius
    if surface.kind == "bowl" and surface.rim_radius is not None:
        r_s = surface.rim_radius

        def rises(radius: float) -> bool:
            return radius > reach and math.degrees(math.asin(reach / radius)) >= MIN_RIM_SLOPE_DEG

        if not rises(r_s):
            slope = math.degrees(math.asin(reach / r_s))
            raise ValueError(
                f"rim_radius = {r_s}: the rim would rise to a slope of only {slope:.3g} deg at build_radius "
                f"(at least {MIN_RIM_SLOPE_DEG:g} deg holds a ball)"
                + hint(r_s, LENGTH_SLIPS, rises, "metres", field_range(type(surface), "rim_radius"))
            )
    if surface.kind == "parabolic":
        a = surface.parabola_coefficient

        def steep(coefficient: float) -> bool:
            return math.degrees(math.atan(2 * coefficient * reach)) >= MIN_RIM_SLOPE_DEG

        def typical(coefficient: float) -> bool:  # a suggestion should be a usual rim, up to 45 deg
            return steep(coefficient) and 2 * coefficient * reach <= 1

        if not steep(a):
            slope = math.degrees(math.atan(2 * a * reach))
            raise ValueError(
                f"parabola_coefficient = {a}: the rim would rise to a slope of only {slope:.3g} deg at "
                f"build_radius (at least {MIN_RIM_SLOPE_DEG:g} deg holds a ball)"
                + hint(a, (1e3,), typical, "1/m", field_range(type(surface), "parabola_coefficient"))
            )


def check_coil_layout(platform: Platform) -> None:
    """The coil array must lie under the surface, with at least one coil under the flat region."""
    coils, surface = platform.coils, platform.surface
    pitch_range = field_range(type(coils), "pitch")

    def extent(pitch: float) -> tuple[float, float]:
        """(outermost, innermost) coil centre distance from the axis for a given pitch."""
        half_x, half_y = (coils.columns - 1) / 2 * pitch, (coils.rows - 1) / 2 * pitch
        inner_x = 0.5 * pitch if coils.columns % 2 == 0 else 0.0
        inner_y = 0.5 * pitch if coils.rows % 2 == 0 else 0.0
        return math.hypot(half_x, half_y), math.hypot(inner_x, inner_y)

    def fits(pitch: float) -> bool:
        outer, inner = extent(pitch)
        return pitch <= 2 * surface.build_radius and outer <= surface.build_radius and inner <= surface.flat_radius

    slip = hint(coils.pitch, LENGTH_SLIPS, fits, "metres", pitch_range)
    outer, inner = extent(coils.pitch)
    if coils.pitch > 2 * surface.build_radius:
        raise ValueError(
            f"coils.pitch = {coils.pitch}: a coil of this diameter is wider than the whole surface "
            f"(2 * surface.build_radius = {_fmt(2 * surface.build_radius)} m){slip}"
        )
    if outer > surface.build_radius:
        raise ValueError(
            f"coils.pitch = {coils.pitch}: the outer coils of the {coils.rows} x {coils.columns} array would sit at "
            f"rho = {_fmt(outer)} m, beyond the edge of the surface (surface.build_radius = "
            f"{surface.build_radius} m){slip}"
        )
    if inner > surface.flat_radius:
        raise ValueError(
            f"coils.pitch = {coils.pitch}: no coil lies under the flat region (the nearest sits at rho = "
            f"{_fmt(inner)} m, surface.flat_radius = {surface.flat_radius} m), where the coil law holds{slip}"
        )


def check_balls_fit(platform: Platform) -> None:
    """Every ball fits on the surface and its centre surface has no cusp."""
    for index, ball in enumerate(platform.balls):
        _check_ball_fits(platform.surface, index, ball)


def _check_ball_fits(surface: Surface, index: int, ball: Ball) -> None:
    field = f"balls[{index}].radius = {ball.radius}"
    radius_range = field_range(type(ball), "radius")
    if ball.radius >= surface.build_radius:
        raise ValueError(
            f"{field}: must be smaller than surface.build_radius = {surface.build_radius} m "
            "(the ball must fit on the surface)"
            + hint(ball.radius, LENGTH_SLIPS, lambda r: r < surface.build_radius, "metres", radius_range)
        )
    if surface.kind == "bowl" and ball.radius >= surface.rim_radius_design:
        raise ValueError(
            f"{field}: must be smaller than the rim radius "
            f"{surface.rim_radius_design:.6g} m (the centre surface would form a cusp)"
            + hint(ball.radius, LENGTH_SLIPS, lambda r: r < surface.rim_radius_design, "metres", radius_range)
        )
    if surface.kind == "parabolic" and 2 * surface.parabola_coefficient * ball.radius >= 1:
        limit = 1 / (2 * surface.parabola_coefficient)
        raise ValueError(
            f"{field}: must be smaller than the rim's smallest curvature radius 1/(2a) = {limit:.6g} m"
            + hint(ball.radius, LENGTH_SLIPS, lambda r: r < limit, "metres", radius_range)
        )


def _density(mass: float, radius: float) -> float:
    return mass / (4.0 / 3.0 * math.pi * radius**3)


def _steel_like(mass: float, radius: float) -> bool:
    return 1000 <= _density(mass, radius) <= 25000


def check_ball_density(platform: Platform) -> None:
    """Mass and radius of each ball must give the density of a solid (:data:`DENSITY_RANGE`).

    A factor of 1000 in the density is a slip of the mass (grams) or of the radius (a factor of 10,
    millimetres read as centimetres): the message suggests whichever of the two lands near steel.
    """
    for index, ball in enumerate(platform.balls):
        _check_density(index, ball)


def _check_density(index: int, ball: Ball) -> None:
    low, high = DENSITY_RANGE
    density = _density(ball.mass, ball.radius)
    if low <= density <= high:
        return
    masses, radii = field_range(type(ball), "mass"), field_range(type(ball), "radius")
    mass = guess_slip(ball.mass, (*MILLI, 1e3), lambda m: m in masses and _steel_like(m, ball.radius))
    radius = guess_slip(ball.radius, (10.0, 0.1), lambda r: r in radii and _steel_like(ball.mass, r))
    guesses = [f"mass {mass:.4g} kg?"] if mass is not None else []
    guesses += [f"radius {radius:.4g} m?"] if radius is not None else []
    raise ValueError(
        f"balls[{index}].mass = {ball.mass}: with radius {ball.radius} m the ball would have a density of "
        f"{density:.3g} kg/m^3 (steel {STEEL_DENSITY:g}, plausible {low:g} to {high:g}); "
        "check the mass (kg) and the radius (m)" + (f": {' or '.join(guesses)}" if guesses else "")
    )


def peak_pull(platform: Platform, ball_index: int = 0, force_constant: float | None = None) -> float:
    """Largest horizontal pull (N) of one fully excited coil on a ball on the flat (physics.md §3).

    |F| = w_max |c| s r / (r^2 + d^2)^3 is largest at r = d / sqrt(5).
    """
    coils = platform.coils
    c = coils.force_constant if force_constant is None else force_constant
    d = coils.height
    r = d / math.sqrt(5.0)
    return coils.weight_max * abs(c) * platform.balls[ball_index].force_scale * r / (r * r + d * d) ** 3


def check_coil_pull(platform: Platform) -> None:
    """One coil pulls each ball with :data:`PULL_TO_WEIGHT_RANGE` times its weight."""
    for index in range(len(platform.balls)):
        _check_pull(platform, index)


def _check_pull(platform: Platform, index: int) -> None:
    low, high = PULL_TO_WEIGHT_RANGE
    coils, ball = platform.coils, platform.balls[index]
    weight = ball.mass * GRAVITY
    pull = peak_pull(platform, index)
    if low <= pull / weight <= high:
        return
    guess = hint(coils.force_constant, FORCE_CONSTANT_SLIPS,
                 lambda c: low <= peak_pull(platform, index, c) / weight <= high, "N m^5",
                 field_range(type(coils), "force_constant"))
    raise ValueError(
        f"coils.force_constant = {coils.force_constant}: one fully excited coil would pull balls[{index}] "
        f"({ball.mass} kg) with up to {pull:.3g} N at coils.height = {coils.height} m, "
        f"{pull / weight:.3g} times its weight (plausible {low:g} to {high:g}); check the force constant, "
        "i_max, field_coefficients and height" + guess
    )


def check_damping(platform: Platform) -> None:
    """Drag plus the largest eddy damping must not stop a ball within one plant step."""
    plant, step = platform.plant, 1.0 / platform.rates.plant
    for index, ball in enumerate(platform.balls):
        inertance = (1 + ball.inertia_factor) * ball.mass
        eddy = plant.eddy_damping * platform.coils.count
        if (plant.viscous_drag + eddy) / inertance * step > MAX_DECAY_PER_STEP:
            field, value = (("viscous_drag", plant.viscous_drag) if plant.viscous_drag / inertance * step
                            > MAX_DECAY_PER_STEP / 2 else ("eddy_damping", plant.eddy_damping))
            time_constant = inertance / (plant.viscous_drag + eddy)
            raise ValueError(
                f"plant.{field} = {value}: would slow balls[{index}] ({ball.mass} kg) with a time constant of "
                f"{time_constant:.3g} s (all coils on), shorter than the plant step 1/rates.plant = {step:.3g} s"
            )


def check_unevenness(platform: Platform) -> None:
    """The bumps are gentle (slope <= :data:`MAX_BUMP_SLOPE`) and curve less than the balls do."""
    plant = platform.plant
    if plant.unevenness <= 0:
        return
    wavenumber = 2 * math.pi / (BUMP_WAVELENGTH_SPREAD * plant.unevenness_wavelength)
    slope = plant.unevenness * wavenumber
    curvature_radius = 1.0 / (plant.unevenness * wavenumber**2)
    largest_ball = max(ball.radius for ball in platform.balls)
    if slope > MAX_BUMP_SLOPE:
        raise ValueError(
            f"plant.unevenness_wavelength = {plant.unevenness_wavelength}: bumps of plant.unevenness = "
            f"{plant.unevenness} m this short would slope up to {slope:.3g} (at most {MAX_BUMP_SLOPE:g})"
        )
    if curvature_radius < largest_ball:
        raise ValueError(
            f"plant.unevenness_wavelength = {plant.unevenness_wavelength}: bumps this short would curve with a "
            f"radius of {curvature_radius:.3g} m, tighter than the ball (radius {largest_ball} m) can follow"
        )


def check_serial_coil_count(platform: Platform, limit: int) -> None:
    """Refuse a platform with more coils than one frame of the serial board protocol carries.

    ``limit`` is the protocol's largest coil count per frame (``MagmanProtocol.MAX_COILS`` for
    ``magman-v1``: its count byte could say 255, but both ends refuse frames above 64 coils). Call
    it before a serial run opens the port: otherwise the first command frame fails deep inside the
    driver, after the run has started. Raises :class:`~magman.errors.ConfigError` (exit status 2).
    """
    coils = platform.coils
    if coils.count > limit:
        raise ConfigError(
            f"coils.rows x coils.columns = {coils.rows} x {coils.columns}: {coils.count} coils, more than the "
            f"serial board protocol carries in one frame (at most {limit}); run it with --coils sim, or use a "
            "board protocol with room for more"
        )
