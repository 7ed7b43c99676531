"""Thesis chapter 4 figures: the homography's error on the rim (Fig. 4.1), its eq. 4.8 correction
(Fig. 4.2), and what the thesis could not show: the exact ray cast for any camera pose.

All geometry comes from :mod:`magman.vision` (camera model, ray cast, thesis correction); this
module only samples and draws.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from magman.geometry import centre_profile, support_profile
from magman.vision import CameraModel, cast_to_plane, cast_to_surface, thesis_rim_correction

from .style import legend_above


def rim_errors(platform, camera: CameraModel | None = None, samples: int = 200, azimuth: float = 0.0) -> dict:
    """Errors (m) along a meridian at ``azimuth`` of: plane homography, homography + eq. 4.8, exact ray cast.

    Returns a dict of arrays: rho (true centre radius), true (n, 3), plane (n, 3) (homography:
    the ray meets z = 0), thesis (n, 3) (eq. 4.8 with the camera assumed on the axis at its
    height), exact (n, 3) (ray cast onto the centre surface), and the error norms of each.
    """
    camera = camera or CameraModel.from_config(platform.camera)
    profile = centre_profile(platform.surface, platform.ball.radius)
    rho = np.linspace(0.0, profile.rho_max * 0.999, samples)
    xy = np.column_stack([rho * np.cos(azimuth), rho * np.sin(azimuth)])
    true = profile.point_xy(xy)
    pixels = camera.project(true)
    plane = cast_to_plane(camera, pixels)
    thesis = thesis_rim_correction(plane[:, :2], profile, camera_height=float(camera.centre[2]))
    exact = cast_to_surface(camera, pixels, profile)
    result = {"rho": rho, "true": true, "plane": plane, "thesis": thesis, "exact": exact}
    for name in ("plane", "thesis", "exact"):
        result[f"{name}_error"] = np.linalg.norm(result[name] - true, axis=-1)
        result[f"{name}_horizontal"] = np.linalg.norm(result[name][:, :2] - true[:, :2], axis=-1)
    return result


def misaligned_camera(platform, offset: float = 0.01, tilt_deg: float = 2.0) -> CameraModel:
    """The preset camera moved sideways by ``offset`` (m) and tilted by ``tilt_deg`` about the y axis."""
    camera = CameraModel.from_config(platform.camera)
    eye = camera.centre + np.array([offset, 0.0, 0.0])
    target = np.array([offset + eye[2] * np.tan(np.radians(tilt_deg)), 0.0, 0.0])
    k = camera.K
    return CameraModel.look_at(eye, target, up=(0.0, 1.0, 0.0), focal=float(k[0, 0]), resolution=camera.resolution)


def figure_4_1(platform) -> tuple[Figure, str]:
    """Reprojection error of the ball centre by the plane homography (thesis Fig. 4.1)."""
    camera = CameraModel.from_config(platform.camera)
    data = rim_errors(platform, camera, samples=400)
    support = support_profile(platform.surface)
    fig = Figure(figsize=(11, 4.8), layout="constrained")
    ax_scene, ax_error = fig.subplots(1, 2)
    rho_s = np.linspace(0, support.rho_max, 300)
    ax_scene.plot(rho_s * 1e3, (support.height(rho_s) - platform.ball.radius) * 1e3, "k-", lw=1,
                  label="support surface")
    ax_scene.plot(data["rho"] * 1e3, data["true"][:, 2] * 1e3, "b-", lw=1, label="ball-centre surface")
    picks = np.searchsorted(data["rho"], np.linspace(platform.surface.flat_radius + 0.005, data["rho"][-1], 7))
    for i in picks:
        t, m = data["true"][i], data["plane"][i]
        ax_scene.annotate("", xy=(np.hypot(*m[:2]) * 1e3, m[2] * 1e3), xytext=(data["rho"][i] * 1e3, t[2] * 1e3),
                          arrowprops=dict(arrowstyle="->", color="red", lw=1.2))
    ax_scene.plot([], [], "r-", label="true -> homography")
    ax_scene.set(xlabel="rho (mm)", ylabel="z (mm), world (0 = ball centre on the flat)",
                 title="(a) reprojection error, camera on the axis")
    ax_scene.set_aspect("equal", adjustable="datalim")
    ax_error.plot(data["rho"] * 1e3, data["plane_horizontal"] * 1e3, label="horizontal |rho_hat - rho|")
    ax_error.plot(data["rho"] * 1e3, np.abs(data["plane"][:, 2] - data["true"][:, 2]) * 1e3,
                  label="vertical (height lost)")
    ax_error.plot(data["rho"] * 1e3, data["plane_error"] * 1e3, "k--", label="total")
    ax_error.set(xlabel="rho (mm)", ylabel="error (mm)", title="(b) homography error (eqs. 4.3-4.4)")
    ax_error.axvline(platform.surface.flat_radius * 1e3, color="grey", lw=0.8, label="edge of the flat")
    for ax in (ax_scene, ax_error):
        ax.grid(True, alpha=0.3)
        ax.title.set_fontsize(10)
        legend_above(ax, ncol=2, fontsize=8)
    rim = data["rho"] > platform.surface.flat_radius
    caption = (
        f"Thesis Fig. 4.1: the plane homography's error for a ball centre on the rim, camera on the axis "
        f"{camera.centre[2] * 1e3:.0f} mm above the ball-centre plane (z0 = 40 cm above the printed flat). "
        f"Horizontal error up to {data['plane_horizontal'][rim].max() * 1e3:.2f} mm, total (with the lost height) "
        f"up to {data['plane_error'][rim].max() * 1e3:.2f} mm at rho = {data['rho'][-1] * 1e3:.1f} mm; "
        "zero on the flat."
    )
    return fig, caption


def figure_4_2(platform) -> tuple[Figure, str]:
    """The eq. 4.8 correction (thesis Fig. 4.2) and the exact ray cast, on the axis and misaligned."""
    axis_camera = CameraModel.from_config(platform.camera)
    tilted = misaligned_camera(platform)
    on_axis = rim_errors(platform, axis_camera, samples=400)
    off_axis = rim_errors(platform, tilted, samples=400)
    fig = Figure(figsize=(11, 4.8), layout="constrained")
    ax_axis, ax_tilt = fig.subplots(1, 2)
    floor = 1e-7  # mm, for the log axis: smaller errors are drawn on it (and the legend says so)
    for ax, data, title in (
        (ax_axis, on_axis, "(a) camera on the axis (thesis assumption)"),
        (ax_tilt, off_axis, "(b) camera 10 mm off the axis, tilted 2 deg"),
    ):
        ax.semilogy(data["rho"] * 1e3, np.maximum(data["plane_error"] * 1e3, floor), label="homography")
        ax.semilogy(data["rho"] * 1e3, np.maximum(data["thesis_error"] * 1e3, floor), label="homography + eq. 4.8")
        ax.semilogy(data["rho"] * 1e3, np.maximum(data["exact_error"] * 1e3, floor), lw=2.5,
                    label=f"exact ray cast (< {floor:g} mm: on the axis)")
        ax.axvline(platform.surface.flat_radius * 1e3, color="grey", lw=0.8, label="edge of the flat")
        ax.set(xlabel="rho (mm)", ylabel="3-D error of the ball centre (mm)", title=title, ylim=(0.7 * floor, 30))
        ax.title.set_fontsize(10)
        ax.grid(True, which="both", alpha=0.3)
        legend_above(ax, ncol=2, fontsize=8)
    rim = on_axis["rho"] > platform.surface.flat_radius
    caption = (
        "Thesis Fig. 4.2 and beyond: error of the reconstructed ball centre along a meridian. On the axis the "
        f"eq. 4.8 line-torus correction is exact (max {on_axis['thesis_error'][rim].max() * 1e3:.1e} mm), as is the "
        f"ray cast ({on_axis['exact_error'].max() * 1e3:.1e} mm); the homography alone errs by up to "
        f"{on_axis['plane_error'][rim].max() * 1e3:.2f} mm. With the camera 10 mm off the axis and tilted 2 deg the "
        f"homography errs by up to {np.nanmax(off_axis['plane_error']) * 1e3:.2f} mm and eq. 4.8 (which assumes the "
        f"axis) by up to {np.nanmax(off_axis['thesis_error'][rim]) * 1e3:.2f} mm on the rim, while the exact ray "
        f"cast through the calibrated camera stays at {np.nanmax(off_axis['exact_error']) * 1e3:.1e} mm."
    )
    return fig, caption


def figure_blob_bias(platform) -> tuple[Figure, str]:
    """The perspective offset between a ball's blob centroid and its centre's image, and its world effect."""
    camera = CameraModel.from_config(platform.camera)
    profile = centre_profile(platform.surface, platform.ball.radius)
    # Up to where the blob centroid's ray still meets the surface (it lies outward of the centre).
    rho = np.linspace(0.0, profile.rho_max * 0.98, 200)
    true = profile.point_xy(np.column_stack([rho, np.zeros_like(rho)]))
    blob = camera.sphere_image_centre(true, platform.ball.radius)
    offset = np.linalg.norm(blob - camera.project(true), axis=-1)
    naive = np.linalg.norm(cast_to_surface(camera, blob, profile) - true, axis=-1)
    corrected = np.linalg.norm(cast_to_surface(camera, blob, profile, ball_radius=platform.ball.radius) - true, axis=-1)
    fig = Figure(figsize=(10, 4.2), layout="constrained")
    ax_image, ax_world = fig.subplots(1, 2, sharex=True)
    ax_image.plot(rho * 1e3, offset, color="C0")
    ax_image.set(xlabel="rho (mm)", ylabel="blob centroid - image of the centre (px)",
                 title="(a) offset in the image")
    ax_world.plot(rho * 1e3, naive * 1e3, color="C1", label="casting the centroid")
    ax_world.plot(rho * 1e3, corrected * 1e3, color="C2", label="with the perspective correction")
    ax_world.set(xlabel="rho (mm)", ylabel="world error of the ball centre (mm)", title="(b) error in the world")
    for ax in (ax_image, ax_world):
        ax.grid(True, alpha=0.3)
        ax.title.set_fontsize(10)
    legend_above(ax_world, ncol=2, fontsize=8)
    fig.suptitle("Perspective offset of a sphere's image", fontsize=11)
    caption = (
        f"A sphere's image is an ellipse whose centroid lies outward of the centre's image: {offset.max():.2f} px at "
        f"the rim for the {platform.ball.radius * 1e3:.0f} mm ball. Casting the centroid's ray errs by up to "
        f"{np.nanmax(naive) * 1e3:.3f} mm; cast_to_surface(..., ball_radius=r) removes it "
        f"({np.nanmax(corrected) * 1e3:.1e} mm)."
    )
    return fig, caption


def write_thesis_ch4(platform, out: str | Path, progress=None) -> list[Path]:
    """Write fig4_1, fig4_2 and fig4_blob_bias as PNG with a caption .txt each; returns the paths.

    ``progress(fraction)`` after each figure.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    figures = (("fig4_1_homography_error", figure_4_1), ("fig4_2_correction", figure_4_2),
               ("fig4_blob_bias", figure_blob_bias))
    for index, (name, make) in enumerate(figures):
        fig, caption = make(platform)
        if progress is not None:
            progress((index + 1) / len(figures))
        png = out / f"{name}.png"
        fig.savefig(png, dpi=130)
        (out / f"{name}.txt").write_text(caption + "\n")
        written += [png, out / f"{name}.txt"]
    return written
