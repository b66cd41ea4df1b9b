"""Linear operators with forward and adjoint: the sparsity bases Ψ and the measurement A = S Ψᵀ.

Vectors are 1-D arrays; several vectors at once are the columns of a 2-D array (pylops' matvec
and matmat). Bases also work on rows of images in bulk (``analyze_rows``), which is how the dense
measurement matrix is formed: row i of A = S Ψᵀ is Ψ applied to pattern i.
"""

from functools import cached_property

import numpy as np
import pywt

from dualpix.errors import DualpixError
from dualpix.patterns import PatternSet
from dualpix.patterns.walsh import fwht_columns, hadamard_entries
from dualpix.reconstruction.banded import BandedMatrix


class LinearOperator:
    """A matrix given by its action: ``forward`` computes M x, ``adjoint`` computes Mᵀ y."""

    shape: tuple[int, int]

    def forward(self, x: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def adjoint(self, y: np.ndarray) -> np.ndarray:
        raise NotImplementedError


class Basis(LinearOperator):
    """An orthonormal basis Ψ of images: forward analyses, adjoint synthesises."""

    name: str
    image_shape: tuple[int, int]

    @property
    def shape(self) -> tuple[int, int]:  # type: ignore[override]
        n = self.image_shape[0] * self.image_shape[1]
        return n, n

    def analyze_rows(self, rows: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Coefficients of each row of ``rows`` (b, n), each row a row-major image; written
        into ``out`` when given."""
        raise NotImplementedError

    def synthesize_rows(self, rows: np.ndarray) -> np.ndarray:
        """Images (row-major, one per row) from the coefficient rows of ``rows`` (b, n)."""
        raise NotImplementedError

    def forward(self, x: np.ndarray) -> np.ndarray:
        return _as_columns(self.analyze_rows, x)

    def adjoint(self, y: np.ndarray) -> np.ndarray:
        return _as_columns(self.synthesize_rows, y)


def _as_columns(rowwise, v: np.ndarray) -> np.ndarray:
    """Apply a rows-in, rows-out map to a vector or to the columns of a matrix."""
    v = np.asarray(v)
    if v.ndim == 1:
        return rowwise(v[None, :])[0]
    return rowwise(v.T).T


class IdentityBasis(Basis):
    """The spatial (pixel) basis: the image is its own coefficient vector."""

    name = "identity"

    def __init__(self, image_shape: tuple[int, int]):
        self.image_shape = tuple(image_shape)

    def analyze_rows(self, rows: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        if out is None:
            return _images(rows, self.image_shape).reshape(len(rows), -1)
        out[...] = rows
        return out

    def synthesize_rows(self, rows: np.ndarray) -> np.ndarray:
        return _images(rows, self.image_shape).reshape(len(rows), -1)


MIN_DEFAULT_LEVEL = 3


class WaveletBasis(Basis):
    """Orthonormal 2-D discrete wavelet transform (PyWavelets filters, periodization mode).

    Each level is a pair of small orthogonal matrices taken from ``pywt.dwt`` itself, applied to
    the low-pass block as matrix products, so whole stacks of images transform at BLAS speed.
    The coefficient layout is that of ``pywt.coeffs_to_array(pywt.wavedec2(...))``.

    The default level is PyWavelets' maximum (filters not wrapping) but at least
    ``MIN_DEFAULT_LEVEL``: periodization stays exactly orthogonal when filters wrap, and on
    small images one or two levels leave too many approximation coefficients for a k/5-term
    budget (measured: docs/performance.md, 'Design measurements').
    """

    def __init__(
        self, image_shape: tuple[int, int], wavelet: str = "db8", level: int | None = None
    ):
        self.image_shape = tuple(image_shape)
        self.name = wavelet
        h, w = self.image_shape
        try:
            filter_length = pywt.Wavelet(wavelet).dec_len
        except ValueError:
            raise DualpixError(
                f"unknown wavelet {wavelet!r}; use a PyWavelets name such as db8 or haar"
            ) from None
        divisible = _twos(h, w)
        if divisible == 0:
            raise DualpixError(
                f"a wavelet basis needs even image sides, not {h}x{w}; "
                "choose an even size or --basis identity"
            )
        if level is None:
            deepest_unwrapped = pywt.dwt_max_level(min(h, w), filter_length)
            level = min(max(MIN_DEFAULT_LEVEL, deepest_unwrapped), divisible)
        if level < 1 or level > divisible:
            raise DualpixError(
                f"a {level}-level wavelet transform needs image sides divisible by 2**{level}, "
                f"not {h}x{w}; choose a size such as 128 or a lower level"
            )
        self.level = level
        self._matrices = [
            (_level_matrix(wavelet, h >> j), _level_matrix(wavelet, w >> j)) for j in range(level)
        ]
        self._banded = [(_banded(rows), _banded(cols)) for rows, cols in self._matrices]

    def analyze_rows(self, rows: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Bulk analysis, in chunks of rows so temporaries stay small and cache-friendly.

        Each chunk is laid out as (h, images, w): then both the row and the column transform
        of every level are single large banded matrix products, with no per-image loop.
        ``out`` (rows' shape) receives the coefficients, so a caller can place them inside a
        larger matrix without a copy.
        """
        rows = np.asarray(rows)
        dtype = rows.dtype if rows.dtype in (np.float32, np.float64) else np.float64
        if out is None:
            out = np.empty(rows.shape, dtype=dtype)
        levels = [(r.astype(dtype), c.astype(dtype)) for r, c in self._banded]
        h, w = self.image_shape
        for start in range(0, len(rows), ANALYSIS_CHUNK):
            chunk = rows[start : start + ANALYSIS_CHUNK].astype(dtype, copy=False)
            count = len(chunk)
            stack = chunk.reshape(count, h, w).transpose(1, 0, 2).copy()
            for rows_matrix, cols_matrix in levels:
                bh, bw = rows_matrix.matrix.shape[0], cols_matrix.matrix.shape[0]
                block = np.ascontiguousarray(stack[:bh, :, :bw]).reshape(bh * count, bw)
                block = cols_matrix.right(block).reshape(bh, count * bw)
                stack[:bh, :, :bw] = rows_matrix.left(block).reshape(bh, count, bw)
            out[start : start + count] = stack.transpose(1, 0, 2).reshape(count, h * w)
        return out

    def synthesize_rows(self, rows: np.ndarray) -> np.ndarray:
        images = _images(rows, self.image_shape)
        for rows_matrix, cols_matrix in reversed(self._matrices):
            bh, bw = rows_matrix.shape[0], cols_matrix.shape[0]
            block = np.matmul(images[:, :bh, :bw], cols_matrix.astype(images.dtype))
            images[:, :bh, :bw] = np.matmul(rows_matrix.T.astype(images.dtype), block)
        return images.reshape(len(images), -1)


ANALYSIS_CHUNK = 16
"""patterns transformed at once by ``analyze_rows`` (small: the working set stays in cache)"""
BAND_GROUP = 16
"""approximation (and as many detail) rows per banded block"""


def _banded(matrix: np.ndarray) -> BandedMatrix:
    """A level matrix [approximation; detail] grouped as matching approximation/detail rows."""
    half = len(matrix) // 2
    groups = [
        (
            slice(start, min(start + BAND_GROUP, half)),
            slice(half + start, half + min(start + BAND_GROUP, half)),
        )
        for start in range(0, half, BAND_GROUP)
    ]
    return BandedMatrix(matrix, groups)


def _images(rows: np.ndarray, image_shape: tuple[int, int]) -> np.ndarray:
    """A writable float copy of ``rows`` viewed as a stack of images."""
    rows = np.asarray(rows)
    dtype = rows.dtype if rows.dtype in (np.float32, np.float64) else np.float64
    return np.array(rows, dtype=dtype, copy=True).reshape(len(rows), *image_shape)


def _twos(*sides: int) -> int:
    """How many times every side can be halved exactly."""
    count = 0
    while all(side % (2 ** (count + 1)) == 0 for side in sides):
        count += 1
    return count


def _level_matrix(wavelet: str, length: int) -> np.ndarray:
    """The orthogonal matrix of one periodized DWT level: rows give [approximation; detail]."""
    approx, detail = pywt.dwt(np.eye(length), wavelet, mode="periodization", axis=0)
    matrix = np.vstack([approx, detail])
    if not np.allclose(matrix @ matrix.T, np.eye(length), atol=1e-9):
        raise DualpixError(
            f"wavelet {wavelet!r} is not orthogonal on length {length}; use an orthogonal wavelet"
        )
    return matrix


BASES = ("db8", "haar", "identity")


def make_basis(name: str, image_shape: tuple[int, int], level: int | None = None) -> Basis:
    """A basis by its CLI name: ``identity`` or any orthogonal PyWavelets wavelet (db8, haar...)."""
    if name == "identity":
        return IdentityBasis(image_shape)
    return WaveletBasis(image_shape, name, level)


class PatternOperator(LinearOperator):
    """S: the k x n matrix of ±1 patterns, one pattern per row."""

    def __init__(self, signs: np.ndarray):
        self.matrix = np.asarray(signs)
        self.shape = self.matrix.shape

    def forward(self, x: np.ndarray) -> np.ndarray:
        return self.matrix @ x

    def adjoint(self, y: np.ndarray) -> np.ndarray:
        return self.matrix.T @ y


class HadamardOperator(LinearOperator):
    """S for a Hadamard family: row i is row ``rows[i]`` of H_N read at the columns
    ``positions`` (one per cell), applied through the fast Walsh-Hadamard transform (``fwht``) in
    O(N log N) per signal; the dense k x n matrix exists only if ``matrix`` is asked for.

    S x: the cells placed at their columns of a length-N signal (zeros elsewhere), transformed,
    the rows picked. Sᵀ y: the measurements placed at their rows, transformed (H is symmetric),
    the cells' columns picked.
    """

    def __init__(self, rows: np.ndarray, positions: np.ndarray, length: int):
        self.rows = np.asarray(rows, dtype=np.int64)
        self.positions = np.asarray(positions, dtype=np.int64)
        self.length = int(length)
        self.shape = (len(self.rows), len(self.positions))
        self._in_place = len(self.positions) == self.length and np.array_equal(
            self.positions, np.arange(self.length)
        )

    @classmethod
    def of(cls, patterns: PatternSet) -> "HadamardOperator":
        return cls(patterns.hadamard_rows, patterns.cell_positions, patterns.length)

    def forward(self, x: np.ndarray) -> np.ndarray:
        return self._apply(x, self.positions, self.rows, self._in_place)

    def adjoint(self, y: np.ndarray) -> np.ndarray:
        return self._apply(y, self.rows, self.positions, False)

    def _apply(self, v, into: np.ndarray, out_of: np.ndarray, in_place: bool) -> np.ndarray:
        """Place ``v``'s entries at ``into`` of a length-N signal, transform, read ``out_of``."""
        v = np.asarray(v)
        dtype = v.dtype if v.dtype in (np.float32, np.float64) else np.float64
        if len(v) != len(into):
            raise DualpixError(f"an operand of length {len(v)} does not fit {len(into)}")
        columns = v.reshape(len(v), -1)
        if in_place:
            signal = np.array(columns, dtype=dtype, order="C", copy=True)
        else:
            signal = np.zeros((self.length, columns.shape[1]), dtype=dtype)
            signal[into] = columns
        fwht_columns(signal)
        out = signal[out_of]
        return out[:, 0] if v.ndim == 1 else out

    @cached_property
    def matrix(self) -> np.ndarray:
        """The dense k x n ±1 matrix (float32): only for what needs it whole."""
        return hadamard_entries(self.rows, self.positions).astype(np.float32)


def pattern_operator(patterns: PatternSet, dtype: type = np.float32) -> LinearOperator:
    """S for a pattern set: the fast operator for the Hadamard families, the dense matrix of
    its rows (in ``dtype``) for Bernoulli, whose rows have no fast transform."""
    if patterns.is_hadamard:
        return HadamardOperator.of(patterns)
    return PatternOperator(patterns.signs().astype(dtype))


def acquisition_operator(acquisition, dtype: type = np.float32) -> LinearOperator:
    """S of a scan's completed patterns (an ``Acquisition``): through the transform when the
    file's Hadamard rows are the ones its attributes make (``fast_patterns``, checked at read
    time), otherwise the stored rows as a dense matrix: the file is the truth."""
    fast = acquisition.fast_patterns
    if fast is not None:
        return HadamardOperator.of(fast)
    return PatternOperator(acquisition.signs(dtype))


class MeasurementOperator(LinearOperator):
    """A = S Ψᵀ: coefficients to measurements. Applied matrix-free, or formed once by ``dense``."""

    def __init__(self, patterns: "PatternOperator | HadamardOperator", basis: Basis):
        if patterns.shape[1] != basis.shape[0]:
            raise DualpixError(
                f"patterns have {patterns.shape[1]} pixels but the basis has {basis.shape[0]}"
            )
        self.patterns = patterns
        self.basis = basis
        self.shape = patterns.shape

    def forward(self, x: np.ndarray) -> np.ndarray:
        return self.patterns.forward(self.basis.adjoint(x))

    def adjoint(self, y: np.ndarray) -> np.ndarray:
        return self.basis.forward(self.patterns.adjoint(y))

    @cached_property
    def dense(self) -> np.ndarray:
        """The k x n matrix itself: row i is Ψ applied to pattern i (one bulk transform)."""
        return self.basis.analyze_rows(self.patterns.matrix)
