"""Pattern sets: every family's rows, made a block at a time, and their file attributes."""

import numpy as np
import pytest

from dualpix.errors import DualpixError
from dualpix.patterns import PatternSet, bernoulli_signs, pack_signs
from dualpix.patterns.walsh import hadamard_entries, ordered_rows

HADAMARD = ("hadamard", "hadamard-scrambled", "hadamard-vd")


def test_bernoulli_set_is_todays_rows_bit_for_bit():
    rows = PatternSet("bernoulli", (5, 7), 30, seed=9, start=4)
    np.testing.assert_array_equal(rows.signs(), bernoulli_signs(9, (5, 7), 30, start=4))
    np.testing.assert_array_equal(rows.signs(10, 5), bernoulli_signs(9, (5, 7), 5, start=14))


@pytest.mark.parametrize("family", HADAMARD)
def test_hadamard_rows_are_distinct_orthogonal_rows_without_the_all_ones_row(family):
    rows = PatternSet(family, (16, 16), 120, seed=2).signs().astype(np.int64)
    assert rows.shape == (120, 256) and rows.dtype == np.int64
    assert set(np.unique(rows)) == {-1, 1}
    np.testing.assert_array_equal(rows @ rows.T, 256 * np.eye(120, dtype=np.int64))
    assert not (rows == 1).all(axis=1).any()


@pytest.mark.parametrize("family", HADAMARD)
def test_any_block_is_the_same_rows_as_the_whole(family):
    whole = PatternSet(family, (8, 16), 100, seed=5)
    np.testing.assert_array_equal(whole.signs(30, 20), whole.signs()[30:50])
    blocks = np.concatenate(list(whole.packed_blocks(rows=32)))
    np.testing.assert_array_equal(blocks, pack_signs(whole.signs()))
    again = PatternSet(family, (8, 16), 100, seed=5)
    np.testing.assert_array_equal(again.signs(), whole.signs())


def test_ordered_hadamard_takes_the_order_from_its_second_row():
    for order in ("sequency", "cake-cutting"):
        rows = PatternSet("hadamard", (8, 8), 20, order=order).hadamard_rows
        np.testing.assert_array_equal(rows, ordered_rows((8, 8), order)[1:21])
    later = PatternSet("hadamard", (8, 8), 5, start=20)
    np.testing.assert_array_equal(later.hadamard_rows, ordered_rows((8, 8), "sequency")[21:26])


def test_variable_density_takes_the_lowest_share_then_random_rows_beyond():
    ordered = ordered_rows((16, 16), "sequency")[1:]
    rows = PatternSet("hadamard-vd", (16, 16), 40, seed=3, share=0.25).hadamard_rows
    np.testing.assert_array_equal(rows[:10], ordered[:10])
    rest = rows[10:]
    assert len(set(rest)) == 30 and not set(rest) & set(ordered[:10])
    assert not np.array_equal(rest, ordered[10:40])  # random, not the next in order
    other = PatternSet("hadamard-vd", (16, 16), 40, seed=4, share=0.25).hadamard_rows
    assert not np.array_equal(other[10:], rest)
    first = PatternSet("hadamard-vd", (16, 16), 40, seed=3, share=0.25).with_rows(0, 12)
    np.testing.assert_array_equal(first.hadamard_rows, rows[:12])  # a partial scan's rows
    assert first.total == 40
    everything = PatternSet("hadamard-vd", (16, 16), 40, share=1.0).hadamard_rows
    np.testing.assert_array_equal(everything, ordered[:40])


def test_scrambled_rows_fit_any_grid_and_change_with_the_seed():
    odd = PatternSet("hadamard-scrambled", (5, 7), 31, seed=1)
    assert odd.length == 64
    signs = odd.signs()
    assert signs.shape == (31, 35) and len({row.tobytes() for row in signs}) == 31
    # each row is a row of H_64 read at 35 distinct columns
    assert len(set(odd.cell_positions)) == 35 and odd.cell_positions.max() < 64
    np.testing.assert_array_equal(signs, hadamard_entries(odd.hadamard_rows, odd.cell_positions))
    other = PatternSet("hadamard-scrambled", (5, 7), 31, seed=2)
    assert not np.array_equal(other.signs(), signs)
    # random-like: about half the cells lit, no row is a low-frequency pattern
    square = PatternSet("hadamard-scrambled", (32, 32), 200, seed=1).signs()
    lit = (square > 0).mean(axis=1)
    assert 0.45 < lit.mean() < 0.55


@pytest.mark.parametrize("family", ["hadamard", "hadamard-vd"])
def test_ordered_families_refuse_sides_that_are_not_powers_of_two(family):
    with pytest.raises(DualpixError, match=r"powers of two, not 24x16.*hadamard-scrambled"):
        PatternSet(family, (16, 24), 10)


@pytest.mark.parametrize(
    ("arguments", "message"),
    [
        (("hadamard", (8, 8), 64), "has 63 hadamard patterns"),
        (("hadamard-scrambled", (5, 7), 70), "has 63 hadamard-scrambled patterns"),
        (("fourier", (8, 8), 5), "unknown pattern family 'fourier'"),
        (("hadamard", (8, 8), 5, 0, 0, "zigzag"), "unknown pattern order 'zigzag'"),
        (("hadamard-vd", (8, 8), 5, 0, 0, "sequency", 1.5), "share 1.5 must be between"),
        (("bernoulli", (8, 8), -1), "must not be negative"),
        (("bernoulli", (8, 8), 1, -3), "seed -3 must be"),
    ],
)
def test_impossible_sets_are_refused_in_one_line(arguments, message):
    with pytest.raises(DualpixError, match=message) as caught:
        PatternSet(*arguments)
    assert "\n" not in str(caught.value)


@pytest.mark.parametrize(
    "patterns",
    [
        PatternSet("bernoulli", (8, 8), 10, seed=3),
        PatternSet("hadamard", (8, 8), 10, seed=3, order="cake-cutting"),
        PatternSet("hadamard-scrambled", (6, 5), 10, seed=3),
        PatternSet("hadamard-vd", (8, 16), 10, seed=3, share=0.3),
    ],
)
def test_attributes_round_trip(patterns):
    attrs = patterns.attributes()
    assert attrs["pattern_kind"] == patterns.family
    again = PatternSet.from_attributes(attrs, patterns.shape, patterns.count)
    assert again == patterns
    np.testing.assert_array_equal(again.signs(), patterns.signs())


def test_bernoulli_attributes_are_todays():
    assert PatternSet("bernoulli", (8, 8), 3, seed=7).attributes() == {
        "pattern_kind": "bernoulli",
        "seed": 7,
    }


@pytest.mark.parametrize(
    ("attrs", "message"),
    [
        ({"pattern_kind": "walsh", "seed": 1}, "pattern_kind is 'walsh'"),
        ({"pattern_kind": "hadamard", "seed": 1.5}, "seed is 1.5, not an integer"),
        ({"pattern_kind": "hadamard", "seed": 1, "pattern_order": "up"}, "pattern_order is 'up'"),
        ({"pattern_kind": "hadamard", "seed": 1}, "pattern_order is None"),
        (
            {"pattern_kind": "hadamard-vd", "seed": 1, "pattern_order": "sequency"},
            "pattern_share is None",
        ),
        (
            {
                "pattern_kind": "hadamard-vd",
                "seed": 1,
                "pattern_order": "sequency",
                "pattern_share": float("nan"),
            },
            "pattern_share is nan",
        ),
    ],
)
def test_bad_attributes_are_refused_in_one_line(attrs, message):
    with pytest.raises(DualpixError, match=message):
        PatternSet.from_attributes(attrs, (8, 8), 4)
