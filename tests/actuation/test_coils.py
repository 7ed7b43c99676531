import numpy as np
import pytest

from magman import config
from magman.actuation import CoilModel, current_for_weight, field, field_weight


@pytest.fixture
def model():
    return CoilModel.from_platform(config.load("filip2015"))


def test_single_coil_peak_force_matches_the_thesis_in_si(model):
    # physics.md §3: 0.71 N at 6.5 mm from the axis of one fully excited coil.
    offsets = np.linspace(0.0, 0.03, 30001)
    positions = model.positions[0] + np.stack([offsets, np.zeros_like(offsets)], axis=-1)
    w = np.zeros(model.coil_count)
    w[0] = model.w_max
    force = model.force(positions[:, None, :], w)[:, 0]
    magnitude = np.linalg.norm(force, axis=-1)
    assert magnitude.max() == pytest.approx(0.71, abs=0.005)
    # The peak of |r| / (r^2 + d^2)^3 is at r = d / sqrt(5).
    assert offsets[magnitude.argmax()] == pytest.approx(0.0145 / np.sqrt(5), abs=2e-5)
    assert np.all(force[1:, 0] < 0)  # attractive: points back to the coil


def test_force_is_linear_in_weights_and_superposes(model):
    rng = np.random.default_rng(1)
    p = rng.uniform(-0.05, 0.05, (10, 1, 2))
    w1, w2 = rng.uniform(0, model.w_max, (2, model.coil_count))
    np.testing.assert_allclose(model.force(p, w1 + w2), model.force(p, w1) + model.force(p, w2), rtol=1e-12)
    single = np.stack([model.force(p, np.eye(model.coil_count)[k] * w1[k]) for k in range(model.coil_count)])
    np.testing.assert_allclose(single.sum(axis=0), model.force(p, w1), rtol=1e-10, atol=1e-15)


def test_symmetric_pattern_gives_no_force_at_the_centre(model):
    w = np.full(model.coil_count, 0.5)
    np.testing.assert_allclose(model.force(np.zeros((1, 2)), w), 0.0, atol=1e-15)
    # Mirror symmetry: reflecting the ball across x = 0 reflects the force of a symmetric pattern.
    p = np.array([[0.013, 0.021]])
    f, f_mirror = model.force(p, w)[0], model.force(p * [-1, 1], w)[0]
    np.testing.assert_allclose(f_mirror, f * [-1, 1], rtol=1e-12)


def test_3d_extension_reduces_to_the_planar_law_and_pulls_down(model):
    p = np.array([[0.01, -0.02]])
    g3 = model.force_matrix_3d(p, np.array([model.height]))
    np.testing.assert_allclose(g3[..., :2, :], model.force_matrix(p), rtol=1e-12)
    assert np.all(g3[..., 2, :] < 0)
    # Horizontal and vertical components are the gradient of U = (c / 4) / (r^2 + z^2)^2.
    c = model.scale[0]
    def potential(x, y, z):
        r2 = (x - model.positions[:, 0]) ** 2 + (y - model.positions[:, 1]) ** 2
        return c / 4 / (r2 + z * z) ** 2
    h, (x, y, z) = 1e-7, (0.01, -0.02, model.height)
    numeric = -np.stack([
        (potential(x + h, y, z) - potential(x - h, y, z)) / (2 * h),
        (potential(x, y + h, z) - potential(x, y - h, z)) / (2 * h),
        (potential(x, y, z + h) - potential(x, y, z - h)) / (2 * h),
    ])
    np.testing.assert_allclose(g3[0], numeric, rtol=1e-5)


def test_field_law_and_its_inverse():
    i = np.linspace(0.0, 0.42, 100)
    np.testing.assert_allclose(current_for_weight(field_weight(i)), i, atol=1e-12)
    np.testing.assert_allclose(field(-i), -field(i))
    assert field_weight(0.42) == pytest.approx(0.9504, abs=1e-4)
