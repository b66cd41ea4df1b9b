"""Bernoulli ±1 rows: each row from its own generator keyed by (seed, row index)."""

import numpy as np


def bernoulli_signs(seed: int, shape: tuple[int, int], count: int, start: int = 0) -> np.ndarray:
    """Rows ``start .. start+count-1`` of the pattern set, as int8 ±1 of shape (count, h*w).

    Each row comes from its own generator keyed by (seed, row index), so any slice of the set can
    be produced without the rows before it and a resumed scan sees the same patterns.
    """
    h, w = shape
    n = h * w
    signs = np.empty((count, n), dtype=np.int8)
    for i in range(count):
        rng = np.random.default_rng([seed, start + i])
        bits = rng.integers(0, 2, size=n, dtype=np.int8)
        signs[i] = 2 * bits - 1
    return signs
