"""Orientation of the balls, integrated from their angular velocity (for drawing only).

The dynamics never need the orientation (docs/physics.md §6): the rolling constraint makes the
angular velocity a function of the state, omega = (1/r_b) n x v + s n. For pictures and the CSV
export the orientation is integrated along the samples with
``scipy.spatial.transform.Rotation``: over each sample interval the ball turns by the rotation
vector omega_mid dt, omega_mid the mean of the two samples' angular velocities (second order),
applied on the left because omega is in world coordinates, R(t + dt) = exp(omega_mid dt) R(t).

Quaternions handed out are unit quaternions in the order (w, x, y, z), scalar first (the CSV's
columns qw, qx, qy, qz), and rotate body coordinates into world coordinates: a vector fixed in
the ball, with body coordinates b, points along R b in the world. No compiled code needs
orientation, so there is no quaternion arithmetic of our own.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from . import exact as ex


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


def integrate_orientation(system, t: np.ndarray, states: np.ndarray, initial: np.ndarray | None = None,
                          omega: np.ndarray | None = None) -> np.ndarray:
    """Unit quaternions (N, B, 4), (w, x, y, z), along samples ``states`` (N, B, 5) at times ``t`` (N,).

    ``initial`` (B, 4) (w, x, y, z), normalized here; default the identity. ``omega`` (N, B, 3): the
    angular velocities (default the rolling ones of the states; a sliding ball's are its own).
    ``Rotation.from_quat(q, scalar_first=True)`` turns the result back into rotations.
    """
    count = states.shape[1]
    if initial is None:
        orientation = Rotation.identity(count)
    else:
        orientation = Rotation.from_quat(np.asarray(initial, dtype=float).reshape(count, 4), scalar_first=True)
    omega = angular_velocity(system, states) if omega is None else np.asarray(omega, dtype=float)
    turns = Rotation.from_rotvec(0.5 * (omega[:-1] + omega[1:]) * np.diff(t)[:, None, None])
    out = np.empty(states.shape[:2] + (4,))
    out[0] = orientation.as_quat(scalar_first=True)
    for n in range(len(t) - 1):
        orientation = turns[n] * orientation
        out[n + 1] = orientation.as_quat(scalar_first=True)
    return out
