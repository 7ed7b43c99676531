"""The thesis's result figures that compare with measurement, reproduced on simulated "measured" runs.

* Fig. 3.4 (``thesis-ch3``): model verification. A release on the rim, uncontrolled, on a hidden
  realistic plant (other drag, tilt and bump pattern than the configuration says; camera noise and
  latency), measured by the simulated camera; then ``magman verify`` with 2 s windows.
* Fig. 5.4 (``thesis-ch5``): the reference oscillation: the ideal model's x(t) from the centre at
  24 cm/s and the triangle the reference tracking follows.
* Fig. 5.6 (``thesis-ch5``): experiments: the uncontrolled response to an initial displacement,
  reference tracking with the thesis's Tab. 5.1 gains, reference tracking with the tuned gains,
  natural oscillations with the thesis's push; positions with the reference and coil activity.
* Fig. 4.4 (``thesis-ch4``): detections against automated annotations (Hough circles, the
  thesis's ``imfindcircles``) on rendered frames of a moving ball, and the error vectors.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure

from magman import config

#: The hidden plant of the simulated "measured" runs (what the configuration does not know).
HIDDEN_PLANT = {"viscous_drag": 0.13, "tilt_deg": 0.3, "tilt_azimuth_deg": 100.0, "seed": 7}
CAMERA_NOISE = 3e-4


def _save(figure: Figure, caption: str, out: Path, name: str) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    png = out / f"{name}.png"
    figure.savefig(png, dpi=110)
    plt.close(figure)
    text = out / f"{name}.txt"
    text.write_text(caption + "\n")
    return [png, text]


def measured_free_run(platform, start, duration: float, *, seed: int = 0):
    """A :class:`~magman.identify.MeasuredLog` of an uncontrolled run on the hidden plant (coils off).

    The hidden plant is ``platform`` with :data:`HIDDEN_PLANT`; the camera averages each frame over
    its exposure (the identification's camera model, the same as the loop's), adds 0.3 mm noise,
    and delivers it the configured latency after the exposure start.
    """
    from magman.dynamics import simulate
    from magman.identify.log import MeasuredLog
    from magman.identify.simulation import camera_means
    from magman.identify.windows import Windows

    truth = config.replace(platform, plant={k: v for k, v in HIDDEN_PLANT.items()})
    dt = 1.0 / platform.rates.plant
    run = simulate(truth, np.atleast_2d(start), duration, plant="realistic", engine="fast", dt=dt)
    states = run.states[:, 0, :]
    tick = 1.0 / platform.rates.control
    steps = platform.plant_steps_per_control
    ticks = int((len(states) - 1) // steps)
    exposure, latency = platform.camera.exposure, platform.camera.latency
    starts = np.arange(0.0, ticks * tick - latency - exposure, 1.0 / platform.camera.rate)
    arrival = starts + latency
    windows = Windows(tick, ticks, steps, exposure, latency, (latency, latency), np.zeros(1), np.zeros(1, int),
                      np.zeros((1, ticks, platform.coils.count)), np.zeros(len(arrival), int), arrival,
                      np.zeros((len(arrival), 2)))
    trajectories = states[: ticks * steps + 1, None, :4]
    means = camera_means(windows, trajectories, latency)
    means += np.random.default_rng(seed).normal(0.0, CAMERA_NOISE, means.shape)
    t = np.arange(ticks) * tick
    log = MeasuredLog(platform, t, np.zeros((ticks, platform.coils.count)), arrival, means, source="simulated")
    log.truth = {"t": run.t, "states": states}
    return log


def figure_3_4(platform) -> tuple[Figure, str]:
    from magman.identify import verify
    from magman.viz.identify_figures import plot_verification

    start = np.array([0.085, 0.004, 0.0, 0.0, 0.0])  # released on the rim, as in the thesis
    log = measured_free_run(platform, start, 12.0)
    check = verify([log], window=2.0, estimate_frames=5)
    figure = plot_verification(check, windows=[0, 2])
    caption = (f"Fig. 3.4: model verification. A ball released at rest on the rim (x = 85 mm) of a simulated "
               f"platform whose drag ({HIDDEN_PLANT['viscous_drag']} kg/s), tilt ({HIDDEN_PLANT['tilt_deg']} deg) and "
               f"bump pattern differ from the configuration, measured with 0.3 mm camera noise. Each 2 s window "
               f"starts the exact model (configured parameters) from the state estimated from its first 5 frames. "
               f"RMS error over the later frames: {1e3 * check.rms[0]:.2f} mm and {1e3 * check.rms[2]:.2f} mm in "
               f"the two windows shown, {1e3 * check.overall_rms:.2f} mm over all {check.windows.count} windows. "
               f"As in the thesis, the paths agree over the first flat crossing and part where the unmodelled "
               f"tilt and bumps turn the real ball. `magman verify RUN --plot` draws this for a measured run.")
    return figure, caption


def figure_5_4(platform) -> tuple[Figure, str]:
    from magman.control.oscillation import ReferenceOscillation
    from magman.dynamics import simulate

    speed = 0.24
    run = simulate(platform, np.array([[0.0, 0.0, speed, 0.0, 0.0]]), 4.0, plant="ideal", engine="fast")
    x = run.states[:, 0, 0]
    controller = ReferenceOscillation(platform, speed, 0.0)
    reference = np.array([controller.reference(float(t))[0] for t in run.t])
    figure = Figure(figsize=(8, 3.8), layout="constrained")
    ax = figure.subplots()
    ax.plot(run.t, 1e3 * x, label="model, v_x(0) = 24 cm/s from the centre")
    ax.plot(run.t, 1e3 * reference, "--", label="piece-wise linear reference (slope 24 cm/s, same period)")
    ax.axhline(1e3 * platform.surface.flat_radius, color="0.7", lw=0.8)
    ax.axhline(-1e3 * platform.surface.flat_radius, color="0.7", lw=0.8)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("x (mm)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower left")
    ax.set_title("Fig. 5.4: linear approximation of the trajectory used as the reference of PID_x", fontsize=10)
    period = controller.oscillation_period
    caption = (f"Fig. 5.4: x(t) of the ideal exact model started at the centre with 24 cm/s (grey lines: the flat's "
               f"edge at +-{1e3 * platform.surface.flat_radius:.0f} mm) and the triangle reference of "
               f"oscillate-reference: slope 24 cm/s, period {period:.3f} s, amplitude "
               f"{1e3 * speed * period / 4:.1f} mm; the model's largest |x| is {1e3 * np.abs(x).max():.1f} mm.")
    return figure, caption


def _experiment_rows(platform, duration: float):
    from magman.loop.runner import PlantMismatch
    from magman.loop.scenarios import reference_positions, run_scenario

    rows = []
    free = measured_free_run(platform, np.array([0.0, 0.0, 0.0, 0.0, 0.0]) + np.array([0.075, 0, 0, 0, 0]), duration)
    rows.append(("(a, b) response to an initial displacement (coils off)", free.truth["t"], free.truth["states"][:, :2],
                 None, None))
    mismatch = PlantMismatch(b=HIDDEN_PLANT["viscous_drag"], tilt_deg=HIDDEN_PLANT["tilt_deg"],
                             tilt_azimuth_deg=HIDDEN_PLANT["tilt_azimuth_deg"])
    thesis = config.replace(platform, controller={"gains": "thesis", "oscillation": "thesis"})
    for label, name, setting in (("(c, d) reference tracking, thesis Tab. 5.1 gains", "oscillate-reference", thesis),
                                 ("(e, f) reference tracking, tuned gains", "oscillate-reference", platform),
                                 ("(g, h) natural oscillations, the thesis's push F_m", "oscillate-natural", thesis)):
        result = run_scenario(name, setting, duration=duration, seed=1, mismatch=mismatch)
        plant = result.record.channels["plant"]
        coils = result.record.channels["coils"]
        activity = np.mean(np.column_stack([coils[k] for k in coils if k != "t"]), axis=1)
        rows.append((label, plant["t"], np.column_stack([plant["x"], plant["y"]]),
                     reference_positions(result.task, plant["t"]), (coils["t"], activity)))
    return rows


def figure_5_6(platform, duration: float = 15.0) -> tuple[Figure, str]:
    rows = _experiment_rows(platform, duration)
    figure = Figure(figsize=(12, 13), layout="constrained")
    axes = figure.subplots(len(rows), 2, width_ratios=[2.2, 1])
    notes = []
    for row, (label, t, p, reference, coils) in enumerate(rows):
        ax = axes[row, 0]
        ax.plot(t, 1e3 * p[:, 0], color="C0", label="x")
        ax.plot(t, 1e3 * p[:, 1], color="C3", label="y")
        if reference is not None:
            ax.plot(t, 1e3 * reference[:, 0], "--", color="C0", lw=0.8, label="x reference")
        ax.set_ylabel("position (mm)")
        ax.set_title(label, fontsize=9)
        ax.grid(alpha=0.3)
        if coils is not None:
            twin = ax.twinx()
            twin.fill_between(coils[0], coils[1], color="C2", alpha=0.25, step="post", label="coil activity")
            twin.set_ylim(0, max(0.6, 2.5 * float(coils[1].max())))
            twin.set_ylabel("mean excitation", fontsize=8)
            twin.legend(fontsize=7, loc="lower right")
        ax.legend(fontsize=7, loc="upper right", ncol=3)
        cross = float(np.sqrt(np.mean(p[t > 6.0, 1] ** 2))) if np.any(t > 6.0) else float("nan")
        notes.append(f"{label}: y RMS after 6 s {1e3 * cross:.1f} mm" +
                     (f", coil mean {float(coils[1].mean()):.3f}" if coils is not None else ""))
        ax = axes[row, 1]
        angle = np.linspace(0, 2 * np.pi, 200)
        radius = 1e3 * platform.surface.flat_radius
        ax.plot(radius * np.cos(angle), radius * np.sin(angle), color="0.7", lw=0.8, ls="--")
        ax.plot(1e3 * p[:, 0], 1e3 * p[:, 1], lw=0.7)
        ax.set_aspect("equal")
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
    axes[-1, 0].set_xlabel("t (s)")
    figure.suptitle("Fig. 5.6: experiments with one ball (simulated platform with hidden drag, tilt and bumps)",
                    fontsize=10)
    caption = ("Fig. 5.6: oscillation experiments on a simulated 'measured' platform (drag 0.13 kg/s, tilt 0.3 deg, "
               "0.2 mm bumps, camera noise 0.3 mm, 26 ms latency), seed 1, " + f"{duration:g} s each. "
               + "; ".join(notes) + ".")
    return figure, caption


def figure_4_4(platform, frames: int = 60) -> tuple[Figure, str]:
    from magman.geometry import centre_profile
    from magman.vision import BallTracker, CameraModel, Renderer
    from magman.vision.annotate import hough_annotate

    camera = CameraModel.from_config(platform.camera)
    profile = centre_profile(platform.surface, platform.ball.radius)
    renderer = Renderer(camera, platform.surface, platform.ball.radius, seed=3)
    pixel_radius = float(camera.sphere_pixel_radius(np.zeros(3), platform.ball.radius))
    tracker = BallTracker(["blue"], expected_radius=pixel_radius)
    mm_per_px = 1e3 * platform.camera.t[2] / platform.camera.K[0][0]
    angle = np.linspace(0, 2 * np.pi, frames, endpoint=False)
    path = np.column_stack([0.04 * np.cos(angle), 0.03 * np.sin(2 * angle)])  # a moving ball on the flat
    velocity = np.column_stack([-0.04 * np.sin(angle), 0.06 * np.cos(2 * angle)]) * 2 * np.pi / 3.0
    kept = []
    examples = []
    for n in range(frames):
        centre = profile.point_xy(path[n][None])
        frame = renderer.render(centre, ["blue"], velocities=np.column_stack([velocity[n][None], [0.0]]))
        annotation = hough_annotate(frame.image, (0.8 * pixel_radius, 1.2 * pixel_radius))
        found = tracker.detect(frame.image)
        if not len(annotation) or not found:
            continue
        a = annotation[0]
        d = found[0]
        kept.append((a[0], a[1], d.u - a[0], d.v - a[1]))
        if len(examples) < 2 and n in (5, 25):
            examples.append((frame.image, a, d))
    data = np.array(kept)
    figure = Figure(figsize=(12, 9), layout="constrained")
    axes = figure.subplots(2, 2)
    for k, (image, a, d) in enumerate(examples):
        ax = axes[0, k]
        ax.imshow(image[:, :, ::-1])
        ax.add_patch(plt.Circle((a[0], a[1]), a[2], fill=False, color="yellow", lw=1.0))
        ax.plot(a[0], a[1], "+", color="yellow", ms=10, label="annotation (Hough circle)")
        ax.plot(d.u, d.v, "x", color="red", ms=8, label="detection")
        ax.set_title(f"({'ab'[k]}) annotation and detection", fontsize=9)
        ax.legend(fontsize=7, loc="lower right")
        ax.axis("off")
    if examples:
        image, a, d = examples[0]
        ax = axes[1, 0]
        half = int(2 * pixel_radius)
        u0, v0 = int(a[0]), int(a[1])
        ax.imshow(image[max(v0 - half, 0):v0 + half, max(u0 - half, 0):u0 + half, ::-1],
                  extent=(u0 - half, u0 + half, v0 + half, v0 - half))
        ax.add_patch(plt.Circle((a[0], a[1]), a[2], fill=False, color="yellow", lw=1.0))
        ax.plot(a[0], a[1], "+", color="yellow", ms=12)
        ax.plot(d.u, d.v, "x", color="red", ms=10)
        ax.set_title("(c) close-up: highlight and shading move the colour blob", fontsize=9)
    ax = axes[1, 1]
    if len(data):
        error_mm = data[:, 2:] * mm_per_px
        ax.quiver(data[:, 0], data[:, 1], data[:, 2], data[:, 3], angles="xy", scale_units="xy", scale=0.05,
                  width=0.003)
        ax.invert_yaxis()
        ax.set_aspect("equal")
        ax.set_xlabel("u (px)")
        ax.set_ylabel("v (px)")
        mean = error_mm.mean(axis=0)
        ax.set_title(f"(d) error vectors detection - annotation (x20), {len(data)} frames: mean "
                     f"({mean[0]:+.2f}, {mean[1]:+.2f}) mm", fontsize=9)
    caption = (f"Fig. 4.4: automated annotation (OpenCV Hough circles, the counterpart of the thesis's imfindcircles) "
               f"against the colour-blob detection of magman's tracker on {frames} rendered frames of a moving blue "
               f"ball; {len(data)} frames with both. Mean error "
               f"({float(error_mm.mean(axis=0)[0]):+.2f}, {float(error_mm.mean(axis=0)[1]):+.2f}) mm, RMS "
               f"{float(np.sqrt(np.mean(np.sum(error_mm ** 2, axis=1)))):.2f} mm (at {mm_per_px:.2f} mm/px on the "
               f"flat); the thesis measured (-0.05, 0.54) mm on its real frames." if len(data) else
               "Fig. 4.4: no frame had both an annotation and a detection.")
    return figure, caption


def write_ch3(platform, out) -> list[Path]:
    figure, caption = figure_3_4(platform)
    return _save(figure, caption, Path(out), "fig3_4_verification")


def write_ch4(platform, out) -> list[Path]:
    figure, caption = figure_4_4(platform)
    return _save(figure, caption, Path(out), "fig4_4_annotation_errors")


def write_ch5(platform, out) -> list[Path]:
    written = []
    for name, make in (("fig5_4_reference", figure_5_4), ("fig5_6_experiments", figure_5_6)):
        figure, caption = make(platform)
        written += _save(figure, caption, Path(out), name)
    return written
