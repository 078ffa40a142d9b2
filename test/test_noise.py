import numpy as np
import pytest
from scipy import stats

from dels3d_ros.core.geometry import Pose, rotation_error, translation_error
from dels3d_ros.core.noise import GpsImuNoise

N = 4000


@pytest.fixture(scope="module")
def samples():
    gt = Pose.from_euler(0.1, -0.2, 1.3, [10.0, -5.0, 1.5])
    rng = np.random.default_rng(7)
    noise = GpsImuNoise()
    return gt, [noise.perturb(gt, rng) for _ in range(N)]


def test_noise_stays_within_the_paper_bounds(samples):
    gt, noisy = samples
    assert max(translation_error(gt, p) for p in noisy) <= 7.5
    assert max(rotation_error(gt, p) for p in noisy) <= np.deg2rad(15.0) + 1e-9


def test_noise_magnitudes_are_uniform(samples):
    gt, noisy = samples
    t = [translation_error(gt, p) for p in noisy]
    r = [np.rad2deg(rotation_error(gt, p)) for p in noisy]
    assert stats.kstest(t, stats.uniform(0, 7.5).cdf).pvalue > 1e-3
    assert stats.kstest(r, stats.uniform(0, 15.0).cdf).pvalue > 1e-3


def test_noise_directions_are_uniform_on_the_sphere(samples):
    gt, noisy = samples
    d = np.array([p.t - gt.t for p in noisy])
    u = d / np.linalg.norm(d, axis=1, keepdims=True)
    # Archimedes: each coordinate of a uniform unit vector is uniform on [-1, 1].
    for axis in range(3):
        assert stats.kstest(u[:, axis], stats.uniform(-1, 2).cdf).pvalue > 1e-3


def test_covariance_matches_the_sampled_spread(samples):
    gt, noisy = samples
    d = np.array([p.t - gt.t for p in noisy])
    cov = GpsImuNoise().covariance()
    np.testing.assert_allclose(np.var(d, axis=0), np.diag(cov)[:3], rtol=0.1)
    assert cov.shape == (6, 6)


def test_noise_is_reproducible_for_a_seed_and_bounds_are_parameters():
    gt = Pose.identity()
    a = GpsImuNoise(2.0, 5.0).perturb(gt, np.random.default_rng(3))
    b = GpsImuNoise(2.0, 5.0).perturb(gt, np.random.default_rng(3))
    np.testing.assert_array_equal(a.t, b.t)
    assert translation_error(gt, a) <= 2.0 and rotation_error(gt, a) <= np.deg2rad(5.0) + 1e-12
    with pytest.raises(ValueError):
        GpsImuNoise(-1.0, 5.0)
