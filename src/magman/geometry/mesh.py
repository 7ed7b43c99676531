"""Mesh hand-over and print checks: manifold3d solids to trimesh meshes, bounding box, overhang.

Printed parts live in millimetres (the unit of STL files and slicers); the print direction is
+z and the build plate is the plane z = min z of the part.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING

import numpy as np

from magman.errors import MagmanError

if TYPE_CHECKING:  # the kernels take seconds to import: the command line loads them only when used
    import manifold3d
    import trimesh

ULTIMAKER2_BUILD_VOLUME_MM = (230.0, 225.0, 205.0)
"""Build volume of the thesis's printer (x, y, z), mm."""

SUPPORT_THRESHOLD_DEG = 45.0
"""Overhang (from vertical) beyond which the thesis added support structures."""

CEILING_ANGLE_DEG = 89.9
"""Downward faces flatter than this count as horizontal ceilings."""


def to_trimesh(solid: manifold3d.Manifold) -> trimesh.Trimesh:
    """The triangle mesh of a manifold solid (double precision, outward normals)."""
    import manifold3d
    import trimesh

    if solid.status() != manifold3d.Error.NoError or solid.is_empty():
        raise MagmanError(f"geometry kernel failed: {solid.status()}")
    mesh = solid.to_mesh64()
    vertices = np.asarray(mesh.vert_properties, dtype=float)[:, :3]
    faces = np.asarray(mesh.tri_verts, dtype=np.int64)
    return trimesh.Trimesh(vertices=vertices, faces=faces, process=True)


@dataclass(frozen=True)
class PrintReport:
    """Print checks of one part, millimetres and degrees.

    ``max_overhang_deg``: largest angle between a downward face and the vertical (0 = vertical
    wall, 90 = horizontal ceiling), faces on the build plate excluded. ``support_area_mm2``:
    area of the downward faces steeper than ``SUPPORT_THRESHOLD_DEG`` (what would need support).
    Horizontal ceilings (hole tops, which slicers bridge) are also counted apart:
    ``ceiling_area_mm2``, and ``max_sloped_overhang_deg`` is the largest overhang without them.
    """

    triangles: int
    volume_mm3: float
    bbox_min_mm: tuple[float, float, float]
    bbox_max_mm: tuple[float, float, float]
    extents_mm: tuple[float, float, float]
    build_volume_mm: tuple[float, float, float]
    fits_build_volume: bool
    max_overhang_deg: float
    support_area_mm2: float
    max_sloped_overhang_deg: float
    ceiling_area_mm2: float
    watertight: bool
    winding_consistent: bool

    def as_dict(self) -> dict:
        return asdict(self)


def overhang_angles(mesh: trimesh.Trimesh, plate_tolerance: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """Overhang angle (deg, from vertical) of every downward face not on the build plate, and its area."""
    normals = mesh.face_normals
    downward = normals[:, 2] < -1e-9
    z_min = mesh.bounds[0, 2]
    on_plate = np.all(mesh.vertices[mesh.faces][:, :, 2] < z_min + plate_tolerance, axis=1)
    chosen = downward & ~on_plate
    angles = np.degrees(np.arcsin(np.clip(-normals[chosen, 2], 0.0, 1.0)))
    return angles, mesh.area_faces[chosen]


def print_report(mesh: trimesh.Trimesh, build_volume_mm=ULTIMAKER2_BUILD_VOLUME_MM) -> PrintReport:
    """Bounding box against the build volume, overhang and mesh validity of one part."""
    build = tuple(float(v) for v in build_volume_mm)
    if len(build) != 3 or min(build) <= 0:
        raise MagmanError(f"build volume = {build_volume_mm}: must be three positive lengths in mm")
    lower, upper = mesh.bounds
    extents = upper - lower
    angles, areas = overhang_angles(mesh)
    ceiling = angles > CEILING_ANGLE_DEG
    return PrintReport(
        triangles=len(mesh.faces),
        volume_mm3=float(mesh.volume),
        bbox_min_mm=tuple(float(v) for v in lower),
        bbox_max_mm=tuple(float(v) for v in upper),
        extents_mm=tuple(float(v) for v in extents),
        build_volume_mm=build,
        fits_build_volume=bool(np.all(extents <= np.asarray(build) + 1e-9)),
        max_overhang_deg=float(angles.max()) if len(angles) else 0.0,
        support_area_mm2=float(areas[angles > SUPPORT_THRESHOLD_DEG].sum()),
        max_sloped_overhang_deg=float(angles[~ceiling].max()) if np.any(~ceiling) else 0.0,
        ceiling_area_mm2=float(areas[ceiling].sum()),
        watertight=bool(mesh.is_watertight),
        winding_consistent=bool(mesh.is_winding_consistent),
    )
