"""Packed storage of ±1 rows (one bit per cell) and the 0/1 halves a projector shows."""

import numpy as np


def pack_signs(signs: np.ndarray) -> np.ndarray:
    """Packed storage: bit 1 means +1, row-major pixels, ``np.packbits`` along each row."""
    return np.packbits(signs > 0, axis=1)


def unpack_signs(packed: np.ndarray, n: int, dtype: type = np.float32) -> np.ndarray:
    """Inverse of :func:`pack_signs`: a (k, n) array of ±1 in ``dtype``."""
    bits = np.unpackbits(np.asarray(packed, dtype=np.uint8), axis=1, count=n)
    out = bits.astype(dtype)
    out *= 2
    out -= 1
    return out


def halves(signs_row: np.ndarray, shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """The positive and negative 0/1 frames of one ±1 pattern, each of the grid's shape."""
    grid = np.asarray(signs_row).reshape(shape)
    positive = (grid > 0).astype(np.uint8)
    return positive, 1 - positive
