"""Aᵀ of Hadamard rows, never formed: its atoms are the dense Aᵀ's exactly, its screening
products equal theirs to float32 rounding, and a transport reconstructed through them is the one
the dense matrix gives."""

import numpy as np
import pytest

from dualpix.patterns import PatternSet
from dualpix.reconstruction.operators import HadamardOperator
from dualpix.reconstruction.transport.atoms import DenseAtoms, HadamardAtoms
from dualpix.reconstruction.transport.reconstruct import TransportSettings, reconstruct_transport

SETS = [
    PatternSet("hadamard", (16, 16), 90, seed=1),
    PatternSet("hadamard-scrambled", (10, 13), 90, seed=2),
    PatternSet("hadamard-scrambled", (8, 16), 90, seed=3),  # N = 2^7: unequal halves of bits
    PatternSet("hadamard-vd", (32, 32), 90, seed=4, share=0.5),
]


@pytest.mark.parametrize("patterns", SETS, ids=lambda p: f"{p.family}-{p.shape[1]}x{p.shape[0]}")
def test_hadamard_atoms_are_the_dense_atoms(patterns):
    dense = DenseAtoms(np.ascontiguousarray(patterns.signs().T.astype(np.float32)))
    fast = HadamardAtoms(HadamardOperator.of(patterns))
    assert fast.shape == dense.shape == (patterns.cells, patterns.count)
    rng = np.random.default_rng(0)
    cells = rng.integers(0, patterns.cells, (3, 7))
    taken = fast.take(cells)
    assert taken.dtype == np.float32 and taken.shape == (3, 7, patterns.count)
    np.testing.assert_array_equal(taken, dense.take(cells))
    y = rng.standard_normal((5, patterns.count)).astype(np.float32)
    screened = fast.correlate(y)
    assert screened.dtype == np.float32 and screened.flags.c_contiguous
    want = dense.correlate(y)
    np.testing.assert_allclose(screened, want, atol=1e-5 * np.abs(want).max())


@pytest.fixture(scope="module")
def spread_scan():
    """Sparse direct light plus smooth light from everywhere (the global part is fitted), on a
    scrambled grid whose side is not a power of two: the operator, truth, y, noise, flood."""
    grid = (24, 24)
    patterns = PatternSet("hadamard-scrambled", grid, 400, seed=7)
    rng = np.random.default_rng(5)
    truth = np.zeros((30, patterns.cells))
    for row in truth:
        row[rng.choice(patterns.cells, rng.integers(1, 20), replace=False)] = rng.uniform(0.2, 1)
    yy, xx = np.mgrid[: grid[0], : grid[1]] / grid[0]
    smooth = np.exp(-((xx - 0.4) ** 2 + (yy - 0.5) ** 2) / 0.3).ravel()
    truth[::2] += 0.3 * truth[::2].sum(axis=1, keepdims=True) * smooth / smooth.sum()
    y = (patterns.signs().astype(np.float64) @ truth.T).astype(np.float32)
    return HadamardOperator.of(patterns), truth, y, np.zeros(len(truth)), truth.sum(axis=1)


def test_a_transport_through_the_transform_is_the_dense_ones(spread_scan):
    operator, truth, y, noise, flood = spread_scan
    grid = (24, 24)
    fast = reconstruct_transport(operator, y, noise, grid, flood=flood)
    dense = reconstruct_transport(operator.matrix, y, noise, grid, flood=flood)
    assert fast.global_weights is not None and np.any(fast.global_weights)
    lights = np.random.default_rng(6).integers(0, 2, (20, truth.shape[1])).astype(np.float64)
    want = lights @ truth.T

    def error(result) -> float:
        rows = result.coefficients.toarray() + result.global_weights @ result.global_functions
        return float(np.linalg.norm(lights @ rows.T - want) / np.linalg.norm(want))

    assert error(fast) < 1e-3 and error(dense) < 1e-3
    assert error(fast) == pytest.approx(error(dense), abs=1e-4)


def test_hadamard_atoms_travel_to_dask_workers_and_give_the_same_bits(spread_scan):
    pytest.importorskip("dask.distributed")
    operator, _, y, noise, flood = spread_scan
    here = reconstruct_transport(
        operator, y, noise, (24, 24), TransportSettings(block=8), flood=flood
    )
    settings = TransportSettings(block=8, workers=2)
    there = reconstruct_transport(operator, y, noise, (24, 24), settings, flood=flood)
    for name in ("data", "indices", "indptr"):
        np.testing.assert_array_equal(
            getattr(here.coefficients, name), getattr(there.coefficients, name)
        )
    np.testing.assert_array_equal(here.global_weights, there.global_weights)
