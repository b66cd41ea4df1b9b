"""Step sizes for first-order solvers: a bound on ||S||, the norm of the pattern matrix.

Power iterations would cost dozens of passes over the patterns; each family's norm is known
in closed form instead.
"""

import math

NORM_MARGIN = 10.0
"""added to the Bai–Yin edge: a k x n ±1 matrix exceeds √n + √k + t with probability < e^(-t²/8)"""


def bernoulli_norm_bound(rows: int, columns: int) -> float:
    """An upper bound on the spectral norm of a random ±1 matrix: the largest singular value
    of an i.i.d. ±1 matrix concentrates at √n + √k (Bai–Yin) with sub-Gaussian tails."""
    return math.sqrt(rows) + math.sqrt(columns) + NORM_MARGIN


def orthogonal_rows_norm(columns: int) -> float:
    """The spectral norm of any set of rows of an n x n Hadamard matrix, exactly: H Hᵀ = n I,
    so the rows are orthogonal, each of norm √n."""
    return math.sqrt(columns)
