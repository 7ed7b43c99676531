"""Cross-check against an independent physics engine (PyBullet, optional extra ``physics-engine``).

A ball rolling on a tilted flat plane (a constant tangential force m g sin(tilt)) under PyBullet's
contact solver with friction, against the exact model: a = (5/7) g sin(tilt), spin kept.
"""

import numpy as np
import pytest

from magman.dynamics import simulate

from .conftest import quiet_plant

pybullet = pytest.importorskip("pybullet")


def pybullet_roll(start, gravity, radius, mass, duration, dt=1e-3):
    client = pybullet.connect(pybullet.DIRECT)
    try:
        pybullet.setGravity(*gravity, physicsClientId=client)
        pybullet.setTimeStep(dt, physicsClientId=client)
        pybullet.setPhysicsEngineParameter(numSolverIterations=100, physicsClientId=client)
        plane = pybullet.createMultiBody(0, pybullet.createCollisionShape(pybullet.GEOM_PLANE, physicsClientId=client),
                                         physicsClientId=client)
        sphere = pybullet.createCollisionShape(pybullet.GEOM_SPHERE, radius=radius, physicsClientId=client)
        ball = pybullet.createMultiBody(mass, sphere, basePosition=[start[0], start[1], radius], physicsClientId=client)
        for body in (plane, ball):
            pybullet.changeDynamics(body, -1, lateralFriction=1.0, rollingFriction=0.0, spinningFriction=0.0,
                                    restitution=0.0, linearDamping=0.0, angularDamping=0.0, physicsClientId=client)
        v = np.array([start[2], start[3], 0.0])
        omega = np.cross([0.0, 0.0, 1.0], v) / radius + start[4] * np.array([0.0, 0.0, 1.0])
        pybullet.resetBaseVelocity(ball, v.tolist(), omega.tolist(), physicsClientId=client)
        path = []
        for _ in range(round(duration / dt)):
            pybullet.stepSimulation(physicsClientId=client)
            position, _ = pybullet.getBasePositionAndOrientation(ball, physicsClientId=client)
            _, angular = pybullet.getBaseVelocity(ball, physicsClientId=client)
            path.append((*position[:2], angular[2]))
        return np.array(path)
    finally:
        pybullet.disconnect(client)


def test_ball_rolling_down_a_tilted_plane_agrees_with_pybullet(flat):
    tilt, azimuth = 2.0, 30.0
    platform = quiet_plant(flat, tilt_deg=tilt, tilt_azimuth_deg=azimuth)
    start = [-0.02, 0.01, 0.05, -0.03, 2.0]
    duration = 0.5
    ours = simulate(platform, [start], duration, plant="realistic", engine="fast", dt=1e-3)
    t, a = np.radians(tilt), np.radians(azimuth)
    gravity = 9.81 * np.array([np.sin(t) * np.cos(a), np.sin(t) * np.sin(a), -np.cos(t)])
    # PyBullet's plane is z = 0 and its gravity the tilted vector: the same problem in the same frame
    theirs = pybullet_roll(start, gravity, flat.ball.radius, flat.ball.mass, duration)
    travelled = np.hypot(*(ours.states[-1, 0, :2] - ours.states[0, 0, :2]))
    gap = np.max(np.hypot(*(theirs[:, :2] - ours.states[1:, 0, :2]).T))
    assert gap < 0.01 * travelled  # the contact solver agrees to within 1 % of the distance rolled
    # a sliding (frictionless) point mass would be 7/5 faster: make sure we are on the rolling side of it
    downhill = np.array([np.cos(a), np.sin(a)])
    sliding = np.array(start[:2]) + np.array(start[2:4]) * duration + 0.5 * 9.81 * np.sin(t) * downhill * duration**2
    assert np.hypot(*(theirs[-1, :2] - sliding)) > 5 * gap
    np.testing.assert_allclose(theirs[:, 2], 2.0, atol=0.02)  # the spin about the normal is kept
