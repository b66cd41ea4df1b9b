"""The Walsh-Hadamard transform and the rows of Sylvester Hadamard matrices.

H_N (N a power of two) in natural (Sylvester) order has entry (-1)^popcount(r & j) at row r,
column j. For a grid of h x w cells, both powers of two, H_{hw} = H_h ⊗ H_w, so row r of H_{hw}
read row-major as an image is the outer product of row r // w of H_h and row r % w of H_w: the
2-D Walsh-Hadamard patterns, and the 1-D transform of a flattened image is the 2-D transform.
"""

import numpy as np

from dualpix.errors import DualpixError

SMALL_SIDE = 16
"""the first butterflies are done as one product with H_16: four passes over the data become
one (measured faster than radix-2 throughout: docs/performance.md)"""


def is_power_of_two(value: int) -> bool:
    return value >= 1 and value & (value - 1) == 0


def next_power_of_two(value: int) -> int:
    return 1 << max(0, int(value) - 1).bit_length()


def fwht(values: np.ndarray, axis: int = -1) -> np.ndarray:
    """H_N v along ``axis`` (unnormalised, natural order), for every other index at once.

    float32 stays float32 and float64 float64 (anything else becomes float64); the input is
    not changed. The length along ``axis`` must be a power of two. The butterflies run in place
    on a copy laid out (N, signals), so each pass is a few large contiguous numpy operations.
    """
    values = np.asarray(values)
    dtype = values.dtype if values.dtype in (np.float32, np.float64) else np.float64
    length = values.shape[axis]
    if not is_power_of_two(length):
        raise DualpixError(f"a Walsh-Hadamard transform needs a power-of-two length, not {length}")
    moved = np.moveaxis(values, axis, 0)
    work = np.array(moved, dtype=dtype, order="C", copy=True).reshape(length, -1)
    _butterflies(work)
    return np.moveaxis(work.reshape(moved.shape), 0, axis)


def _butterflies(work: np.ndarray) -> None:
    """Transform the columns of ``work`` (N, M), C-ordered, in place."""
    length, signals = work.shape
    small = min(SMALL_SIDE, length)
    if small > 1:
        # the lowest log2(small) stages at once: H_small applied to each run of `small` rows
        blocks = work.reshape(length // small, small, signals)
        blocks[...] = np.matmul(sylvester(small).astype(work.dtype), blocks)
    half = small
    while half < length:
        view = work.reshape(length // (2 * half), 2, half * signals)
        upper, lower = view[:, 0], view[:, 1]
        kept = upper.copy()
        upper += lower
        np.subtract(kept, lower, out=lower)
        half *= 2


def sylvester(length: int) -> np.ndarray:
    """H_length itself, int8 (small lengths only: it is length² bytes)."""
    index = np.arange(length)
    return hadamard_entries(index, index)


def hadamard_entries(rows: np.ndarray, columns: np.ndarray) -> np.ndarray:
    """int8 ±1 of shape (len(rows), len(columns)): H_N's entries at those natural-order rows and
    columns, (-1)^popcount(r & j), for any N above every index."""
    rows = np.asarray(rows, dtype=np.int64)[:, None]
    columns = np.asarray(columns, dtype=np.int64)[None, :]
    parity = np.bitwise_count(rows & columns) & 1
    return (1 - 2 * parity).astype(np.int8)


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

    ``sequency``: by sa² + sb² (sa, sb the sign changes down and across the pattern), so the
    first k rows are the patterns of lowest 2-D spatial frequency, a quarter disc as with
    low-pass Fourier sampling. ``cake-cutting``: by the number of connected pieces of the
    pattern, (sa + 1)(sb + 1) (Yu et al. 2019, Sci. Rep. 9: 'cake-cutting' ordering). Ties go
    by natural index, so the order is one fixed permutation.
    """
    h, w = shape
    across = sequency(np.arange(w), w)
    down = sequency(np.arange(h), h)
    sa = np.repeat(down, w)
    sb = np.tile(across, h)
    if order == "sequency":
        key = sa * sa + sb * sb
    elif order == "cake-cutting":
        key = (sa + 1) * (sb + 1)
    else:
        raise DualpixError(f"unknown order {order!r}; choose {' or '.join(ORDERS)}")
    return np.argsort(key, kind="stable")
