"""Printable parts, measured on the meshes (sections and ray casts), not read back from parameters."""

import itertools
import math

import manifold3d
import numpy as np
import pytest
import trimesh
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from magman import config
from magman.errors import MagmanError
from magman.geometry.mesh import print_report, to_trimesh
from magman.geometry.parts import LinkSpec, ShellSpec, build_link, build_shell, export_stl
from magman.geometry.profiles import support_profile


@pytest.fixture(scope="module")
def bowl():
    surface = config.load("filip2015").surface
    return surface, build_shell(surface)


@pytest.fixture(scope="module")
def link():
    return build_link()


def _loops(mesh, z):
    """Closed polygons (xy vertices, first = last) of the section of ``mesh`` at height z.

    The plane cuts the triangles into segments (trimesh); segments sharing end points form one loop.
    """
    segments = trimesh.intersections.mesh_plane(mesh, plane_normal=[0, 0, 1], plane_origin=[0, 0, z])[:, :, :2]
    points = segments.reshape(-1, 2)
    keys, index = np.unique(np.round(points, 6), axis=0, return_inverse=True)
    index = index.reshape(-1, 2)
    graph = coo_matrix((np.ones(len(index)), (index[:, 0], index[:, 1])), shape=(len(keys), len(keys)))
    count, label = connected_components(graph, directed=False)
    loops = []
    for component in range(count):
        chosen = index[label[index[:, 0]] == component]
        # walk the loop: each end point has exactly two segments
        neighbours = {}
        for a, b in chosen:
            neighbours.setdefault(a, []).append(b)
            neighbours.setdefault(b, []).append(a)
        start = chosen[0, 0]
        order, previous, current = [start], None, start
        while True:
            nxt = [n for n in neighbours[current] if n != previous][0]
            if nxt == start:
                break
            order.append(nxt)
            previous, current = current, nxt
        loop = keys[order]
        loops.append(np.vstack([loop, loop[:1]]))
    return loops


def _circles(loops, max_radius):
    """(centre, largest vertex radius, area-equivalent radius) of the small loops."""
    found = []
    for loop in loops:
        centre = loop[:-1].mean(axis=0)
        radii = np.linalg.norm(loop - centre, axis=1)
        if radii.max() < max_radius:
            x, y = loop[:, 0], loop[:, 1]
            area = abs(0.5 * np.sum(x[:-1] * y[1:] - x[1:] * y[:-1]))
            found.append((centre, radii.max(), math.sqrt(area / math.pi)))
    return found


def _ray_hits(mesh, origin, direction):
    """Distances along a ray to every triangle it crosses (Moller-Trumbore, all triangles at once)."""
    origin, direction = np.asarray(origin, float), np.asarray(direction, float)
    a, b, c = (mesh.triangles[:, i] for i in range(3))
    e1, e2 = b - a, c - a
    p = np.cross(direction, e2)
    det = np.einsum("ij,ij->i", e1, p)
    ok = np.abs(det) > 1e-12
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    s = origin - a
    u = np.einsum("ij,ij->i", s, p) * inv
    q = np.cross(s, e1)
    v = (q @ direction) * inv
    t = np.einsum("ij,ij->i", e2, q) * inv
    hit = ok & (u >= -1e-9) & (v >= -1e-9) & (u + v <= 1 + 1e-9) & (t > 0)
    # a ray through a shared edge meets both triangles: merge hits closer than 1 um
    distances = np.sort(t[hit])
    return distances[np.concatenate([[True], np.diff(distances) > 1e-3])] if len(distances) else distances


def _hits_z(mesh, origin, direction):
    distances = _ray_hits(mesh, origin, direction)
    return np.sort(origin[2] + distances * direction[2])


def test_meshes_are_closed_oriented_solids(bowl, link):
    _, shell = bowl
    for mesh in (shell.mesh, link, build_link(LinkSpec(pegs="same")), build_shell(config.load("flat").surface).mesh):
        assert mesh.is_watertight
        assert mesh.is_winding_consistent
        assert mesh.volume > 0
        assert mesh.is_volume


def test_rolling_surface_is_the_designed_profile_and_wall_is_2mm(bowl):
    surface, shell = bowl
    profile = support_profile(surface)
    mesh = shell.mesh
    for rho in (0.0123, 0.030, 0.060, 0.080, 0.1):
        x, y = rho * 1e3 * math.cos(0.3), rho * 1e3 * math.sin(0.3)
        top = _hits_z(mesh, [x, y, 100.0], [0, 0, -1])[-1]
        assert top == pytest.approx(2.0 + float(profile.height(rho)) * 1e3, abs=0.02)
    # Along the inward normal from a rim point the ray leaves the wall after 2 mm.
    rho = 0.095
    slope = float(profile.slope(rho))
    normal = np.array([-slope, 0.0, 1.0]) / math.hypot(slope, 1.0)
    point = np.array([rho * 1e3, 0.0, 2.0 + float(profile.height(rho)) * 1e3])
    distances = _ray_hits(mesh, point + 0.5 * normal, -normal) - 0.5
    exit_distance = distances[distances > 0.1][0]
    assert exit_distance == pytest.approx(2.0, abs=0.02)


def test_mounting_holes_diameter_spacing_depth(bowl):
    _, shell = bowl
    mesh = shell.mesh
    holes = _circles(_loops(mesh, 2.5), max_radius=6.0)
    assert len(holes) == 4
    for _, vertex_radius, area_radius in holes:
        assert 2 * vertex_radius == pytest.approx(8.2, abs=0.02)
        assert 2 * area_radius == pytest.approx(8.2, abs=0.03)
    centres = np.array([c for c, _, _ in holes])
    distances = sorted(np.linalg.norm(a - b) for a, b in itertools.combinations(centres, 2))
    np.testing.assert_allclose(distances[:4], 130.0, atol=0.02)  # the sides of the square
    np.testing.assert_allclose(distances[4:], 130.0 * math.sqrt(2), atol=0.03)  # its diagonals
    np.testing.assert_allclose(centres.mean(axis=0), 0.0, atol=0.02)  # centred on the axis
    for cx, cy in centres:
        # Up the hole axis: first the ceiling at 5 mm, then the rolling surface; nothing else (blind).
        hits = _hits_z(mesh, [cx, cy, -1.0], [0, 0, 1])
        assert len(hits) == 2
        assert hits[0] == pytest.approx(5.0, abs=0.01)
        assert hits[1] - hits[0] >= 1.0  # roof under the rolling surface
        # Beside the hole the boss stands on the plate.
        beside = _hits_z(mesh, [cx + 5.5 * np.sign(cx), cy, -1.0], [0, 0, 1])
        assert beside[0] == pytest.approx(0.0, abs=1e-6)
    # No hole is deeper than 5 mm: just above the ceiling the section has no small loop.
    assert _circles(_loops(mesh, 5.2), max_radius=6.0) == []


def test_flat_board_gets_feet_and_still_blind_holes():
    shell = build_shell(config.load("flat").surface)
    assert shell.plate_z_mm < 0
    mesh = shell.mesh
    holes = _circles(_loops(mesh, 2.5), max_radius=6.0)
    assert len(holes) == 4
    for centre, _, _ in holes:
        hits = _hits_z(mesh, [*centre, -1.0], [0, 0, 1])
        assert hits[0] == pytest.approx(5.0, abs=0.01) and hits[-1] - hits[0] >= 1.0 - 1e-6


def test_link_pegs_measured(link):
    lower, upper = link.bounds
    thickness = 5.0
    # opposite pegs: the lower peg stands on the plate, the upper one sits on top of the bar
    low_pegs = _circles(_loops(link, 2.0), max_radius=5.0)
    high_pegs = _circles(_loops(link, upper[2] - 2.0), max_radius=5.0)
    assert len(low_pegs) == 1 and len(high_pegs) == 1
    for _, vertex_radius, _ in low_pegs + high_pegs:
        assert 2 * vertex_radius == pytest.approx(8.0, abs=0.02)
    distance = np.linalg.norm(low_pegs[0][0] - high_pegs[0][0])
    assert distance == pytest.approx(25.0, abs=0.02)
    assert upper[2] - lower[2] == pytest.approx(4.5 + thickness + 4.5, abs=1e-6)


def test_print_report_overhang_and_build_volume():
    # A cone widening upwards at 60 deg from the vertical: overhang 60 deg on its whole mantle;
    # its base is on the plate and its top faces up, so neither counts.
    r_low, height = 5.0, 10.0
    r_high = r_low + height * math.tan(math.radians(60))
    # by position: manifold3d 4 renamed the segment-count keyword
    cone = to_trimesh(manifold3d.Manifold.cylinder(height, r_low, r_high, 128))
    report = print_report(cone)
    assert report.max_overhang_deg == pytest.approx(60.0, abs=0.05)
    mantle = math.pi * (r_low + r_high) * math.hypot(height, r_high - r_low)
    assert report.support_area_mm2 == pytest.approx(mantle, rel=2e-3)
    steep = to_trimesh(manifold3d.Manifold.cylinder(height, r_low, r_low + height * math.tan(math.radians(30))))
    assert print_report(steep).support_area_mm2 == 0.0
    cube = to_trimesh(manifold3d.Manifold.cube((10.0, 20.0, 30.0)))
    report = print_report(cube, (30.0, 30.0, 30.0))
    assert report.max_overhang_deg == 0.0 and report.fits_build_volume
    assert report.extents_mm == pytest.approx((10.0, 20.0, 30.0))
    assert not print_report(cube, (30.0, 30.0, 29.0)).fits_build_volume


def test_shell_fits_the_ultimaker(bowl):
    _, shell = bowl
    report = print_report(shell.mesh)
    assert report.fits_build_volume
    # footprint: the outer wall ends at R + (r_s + t) sin(alpha_max)
    alpha = math.asin(50.0 / 104.5)
    assert report.extents_mm[0] == pytest.approx(2 * (53.0 + 106.5 * math.sin(alpha)), abs=0.05)
    # under the rim the shell overhangs by 90 - alpha from vertical; it is steepest where the
    # base fill ends (R + 15 mm); the hole ceilings are horizontal: 4 discs of 8.2 mm
    alpha_base = math.asin(15.0 / 104.5)
    assert report.max_sloped_overhang_deg == pytest.approx(90 - math.degrees(alpha_base), abs=0.5)
    assert report.max_overhang_deg == pytest.approx(90.0)
    assert report.ceiling_area_mm2 == pytest.approx(4 * math.pi * 4.1**2, rel=2e-3)
    assert not print_report(shell.mesh, (200.0, 200.0, 205.0)).fits_build_volume


def test_binary_stl_round_trip(tmp_path, link):
    path = tmp_path / "link.stl"
    export_stl(link, path)
    data = path.read_bytes()
    count = int(np.frombuffer(data[80:84], dtype="<u4")[0])
    assert count == len(link.faces) and len(data) == 84 + 50 * count
    again = trimesh.load(path)
    assert again.is_watertight and again.volume == pytest.approx(link.volume, rel=1e-5)


@pytest.mark.parametrize(
    "make",
    [
        lambda: ShellSpec(wall=0.0),
        lambda: ShellSpec(hole_diameter=-0.008),
        lambda: ShellSpec(boss_diameter=0.009),
        lambda: LinkSpec(width=0.007),
        lambda: LinkSpec(pegs="sideways"),
        lambda: build_shell(config.load("filip2015").surface, ShellSpec(hole_square=0.15)),
    ],
)
def test_bad_specs_raise(make):
    with pytest.raises(MagmanError):
        make()
