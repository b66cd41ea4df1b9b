"""Transport blocks on a dask.distributed cluster: an existing one, or a local one started here.

The shared problem (Aᵀ in each basis, n x k floats, by far the largest input) goes to each
worker once, when the runner opens. Each task is one block of camera pixels: its measurements,
tolerances and flood values travel with it (1 MB for 256 pixels and 1000 patterns) and its
sparse solution comes back. Tasks are submitted a few per worker ahead and collected as they
finish, so neither this process nor the scheduler ever holds more than that window of blocks.
"""

import logging
import threading
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from typing import Any

from dualpix.errors import DualpixError
from dualpix.reconstruction.backend import keep_freed_memory, one_blas_thread
from dualpix.reconstruction.transport.blocks import BlockOutput, BlockProblem, Runner, Task

AHEAD = 4
"""tasks in flight per worker: enough to keep each busy while results travel back"""
CONNECT_SECONDS = 30
_ONE_BLAS_THREAD = threading.Lock()
"""held while a task solves: BLAS's thread count is per process, so worker threads of one
process take turns, each on one BLAS thread"""


@contextmanager
def dask_runner(
    problem: BlockProblem, workers: int | None, scheduler: str | None
) -> Iterator[Runner]:
    """A runner on the cluster at ``scheduler``, or on a local cluster of ``workers``
    single-threaded processes (closed again when the runner closes)."""
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError:
        raise DualpixError(
            "--workers and --scheduler need dask.distributed: pip install 'dask[distributed]'"
        ) from None
    cluster = None
    try:
        if scheduler is not None:
            client = _connect(Client, scheduler)
        else:
            cluster = LocalCluster(
                n_workers=workers,
                threads_per_worker=1,
                processes=True,
                dashboard_address=None,
                silence_logs=logging.ERROR,
            )
            client = Client(cluster)
            client.run(keep_freed_memory)  # its own workers only: a shared cluster's stay as set
    except (OSError, TimeoutError) as error:
        raise DualpixError(f"cannot reach the dask scheduler at {scheduler}: {error}") from None
    try:
        shared = client.scatter(problem, broadcast=True, hash=False)
        yield lambda tasks: _run(client, shared, tasks)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def _connect(client_class: Any, scheduler: str) -> Any:
    """A client of the scheduler at ``scheduler``. An address dask cannot use (no port, a port
    that is not a number or out of range, an unknown scheme) is one line naming the form it
    takes, and is caught before a client exists: a client that failed to start is closed at
    exit, which then waits twice the connect timeout."""
    from distributed.comm import get_address_host_port, parse_address
    from distributed.comm.registry import get_backend

    try:
        scheme, _ = parse_address(scheduler)
        get_backend(scheme).get_connector()
        if scheme != "inproc":  # this process's own in-memory clusters have no port
            _, port = get_address_host_port(scheduler)
            if not 0 < port < 65536:
                raise ValueError(f"port {port} is not in 1-65535")
    except (ValueError, TypeError, KeyError, AttributeError) as error:
        reason = str(error).splitlines()[0] if str(error) else type(error).__name__
        raise DualpixError(
            f"--scheduler {scheduler!r} is not a dask scheduler address ({reason}); "
            "give it as tcp://HOST:PORT, for example tcp://scheduler-host:8786"
        ) from None
    return client_class(scheduler, timeout=CONNECT_SECONDS)


def _run(client: Any, shared: Any, tasks: Iterable[Task]) -> Iterator[tuple[Any, BlockOutput]]:
    from dask.distributed import as_completed

    window = AHEAD * max(1, len(client.scheduler_info()["workers"]))
    queue = iter(tasks)
    keys: dict = {}
    running = as_completed()

    def submit() -> None:
        for key, *block in queue:
            future = client.submit(_solve, shared, *block, pure=False)
            keys[future] = key
            running.add(future)
            return

    for _ in range(window):
        submit()
    for future in running:
        yield keys.pop(future), future.result()
        submit()


def _solve(problem: BlockProblem, *block) -> BlockOutput:
    """One block on one BLAS thread, as this machine's processes solve it: products split
    over threads sum in another order and change the low bits."""
    with _ONE_BLAS_THREAD, one_blas_thread():
        return problem.solve(*block)
