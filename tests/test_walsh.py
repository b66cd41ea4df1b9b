"""The fast Walsh-Hadamard transform and the orders of the 2-D Walsh-Hadamard patterns."""

import numpy as np
import pytest
import scipy.linalg

from dualpix.errors import DualpixError
from dualpix.patterns import fwht
from dualpix.patterns.walsh import (
    ENTRY_CHUNK,
    PRODUCT_ELEMENTS,
    hadamard_entries,
    ordered_rows,
    sequency,
    sylvester,
)


@pytest.mark.parametrize("length", [1, 2, 8, 16, 64, 512])
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_fwht_is_the_sylvester_product_for_many_signals(length, dtype):
    H = scipy.linalg.hadamard(length).astype(np.float64)
    signals = np.random.default_rng(length).standard_normal((7, length)).astype(dtype)
    out = fwht(signals)
    assert out.dtype == dtype
    tolerance = 1e-4 * np.sqrt(length) if dtype == np.float32 else 1e-10
    np.testing.assert_allclose(out, signals.astype(np.float64) @ H.T, atol=tolerance)


def test_fwht_works_along_any_axis_and_leaves_its_input_alone():
    rng = np.random.default_rng(1)
    cube = rng.standard_normal((3, 32, 5))
    kept = cube.copy()
    along = fwht(cube, axis=1)
    np.testing.assert_array_equal(cube, kept)
    expected = np.einsum("ij,ajb->aib", scipy.linalg.hadamard(32), cube)
    np.testing.assert_allclose(along, expected, atol=1e-10)
    np.testing.assert_allclose(fwht(fwht(cube, axis=1), axis=1), 32 * cube, atol=1e-10)


def test_fwht_of_integers_is_float64():
    out = fwht(np.array([1, 0, 0, 0], dtype=np.int8))
    assert out.dtype == np.float64
    np.testing.assert_array_equal(out, [1, 1, 1, 1])


def test_fwht_refuses_a_length_that_is_not_a_power_of_two():
    with pytest.raises(DualpixError, match="power-of-two length, not 12"):
        fwht(np.zeros(12))


def test_2d_transform_is_fwht_of_the_flattened_grid():
    # H_{hw} = H_h ⊗ H_w: row r is the outer product of rows r // w and r % w
    h, w = 4, 8
    image = np.random.default_rng(2).standard_normal((h, w))
    both_axes = fwht(fwht(image, axis=0), axis=1).ravel()
    np.testing.assert_allclose(fwht(image.ravel()), both_axes, atol=1e-10)
    rows = hadamard_entries(np.arange(h * w), np.arange(h * w))
    r = 13
    np.testing.assert_array_equal(
        rows[r].reshape(h, w), np.outer(sylvester(h)[r // w], sylvester(w)[r % w])
    )


def test_sequency_counts_the_sign_changes_of_each_row():
    H = scipy.linalg.hadamard(128)
    changes = (np.diff(H, axis=1) != 0).sum(axis=1)
    np.testing.assert_array_equal(sequency(np.arange(128), 128), changes)


@pytest.mark.parametrize("order", ["sequency", "cake-cutting"])
def test_orders_are_permutations_starting_at_the_all_ones_row(order):
    rows = ordered_rows((8, 16), order)
    assert sorted(rows) == list(range(128))
    assert rows[0] == 0


def _pieces(pattern: np.ndarray) -> int:
    """Connected constant-sign regions (4-neighbours) of a ±1 image."""
    import scipy.ndimage

    return sum(scipy.ndimage.label(pattern == sign)[1] for sign in (-1, 1))


def test_cake_cutting_sorts_by_the_connected_pieces_of_the_patterns():
    shape = (8, 8)
    rows = ordered_rows(shape, "cake-cutting")
    patterns = hadamard_entries(rows, np.arange(64)).reshape(-1, *shape)
    pieces = [_pieces(p) for p in patterns]
    assert pieces == sorted(pieces)
    assert pieces[:3] == [1, 2, 2]


def test_sequency_order_puts_the_low_frequencies_first():
    shape = (16, 16)
    rows = ordered_rows(shape, "sequency")
    patterns = hadamard_entries(rows, np.arange(256)).reshape(-1, *shape)
    down = (np.diff(patterns, axis=1) != 0).sum(axis=1).max(axis=1)
    across = (np.diff(patterns, axis=2) != 0).sum(axis=2).max(axis=1)
    keys = list(zip((down + across).tolist(), (down**2 + across**2).tolist(), strict=True))
    assert keys == sorted(keys) and keys[:3] == [(0, 0), (1, 1), (1, 1)]


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_large_blocks_take_the_product_stages_and_agree_with_the_additions(dtype):
    # 4096 x 256 = 2^20 elements: radix-16 products; 4096 x 8 columns at a time: additions
    assert 4096 * 256 >= PRODUCT_ELEMENTS > 4096 * 8
    block = np.random.default_rng(4).standard_normal((4096, 256)).astype(dtype)
    whole = fwht(block, axis=0)
    pieces = np.hstack([fwht(block[:, i : i + 8], axis=0) for i in range(0, 256, 8)])
    H = sylvester(64).astype(np.float64)  # H_4096 = H_64 ⊗ H_64
    cube = block.astype(np.float64).reshape(64, 64, 256)
    exact = np.einsum("ij,jkm->ikm", H, np.einsum("ij,kjm->kim", H, cube)).reshape(4096, 256)
    tolerance = 1e-4 * np.abs(exact).max() if dtype == np.float32 else 1e-9
    np.testing.assert_allclose(whole, exact, atol=tolerance)
    np.testing.assert_allclose(pieces, exact, atol=tolerance)


def test_entries_made_in_chunks_are_the_transform_s_rows():
    # 70 x 65536 entries is more than one chunk; row r of H_N is the transform of e_r
    assert 70 * 65536 > ENTRY_CHUNK
    rows = np.random.default_rng(5).choice(65536, size=70, replace=False)
    units = np.zeros((70, 65536))
    units[np.arange(70), rows] = 1
    np.testing.assert_array_equal(hadamard_entries(rows, np.arange(65536)), fwht(units))
