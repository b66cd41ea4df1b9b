"""Where a reconstruction's arithmetic runs: the array device (numpy on the CPU, CuPy on an
NVIDIA GPU) and on how many threads.

The batched solver is written once against an array module ``xp``; ``array_module`` picks it
by array device name and ``to_host`` moves results back to numpy.

The same inputs must give the same output bits at any load and on any number of cores. A BLAS
product split over threads adds in another order, and OpenBLAS splits by its thread count
(measured: docs/performance.md, 'Deterministic at any load'), so every product whose result
feeds an output runs on one BLAS thread (``one_blas_thread``). The cores other processes leave
idle (``idle_cores``) are used by ``fixed_products``: large products are cut into blocks of
rows fixed by the matrix's shape alone, each block one single-threaded BLAS call, and the
blocks run on a pool of threads (numpy releases the GIL inside BLAS), so how many threads ran
them changes the time, never the bits. Only the idle cores, because a thread waiting for a
core held by another process stalls the whole product (measured: docs/performance.md,
'Design measurements').
"""

import ctypes
import os
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from typing import Any

import numpy as np
from threadpoolctl import threadpool_limits

from dualpix.errors import DualpixError

ARRAY_DEVICES = ("cpu", "cuda")


def array_module(array_device: str) -> Any:
    """numpy for ``cpu``; CuPy for ``cuda``, if it is installed and sees a GPU."""
    if array_device == "cpu":
        return np
    if array_device != "cuda":
        raise DualpixError(
            f"unknown device {array_device!r}; use one of {', '.join(ARRAY_DEVICES)}"
        )
    try:
        import cupy
    except ImportError:
        raise DualpixError(
            "--device cuda needs CuPy: pip install 'dualpix[cuda]' on a machine with an "
            "NVIDIA GPU, or use --device cpu"
        ) from None
    try:
        count = cupy.cuda.runtime.getDeviceCount()
    except cupy.cuda.runtime.CUDARuntimeError:
        count = 0
    if count == 0:
        raise DualpixError("--device cuda: CuPy finds no GPU; use --device cpu")
    return cupy


def to_host(array: Any) -> np.ndarray:
    """A numpy array from a numpy or CuPy one."""
    return array.get() if hasattr(array, "get") else np.asarray(array)


def idle_cores() -> int:
    """Cores this process may use less the whole cores the 1-minute load average keeps busy,
    at least 1. Whole cores: the average lags, and a command just finished (often the
    previous reconstruction) must not halve the next one."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return max(1, (cores or 1) - int(os.getloadavg()[0]))


def blas_on_idle_cores() -> threadpool_limits:
    """A context in which BLAS runs on the idle cores only. Not for a reconstruction's
    products: how OpenBLAS splits a product depends on its thread count, so the output bits
    would depend on the load (``fixed_products`` uses the idle cores without that)."""
    return threadpool_limits(limits=idle_cores(), user_api="blas")


def one_blas_thread() -> threadpool_limits:
    """BLAS on one thread (until the returned limiter is left, if used as a context): for
    processes that each take a core, and for results that must not depend on the load."""
    return threadpool_limits(limits=1, user_api="blas")


def worker_process() -> None:
    """Set up a process that solves blocks and nothing else: BLAS on one thread (see above),
    freed memory kept for reuse (``keep_freed_memory``)."""
    one_blas_thread()
    keep_freed_memory()


KEPT_BYTES = 1 << 30
"""allocations below this come from the heap, and this much freed memory is kept, in a worker
process (glibc's defaults: 32 MiB at most, and 128 KiB)"""
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3


def keep_freed_memory() -> None:
    """Large arrays from this process's heap, kept there when freed (glibc; elsewhere nothing).

    A block's pursuit makes the same tens-of-MiB temporaries again and again; glibc maps each
    afresh and the kernel zeroes its pages, which was 10-14 % of a block's CPU time (measured:
    docs/performance.md, 'Where the time of a block goes'). Kept, they reuse the same pages.
    It changes how the whole process allocates, so only processes made to solve blocks call it.
    """
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):  # not glibc
        return
    mallopt(_M_MMAP_THRESHOLD, KEPT_BYTES)
    mallopt(_M_TRIM_THRESHOLD, KEPT_BYTES)


BLOCK_ELEMENTS = 1 << 21
"""matrix elements per block of a blocked product at least (8 MiB of float32): a block's BLAS
call then dwarfs handing it to a thread"""
BLOCK_ROWS = 512
"""the least rows of a block of a product: numpy holds the GIL through a matmul of 500 output
rows or fewer, so smaller blocks would run one at a time (measured: docs/performance.md,
'Deterministic at any load')"""
STRIDED_BLOCK_ROWS = 4096
"""the least rows of a block of a matrix whose rows are strided (``A.T`` of a C-ordered A):
such a block reads a run of that many contiguous floats from every row of A, and shorter
runs starve the prefetcher (measured: docs/performance.md, 'Deterministic at any load')"""
ALIGN = 16
"""block boundaries fall on multiples of this many rows"""


def block_rows(rows: int, least: int) -> int:
    """Rows per block when ``rows`` are cut into equal blocks of at least ``least`` rows
    (one block if there are fewer): a function of the shape alone, never of the threads."""
    blocks = max(1, rows // max(1, least))
    per_block = -(-rows // blocks)
    return -(-per_block // ALIGN) * ALIGN


class Products:
    """Products cut into blocks fixed by their shapes, run on ``threads`` threads.

    Use it inside ``fixed_products`` (BLAS on one thread): then every block is one
    single-threaded BLAS call whose bits depend only on its operands, and the result is the
    same on any number of threads.
    """

    def __init__(self, threads: int = 1):
        self.threads = max(1, int(threads))
        self._pool = ThreadPoolExecutor(self.threads) if self.threads > 1 else None

    def map(self, function: Callable[[Any], Any], items: Iterable[Any]) -> list:
        """``function`` of each item, in the items' order, on the pool."""
        if self._pool is None:
            return [function(item) for item in items]
        return list(self._pool.map(function, items))

    def matmul(self, matrix: np.ndarray, x: np.ndarray) -> np.ndarray:
        """``matrix @ x`` for a 2-D ``matrix`` (any strides: ``A.T`` is fine) and a vector or
        matrix ``x``, by fixed blocks of the matrix's rows. Each output row is computed whole
        by one block, so no sum is ever split."""
        rows, columns = matrix.shape
        if columns > 1 and matrix.strides[1] != matrix.itemsize:
            least = STRIDED_BLOCK_ROWS
        else:
            least = max(BLOCK_ROWS, -(-BLOCK_ELEMENTS // max(1, columns)))
        step = block_rows(rows, least)
        if step >= rows:
            return np.matmul(matrix, x)
        out = np.empty((rows, *np.shape(x)[1:]), np.result_type(matrix, x))

        def block(start: int) -> None:
            np.matmul(matrix[start : start + step], x, out=out[start : start + step])

        self.map(block, range(0, rows, step))
        return out

    def by_rows(
        self,
        function: Callable[..., Any],
        rows: np.ndarray,
        out: np.ndarray,
        multiple: int = 1,
    ) -> np.ndarray:
        """``function(rows[a:b], out=out[a:b])`` over fixed blocks of rows, each a multiple of
        ``multiple`` rows (a row-wise function that itself works in chunks of ``multiple``
        rows then gives the bits of one call on all rows)."""
        columns = max(1, int(np.prod(rows.shape[1:])))
        step = block_rows(len(rows), max(multiple, -(-BLOCK_ELEMENTS // columns)))
        step = max(multiple, -(-step // multiple) * multiple)

        def block(start: int) -> None:
            function(rows[start : start + step], out=out[start : start + step])

        self.map(block, range(0, len(rows), step))
        return out

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown()


@contextmanager
def fixed_products(threads: int | None = None) -> Iterator[Products]:
    """BLAS on one thread and a ``Products`` on ``threads`` threads (default: the idle cores)
    while the context lasts: output bits independent of the load and of the core count."""
    products = Products(idle_cores() if threads is None else threads)
    try:
        with one_blas_thread():
            yield products
    finally:
        products.close()
