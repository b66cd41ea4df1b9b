"""The linear inverse for rows of a Hadamard matrix: the least-squares image, in one product.

Rows of an n x n Hadamard matrix are orthogonal with S Sᵀ = n I, and the all-ones row is the
flood's sum Σx, so x̂ = (Sᵀ y + Σx) / n is the least-squares (and minimum-norm) image: exact
once all rows are measured, and for sequency-ordered rows the image low-passed to the
measured sequencies. It is the start point and the quick look; TV and AMP recover more.
"""

import numpy as np

from dualpix.reconstruction.operators import LinearOperator


def orthogonal_inverse(
    patterns: LinearOperator, measurements: np.ndarray, total: np.ndarray
) -> np.ndarray:
    """x̂ (n, channels) from ``measurements`` (k, channels) and Σx per channel ``total``, for
    ``patterns`` S whose rows are Hadamard rows other than the all-ones one."""
    n = patterns.shape[1]
    y = np.asarray(measurements, np.float64).reshape(patterns.shape[0], -1)
    return (patterns.adjoint(y) + np.asarray(total, np.float64).reshape(1, -1)) / n
