"""The fast pattern operator: S x and Sᵀ y through the transform equal the dense products."""

import numpy as np
import pytest

from dualpix.patterns import PatternSet
from dualpix.reconstruction.operators import HadamardOperator, PatternOperator, pattern_operator

SETS = [
    PatternSet("hadamard", (16, 16), 60, seed=1),
    PatternSet("hadamard", (8, 32), 60, seed=1, order="cake-cutting"),
    PatternSet("hadamard-scrambled", (16, 16), 60, seed=2),
    PatternSet("hadamard-scrambled", (10, 13), 60, seed=3),
    PatternSet("hadamard-vd", (16, 16), 60, seed=4, share=0.4),
    PatternSet("bernoulli", (16, 16), 60, seed=5),
]


def _ids(patterns: PatternSet) -> str:
    return f"{patterns.family}-{patterns.shape[1]}x{patterns.shape[0]}"


@pytest.mark.parametrize("patterns", SETS, ids=_ids)
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_fast_products_equal_the_dense_ones(patterns, dtype):
    operator = pattern_operator(patterns, dtype)
    dense = patterns.signs().astype(np.float64)
    assert operator.shape == dense.shape
    rng = np.random.default_rng(0)
    x = rng.standard_normal((patterns.cells, 4)).astype(dtype)
    y = rng.standard_normal((patterns.count, 4)).astype(dtype)
    tolerance = 1e-3 if dtype == np.float32 else 1e-10
    for got, want in [
        (operator.forward(x), dense @ x),
        (operator.adjoint(y), dense.T @ y),
        (operator.forward(x[:, 0]), dense @ x[:, 0]),
        (operator.adjoint(y[:, 0]), dense.T @ y[:, 0]),
    ]:
        assert got.dtype == dtype and got.shape == want.shape
        np.testing.assert_allclose(got, want, atol=tolerance * np.abs(want).max())


@pytest.mark.parametrize("patterns", SETS, ids=_ids)
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_dot_test(patterns, dtype):
    operator = pattern_operator(patterns, dtype)
    rng = np.random.default_rng(1)
    x = rng.standard_normal(patterns.cells).astype(dtype)
    y = rng.standard_normal(patterns.count).astype(dtype)
    left = float(np.dot(operator.forward(x), y))
    right = float(np.dot(x, operator.adjoint(y)))
    assert abs(left - right) <= (1e-5 if dtype == np.float32 else 1e-12) * np.sqrt(
        patterns.cells * patterns.count
    ) * max(abs(left), 1.0)


def test_the_right_operator_for_each_family():
    assert isinstance(pattern_operator(SETS[0]), HadamardOperator)
    dense = pattern_operator(SETS[-1])
    assert isinstance(dense, PatternOperator) and dense.matrix.dtype == np.float32
    np.testing.assert_array_equal(dense.matrix, SETS[-1].signs())


def test_the_dense_matrix_is_made_only_when_asked():
    operator = pattern_operator(PatternSet("hadamard-scrambled", (16, 16), 30, seed=1))
    assert "matrix" not in vars(operator)
    np.testing.assert_array_equal(operator.matrix, operator.forward(np.eye(256)))


def test_ordered_rows_are_the_image_s_walsh_coefficients():
    # rows 1..n-1 of the sequency order with the flood's row give the image back exactly
    shape = (8, 8)
    image = np.random.default_rng(3).random(shape)
    operator = pattern_operator(PatternSet("hadamard", shape, 63))
    coefficients = np.concatenate([[image.sum()], operator.forward(image.ravel())])
    full = PatternSet("hadamard", shape, 63).hadamard_rows
    rebuilt = HadamardOperator(np.concatenate([[0], full]), np.arange(64), 64).adjoint(coefficients)
    np.testing.assert_allclose(rebuilt / 64, image.ravel(), atol=1e-12)
