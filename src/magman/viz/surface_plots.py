"""Surface design figures: profile and slope angle of the current and the first design (thesis Fig. 2.1)."""

from __future__ import annotations

import math

import numpy as np
from matplotlib.figure import Figure

from magman.geometry.design import FIRST_DESIGN_RIM_RADIUS, THESIS_OBSERVED_SLIP_ANGLE_DEG, Design
from magman.geometry.profiles import ArcRimProfile, support_profile


def first_design_profile(flat_radius: float) -> ArcRimProfile:
    """The rejected first bowl: an r_s = 50 mm arc up to (just short of) its vertical point."""
    return ArcRimProfile(flat_radius, FIRST_DESIGN_RIM_RADIUS, flat_radius + FIRST_DESIGN_RIM_RADIUS * (1 - 1e-9))


def plot_design_comparison(surface, design: Design, samples: int = 600):
    """Figure with (a) the support profiles z(rho) and (b) their slope angles, in mm and degrees.

    ``surface`` is a :class:`magman.config.Surface`; ``design`` its :class:`Design` (for the labels).
    """
    current = support_profile(surface)
    first = first_design_profile(float(surface.flat_radius))
    # A bare Figure (no pyplot): no global backend state, savefig works headless.
    fig = Figure(figsize=(11, 4.2))
    ax_profile, ax_angle = fig.subplots(1, 2)
    for profile, label, style in (
        (first, f"first design, r_s = {FIRST_DESIGN_RIM_RADIUS * 1e3:.1f} mm", "--"),
        (current, f"current design ({surface.kind}, r_s = {design.rim_radius * 1e3:.1f} mm)", "-"),
    ):
        rho = np.linspace(0.0, profile.rho_max, samples)
        ax_profile.plot(rho * 1e3, profile.height(rho) * 1e3, style, label=label)
        ax_angle.plot(rho * 1e3, np.degrees(profile.slope_angle(rho)), style, label=label)
    ax_angle.axhline(design.alpha_max_deg, color="grey", lw=0.8)
    ax_angle.axhline(THESIS_OBSERVED_SLIP_ANGLE_DEG, color="red", lw=0.8, ls=":",
                     label=f"ball slid above ~{THESIS_OBSERVED_SLIP_ANGLE_DEG:.0f} deg (thesis)")
    reach = design.first_design().radius_at_angle(design.alpha_max)
    if math.isfinite(reach):
        ax_angle.plot([reach * 1e3], [design.alpha_max_deg], "ko", ms=4)
        ax_angle.annotate(f"first design reaches {design.alpha_max_deg:.1f} deg at {reach * 1e3:.0f} mm",
                          (reach * 1e3, design.alpha_max_deg), textcoords="offset points", xytext=(-150, 12))
    ax_profile.set(xlabel="rho (mm)", ylabel="z (mm)", title="(a) surface profile")
    ax_angle.set(xlabel="rho (mm)", ylabel="slope angle alpha (deg)", title="(b) angle of inclination", ylim=(0, 92))
    ax_profile.set_aspect("equal", adjustable="datalim")
    for ax in (ax_profile, ax_angle):
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    return fig
