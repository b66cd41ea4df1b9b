"""Transport blocks solved on this machine: forked processes, one per core, sharing Aᵀ."""

import multiprocessing
import os
from collections.abc import Iterable, Iterator
from typing import Any

from dualpix.reconstruction.backend import one_blas_thread, worker_process
from dualpix.reconstruction.transport.blocks import BlockOutput, BlockProblem, Runner, Task

_SHARED: BlockProblem | None = None
"""the problem forked workers inherit from their parent (never pickled: Aᵀ is large)"""


def local_runner(problem: BlockProblem) -> Runner:
    """Blocks solved in order by forked processes, one per core, that share Aᵀ copy-on-write.

    Processes, not threads: the batched pursuit makes many small numpy calls, which hold the
    GIL, so threads only slow it down (measured: docs/performance.md, 'Design measurements').
    Each process keeps BLAS to one thread, as dask workers do, so a block's arithmetic and
    result are the same wherever it runs, and keeps its freed memory for reuse
    (``backend.worker_process``); results come back in task order (``imap``), so the process
    count (``os.cpu_count()``; one core solves in this process) changes the time only
    (tested: tests/test_deterministic.py). A GPU is driven from this process alone.
    """
    count = os.cpu_count() or 1
    forked = count > 1 and problem.array_device == "cpu"
    forked &= "fork" in multiprocessing.get_all_start_methods()

    def run(tasks: Iterable[Task]) -> Iterator[tuple[Any, BlockOutput]]:
        global _SHARED
        if not forked:
            with one_blas_thread():
                yield from map(_solve, ((problem, *task) for task in tasks))
            return
        _SHARED = problem
        try:
            context = multiprocessing.get_context("fork")
            with context.Pool(count, initializer=worker_process) as pool:
                yield from pool.imap(_solve_shared, tasks)
        finally:
            _SHARED = None

    return run


def _solve(
    arguments: tuple,
) -> tuple[Any, BlockOutput]:
    problem, key, *block = arguments
    return key, problem.solve(*block)


def _solve_shared(task: Task) -> tuple[Any, BlockOutput]:
    return _solve((_SHARED, *task))
