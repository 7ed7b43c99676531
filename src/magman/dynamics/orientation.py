"""Orientation of the balls as unit quaternions, integrated from omega (for drawing only).

The dynamics never need the orientation (physics.md §6). For pictures and the CSV export the
angular velocity omega = (1/r_b) n x v + s n at the samples is integrated by
q(t + dt) = exp(omega_mid dt / 2) q(t), omega_mid the mean of the two samples (second order,
exactly unit length up to rounding, renormalized anyway). Quaternions are (w, x, y, z), scalar
first, rotating body coordinates into world coordinates.
"""

from __future__ import annotations

import numpy as np

from . import exact as ex


def quaternion_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a b of (..., 4) quaternions (w, x, y, z)."""
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ], axis=-1)


def rotation_quaternion(rotation_vector: np.ndarray) -> np.ndarray:
    """exp of a rotation vector (..., 3): the quaternion of a turn by |r| about r / |r|."""
    angle = np.linalg.norm(rotation_vector, axis=-1)
    half = 0.5 * angle
    # sin(half)/angle -> 1/2 as angle -> 0
    factor = np.where(angle > 1e-12, np.sin(half) / np.where(angle > 1e-12, angle, 1.0), 0.5)
    return np.concatenate([np.cos(half)[..., None], rotation_vector * factor[..., None]], axis=-1)


def angular_velocity(system, states: np.ndarray) -> np.ndarray:
    """omega (..., B, 3) = (1/r_b) n x v + s n for states (..., B, 5) of the balls of ``system``."""
    states = np.asarray(states, dtype=float)
    grad = np.empty(states.shape[:-1] + (2,))
    for b, profile in enumerate(system.ball_profiles):
        grad[..., b, :] = profile.gradient_xy(states[..., b, :2])
    bumps = system.effects.bumps
    if len(bumps):
        phase = states[..., :2] @ bumps[:, 1:3].T + bumps[:, 3]
        grad = grad + (np.cos(phase) * bumps[:, 0]) @ bumps[:, 1:3]
    n = np.concatenate([-grad, np.ones(grad.shape[:-1] + (1,))], axis=-1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    v = np.concatenate([states[..., 2:4], np.sum(grad * states[..., 2:4], axis=-1, keepdims=True)], axis=-1)
    radius = system.ball[:, ex.BALL_RADIUS]
    return np.cross(n, v) / radius[:, None] + states[..., 4:5] * n


def integrate_orientation(result, initial: np.ndarray | None = None) -> np.ndarray:
    """Quaternions (N, B, 4) along a :class:`SimulationResult`; ``initial`` (B, 4) default identity."""
    states = result.states
    count = states.shape[1]
    q = np.tile([1.0, 0.0, 0.0, 0.0], (count, 1)) if initial is None else np.array(initial, dtype=float).reshape(count, 4)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    omega = angular_velocity(result.system, states)
    out = np.empty(states.shape[:2] + (4,))
    out[0] = q
    dt = np.diff(result.t)
    for n in range(len(dt)):
        turn = rotation_quaternion(0.5 * (omega[n] + omega[n + 1]) * dt[n])
        q = quaternion_multiply(turn, q)
        q /= np.linalg.norm(q, axis=-1, keepdims=True)
        out[n + 1] = q
    return out
