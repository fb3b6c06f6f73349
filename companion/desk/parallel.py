"""Batch work over many items on several processes, or on a Dask cluster.

``detect``, ``evaluate``, ``replay`` and ``synth`` take ``--workers N`` (processes on
this machine; default: its cores) and ``--scheduler ADDRESS`` (a ``dask.distributed``
scheduler, with the optional extra ``paddypilot[cluster]``). Either way the results
come back in the order of the items, identical to one worker's: every item is computed
by the same pure function of the item, and only the place where it runs changes.

The function must be picklable (a module-level function or a frozen dataclass with a
``__call__``) and keep any per-process state (a detector, say) in a cache of its own
module, so that a worker builds it once and not once per item.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from typing import Generic, TypeVar

T = TypeVar("T")
R = TypeVar("R")

#: Items per task sent to a worker, at most: few enough that the progress bar moves and
#: the last worker does not finish long after the others, many enough that a task's
#: round trip (pickling, the pipe) stays small beside its work.
MAX_CHUNK = 8


def default_workers() -> int:
    """The cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def check_workers(workers: int | None) -> int:
    """``workers`` as given (>= 1), or the default; a clear error for anything else.
    ``ordered_map`` checks its argument with it: callers pass the user's value on."""
    if workers is None:
        return default_workers()
    if workers < 1:
        raise ValueError(f"--workers must be >= 1, got {workers}")
    return workers


@dataclass(frozen=True)
class _Chunk(Generic[T, R]):
    fn: Callable[[T], R]

    def __call__(self, items: Sequence[T]) -> list[R]:
        return [self.fn(item) for item in items]


#: The thread pools of numpy's BLAS, sized by the environment their process starts with.
BLAS_THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


@contextlib.contextmanager
def _one_blas_thread_in_children() -> Iterator[None]:
    """Start the workers with one BLAS thread each: a BLAS pool per worker, as wide as
    the machine, spins on the cores the other workers need (measured: 2 workers on 2
    cores no faster than one). Set while the pool starts, restored after; a value the
    user gave is kept."""
    saved = {k: os.environ.get(k) for k in BLAS_THREAD_VARIABLES}
    for k, v in saved.items():
        if v is None:
            os.environ[k] = "1"
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)


def _one_thread_each() -> None:
    """A worker's OpenCV runs one thread: the processes are the parallelism (N
    processes of OpenCV's N threads each would only contend for the same cores)."""
    import cv2

    cv2.setNumThreads(1)


def _context() -> multiprocessing.context.BaseContext:
    """Workers forked from a clean server process that has imported the detector once:
    cheap to start (spawn re-imports numpy, OpenCV and the package in each), and safe
    where a plain fork of this process is not (a fork copies whatever lock one of its
    threads held, and the copy waits on it for ever)."""
    if "forkserver" not in multiprocessing.get_all_start_methods():
        return multiprocessing.get_context("spawn")
    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(["paddypilot.companion.desk.evaluate", "paddypilot.sim.dataset"])
    return ctx


def _chunk_size(n_items: int, workers: int) -> int:
    """Items per task: about four tasks per worker, at most ``MAX_CHUNK`` items each."""
    return max(1, min(MAX_CHUNK, n_items // (4 * workers)))


def _chunks(items: Sequence[T], size: int) -> list[Sequence[T]]:
    return [items[i:i + size] for i in range(0, len(items), size)]


def ordered_map(fn: Callable[[T], R], items: Sequence[T], workers: int | None = None,
                scheduler: str | None = None) -> Iterator[R]:
    """``fn(item)`` for every item, yielded in the items' order as they are ready.

    Parameters
    ----------
    fn : callable
        A picklable function of one item.
    items : sequence
        The work; each item picklable.
    workers : int, optional
        Processes on this machine (default: its cores); 1 runs in this process.
    scheduler : str, optional
        Address of a Dask distributed scheduler (``tcp://host:8786``); ``workers`` is
        then the cluster's business.
    """
    items = list(items)
    workers = check_workers(workers)
    if not items:
        return
    if scheduler is not None:
        yield from _dask_map(fn, items, scheduler)
        return
    workers = min(workers, len(items))
    if workers == 1:
        yield from map(fn, items)
        return
    size = _chunk_size(len(items), workers)
    with _one_blas_thread_in_children(), ProcessPoolExecutor(
            workers, mp_context=_context(), initializer=_one_thread_each) as pool:
        for done in pool.map(_Chunk(fn), _chunks(items, size)):
            yield from done


def _dask_map(fn: Callable[[T], R], items: list[T], address: str) -> Iterator[R]:
    try:
        from dask.distributed import Client
    except ImportError:
        raise ValueError("--scheduler needs Dask: pip install 'paddypilot[cluster]'") from None
    try:
        client = Client(address, timeout="10s")
    except (OSError, TimeoutError) as e:
        raise ValueError(f"--scheduler {address}: cannot reach it ({e})") from None
    with client:
        workers = max(1, len(client.scheduler_info().get("workers", {})))
        futures = client.map(_Chunk(fn), _chunks(items, _chunk_size(len(items), workers)),
                             pure=False)
        for future in futures:
            yield from future.result()
