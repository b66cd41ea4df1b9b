"""The Walsh-Hadamard transform and the rows of Sylvester Hadamard matrices.

H_N (N a power of two) in natural (Sylvester) order has entry (-1)^popcount(r & j) at row r,
column j. For a grid of h x w cells, both powers of two, H_{hw} = H_h ⊗ H_w, so row r of H_{hw}
read row-major as an image is the outer product of row r // w of H_h and row r % w of H_w: the
2-D Walsh-Hadamard patterns, and the 1-D transform of a flattened image is the 2-D transform.
"""

from functools import cache
from typing import Any

import numpy as np

from dualpix.errors import DualpixError


def is_power_of_two(value: int) -> bool:
    return value >= 1 and value & (value - 1) == 0


def next_power_of_two(value: int) -> int:
    return 1 << max(0, int(value) - 1).bit_length()


def fwht(values: np.ndarray, axis: int = -1) -> np.ndarray:
    """H_N v along ``axis`` (unnormalised, natural order), for every other index at once.

    float32 stays float32 and float64 float64 (anything else becomes float64); the input is
    not changed. The length along ``axis`` must be a power of two. The butterflies run in place
    on a copy laid out (N, signals), so each pass is a few large contiguous numpy operations
    (measured against a compiled transform and cache-blocked variants: docs/performance.md).
    """
    values = np.asarray(values)
    dtype = values.dtype if values.dtype in (np.float32, np.float64) else np.float64
    length = values.shape[axis]
    if not is_power_of_two(length):
        raise DualpixError(f"a Walsh-Hadamard transform needs a power-of-two length, not {length}")
    moved = np.moveaxis(values, axis, 0)
    work = np.array(moved, dtype=dtype, order="C", copy=True).reshape(length, -1)
    fwht_columns(work)
    return np.moveaxis(work.reshape(moved.shape), 0, axis)


RADIX = 16
"""stages done at once, as one product with H_16, on large arrays"""
PRODUCT_ELEMENTS = 1 << 20
"""arrays of at least this many elements take the radix-16 products (BLAS on one thread: 2 to 3
times faster than the additions there, measured: docs/performance.md); smaller ones, where
limiting BLAS's threads would cost more than it saves, the radix-2 additions. The choice
depends on the shape alone, so the bits never depend on the load or the cores."""


def fwht_columns(work: np.ndarray) -> None:
    """Transform the columns of ``work`` (N, M), C-ordered float, in place (no copy: for
    callers that built the array themselves)."""
    if work.size == 0 or work.shape[0] == 1:
        return
    if work.size < PRODUCT_ELEMENTS:
        addition_stages(work)
        return
    with _blas_threads().limit(limits=1, user_api="blas"):
        _product_stages(work)


def addition_stages(work: Any, xp: Any = np) -> None:
    """Radix-2 butterflies in place on ``work`` (N, M): per stage, a few large contiguous
    operations, on any array module ``xp`` (numpy, or CuPy for arrays on a GPU)."""
    length = work.shape[0]
    half = 1
    while half < length:
        view = work.reshape(length // (2 * half), 2, -1)
        upper, lower = view[:, 0], view[:, 1]
        kept = upper.copy()
        upper += lower
        xp.subtract(kept, lower, out=lower)
        half *= 2


def _product_stages(work: np.ndarray) -> None:
    """log16(N) passes, each H_16 (or a smaller H at the last) times every group of 16 rows
    ``span`` apart, written alternately into a scratch array and back."""
    length = work.shape[0]
    source, target = work, np.empty_like(work)
    span = 1
    while span < length:
        small = min(RADIX, length // span)
        shape = (length // (small * span), small, -1)
        matrix = sylvester(small).astype(work.dtype)
        np.matmul(matrix, source.reshape(shape), out=target.reshape(shape))
        source, target = target, source
        span *= small
    if source is not work:
        work[...] = source


@cache
def _blas_threads():
    """One controller for every call: making one reads the loaded libraries (slow)."""
    from threadpoolctl import ThreadpoolController

    return ThreadpoolController()


def sylvester(length: int) -> np.ndarray:
    """H_length itself, int8 (small lengths only: it is length² bytes)."""
    index = np.arange(length)
    return hadamard_entries(index, index)


ENTRY_CHUNK = 1 << 22
"""entries computed at once by ``hadamard_entries`` (its int64 temporaries stay at 32 MiB)"""


def hadamard_entries(rows: np.ndarray, columns: np.ndarray) -> np.ndarray:
    """int8 ±1 of shape (len(rows), len(columns)): H_N's entries at those natural-order rows and
    columns, (-1)^popcount(r & j), for any N above every index."""
    rows = np.asarray(rows, dtype=np.int64)
    columns = np.asarray(columns, dtype=np.int64)
    out = np.empty((len(rows), len(columns)), dtype=np.int8)
    step = max(1, ENTRY_CHUNK // max(1, len(columns)))
    for first in range(0, len(rows), step):
        parity = np.bitwise_count(rows[first : first + step, None] & columns[None, :]) & 1
        out[first : first + step] = 1 - 2 * parity.astype(np.int8)
    return out


def sequency(index: np.ndarray, length: int) -> np.ndarray:
    """Sign changes along row ``index`` of H_length (natural order): the inverse Gray code of
    the index's bits reversed."""
    bits = length.bit_length() - 1
    index = np.asarray(index, dtype=np.int64)
    reversed_bits = np.zeros_like(index)
    for bit in range(bits):
        reversed_bits |= ((index >> bit) & 1) << (bits - 1 - bit)
    changes = reversed_bits.copy()
    shift = 1
    while shift < bits:
        changes ^= changes >> shift
        shift *= 2
    return changes


ORDERS = ("sequency", "cake-cutting")
"""how the rows of an ordered Hadamard family follow each other"""


def ordered_rows(shape: tuple[int, int], order: str) -> np.ndarray:
    """Natural-order row indices of H_{hw} for a grid (h, w), lowest first, all-ones row first.

    ``sequency``: by sa + sb (sa, sb the sign changes down and across the pattern), ties by
    sa² + sb², so the first k rows are the patterns of lowest 2-D spatial frequency, a
    triangle of them rounded at its corners (measured 0.1-0.8 dB above the quarter disc of
    sa² + sb² under TV: docs/performance.md). ``cake-cutting``: by the number of connected
    pieces of the pattern, (sa + 1)(sb + 1) (Yu et al. 2019, Sci. Rep. 9: 'cake-cutting'
    ordering). Ties go by natural index, so the order is one fixed permutation.
    """
    h, w = shape
    across = sequency(np.arange(w), w)
    down = sequency(np.arange(h), h)
    sa = np.repeat(down, w)
    sb = np.tile(across, h)
    if order == "sequency":
        radial = sa * sa + sb * sb
        key = (sa + sb) * (int(radial.max()) + 1) + radial
    elif order == "cake-cutting":
        key = (sa + 1) * (sb + 1)
    else:
        raise DualpixError(f"unknown order {order!r}; choose {' or '.join(ORDERS)}")
    return np.argsort(key, kind="stable")
