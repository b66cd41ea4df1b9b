"""Total variation and FISTA: what each must recover, on small exact problems."""

import numpy as np
import pytest

from dualpix.patterns import bernoulli_signs
from dualpix.reconstruction.operators import MeasurementOperator, PatternOperator, make_basis
from dualpix.reconstruction.solvers.fista import fista
from dualpix.reconstruction.solvers.steps import bernoulli_norm_bound
from dualpix.reconstruction.solvers.tv import total_variation


def rows(signs: np.ndarray) -> PatternOperator:
    """Stored ±1 rows as the solvers take them: float32 products."""
    return PatternOperator(np.asarray(signs, np.float32))


def tv_bernoulli(signs, y, shape, *args, **kwargs):
    """TV on Bernoulli rows, with their norm bound."""
    return total_variation(
        rows(signs), y, shape, bernoulli_norm_bound(*signs.shape), *args, **kwargs
    )


def cartoon(size: int = 32) -> np.ndarray:
    """A piecewise-constant image: the kind TV reconstructs from few measurements."""
    image = np.full((size, size), 0.2)
    image[4:20, 6:18] = 0.9
    image[18:28, 14:30] = 0.5
    return image


@pytest.mark.parametrize(("rows", "columns"), [(50, 1024), (400, 1024), (1024, 1024), (64, 64)])
def test_the_norm_bound_holds_for_bernoulli_patterns(rows, columns):
    signs = bernoulli_signs(7, (1, columns), rows).astype(np.float64)
    actual = np.linalg.norm(signs, 2)
    bound = bernoulli_norm_bound(rows, columns)
    assert actual <= bound < actual + 2 * 10.0


def test_tv_recovers_a_cartoon_from_a_quarter_of_the_measurements():
    truth = cartoon()
    signs = bernoulli_signs(1, truth.shape, 256)
    y = signs @ truth.ravel()
    result = tv_bernoulli(
        signs, y, truth.shape, np.array([truth.sum()]), tol=1e-6, max_iterations=3000
    )
    error = np.abs(result.image[..., 0] - truth).max()
    assert result.stopped == "converged" and error < 0.02


def test_tv_keeps_light_non_negative_and_the_measured_sum():
    truth = cartoon()
    signs = bernoulli_signs(2, truth.shape, 100)
    y = signs @ truth.ravel()
    result = tv_bernoulli(signs, y, truth.shape, np.array([truth.sum()]), max_iterations=40)
    assert result.image.min() >= 0.0
    assert result.image.sum() == pytest.approx(truth.sum(), rel=1e-4)


def test_tv_fits_within_the_allowed_residual_and_no_closer_than_needed():
    truth = cartoon()
    signs = bernoulli_signs(3, truth.shape, 300)
    y = signs @ truth.ravel()
    radius = 0.05 * np.linalg.norm(y)
    result = tv_bernoulli(signs, y, truth.shape, None, np.array([radius]), 2000, 1e-6)
    residual = np.linalg.norm(signs @ result.image.ravel() - y)
    assert 0.9 * radius < residual < 1.02 * radius


def test_tv_solves_channels_jointly_and_identically_when_they_agree():
    truth = cartoon()
    signs = bernoulli_signs(4, truth.shape, 300)
    y = signs @ truth.ravel()
    both = tv_bernoulli(
        signs,
        np.stack([y, 0.5 * y], 1),
        truth.shape,
        np.array([truth.sum(), 0.5 * truth.sum()]),
        max_iterations=200,
    )
    assert both.image.shape == (32, 32, 2)
    np.testing.assert_allclose(both.image[..., 1], 0.5 * both.image[..., 0], atol=1e-4)


def sparse_wavelet_image(size: int, terms: int, seed: int):
    basis = make_basis("db8", (size, size))
    rng = np.random.default_rng(seed)
    coefficients = np.zeros(size * size)
    coefficients[rng.choice(size * size, terms, replace=False)] = rng.standard_normal(terms)
    return basis, coefficients


def test_fista_recovers_a_sparse_wavelet_image_noise_free():
    basis, truth = sparse_wavelet_image(32, 20, 5)
    signs = bernoulli_signs(5, (32, 32), 200).astype(np.float32)
    A = MeasurementOperator(PatternOperator(signs), basis)
    y = A.forward(truth)
    lipschitz = bernoulli_norm_bound(*signs.shape) ** 2
    result = fista(A.forward, A.adjoint, lipschitz, y, noise=0.0, max_iterations=3000)
    assert np.linalg.norm(result.coefficients - truth) < 1e-2 * np.linalg.norm(truth)


def test_fista_shrinks_pure_noise_to_nothing():
    signs = bernoulli_signs(6, (32, 32), 300).astype(np.float32)
    A = PatternOperator(signs)
    noise = np.random.default_rng(6).standard_normal(300).astype(np.float32)
    lipschitz = bernoulli_norm_bound(*signs.shape) ** 2
    result = fista(A.forward, A.adjoint, lipschitz, noise, noise=1.0)
    assert np.count_nonzero(result.coefficients) <= 0.01 * signs.shape[1]
