"""Solvers on rows of a Hadamard matrix: the linear inverse, TV and the pursuits on an operator."""

import numpy as np
import pytest
from scipy.linalg import hadamard

from dualpix.patterns import bernoulli_signs
from dualpix.reconstruction.metrics import psnr
from dualpix.reconstruction.operators import LinearOperator, PatternOperator
from dualpix.reconstruction.solvers import omp, romp
from dualpix.reconstruction.solvers.linear import orthogonal_inverse
from dualpix.reconstruction.solvers.steps import orthogonal_rows_norm
from dualpix.reconstruction.solvers.tv import total_variation


def cartoon(size: int = 32) -> np.ndarray:
    image = np.full((size, size), 0.2)
    image[4:20, 6:18] = 0.9
    image[18:28, 14:30] = 0.5
    return image


def lowest_sequency_rows(side: int, count: int) -> np.ndarray:
    """Rows of H_side ⊗ H_side (not the all-ones one) by the sum of their two sequencies."""
    changes = (np.diff(hadamard(side), axis=1) != 0).sum(axis=1)
    total = (changes[:, None] + changes[None, :]).ravel()
    order = np.lexsort((np.arange(side * side), total))
    return np.kron(hadamard(side), hadamard(side))[order[1 : count + 1]].astype(np.float32)


class Implicit(LinearOperator):
    """A matrix seen only through its products, as the pursuits see a fast transform."""

    def __init__(self, matrix: np.ndarray):
        self._matrix = matrix
        self.shape = matrix.shape

    def forward(self, x):
        return self._matrix @ x

    def adjoint(self, y):
        return self._matrix.T @ y


def test_the_linear_inverse_is_exact_with_every_row():
    truth = cartoon(16)
    rows = lowest_sequency_rows(16, 255)
    image = orthogonal_inverse(PatternOperator(rows), rows @ truth.ravel(), [truth.sum()])
    np.testing.assert_allclose(image[:, 0], truth.ravel(), atol=1e-5)


def test_the_linear_inverse_of_the_lowest_rows_is_the_low_passed_image():
    truth = cartoon()
    rows = lowest_sequency_rows(32, 200)
    image = orthogonal_inverse(PatternOperator(rows), rows @ truth.ravel(), [truth.sum()])
    assert image.sum() == pytest.approx(truth.sum())
    np.testing.assert_allclose(rows @ image[:, 0], rows @ truth.ravel(), atol=1e-3)
    assert psnr(image.reshape(32, 32), truth) > 20.0


def test_tv_on_the_lowest_rows_beats_their_linear_inverse():
    truth = cartoon()
    rows = lowest_sequency_rows(32, 200)
    y = rows @ truth.ravel()
    linear = orthogonal_inverse(PatternOperator(rows), y, [truth.sum()]).reshape(32, 32)
    norm = orthogonal_rows_norm(truth.size)
    assert np.linalg.norm(rows, 2) == pytest.approx(norm, rel=1e-5)
    tv = total_variation(PatternOperator(rows), y, truth.shape, norm, np.array([truth.sum()]))
    assert psnr(tv.image[..., 0], truth) > psnr(linear, truth) + 5.0


@pytest.mark.parametrize("solver", ["omp", "romp"])
def test_pursuits_on_an_operator_match_the_matrix(solver):
    rng = np.random.default_rng(3)
    A = bernoulli_signs(3, (16, 16), 120).astype(np.float64)
    truth = np.zeros(256)
    truth[rng.choice(256, 12, replace=False)] = rng.standard_normal(12)
    y = A @ truth
    pursue = omp if solver == "omp" else romp
    dense, implicit = pursue(A, y, 24), pursue(Implicit(A), y, 24)
    np.testing.assert_array_equal(implicit.support, dense.support)
    np.testing.assert_allclose(implicit.coefficients, dense.coefficients, atol=1e-10)
    assert implicit.stopped == dense.stopped and implicit.iterations == dense.iterations
    if solver == "omp":
        np.testing.assert_allclose(implicit.coefficients, truth, atol=1e-8)
