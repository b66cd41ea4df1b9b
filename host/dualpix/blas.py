"""How many BLAS threads a reconstruction may use: the cores other processes leave idle.

OpenBLAS's threads spin while they wait for each other, so on a busy machine a thread that
waits for a core held by another process stalls the whole product: measured at load 5 on 2
cores, ROMP on a 128x128 scan of 16,384 patterns took 171 s with 2 threads and 23 s with 1.
"""

import os

from threadpoolctl import threadpool_limits


def idle_cores() -> int:
    """Cores this process may use less the whole cores the 1-minute load average keeps busy,
    at least 1. Whole cores: the average lags, and a command just finished (often the
    previous reconstruction) must not halve the next one (measured on 2 cores at load 0.8:
    TV at 40 % 2.8 s on 2 threads vs 5.5 s on one)."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return max(1, (cores or 1) - int(os.getloadavg()[0]))


def blas_on_idle_cores() -> threadpool_limits:
    """A context in which BLAS runs on the idle cores only."""
    return threadpool_limits(limits=idle_cores(), user_api="blas")


def one_blas_thread() -> threadpool_limits:
    """BLAS on one thread (until the returned limiter is left, if used as a context): for
    processes that each take a core, and for results that must not depend on the load."""
    return threadpool_limits(limits=1, user_api="blas")
