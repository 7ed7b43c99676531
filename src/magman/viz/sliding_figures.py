"""Figures of the sliding phase (physics.md §6a): a ball that slides, then grips and rolls.

(a) the level-plane closed form: launched sliding without spin, the centre slows at mu_k g while
the friction torque spins the ball up; the contact point stops at t* = 2 v0 / (7 mu_k g) and the
ball rolls on at 5/7 v0. (b)-(d) a ball struck with side spin on a smooth bowl (mu_s = 0.06,
mu_k = 0.05): it swerves while it slides, then rolls straight on; up the rim it slides again where the
slope passes the slide angle, grips and rolls back; its path coloured
by phase, the contact point's slip speed |u| against the centre speed, and the energy against the
start energy plus the friction's work (their difference is the integration error).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from magman import config
from magman.dynamics import simulate

GRAVITY = 9.81
LEVEL_SPEED = 0.3  # m/s, launch speed on the level plane
SWERVE_START = [[-0.045, -0.03, 0.25, 0.05, 0.0]]  # on the flat, heading across it
SWERVE_OMEGA = [[20.0, 16.7, 0.0]]  # rad/s: the rolling omega (-3.3, 16.7, 0) plus side spin about x
SWERVE_FRICTION = {"static_friction": 0.06, "kinetic_friction": 0.05}
SWERVE_DURATION = 1.2


def slip_speed(result) -> np.ndarray:
    """|u| (N, B) of the contact point, u = v - r_b omega x n (zero while rolling, up to rounding)."""
    system = result.system
    states = result.states
    grad = np.empty(states.shape[:-1] + (2,))
    for b, profile in enumerate(system.ball_profiles):
        grad[:, b] = profile.gradient_xy(states[:, b, :2])
    n = np.concatenate([-grad, np.ones(grad.shape[:-1] + (1,))], axis=-1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    v = np.concatenate([states[..., 2:4], np.sum(grad * states[..., 2:4], axis=-1, keepdims=True)], axis=-1)
    radius = system.ball[:, 1]
    u = v - radius[:, None] * np.cross(result.omega, n)
    return np.linalg.norm(u, axis=-1)


def slide_then_roll(platform) -> tuple[Figure, str]:
    """The figure and its caption (measured numbers included)."""
    mu_k = platform.plant.kinetic_friction
    level = simulate(config.load("flat"), [[0.0, 0.0, LEVEL_SPEED, 0.0, 0.0]], 0.08, plant="ideal", sliding=True,
                     omega=[[0.0, 0.0, 0.0]], engine="accurate", dt=5e-4)
    smooth = config.replace(platform, plant=SWERVE_FRICTION)
    rim = simulate(smooth, SWERVE_START, SWERVE_DURATION, plant="ideal", sliding=True, omega=SWERVE_OMEGA,
                   engine="accurate", dt=1e-3)
    fig = Figure(figsize=(12, 9), layout="constrained")
    axes = fig.subplots(2, 2)

    ax = axes[0, 0]
    t = level.t
    t_grip = 2 * LEVEL_SPEED / (7 * mu_k * GRAVITY)
    closed = np.where(t < t_grip, LEVEL_SPEED - mu_k * GRAVITY * t, 5 / 7 * LEVEL_SPEED)
    ax.plot(t * 1e3, level.states[:, 0, 2] * 1e2, lw=2.5, label="centre speed (simulated)")
    ax.plot(t * 1e3, closed * 1e2, "k--", lw=1, label="closed form v0 - mu_k g t, then 5/7 v0")
    ax.plot(t * 1e3, slip_speed(level)[:, 0] * 1e2, label="contact slip speed |u|")
    ax.axvline(t_grip * 1e3, color="grey", lw=0.8, ls=":")
    ax.text(t_grip * 1e3, 2, f" grip t* = 2 v0 / (7 mu_k g) = {t_grip * 1e3:.2f} ms", fontsize=9)
    ax.set_xlabel("t (ms)")
    ax.set_ylabel("speed (cm/s)")
    ax.set_title(f"(a) level plane, launched sliding without spin, mu_k = {mu_k:g}")
    ax.legend(loc="upper right", fontsize=9)

    ax = axes[0, 1]
    xy = rim.states[:, 0, :2] * 1e3
    angle = np.linspace(0, 2 * np.pi, 300)
    flat = platform.surface.flat_radius * 1e3
    edge = rim.system.ball_profiles[0].rho_max * 1e3
    ax.plot(flat * np.cos(angle), flat * np.sin(angle), "k:", lw=0.8, label=f"join R = {flat:.0f} mm")
    ax.plot(edge * np.cos(angle), edge * np.sin(angle), "k-", lw=0.8, label=f"rim edge {edge:.1f} mm")
    sliding = rim.sliding[:, 0]
    ax.plot(xy[:, 0], xy[:, 1], color="tab:blue", lw=1, label="rolling")
    ax.plot(np.where(sliding, xy[:, 0], np.nan), np.where(sliding, xy[:, 1], np.nan), color="tab:red", lw=3,
            label="sliding")
    ax.plot(*xy[0], "ko", ms=4)
    ax.set_aspect("equal")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_title(f"(b) struck with side spin, mu_k = {SWERVE_FRICTION['kinetic_friction']:g}: path "
                 f"({SWERVE_DURATION:g} s)")
    ax.legend(loc="lower left", fontsize=9)

    ax = axes[1, 0]
    speed = np.hypot(rim.states[:, 0, 2], rim.states[:, 0, 3])
    ax.plot(rim.t, speed * 1e2, label="centre speed |v_xy|")
    ax.plot(rim.t, slip_speed(rim)[:, 0] * 1e2, label="contact slip speed |u|")
    grips = [e.t for e in rim.events if e.kind == "grip"]
    for t_event in grips:
        ax.axvline(t_event, color="grey", lw=0.8, ls=":")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("speed (cm/s)")
    ax.set_title("(c) slip speed falls to zero at the grip; rolling from then on")
    ax.legend(loc="upper right", fontsize=9)

    ax = axes[1, 1]
    energy = rim.energy[:, 0] * 1e3
    budget = (rim.energy[0, 0] + rim.friction_work[:, 0]) * 1e3
    ax.plot(rim.t, energy, lw=2.5, label="mechanical energy E")
    ax.plot(rim.t, budget, "k--", lw=1, label="E(0) + friction work")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("energy (mJ)")
    ax.set_title("(d) the energy lost while sliding is the friction's work")
    ax.legend(loc="upper right", fontsize=9)

    balance = float(np.max(np.abs(energy - budget)) / max(abs(rim.friction_work[-1, 0]) * 1e3, 1e-30))
    level_grip = [e.t for e in level.events if e.kind == "grip"]
    caption = (
        "Sliding, then rolling (physics.md §6a), accurate engine, ideal plant with sliding on. "
        f"(a) Level plane, v0 = {LEVEL_SPEED * 1e2:.0f} cm/s, no spin, mu_k = {mu_k:g}: grip at "
        f"{level_grip[0] * 1e3:.4f} ms (closed form {t_grip * 1e3:.4f} ms), then "
        f"{level.states[-1, 0, 2] * 1e2:.4f} cm/s (5/7 v0 = {5 / 7 * LEVEL_SPEED * 1e2:.4f} cm/s). "
        f"(b)-(d) {platform.name} with mu_s = {SWERVE_FRICTION['static_friction']:g}, mu_k = "
        f"{SWERVE_FRICTION['kinetic_friction']:g}: start at ({SWERVE_START[0][0] * 1e3:.0f}, "
        f"{SWERVE_START[0][1] * 1e3:.0f}) mm with v = ({SWERVE_START[0][2] * 1e2:.0f}, "
        f"{SWERVE_START[0][3] * 1e2:.0f}) cm/s and omega = {SWERVE_OMEGA[0]} rad/s (side spin); "
        f"slides {len(grips)} times (until {', '.join(f'{1e3 * g:.1f}' for g in grips)} ms; the second slide "
        f"starts on the rim, where the slope passes atan((1 + k) / k mu_s) = "
        f"{np.degrees(np.arctan(3.5 * SWERVE_FRICTION['static_friction'])):.1f} deg), friction work "
        f"{rim.friction_work[-1, 0] * 1e3:.3f} mJ; |E - E(0) - W| at most {balance:.1e} of |W|."
    )
    return fig, caption


def write_sliding(platform, out: Path) -> list[Path]:
    """Write slide_then_roll.png and its caption .txt into ``out``; returns the paths."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    fig, caption = slide_then_roll(platform)
    png = out / "slide_then_roll.png"
    fig.savefig(png, dpi=110)
    text = out / "slide_then_roll.txt"
    text.write_text(caption + "\n")
    return [png, text]
