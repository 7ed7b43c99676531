"""Printable parts of the surface (thesis section 2.4): the surface shell and the connecting link.

Built with the manifold3d kernel (revolve, cylinders, booleans), handed to trimesh for STL.
Specifications are SI (m); meshes are in millimetres with z up = print direction, the build
plate at z = 0.

Shell. The support profile z_s(rho) of the platform (magman.geometry.profiles) is the *top*
of the shell, so the surface the ball rolls on is exactly the designed one. The wall is
thickened along the outer normal (as the thesis did with AutoCAD's Thicken): a top point
(rho, z) with unit normal n = (-z', 1) / sqrt(1 + z'^2) gets the bottom point (rho, z) - t n.
For the arc rim this is the concentric arc of radius r_s + t; the end face at r_build is
normal to the surface. The flat board (kind ``flat``) gets a vertical bumper ring instead.

Mounting. Four blind holes (8.2 mm, 5 mm deep) open downwards on a 130 mm square; their
centres (rho = 91.9 mm) lie under the rim, where a 2 mm wall alone cannot hold a 5 mm hole.
Each hole therefore sits in a vertical boss (a cylinder, 16 mm by default) that stands on
the build plate and merges into the wall above it; the boss top stops inside the wall, so
the rolling surface is untouched. The plate plane is the underside of the flat, unless a
hole would leave less than ``min_roof`` of material under the rolling surface: then the
bosses grow downwards into feet (the flat board needs this). The flat's slab is also filled
solid out to ``base_radius`` (the thesis's advice: "the radius of base may be further
increased to provide more support for first layers of the curved sides").

Link. A bar with rounded ends and two 8.0 mm pegs (they fit the 8.2 mm holes) at
``centre_distance``: one peg up into the shell, one down into the rack (``pegs="opposite"``,
the thesis's offset joint), or both up (``pegs="same"``, prints without support).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import manifold3d
import numpy as np
import trimesh

from magman.errors import MagmanError

from .mesh import to_trimesh
from .profiles import FlatProfile, support_profile

MM = 1000.0
"""Millimetres per metre (meshes are in mm)."""


def _require_positive_lengths(spec, names) -> None:
    for name in names:
        value = getattr(spec, name)
        if not (np.isfinite(value) and value > 0):
            raise MagmanError(f"{name} = {value}: must be a positive length (m)")


@dataclass(frozen=True)
class ShellSpec:
    """Printed shell around the support profile (SI lengths)."""

    wall: float = 0.002
    """Wall thickness along the normal (the thesis printed 1 mm and found it too thin)."""
    hole_diameter: float = 0.0082
    hole_depth: float = 0.005
    hole_square: float = 0.130
    """Side of the square on which the hole centres lie."""
    boss_diameter: float = 0.016
    base_radius: float | None = None
    """Radius out to which the space under the shell is filled solid; None: flat radius + 15 mm."""
    min_roof: float = 0.001
    """Least material between a hole's ceiling and the rolling surface."""
    meridian_step: float = 0.001
    """Sampling step of the curved profile."""
    segments: int = 180
    """Polygon segments around the axis (shell)."""
    hole_segments: int = 64

    def __post_init__(self):
        _require_positive_lengths(self, ("wall", "hole_diameter", "hole_depth", "hole_square", "boss_diameter",
                                         "min_roof", "meridian_step"))
        if self.boss_diameter <= self.hole_diameter + 2 * 0.001:
            raise MagmanError(
                f"boss_diameter = {self.boss_diameter}: must exceed hole_diameter + 2 mm = "
                f"{self.hole_diameter + 0.002:.4g} m"
            )
        if self.segments < 16 or self.hole_segments < 8:
            raise MagmanError(f"segments = {self.segments}, hole_segments = {self.hole_segments}: too coarse")

    @property
    def hole_centres(self) -> np.ndarray:
        """(4, 2) hole centres (m): the corners of the hole square, centred on the axis."""
        half = self.hole_square / 2
        return np.array([[half, half], [-half, half], [-half, -half], [half, -half]])


@dataclass(frozen=True)
class LinkSpec:
    """The connecting link between a shell hole and the rack (SI lengths)."""

    peg_diameter: float = 0.008
    peg_length: float = 0.0045
    """A little shorter than the 5 mm hole, so the shoulder, not the peg tip, carries the shell."""
    centre_distance: float = 0.025
    width: float = 0.014
    thickness: float = 0.005
    pegs: Literal["opposite", "same"] = "opposite"
    segments: int = 64

    def __post_init__(self):
        _require_positive_lengths(self, ("peg_diameter", "peg_length", "centre_distance", "width", "thickness"))
        if self.width <= self.peg_diameter:
            raise MagmanError(f"width = {self.width}: must exceed peg_diameter = {self.peg_diameter}")
        if self.centre_distance < self.peg_diameter:
            raise MagmanError(f"centre_distance = {self.centre_distance}: pegs would overlap (< {self.peg_diameter})")
        if self.pegs not in ("opposite", "same"):
            raise MagmanError(f"pegs = {self.pegs!r}: must be 'opposite' or 'same'")


# -- the shell ---------------------------------------------------------------------------------


def _top_samples(profile, flat_radius: float, step: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Radii, heights and slopes of the rolling surface: the flat by its end points, the rim finely."""
    rho_max = float(profile.rho_max)
    rim = np.linspace(flat_radius, rho_max, max(2, int(np.ceil((rho_max - flat_radius) / step)) + 1))
    rho = np.concatenate([[0.0], rim]) if flat_radius > 0 else rim
    return rho, profile.height(rho), profile.slope(rho)


# manifold3d 4 renamed the segment-count keyword (circular_segments -> quality); passed by
# position, the same calls work with manifold3d 2.x, 3.x and 4.x.
def _revolve(section: manifold3d.CrossSection, segments: int) -> manifold3d.Manifold:
    """The solid swept by ``section`` (x = radius, y = height) about the z axis."""
    return section.revolve(segments)


def _cylinder(height: float, radius: float, segments: int) -> manifold3d.Manifold:
    """An upright cylinder standing on z = 0, centred on the z axis."""
    return manifold3d.Manifold.cylinder(height, radius, radius, segments)


def _ccw(points: np.ndarray) -> np.ndarray:
    x, y = points[:, 0], points[:, 1]
    area = 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)
    return points if area > 0 else points[::-1]


def shell_section(surface, spec: ShellSpec = ShellSpec()) -> list[np.ndarray]:
    """Meridian polygons (mm, columns rho and z, z = 0 at the flat's underside) whose union is revolved.

    Bowl and parabolic rim: the wall band (along the top profile out to r_build and back along
    its offset by the wall thickness) and the base fill (the region under the top profile out
    to ``base_radius``). Flat board: the board and its bumper ring.
    """
    profile = support_profile(surface)
    t = spec.wall
    if isinstance(profile, FlatProfile):
        edge = float(profile.rho_max)
        board = np.array([[0.0, 0.0], [edge + t, 0.0], [edge + t, t], [0.0, t]])
        bumper = np.array([[edge, 0.0], [edge + t, 0.0], [edge + t, t + float(surface.wall_height)],
                           [edge, t + float(surface.wall_height)]])
        return [board * MM, bumper * MM]
    flat_radius = float(surface.flat_radius)
    rho, z, slope = _top_samples(profile, flat_radius, spec.meridian_step)
    w = np.sqrt(1.0 + slope**2)
    top = np.column_stack([rho, z + t])
    bottom = np.column_stack([rho + t * slope / w, z + t - t / w])
    band = _ccw(np.vstack([top, bottom[::-1]]))
    base_radius = flat_radius + 0.015 if spec.base_radius is None else float(spec.base_radius)
    base_radius = min(max(base_radius, flat_radius), float(profile.rho_max))
    inner = rho < base_radius
    base_top = np.vstack([top[inner], [[base_radius, float(profile.height(base_radius)) + t]]])
    base = _ccw(np.vstack([[[0.0, 0.0], [base_radius, 0.0]], base_top[::-1]]))
    return [band * MM, base * MM]


def _under_surface(surface, spec: ShellSpec, depth_below_top: float, floor_mm: float, segments: int):
    """Solid between the plane z = floor and the rolling surface lowered by ``depth_below_top`` (mm)."""
    profile = support_profile(surface)
    if isinstance(profile, FlatProfile):
        rho = np.array([0.0, float(profile.rho_max)])
    else:
        rho, _, _ = _top_samples(profile, float(surface.flat_radius), spec.meridian_step)
    z = (profile.height(rho) + spec.wall) * MM - depth_below_top
    polygon = np.vstack([[[0.0, floor_mm], [rho[-1] * MM, floor_mm]], np.column_stack([rho * MM, z])[::-1]])
    return _revolve(manifold3d.CrossSection([_ccw(polygon)]), segments)


@dataclass(frozen=True)
class Shell:
    """The built shell: the mesh (mm) and the figures used to build it."""

    mesh: trimesh.Trimesh
    plate_z_mm: float
    """Height of the build plate in the shell frame (0 = underside of the flat; < 0 when bosses became feet)."""
    hole_centres_mm: np.ndarray
    roof_mm: float
    """Least material between a hole ceiling and the rolling surface."""


def build_shell(surface, spec: ShellSpec = ShellSpec()) -> Shell:
    """The surface shell with its mounting bosses and blind holes, translated so the plate is z = 0 (mm)."""
    profile = support_profile(surface)
    t_mm = spec.wall * MM
    hole_r = spec.hole_diameter / 2
    boss_r = spec.boss_diameter / 2
    centres = spec.hole_centres
    hole_rho = float(np.hypot(*centres[0]))
    if hole_rho + boss_r > float(profile.rho_max):
        raise MagmanError(
            f"hole_square = {spec.hole_square}: the bosses (diameter {spec.boss_diameter}) reach beyond the "
            f"surface's build radius {profile.rho_max} m"
        )
    # The rolling surface is lowest over a hole at the point of the hole nearest the axis.
    top_over_hole = (float(profile.height(max(hole_rho - hole_r, 0.0))) + spec.wall) * MM
    plate_z = min(0.0, top_over_hole - (spec.hole_depth + spec.min_roof) * MM)
    roof = top_over_hole - plate_z - spec.hole_depth * MM

    section = manifold3d.CrossSection()
    for polygon in shell_section(surface, spec):
        section = section + manifold3d.CrossSection([polygon])
    solid = _revolve(section, spec.segments)

    # Bosses stop half a wall under the rolling surface, so they merge into the wall without
    # touching the top (no coincident faces for the kernel, the designed surface stays exact).
    under = _under_surface(surface, spec, 0.5 * t_mm, plate_z - 1.0, spec.segments)
    boss_height = top_over_hole + 2 * boss_r * MM - plate_z
    holes = []
    for x, y in centres * MM:
        boss = _cylinder(boss_height, boss_r * MM, spec.hole_segments)
        boss = boss.translate((x, y, plate_z)) ^ under
        solid = solid + boss
        hole = _cylinder(spec.hole_depth * MM + 1.0, hole_r * MM, spec.hole_segments)
        holes.append(hole.translate((x, y, plate_z - 1.0)))
    for hole in holes:
        solid = solid - hole
    solid = solid.translate((0.0, 0.0, -plate_z))
    return Shell(mesh=to_trimesh(solid), plate_z_mm=plate_z, hole_centres_mm=centres * MM, roof_mm=roof)


# -- the link ------------------------------------------------------------------------------------


def build_link(spec: LinkSpec = LinkSpec()) -> trimesh.Trimesh:
    """The connecting link (mm), resting on the build plate z = 0; peg axes at x = 0 and x = centre_distance.

    ``pegs="opposite"``: printed standing on the lower peg (the bar's underside needs support or
    bridging); ``"same"``: the bar lies on the plate, both pegs point up.
    """
    n = spec.segments
    half_width = spec.width / 2 * MM
    length = spec.centre_distance * MM
    thickness = spec.thickness * MM
    peg_r = spec.peg_diameter / 2 * MM
    peg_h = spec.peg_length * MM
    end = manifold3d.CrossSection.circle(half_width, n)
    outline = manifold3d.CrossSection.batch_hull([end, end.translate((length, 0.0))])
    bar = outline.extrude(thickness)
    upper = _cylinder(peg_h, peg_r, n).translate((0.0, 0.0, thickness))
    if spec.pegs == "same":
        lower = _cylinder(peg_h, peg_r, n).translate((length, 0.0, thickness))
        solid = bar + upper + lower
    else:
        lower = _cylinder(peg_h, peg_r, n).translate((length, 0.0, -peg_h))
        solid = (bar + upper + lower).translate((0.0, 0.0, peg_h))
    return to_trimesh(solid)


def export_stl(mesh: trimesh.Trimesh, path) -> None:
    """Write a binary STL (mm)."""
    data = trimesh.exchange.stl.export_stl(mesh)
    with open(path, "wb") as handle:
        handle.write(data)
