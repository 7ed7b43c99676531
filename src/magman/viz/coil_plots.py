"""Coil figures: the force profile of one coil (thesis Fig. 1.2b), the force field of an excitation
pattern, and the pass of a ball over the optimally excited array (thesis §2.3)."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Circle

from magman.actuation.coils import CoilModel
from magman.actuation.performance import PassResult, single_coil_profile


def plot_coil_profile(platform, half_width: float | None = None, samples: int = 1201) -> Figure:
    """Thesis Fig. 1.2b: force of one fully excited coil (i = i_max) on the ball, on the flat.

    (a) F_x along a line through the coil's axis, against x in mm and in coil pitches (the thesis's
    normalized units), with the peak |F| = w_max |c| r / (r^2 + d^2)^3 at r = d / sqrt(5) marked;
    (b) |F| over the plane around the coil: the force is strongly local.
    """
    model = CoilModel.from_platform(platform)
    pitch = platform.coils.pitch
    half_width = 2.5 * pitch if half_width is None else half_width
    x = np.linspace(-half_width, half_width, samples)
    magnitude = single_coil_profile(platform, np.abs(x))
    fx = -np.sign(x) * magnitude  # attractive: towards the axis
    r_peak = model.height / np.sqrt(5.0)
    f_peak = float(single_coil_profile(platform, np.array([r_peak]))[0])

    fig = Figure(figsize=(11, 4.4))
    ax_line, ax_map = fig.subplots(1, 2)
    ax_line.plot(x * 1e3, fx, color="C0")
    ax_line.axhline(0.0, color="grey", lw=0.6)
    for sign in (-1, 1):
        ax_line.plot(sign * r_peak * 1e3, -sign * f_peak, "o", color="C3")
    ax_line.annotate(
        f"peak {f_peak:.2f} N at {r_peak * 1e3:.1f} mm", (-r_peak * 1e3, f_peak),
        xytext=(8, -4), textcoords="offset points", color="C3",
    )
    ax_line.set_xlabel("ball centre x relative to the coil axis (mm)")
    ax_line.set_ylabel("F_x (N)")
    ax_line.set_title(f"one coil at i_max = {platform.coils.i_max * 1e3:.0f} mA, d = {model.height * 1e3:.1f} mm")
    ax_line.grid(True, alpha=0.3)
    top = ax_line.secondary_xaxis("top", functions=(lambda mm: mm / (pitch * 1e3), lambda n: n * pitch * 1e3))
    top.set_xlabel("x (coil pitches d_c)")

    grid = np.linspace(-half_width, half_width, 241)
    gx, gy = np.meshgrid(grid, grid)
    r = np.hypot(gx, gy)
    field = single_coil_profile(platform, r)
    image = ax_map.pcolormesh(gx * 1e3, gy * 1e3, field, shading="auto", cmap="viridis")
    ax_map.contour(gx * 1e3, gy * 1e3, field, levels=[0.1 * f_peak, 0.5 * f_peak], colors="white", linewidths=0.7)
    ax_map.add_patch(Circle((0, 0), platform.coils.radius * 1e3, fill=False, color="white", ls="--", lw=0.8))
    ax_map.set_aspect("equal")
    ax_map.set_xlabel("x (mm)")
    ax_map.set_ylabel("y (mm)")
    ax_map.set_title("|F| around the coil (contours: 10 %, 50 % of the peak)")
    fig.colorbar(image, ax=ax_map, label="|F| (N)")
    fig.tight_layout()
    return fig


def force_field_grid(platform, u, extent: float | None = None, samples: int = 81, ball: int = 0):
    """(x, y, F) on a square grid: the horizontal force (N) on a ball at each point, flat (z = d).

    ``u`` (K,) excitations in [0, 1]; ``extent`` the half-width (m), default the flat radius.
    """
    model = CoilModel.from_platform(platform)
    extent = platform.surface.flat_radius if extent is None else extent
    axis = np.linspace(-extent, extent, samples)
    gx, gy = np.meshgrid(axis, axis)
    points = np.stack([gx, gy], axis=-1)[..., None, :]
    weights = model.weights_from_excitation(u)
    scale_model = CoilModel(model.positions, model.height, model.scale[ball : ball + 1], model.coefficients,
                            model.i_max)
    force = scale_model.force(points, weights)[..., 0, :]
    return gx, gy, force


def plot_force_field(platform, u, title: str | None = None, samples: int = 201) -> Figure:
    """Force field of an excitation pattern over the flat: smooth |F| map (mN), streamlines, the coils.

    The coils are outlines only, so the field under them stays visible: switched-on coils drawn
    thick with their excitation written beside the index, the others thin and dashed.
    """
    u = np.asarray(u, dtype=float)
    gx, gy, force = force_field_grid(platform, u, samples=samples)
    magnitude = np.linalg.norm(force, axis=-1) * 1e3
    fig = Figure(figsize=(7.4, 6.4), layout="constrained")
    ax = fig.subplots()
    extent = (gx.min() * 1e3, gx.max() * 1e3, gy.min() * 1e3, gy.max() * 1e3)
    image = ax.imshow(magnitude, origin="lower", extent=extent, cmap="magma", interpolation="bilinear",
                      vmin=0.0)
    if magnitude.max() > 0:
        ax.streamplot(gx * 1e3, gy * 1e3, force[..., 0], force[..., 1], color=(1, 1, 1, 0.6), density=1.2,
                      linewidth=0.5, arrowsize=0.7)
    r_c = platform.coils.radius * 1e3
    for k, ((cx, cy), level) in enumerate(zip(np.asarray(platform.coil_positions) * 1e3, u)):
        on = level > 0
        ax.add_patch(Circle((cx, cy), r_c, fill=False, edgecolor="cyan" if on else (0.6, 0.8, 1.0, 0.5),
                            lw=1.6 if on else 0.6, ls="-" if on else "--"))
        label = f"{k}: u {level:.2f}" if on else str(k)
        ax.text(cx - 0.95 * r_c, cy + 0.95 * r_c, label, ha="left", va="top", color="cyan", fontsize=7,
                fontweight="bold" if on else "normal")
    ax.add_patch(Circle((0, 0), platform.surface.flat_radius * 1e3, fill=False, color="grey", ls=":", lw=0.8))
    ax.set_xlim(extent[0], extent[1])
    ax.set_ylim(extent[2], extent[3])
    ax.set_aspect("equal")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_title(title or "force on the ball (flat, z = d)", fontsize=10)
    fig.colorbar(image, ax=ax, label="|F| horizontal force on the ball (mN)")
    return fig


def plot_array_pass(platform, result: PassResult) -> Figure:
    """A pass from rest over the optimally excited array: path over the coils, speed and force-on count."""
    fig = Figure(figsize=(11, 4.2))
    ax_path, ax_speed = fig.subplots(1, 2)
    for k, (cx, cy) in enumerate(np.asarray(platform.coil_positions)):
        used = k in result.coils
        ax_path.add_patch(Circle((cx * 1e3, cy * 1e3), platform.coils.radius * 1e3, fill=used, alpha=0.3 if used else 1,
                                 color="C1" if used else "grey", lw=0.8))
    ax_path.add_patch(Circle((0, 0), platform.surface.flat_radius * 1e3, fill=False, color="grey", ls=":"))
    ax_path.plot(result.positions[:, 0] * 1e3, result.positions[:, 1] * 1e3, color="C0", lw=2)
    ax_path.plot(*result.start * 1e3, "o", color="C0")
    limit = platform.surface.flat_radius * 1.1e3
    ax_path.set_xlim(-limit, limit)
    ax_path.set_ylim(-limit, limit)
    ax_path.set_aspect("equal")
    ax_path.set_title(f"path '{result.path}': {result.description}", fontsize=9)
    ax_path.set_xlabel("x (mm)")
    ax_path.set_ylabel("y (mm)")
    along = (result.positions - result.start) @ result.direction
    ax_speed.plot(along * 1e3, result.speeds, color="C0", label="speed")
    ax_speed.axhline(result.exit_speed, color="C0", ls="--", lw=0.8,
                     label=f"exit {result.exit_speed:.3f} m/s -> climbs {result.climb_height * 1e3:.1f} mm")
    ax_speed.axhline(0.75, color="C3", ls=":", lw=0.8, label="thesis eq. 2.4: 0.75 m/s")
    ax_speed.set_xlabel("distance travelled (mm)")
    ax_speed.set_ylabel("speed (m/s)")
    ax_speed.grid(True, alpha=0.3)
    ax_speed.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    return fig
