"""Aᵀ of a transport scan (n x k): the atoms that every pixel's pursuit chooses among.

A pursuit asks two things of it: y Aᵀ for a block's measurements or residuals (B, n), which
screens every cell, and some of its rows, the atoms of a pool (..., k). ``DenseAtoms`` holds
Aᵀ whole, as float32 on the array module: any patterns, any basis. ``HadamardAtoms`` never
forms it, for Walsh-Hadamard rows in the spatial basis: y Aᵀ is a fast transform of each
pixel's measurements, O(N log N) instead of O(k n), and an atom is the product of two small
tables (the Kronecker split of H_N, below). Both give ±1 atoms exactly; their screening
products differ in rounding only.
"""

import copy
from typing import Any

import numpy as np

from dualpix.patterns.walsh import addition_stages, fwht_columns, hadamard_entries
from dualpix.reconstruction.backend import to_host
from dualpix.reconstruction.operators import HadamardOperator

READ_BACK = 256
"""cells read out of the transform at a time: their rows stay in cache while they are turned
into columns of the (B, n) result (faster than one gather and transpose: docs/performance.md,
'Where the time of a block goes')"""

WIDENED_CELLS = 4096
"""atoms widened to float64 at a time for a float64 product (a slice, not a copy of Aᵀ)"""


class DenseAtoms:
    """Aᵀ as a C-ordered (n, k) float32 array on the array module ``xp``."""

    def __init__(self, matrix: Any, xp: Any = np):
        self.matrix = matrix
        self.xp = xp
        self.shape = matrix.shape

    def on(self, xp: Any) -> "DenseAtoms":
        """The same atoms on another array module."""
        return DenseAtoms(xp.asarray(self.matrix), xp)

    def correlate(self, y: Any) -> Any:
        """y Aᵀ (B, n) float32 for rows y (B, k) float32."""
        return self.xp.matmul(y, self.matrix.T)

    def times(self, columns: Any) -> Any:
        """Aᵀ X (n, m) in float64 for X (k, m) float64, Aᵀ widened a slice of cells at a time."""
        xp = self.xp
        out = xp.empty((self.shape[0], columns.shape[1]), dtype=xp.float64)
        for first in range(0, self.shape[0], WIDENED_CELLS):
            part = self.matrix[first : first + WIDENED_CELLS].astype(xp.float64)
            out[first : first + len(part)] = xp.matmul(part, columns)
        return out

    def take(self, cells: Any) -> Any:
        """The atoms of ``cells`` (any shape of indices), (*cells.shape, k) float32."""
        return self.xp.take(self.matrix, cells, axis=0)


class HadamardAtoms:
    """Aᵀ of rows of H_N at the cells' columns (``HadamardOperator``), on the array module
    ``xp``.

    H_N = H_high ⊗ H_low when each index is split into its high and low bits, so the entry at
    row r, column c is H[r_high, c_high] · H[r_low, c_low]: the atom of a cell is the product
    of a row of each of two tables of the scan's k rows, √N x k int8 entries each (2 x 256 kB
    at the Fig. 2 size, where Aᵀ would be 262 MB).
    """

    def __init__(self, patterns: HadamardOperator):
        self.patterns = patterns
        self.shape = patterns.shape[::-1]
        self.length = patterns.length
        self.rows, self.positions = patterns.rows, patterns.positions
        self.low_bits = (patterns.length.bit_length() - 1) // 2
        low = np.arange(1 << self.low_bits)
        high = np.arange(patterns.length >> self.low_bits)
        self.low = hadamard_entries(low, self.rows & (len(low) - 1))  # int8 ±1
        self.high = hadamard_entries(high, self.rows >> self.low_bits)
        self.xp = np

    def on(self, xp: Any) -> "HadamardAtoms":
        """The same atoms on another array module (their index arrays and tables moved)."""
        moved = copy.copy(self)
        for name in ("rows", "positions", "low", "high"):
            setattr(moved, name, xp.asarray(getattr(self, name)))
        moved.xp = xp
        return moved

    def correlate(self, y: Any) -> Any:
        """y Aᵀ (B, n) float32: each row of y placed at the scan's rows of a length-N signal,
        transformed (H is symmetric), read at the cells' columns."""
        xp = self.xp
        signal = xp.zeros((self.length, len(y)), dtype=xp.float32)
        signal[self.rows] = y.astype(xp.float32).T
        if xp is np:
            fwht_columns(signal)
        else:  # the butterflies alone: array operations every array module has
            addition_stages(signal, xp)
        out = xp.empty((len(y), len(self.positions)), dtype=xp.float32)
        for first in range(0, out.shape[1], READ_BACK):
            cells = self.positions[first : first + READ_BACK]
            out[:, first : first + len(cells)] = signal[cells].T
        return out

    def times(self, columns: Any) -> Any:
        """Aᵀ X (n, m) in float64 for X (k, m) float64: the operator's adjoint, on the host."""
        return self.xp.asarray(self.patterns.adjoint(to_host(columns).astype(np.float64)))

    def take(self, cells: Any) -> Any:
        """The atoms of ``cells`` (any shape of indices), (*cells.shape, k) float32: the two
        tables' rows gathered and multiplied as int8 (a quarter of the bytes), widened once."""
        xp = self.xp
        columns = self.positions[cells]
        atoms = xp.take(self.high, columns >> self.low_bits, axis=0)
        atoms *= xp.take(self.low, columns & (len(self.low) - 1), axis=0)
        return atoms.astype(xp.float32)
