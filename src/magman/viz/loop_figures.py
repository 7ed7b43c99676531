"""Closed-loop figures: the summary of one run and the thesis chapter-5 figures (5.3, 5.5)."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from .style import legend_above


def _flat_circle(ax, radius_mm: float, **style) -> None:
    angle = np.linspace(0, 2 * np.pi, 200)
    ax.plot(radius_mm * np.cos(angle), radius_mm * np.sin(angle), **style)


def plot_run_summary(record, platform, *, title: str = "", reference=None, metrics=None) -> Figure:
    """One run at a glance: x, y and speed vs t; the path in the plane; force; the coils as a heat map.

    Parameters
    ----------
    record : magman.loop.recorder.LoopRecord
    platform : Platform (for the flat radius and the rim)
    reference : (N, 2) array, optional
        Reference positions at the plant sample times (tracking scenarios).
    metrics : dict, optional
        The shown metrics, in display units (magman.quantities), under the title.
    """
    from magman.io.plots import coil_heat_map
    from magman.quantities import metric_summary

    plant = record.channels["plant"]
    control = record.channels["control"]
    coils = record.channels["coils"]
    camera = record.channels["camera"]
    t = plant["t"]
    fig = Figure(figsize=(12, 9.5), layout="constrained")
    axes = fig.subplot_mosaic([["position", "path"], ["speed", "path"], ["force", "coils"]],
                              gridspec_kw={"width_ratios": [1.25, 1.0]})
    ax_time, ax_plane, ax_speed, ax_force, ax_coils = (axes[k] for k in ("position", "path", "speed", "force",
                                                                          "coils"))
    for ax in (ax_speed, ax_force):
        ax.sharex(ax_time)

    ax_time.plot(t, plant["x"] * 1e3, label="x (true)", lw=1.0)
    ax_time.plot(t, plant["y"] * 1e3, label="y (true)", lw=1.0)
    ax_time.plot(camera["arrival"], camera["x"] * 1e3, ".", ms=2, label="x measured (at arrival)")
    if reference is not None:
        ax_time.plot(t, reference[:, 0] * 1e3, "k--", lw=0.7, label="x reference")
        ax_time.plot(t, reference[:, 1] * 1e3, "k:", lw=0.7, label="y reference")
    ax_time.set_ylabel("position (mm)")
    ax_time.grid(alpha=0.3)
    legend_above(ax_time, ncol=5)

    flat = platform.surface.flat_radius * 1e3
    rim = platform.surface.build_radius * 1e3
    _flat_circle(ax_plane, flat, color="grey", lw=0.8, ls="--", label=f"flat R = {flat:g} mm")
    _flat_circle(ax_plane, rim, color="grey", lw=0.8, label=f"rim edge {rim:g} mm")
    coil_xy = platform.coil_positions * 1e3
    ax_plane.plot(coil_xy[:, 0], coil_xy[:, 1], "s", mfc="none", color="orange", ms=5, label="coil centres")
    ax_plane.plot(plant["x"] * 1e3, plant["y"] * 1e3, lw=0.8, label="true path")
    if reference is not None:
        ax_plane.plot(reference[:, 0] * 1e3, reference[:, 1] * 1e3, "k--", lw=0.7, label="reference")
    ax_plane.plot(plant["x"][0] * 1e3, plant["y"][0] * 1e3, "o", color="C0", ms=4, label="start")
    ax_plane.set_aspect("equal")
    ax_plane.set_xlabel("x (mm)")
    ax_plane.set_ylabel("y (mm)")
    legend_above(ax_plane, ncol=3)

    speed = np.hypot(plant["vx"], plant["vy"])
    ax_speed.plot(t, speed * 1e3, lw=0.8, label="|v| true")
    ax_speed.plot(control["t"], np.hypot(control["vx_est"], control["vy_est"]) * 1e3, lw=0.6, alpha=0.7,
                  label="|v| estimated")
    ax_speed.set_ylabel("speed (mm/s)")
    ax_speed.grid(alpha=0.3)
    legend_above(ax_speed)

    ax_force.plot(control["t"], np.hypot(control["fx_desired"], control["fy_desired"]) * 1e3, lw=0.6,
                  label="|F| desired")
    if "fx_applied" in control:
        ax_force.plot(control["t"], np.hypot(control["fx_applied"], control["fy_applied"]) * 1e3, lw=0.6,
                      alpha=0.8, label="|F| applied (allocated)")
    ax_force.set_xlabel("t (s)")
    ax_force.set_ylabel("force (mN)")
    ax_force.grid(alpha=0.3)
    legend_above(ax_force)

    names = sorted((n for n in coils if n != "t"), key=lambda n: int(n[1:]) if n[1:].isdigit() else 0)
    if names:
        coil_heat_map(fig, ax_coils, coils["t"], np.column_stack([coils[n] for n in names]) * 100.0)
    ax_coils.set_xlabel("t (s)")
    ax_coils.set_title("coil excitation (k = row * columns + column)", fontsize=8, loc="left")

    text = title
    if metrics:
        text = f"{title}\n{metric_summary(metrics, width=150)}"
    fig.suptitle(text, fontsize=9)
    return fig


# --- thesis chapter 5 --------------------------------------------------------------------------------

ESTIMATOR_LABELS = {
    "delay": "delay-compensated (drives the controller)",
    "observer": "prediction observer (thesis eq. 5.5)",
    "reset": "periodically reset model (thesis eq. 5.8)",
}


def held_measurements(camera: dict, times: np.ndarray) -> np.ndarray:
    """(N, 2) the newest measurement available at each time (zero-order hold at arrival), NaN before the first."""
    index = np.searchsorted(camera["arrival"], times, side="right") - 1
    held = np.full((len(times), 2), np.nan)
    ok = index >= 0
    held[ok, 0] = camera["x"][index[ok]]
    held[ok, 1] = camera["y"][index[ok]]
    return held


def estimation_run(platform, *, duration: float = 12.0, seed: int = 0, mismatch=None, progress=None):
    """oscillate-natural with the delay-compensated estimator in the loop and the thesis's two watched.

    Returns (record, task); channels ``control`` (delay), ``estimate_observer``, ``estimate_reset``.
    """
    from magman.estimation import PredictionObserver, ResetModelEstimator
    from magman.loop.runner import simulated_loop
    from magman.loop.scenarios import build_task
    from magman.loop.stack import StackOptions

    task = build_task("oscillate-natural", platform, seed)
    loop = simulated_loop(
        platform, task.controller, task.initial_state, mismatch=mismatch, seed=seed,
        options=StackOptions(estimator="delay"),
        watched_estimators={"observer": PredictionObserver(platform), "reset": ResetModelEstimator(platform)},
    )
    return loop.run(duration, progress=progress), task


def estimation_errors(record) -> dict[str, np.ndarray]:
    """Position error norms (m) at the control steps of each estimator and of the held measurement."""
    control = record.channels["control"]
    plant = record.channels["plant"]
    t = control["t"]
    # The plant is sampled at the end of each period; its first row is t = 0: same grid as control.
    true = np.column_stack([np.interp(t, plant["t"], plant["x"]), np.interp(t, plant["t"], plant["y"])])
    series = {
        "delay": np.column_stack([control["x_est"], control["y_est"]]),
        "observer": np.column_stack([record.channels["estimate_observer"]["x_est"],
                                     record.channels["estimate_observer"]["y_est"]]),
        "reset": np.column_stack([record.channels["estimate_reset"]["x_est"],
                                  record.channels["estimate_reset"]["y_est"]]),
        "measurement": held_measurements(record.channels["camera"], t),
    }
    return {name: np.linalg.norm(value - true, axis=1) for name, value in series.items()}


def plot_fig_5_3(record, platform, *, window: tuple[float, float] | None = None) -> tuple[Figure, str]:
    """Thesis Fig. 5.3: estimates vs the true position over one transition of the flat, and a close-up."""
    from magman.loop.metrics import flat_passes

    plant = record.channels["plant"]
    control = record.channels["control"]
    t = control["t"]
    p = np.column_stack([plant["x"], plant["y"]])
    if window is None:
        passes = [(a, b) for a, b in flat_passes(plant["t"], p, platform.surface.flat_radius) if plant["t"][a] > 6.0]
        a, b = passes[0] if passes else (len(plant["t"]) // 2, len(plant["t"]) // 2 + 100)
        window = (plant["t"][a] - 0.1, plant["t"][b - 1] + 0.1)
    start, stop = window
    middle = 0.5 * (start + stop)
    zoom = (middle - 0.06, middle + 0.06)
    held = held_measurements(record.channels["camera"], t)
    estimates = {
        "delay": control,
        "observer": record.channels["estimate_observer"],
        "reset": record.channels["estimate_reset"],
    }
    fig = Figure(figsize=(12, 8), layout="constrained")
    axes = fig.subplots(2, 2)
    for column, (coordinate, label) in enumerate((("x", "x"), ("y", "y"))):
        for row, (low, high) in enumerate((window, zoom)):
            ax = axes[row, column]
            shown = (t >= low) & (t <= high)
            shown_plant = (plant["t"] >= low) & (plant["t"] <= high)
            ax.plot(plant["t"][shown_plant], plant[coordinate][shown_plant] * 1e3, "k-", lw=1.6, label="true (plant)")
            ax.step(t[shown], held[shown, column] * 1e3, where="post", color="grey", lw=1.0, label="measured (held)")
            for name, channel in estimates.items():
                ax.plot(t[shown], channel[f"{coordinate}_est"][shown] * 1e3, ".-" if row else "-", ms=3, lw=0.9,
                        label=ESTIMATOR_LABELS[name])
            ax.set_xlabel("t (s)")
            ax.set_ylabel(f"{label} (mm)")
            ax.grid(alpha=0.3)
            ax.set_title(f"({'abcd'[2 * row + column]}) {label}, {'one transition' if row == 0 else 'close-up'}",
                         fontsize=9)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside upper center", ncol=3, fontsize=8, frameon=False)
    errors = estimation_errors(record)
    late = t >= 6.0
    rms = {name: float(np.sqrt(np.nanmean(e[late] ** 2))) for name, e in errors.items()}
    caption = (
        "Thesis Fig. 5.3 reproduced: oscillate-natural on the realistic plant (b = 0.1 kg/s, camera 45 Hz, exposure "
        f"{1e3 * platform.camera.exposure:.1f} ms, latency {1e3 * platform.camera.latency:.1f} ms, noise 0.3 mm). "
        "Black: true ball centre; grey: the newest camera measurement as the controller holds it; coloured: the "
        "estimates at 270 Hz. (a), (b) one transition of the flat region (x oscillates, y is regulated); (c), (d) "
        "close-ups of individual control samples. The delay-compensated estimator (fuses each frame at its exposure "
        "time and predicts to now with the stored forces: the thesis's future work) drives the controller; the "
        "thesis's observer and reset model run alongside on the same frames and forces. Position error RMS after "
        "6 s: " + ", ".join(f"{name} {1e3 * value:.2f} mm" for name, value in rms.items()) + "."
    )
    return fig, caption


def plot_estimation_errors(record) -> tuple[Figure, str]:
    """Position error of each estimator and of the held measurement over the run."""
    t = record.channels["control"]["t"]
    errors = estimation_errors(record)
    fig = Figure(figsize=(11, 4.4), layout="constrained")
    ax = fig.subplots()
    late = t >= 6.0
    rms = {}
    for name, error in errors.items():
        rms[name] = float(np.sqrt(np.nanmean(error[late] ** 2)))
        label = ESTIMATOR_LABELS.get(name, "measurement held since arrival")
        ax.plot(t, error * 1e3, lw=0.7, label=f"{label}: RMS {1e3 * rms[name]:.2f} mm")
    ax.set_yscale("log")
    positive = np.concatenate([e[np.isfinite(e) & (e > 0)] for e in errors.values()]) * 1e3
    # the axis spans the data (the best estimator's error dips far below the others': no clipping)
    ax.set_ylim(max(0.8 * positive.min(), 1e-3), 2.0 * positive.max())  # 1 um: below any camera's resolution
    ax.set_xlabel("t (s)")
    ax.set_ylabel("|position error| (mm)")
    ax.grid(alpha=0.3, which="both")
    legend_above(ax, ncol=2, fontsize=8)
    caption = (
        "Delay compensation (not in the thesis): position error of the three estimators and of the raw held "
        "measurement during oscillate-natural. The held measurement is about one latency plus the hold old, so at "
        "240 mm/s it lags by several millimetres; the thesis's estimators extrapolate between frames but still carry "
        "the camera delay; the delay-compensated estimator removes it. RMS after 6 s: "
        + ", ".join(f"{name} {1e3 * value:.2f} mm" for name, value in rms.items()) + "."
    )
    return fig, caption


def radial_responses(platform, controllers=None, *, starts, duration: float, drag: float = 0.1, substeps: int = 2):
    """Motions along x through the centre (y = 0 held ideally) from several starts at once.

    Simplified rolling model on the centre surface (``SurfaceModel.acceleration``) with viscous
    drag b; each start may have its own controller (``update(t, p, v)``, output held over each
    control period), which acts only on the flat (|x| <= R): beyond it the coils barely reach.
    RK4 with ``substeps`` steps per control period. Returns t (N,), x (N, S), v (N, S); a ball
    that reaches the edge of the surface is frozen there.
    """
    from magman.estimation.model import SurfaceModel

    surface = SurfaceModel.from_platform(platform)
    starts = np.asarray(starts, dtype=float)
    count = len(starts)
    control_period = 1.0 / platform.rates.control
    h = control_period / substeps
    edge = 0.999 * surface.profile.rho_max
    zeros = np.zeros(count)

    def acceleration(x, v, force):
        p = np.column_stack([x, zeros])
        w = np.column_stack([v, zeros])
        total = np.column_stack([force - drag * v, zeros])
        return surface.acceleration(p, w, total)[:, 0]

    steps = int(round(duration / control_period))
    x, v = starts[:, 0].copy(), starts[:, 1].copy()
    xs, vs = [x.copy()], [v.copy()]
    alive = np.ones(count, dtype=bool)
    for k in range(steps):
        t = k * control_period
        force = np.zeros(count)
        if controllers is not None:
            for i, controller in enumerate(controllers):
                if alive[i] and abs(x[i]) <= surface.flat_radius:
                    force[i] = float(controller.update(t, np.array([x[i], 0.0]), np.array([v[i], 0.0]))[0])
        for _ in range(substeps):
            a1 = acceleration(x, v, force)
            a2 = acceleration(x + 0.5 * h * v, v + 0.5 * h * a1, force)
            a3 = acceleration(x + 0.5 * h * (v + 0.5 * h * a1), v + 0.5 * h * a2, force)
            a4 = acceleration(x + h * (v + 0.5 * h * a2), v + h * a3, force)
            x_new = x + h * (v + h * (a1 + a2 + a3) / 6.0)
            v_new = v + h * (a1 + 2 * a2 + 2 * a3 + a4) / 6.0
            x = np.where(alive, x_new, x)
            v = np.where(alive, v_new, 0.0)
            alive &= np.abs(x) < edge
        xs.append(x.copy())
        vs.append(v.copy())
    t = np.arange(steps + 1) * control_period
    return t, np.array(xs), np.array(vs)


def plot_fig_5_5(platform, *, drag: float = 0.1) -> tuple[Figure, str]:
    """Thesis Fig. 5.5: phase portraits (x, v_x) without control, with the thesis's push, with energy pumping."""
    from magman.control import NaturalOscillation

    R = platform.surface.flat_radius
    starts = [(-0.02, 0.05), (0.0, 0.38), (0.045, 0.0), (-0.07, 0.0), (0.01, -0.3)]
    fig = Figure(figsize=(15, 4.8), layout="constrained")
    axes = fig.subplots(1, 3, sharey=True)
    cases = [
        ("(a) no control, b = 0.1 kg/s", None, 12.0),
        ("(b) thesis: F = sign(v) F_m, F_m = 0.025 N", lambda: NaturalOscillation(platform, mode="thesis"), 40.0),
        ("(c) energy pumping to 240 mm/s (default)", lambda: NaturalOscillation(platform), 25.0),
    ]
    cycles = {}
    for ax, (title, make, duration) in zip(axes, cases):
        controllers = None if make is None else [make() for _ in starts]
        t, xs, vs = radial_responses(platform, controllers, starts=starts, duration=duration, drag=drag)
        for index, (x0, v0) in enumerate(starts):
            ax.plot(xs[:, index] * 1e3, vs[:, index] * 1e3, lw=0.7, color=f"C{index}", alpha=0.8)
            ax.plot(x0 * 1e3, v0 * 1e3, "o", color=f"C{index}", ms=3)
        if make is not None:
            last = t >= t[-1] - 2.5
            cycles[title] = (xs[last, 0], vs[last, 0])
        if title in cycles:
            x, v = cycles[title]
            ax.plot(x * 1e3, v * 1e3, color="green", lw=2.5, alpha=0.6, label="limit cycle")
            legend_above(ax, fontsize=8)
        ax.axvspan(-R * 1e3, R * 1e3, color="blue", alpha=0.05)
        ax.axhline(0.0, color="k", lw=0.5)
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("x (mm)")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("v_x (mm/s)")
    speeds = {k: float(np.max(np.abs(v[np.abs(x) < R]))) for k, (x, v) in cycles.items() if np.any(np.abs(x) < R)}
    caption = (
        "Thesis Fig. 5.5 reproduced: phase portraits of motion along x through the centre (y = 0 held ideally), "
        f"simplified rolling model on the filip2015 bowl with viscous drag b = {drag} kg/s; the shaded band is the "
        "flat region, where the coils act (outside it the controller's force is not applied). (a) Without control "
        "every trajectory ends at rest (v = 0) somewhere on the flat: a line of fixed points. (b) The thesis's "
        "natural-oscillation controller pushes with F_m = 0.025 N in the direction of motion: the fixed points are "
        "gone and all trajectories approach one limit cycle (green, flat-region speed up to "
        f"{1000 * speeds.get(cases[1][0], float('nan')):.0f} mm/s; the thesis's estimate F_m / b = 250 mm/s assumes "
        "the push acts all the way, here it stops at the flat's edge). (c) The energy-pumping controller "
        "used here (integral action on the energy error) places the limit cycle at the commanded 240 mm/s whatever "
        f"the real drag (peak flat speed {1000 * speeds.get(cases[2][0], float('nan')):.0f} mm/s). Markers: starts."
    )
    return fig, caption


def write_thesis_ch5(platform, out, *, seed: int = 0, duration: float = 12.0, progress=None) -> list:
    """Write fig5_3_estimates.png, fig5_3_errors.png, fig5_5_phase_portraits.png (+ .txt captions) into ``out``.

    ``progress(fraction)``: called as the simulation and the figures get done.
    """
    report = progress or (lambda fraction: None)
    from pathlib import Path

    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    record, _ = estimation_run(platform, duration=duration, seed=seed, progress=lambda f: report(0.6 * f))
    written = []
    figures = (
        ("fig5_3_estimates", lambda: plot_fig_5_3(record, platform)),
        ("fig5_3_errors", lambda: plot_estimation_errors(record)),
        ("fig5_5_phase_portraits", lambda: plot_fig_5_5(platform)),
    )
    for index, (stem, make) in enumerate(figures):
        fig, caption = make()
        report(0.6 + 0.4 * (index + 1) / len(figures))
        png = folder / f"{stem}.png"
        fig.savefig(png, dpi=120)
        (folder / f"{stem}.txt").write_text(caption + "\n")
        written += [png, folder / f"{stem}.txt"]
    return written
