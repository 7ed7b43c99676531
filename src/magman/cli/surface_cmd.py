"""`magman surface design|check|export`: design relations, design checks and printable parts.

Lengths on the command line are SI metres (``--R 0.053``), except the print options of
``export`` (``--wall``, ``--link-length``, ``--build-volume``), which are millimetres like the
STL files they shape. Angles are degrees.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import typer

from magman import config
from magman.errors import MagmanError
from magman.geometry.design import (
    THESIS_OBSERVED_SLIP_ANGLE_DEG,
    Design,
    climb_height,
    design_table,
    smallest_curvature_radius,
)
from magman.geometry.mesh import ULTIMAKER2_BUILD_VOLUME_MM
from magman.geometry.profiles import support_profile

from .groups import surface_app
from .output import console, print_json, print_table
from .validation import checked

THESIS_EXIT_SPEED = 0.75
"""Speed a ball gains from rest over one optimally excited row (thesis eq. 2.4), m/s."""

DEFAULT_TABLE_ANGLES_DEG = (20.0, 25.0, 28.5, 30.0, 35.0, 45.0)


def _metres(name: str, value: float | None) -> float | None:
    """Guard against millimetres typed where metres are expected (a bowl is well under 1 m)."""
    if value is None:
        return None
    if not math.isfinite(value):
        raise MagmanError(f"--{name} = {value}: must be finite (metres)")
    if value > 1.0:
        raise MagmanError(f"--{name} = {value}: lengths are in metres (did you mean {value / 1000:g}?)")
    return value


def _platform(preset: str, flat_radius=None, rim_radius=None, build_radius=None, alpha_max_deg=None):
    platform = config.load(preset)
    changes: dict = {}
    if rim_radius is not None and alpha_max_deg is not None:
        raise MagmanError("--rs and --alpha: give one of them (r_s follows from alpha_max)")
    if flat_radius is not None:
        changes["flat_radius"] = _metres("R", flat_radius)
    if build_radius is not None:
        changes["build_radius"] = _metres("rbuild", build_radius)
    if rim_radius is not None:
        changes.update(kind="bowl", rim_radius=_metres("rs", rim_radius), alpha_max_deg=None)
    if alpha_max_deg is not None:
        changes.update(kind="bowl", rim_radius=None, alpha_max_deg=alpha_max_deg)
    if changes:
        platform = config.replace(platform, surface=changes)
    return platform


def _angles(text: str) -> list[float]:
    try:
        angles = [float(part) for part in text.split(",") if part.strip()]
    except ValueError:
        raise MagmanError(f"--angles = {text!r}: must be comma-separated degrees, e.g. 20,28.5,30") from None
    if not angles or any(not (0 < a <= 90) for a in angles):
        raise MagmanError(f"--angles = {text!r}: every angle must be in (0, 90] deg")
    return angles


@surface_app.command("design")
def design_command(
    preset: str = typer.Option("filip2015", "--preset", "-p", help="Preset name or platform TOML file."),
    flat_radius: float = typer.Option(None, "--R", callback=checked("surface-radius"),
                                      help="Flat-region radius R (m), e.g. 0.053."),
    rim_radius: float = typer.Option(None, "--rs", callback=checked("rim-radius"),
                                     help="Rim arc radius r_s (m), e.g. 0.1045."),
    build_radius: float = typer.Option(None, "--rbuild", callback=checked("surface-radius"),
                                       help="Largest printable radius r_build (m), e.g. 0.103."),
    alpha_max_deg: float = typer.Option(None, "--alpha", callback=checked("angle"),
                                        help="Design r_s from the rim angle alpha_max (deg) instead."),
    angles: str = typer.Option(",".join(f"{a:g}" for a in DEFAULT_TABLE_ANGLES_DEG), "--angles",
                               help="alpha_max values (deg) of the Table-2.1-like table."),
    json_output: bool = typer.Option(False, "--json", help="Print SI values as JSON."),
    plot: Path = typer.Option(None, "--plot", help="Write profile and slope angle vs the first design (PNG)."),
) -> None:
    """Design relations of the bowl (thesis Table 2.1, eqs. 2.5-2.10): r_s, alpha_max, v_max, h_max.

    Lengths are in metres (SI, like the platform files); angles in degrees.
    """
    platform = _platform(preset, flat_radius, rim_radius, build_radius, alpha_max_deg)
    design = Design.from_platform(platform)
    surface = platform.surface
    table = design_table(_angles(angles), surface.flat_radius, surface.build_radius, design.inertia_factor)
    summary = design.summary()
    if plot is not None:
        from magman.viz.surface_plots import plot_design_comparison

        plot.parent.mkdir(parents=True, exist_ok=True)
        plot_design_comparison(surface, design).savefig(plot, dpi=120)
    if json_output:
        print_json({**summary, "table": table, "plot": None if plot is None else str(plot)})
        return
    from .output import titled_table

    rows = titled_table(f"bowl dimensions for several alpha_max (R = {surface.flat_radius * 1e3:g} mm, "
                       f"r_build = {surface.build_radius * 1e3:g} mm)")
    for column in ("alpha_max (deg)", "R (mm)", "r_s (mm)", "h_max (mm)", "v_max (cm/s)"):
        rows.add_column(column, justify="right")
    for row in table:
        rows.add_row(f"{row['alpha_max_deg']:g}", f"{row['R'] * 1e3:.1f}", f"{row['r_s'] * 1e3:.1f}",
                     f"{row['h_max'] * 1e3:.2f}", f"{row['v_max'] * 1e2:.1f}")
    console.print(rows)
    degrees = int(design.alpha_max_deg)
    minutes = (design.alpha_max_deg - degrees) * 60
    print_table(
        f"surface of {platform.name} ({surface.kind})",
        [
            ("alpha_max", f"{design.alpha_max_deg:.2f} ({degrees} deg {minutes:.0f}')", "deg"),
            ("R (flat radius)", design.flat_radius * 1e3, "mm"),
            ("r_s (rim radius)", design.rim_radius * 1e3, "mm"),
            ("r_build", design.build_radius * 1e3, "mm"),
            ("h_max (rim height at r_build = centre rise over the edge)", design.h_max * 1e3, "mm"),
            ("v_max (escape speed, eq. 2.10)", design.v_max * 1e2, "cm/s"),
            ("contained rise (contact reaches r_build)", design.contained_rise * 1e3, "mm"),
            ("v_contained (contact stays inside r_build)", design.v_contained * 1e2, "cm/s"),
            ("centre surface: radius r_s - r_b", (design.rim_radius - design.ball_radius) * 1e3, "mm"),
            ("centre surface: reach", design.centre_reach * 1e3, "mm"),
            ("slip-limit angle atan(mu_s (1+k)/k)", math.degrees(design.slip_limit), "deg"),
            ("climb height at the coils' 0.75 m/s (eq. 2.5)",
             float(climb_height(THESIS_EXIT_SPEED, design.inertia_factor)) * 1e3, "mm"),
            ("first design (r_s = 50 mm): reaches alpha_max at",
             summary["first_design_radius_at_alpha_max"] * 1e3, "mm"),
            ("first design: height there", summary["first_design_height_at_alpha_max"] * 1e3, "mm"),
            ("first design: centre rise to vertical", summary["first_design_h_max_centre"] * 1e3, "mm"),
        ],
    )
    if plot is not None:
        console.print(f"plot written to {plot}")


def _build_volume(text: str) -> tuple[float, float, float]:
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise MagmanError(f"--build-volume = {text!r}: must be three lengths in mm, e.g. 230,225,205") from None
    if len(values) != 3 or not all(math.isfinite(v) and v > 0 for v in values):
        raise MagmanError(f"--build-volume = {text!r}: must be three positive lengths in mm, e.g. 230,225,205")
    return values  # type: ignore[return-value]


def _wall(wall_mm: float) -> float:
    if not (math.isfinite(wall_mm) and 0 < wall_mm <= 20):
        raise MagmanError(f"--wall = {wall_mm}: must be a thickness in mm in (0, 20]")
    return wall_mm / 1000.0


def design_checks(platform, spec, build_volume_mm) -> list[dict]:
    """Design checks with status "pass", "warn" or "fail" and a one-line reason each (spec: a ShellSpec)."""
    from magman.geometry.parts import shell_section

    design = Design.from_platform(platform)
    surface = platform.surface
    checks: list[dict] = []

    def add(name, status, value, limit, unit, detail):
        checks.append({"check": name, "status": status, "value": value, "limit": limit, "unit": unit, "detail": detail})

    slip = math.degrees(design.slip_limit)
    add("slip limit", "pass" if design.alpha_max_deg <= slip else "fail", design.alpha_max_deg, slip, "deg",
        f"alpha_max vs atan(mu_s (1+k)/k) with mu_s = {design.static_friction:g}: steeper slopes make the ball slide")
    add("observed slip", "pass" if design.alpha_max_deg <= THESIS_OBSERVED_SLIP_ANGLE_DEG else "warn",
        design.alpha_max_deg, THESIS_OBSERVED_SLIP_ANGLE_DEG, "deg",
        "the thesis saw the ball lose rolling contact above about 30 deg on the first bowl")
    checks.extend(slide_onset_checks(platform))
    support = support_profile(surface)
    smallest_radius = smallest_curvature_radius(support, surface.flat_radius)
    for index, ball in enumerate(platform.balls):
        ok = ball.radius < smallest_radius
        add(f"ball {index} vs rim curvature", "pass" if ok else "fail", ball.radius, smallest_radius, "m",
            "the ball radius must stay below the smallest curvature radius of the rim (else the centre surface cusps)")
    if surface.kind != "flat":
        exit_climb = float(climb_height(THESIS_EXIT_SPEED, design.inertia_factor))
        add("rim height vs coil speed", "pass" if exit_climb <= design.h_max else "warn", design.h_max, exit_climb, "m",
            f"a ball at the coils' {THESIS_EXIT_SPEED} m/s (thesis eq. 2.4) climbs {exit_climb * 1e3:.1f} mm: "
            f"the controller must keep the flat speed below v_max = {design.v_max:.3f} m/s")
    polygons = shell_section(surface, spec)
    outer = 2 * max(float(np.max(p[:, 0])) for p in polygons)
    height = max(float(np.max(p[:, 1])) for p in polygons)
    footprint_ok = outer <= min(build_volume_mm[0], build_volume_mm[1])
    add("build volume (footprint)", "pass" if footprint_ok else "fail", outer, min(build_volume_mm[:2]), "mm",
        f"shell diameter with a {spec.wall * 1e3:g} mm wall vs the build plate")
    add("build volume (height)", "pass" if height <= build_volume_mm[2] else "fail", height, build_volume_mm[2], "mm",
        "shell height above the underside of the flat (feet under the bosses excluded)")
    hole_rho = float(np.hypot(*spec.hole_centres[0]))
    boss_ok = hole_rho + spec.boss_diameter / 2 <= support.rho_max
    add("mounting bosses inside the shell", "pass" if boss_ok else "fail", hole_rho + spec.boss_diameter / 2,
        float(support.rho_max), "m",
        f"hole square {spec.hole_square * 1e3:g} mm, bosses {spec.boss_diameter * 1e3:g} mm")
    return checks


def slide_onset_checks(platform) -> list[dict]:
    """The slide onset of the design from the plant's own rolling model (magman.dynamics.onset)."""
    from magman.dynamics.onset import slide_onset

    onset = slide_onset(platform)
    checks = []
    if platform.surface.kind != "flat":
        if onset.rim_rho is None:
            checks.append({"check": "slide onset on the rim", "status": "pass", "value": platform.surface.alpha_max_deg
                           if platform.surface.alpha_max_deg is not None else math.degrees(onset.limit_angle),
                           "limit": math.degrees(onset.limit_angle), "unit": "deg",
                           "detail": "a ball at rest rolls everywhere on the rim (the model's friction demand "
                                     f"stays below mu_s = {onset.static_friction:g})"})
        else:
            checks.append({"check": "slide onset on the rim", "status": "fail",
                           "value": math.degrees(onset.rim_angle), "limit": math.degrees(onset.limit_angle),
                           "unit": "deg",
                           "detail": f"a ball at rest slides from rho = {1e3 * onset.rim_rho:.1f} mm (centre "
                                     f"{1e3 * onset.rim_height:.1f} mm up) where the slope reaches "
                                     f"{math.degrees(onset.rim_angle):.1f} deg"})
    checks.append({"check": "coil force at slide onset", "status": "pass" if onset.coil_ratio <= 1.0 else "fail",
                   "value": onset.coil_force, "limit": onset.slide_force, "unit": "N",
                   "detail": f"one coil fully on pulls {onset.coil_force:.3g} N at {1e3 * onset.coil_distance:.1f} mm "
                             f"from its axis; there the ball would slide from {onset.slide_force:.3g} N "
                             f"(friction demand {onset.coil_ratio:.2f} of mu_s N, 3-D coil law)"})
    return checks


@surface_app.command("check")
def check_command(
    source: str = typer.Argument(None, help="Preset name or platform TOML file (default: --preset)."),
    preset: str = typer.Option("filip2015", "--preset", "-p", help="Preset name or platform TOML file."),
    wall_mm: float = typer.Option(2.0, "--wall", callback=checked("wall-mm"), help="Shell wall thickness (mm)."),
    build_volume: str = typer.Option(",".join(f"{v:g}" for v in ULTIMAKER2_BUILD_VOLUME_MM), "--build-volume",
                                     help="Printer build volume x,y,z (mm)."),
    rim_radius: float = typer.Option(None, "--rs", callback=checked("rim-radius"),
                                     help="Rim arc radius r_s (m) instead of the platform's, e.g. "
                                     "0.05 for the thesis's first bowl."),
    json_output: bool = typer.Option(False, "--json", help="Print the checks as JSON."),
) -> None:
    """Design checks: slip limit and slide onset, ball vs rim curvature, build volume. Exit 1 if one fails."""
    from magman.geometry.parts import ShellSpec

    platform = _platform(source or preset, rim_radius=rim_radius)
    spec = ShellSpec(wall=_wall(wall_mm))
    checks = design_checks(platform, spec, _build_volume(build_volume))
    failed = any(c["status"] == "fail" for c in checks)
    if json_output:
        print_json({"platform": platform.name, "ok": not failed, "checks": checks})
    else:
        from .output import titled_table

        table = titled_table(f"surface checks of {platform.name}")
        for column in ("check", "status", "value", "limit", "unit", "why"):
            table.add_column(column)
        colours = {"pass": "green", "warn": "yellow", "fail": "red"}
        for c in checks:
            # lengths in mm for people (the JSON keeps each check's own unit field)
            scale, unit = (1e3, "mm") if c["unit"] == "m" else (1.0, c["unit"])
            table.add_row(c["check"], f"[{colours[c['status']]}]{c['status']}[/]", f"{c['value'] * scale:.4g}",
                          f"{c['limit'] * scale:.4g}", unit, c["detail"])
        console.print(table)
    if failed:
        raise SystemExit(1)


@surface_app.command("export")
def export_command(
    out: Path = typer.Option(..., "--out", "-o", help="Folder for the STL files (created)."),
    preset: str = typer.Option("filip2015", "--preset", "-p", help="Preset name or platform TOML file."),
    wall_mm: float = typer.Option(2.0, "--wall", callback=checked("wall-mm"),
                                  help="Shell wall thickness along the normal (mm)."),
    link_length_mm: float = typer.Option(25.0, "--link-length", callback=checked("link-mm"),
                                         help="Peg centre distance of the link (mm)."),
    pegs: str = typer.Option("opposite", "--pegs",
                             help="Link pegs on 'opposite' faces (thesis joint) or the 'same' face."),
    build_volume: str = typer.Option(",".join(f"{v:g}" for v in ULTIMAKER2_BUILD_VOLUME_MM), "--build-volume",
                                     help="Printer build volume x,y,z (mm)."),
    json_output: bool = typer.Option(False, "--json", help="Print the part reports as JSON."),
) -> None:
    """Write binary STL files (mm): surface_shell.stl (with 4 blind mounting holes) and link.stl.

    Reports each part's bounding box against the build volume and its largest overhang (angle of downward faces \
from the vertical). Exit status 1 if a part does not fit.
    """
    from magman.geometry.mesh import print_report
    from magman.geometry.parts import LinkSpec, ShellSpec, build_link, build_shell, export_stl

    platform = config.load(preset)
    volume = _build_volume(build_volume)
    if not (math.isfinite(link_length_mm) and link_length_mm > 0):
        raise MagmanError(f"--link-length = {link_length_mm}: must be a positive length in mm")
    spec = ShellSpec(wall=_wall(wall_mm))
    link_spec = LinkSpec(centre_distance=link_length_mm / 1000.0, pegs=pegs)  # type: ignore[arg-type]
    shell = build_shell(platform.surface, spec)
    link = build_link(link_spec)
    out.mkdir(parents=True, exist_ok=True)
    parts = {}
    for name, mesh in (("surface_shell", shell.mesh), ("link", link)):
        path = out / f"{name}.stl"
        export_stl(mesh, path)
        parts[name] = {"file": str(path), **print_report(mesh, volume).as_dict()}
    parts["surface_shell"]["hole_roof_mm"] = shell.roof_mm
    parts["surface_shell"]["plate_offset_mm"] = -shell.plate_z_mm
    fits = all(p["fits_build_volume"] for p in parts.values())
    if json_output:
        print_json({"platform": platform.name, "wall_mm": wall_mm, "fits": fits, "parts": parts})
    else:
        for name, report in parts.items():
            print_table(
                f"{name} -> {report['file']}",
                [
                    ("bounding box", " x ".join(f"{v:.1f}" for v in report["extents_mm"]), "mm"),
                    ("build volume", " x ".join(f"{v:g}" for v in report["build_volume_mm"]), "mm"),
                    ("fits", "yes" if report["fits_build_volume"] else "NO", ""),
                    ("largest overhang (from vertical)", report["max_overhang_deg"], "deg"),
                    ("largest overhang of sloped faces", report["max_sloped_overhang_deg"], "deg"),
                    ("horizontal ceilings (bridged)", report["ceiling_area_mm2"], "mm^2"),
                    ("downward area steeper than 45 deg (needs support)", report["support_area_mm2"], "mm^2"),
                    ("volume", report["volume_mm3"] / 1000.0, "cm^3"),
                    ("triangles", report["triangles"], ""),
                    ("watertight / consistent winding", f"{report['watertight']} / {report['winding_consistent']}", ""),
                ],
            )
    if not fits:
        raise SystemExit(1)
