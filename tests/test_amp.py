"""Collaborative filtering and denoising AMP: what each must recover, on small textured images."""

import numpy as np
import pytest

from dualpix.patterns import bernoulli_signs
from dualpix.reconstruction.metrics import psnr
from dualpix.reconstruction.operators import PatternOperator
from dualpix.reconstruction.solvers.amp import denoising_amp
from dualpix.reconstruction.solvers.collaborative import MIN_SIDE, collaborative_filter
from dualpix.reconstruction.solvers.steps import bernoulli_norm_bound
from dualpix.reconstruction.solvers.tv import total_variation


def rows(signs: np.ndarray) -> PatternOperator:
    return PatternOperator(np.asarray(signs, np.float32))


def texture(size: int = 48) -> np.ndarray:
    """Stripes on a ramp, and a patch of finer stripes: repeating structure TV smears."""
    y, x = np.mgrid[:size, :size] / size
    image = 0.3 + 0.3 * x + 0.2 * (np.sin(2 * np.pi * 6 * (x + 0.5 * y)) > 0)
    image[8:24, 28:44] = 0.9 - 0.3 * (np.cos(2 * np.pi * 8 * y[8:24, 28:44]) > 0)
    return image


@pytest.mark.parametrize("sigma", [0.05, 0.1])
def test_collaborative_filter_removes_most_of_the_noise(sigma):
    truth = texture()
    noisy = truth + np.random.default_rng(0).normal(0.0, sigma, truth.shape)
    # measured +4.7 dB at σ 0.05 and +7.2 dB at σ 0.1
    assert psnr(collaborative_filter(noisy, sigma), truth) > psnr(noisy, truth) + 4.0


def test_collaborative_filter_treats_rows_and_columns_alike_on_rectangles():
    truth = np.hstack([texture(48), texture(48)[:, ::-1]])[:40]  # 40 x 96
    noisy = truth + np.random.default_rng(2).normal(0.0, 0.1, truth.shape)
    filtered = collaborative_filter(noisy, 0.1)
    assert filtered.shape == truth.shape
    assert psnr(filtered, truth) > psnr(noisy, truth) + 4.0
    np.testing.assert_allclose(collaborative_filter(noisy.T, 0.1), filtered.T, atol=1e-5)


def test_collaborative_filter_scales_with_the_image_and_leaves_clean_images_alone():
    truth = texture(32)
    noisy = (truth + np.random.default_rng(1).normal(0.0, 0.1, truth.shape)).astype(np.float32)
    # a power of two scales every float exactly: the same groups, the same thresholds
    np.testing.assert_allclose(
        collaborative_filter(4 * noisy, 0.4), 4 * collaborative_filter(noisy, 0.1), rtol=1e-5
    )
    np.testing.assert_array_equal(collaborative_filter(noisy, 0.0), noisy)
    with pytest.raises(ValueError, match=f"at least {MIN_SIDE}"):
        collaborative_filter(np.zeros((MIN_SIDE - 1, 40)), 0.1)


def test_amp_recovers_texture_that_tv_smears():
    truth = texture()
    signs = bernoulli_signs(1, truth.shape, round(0.2 * truth.size))
    y = signs @ truth.ravel()
    found = denoising_amp(rows(signs), y, truth.shape, truth.sum())
    norm = bernoulli_norm_bound(*signs.shape)
    tv = total_variation(rows(signs), y, truth.shape, norm, np.array([truth.sum()]), tol=1e-5)
    # measured 28.2 dB (AMP, 13 iterations) against 21.9 dB (TV)
    assert psnr(found.image, truth) > 26.0
    assert psnr(found.image, truth) > psnr(tv.image[..., 0], truth) + 4.0
    assert found.stopped == "converged" and found.image.min() >= 0.0


def test_amp_on_two_threads_gives_the_one_thread_result():
    truth = texture(32)
    signs = bernoulli_signs(5, truth.shape, 300)
    y = signs @ truth.ravel()
    one, two = (
        denoising_amp(rows(signs), y, truth.shape, truth.sum(), 5, threads=t) for t in (1, 2)
    )
    np.testing.assert_array_equal(one.image, two.image)
    assert one.iterations == two.iterations


def test_amp_takes_the_mean_from_the_sum_and_repeats_itself_exactly():
    truth = texture(32)
    signs = bernoulli_signs(2, truth.shape, 300)
    images = []
    for offset in (0.0, 0.5, 0.5):
        scene = truth + offset
        found = denoising_amp(rows(signs), signs @ scene.ravel(), truth.shape, scene.sum(), 6)
        images.append(found.image)
    assert images[1].mean() == pytest.approx(truth.mean() + 0.5, abs=5e-3)
    assert images[1].mean() - images[0].mean() == pytest.approx(0.5, abs=5e-3)
    np.testing.assert_array_equal(images[1], images[2])


def test_amp_noise_level_settles_at_the_measurement_noise():
    """Reading noise σ in y is σ/√k in each pixel of the pseudo-image x + Aᵀz."""
    truth = texture(32)
    signs = bernoulli_signs(3, truth.shape, 400)
    y = signs @ truth.ravel()
    noise = 2.0
    noisy = y + np.random.default_rng(4).normal(0.0, noise, y.shape)
    found = denoising_amp(rows(signs), noisy, truth.shape, truth.sum())
    floor = noise / np.sqrt(len(y))
    # measured 1.24 σ/√k, 25.8 dB (32.4 dB noise-free)
    assert floor < found.noise < 1.5 * floor
    assert psnr(found.image, truth) > 23.0
