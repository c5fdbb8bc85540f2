"""A local process pool that Ctrl-C stops: the sweeps of ``impedance validate`` and ``demo``.

``concurrent.futures.ProcessPoolExecutor`` used as a context manager waits, on any exception
including ``KeyboardInterrupt``, for every job already submitted (``shutdown(wait=True)``): Ctrl-C
kept a ``validate --all`` sweep running for minutes, and a second Ctrl-C interrupted that wait
and left the interpreter joining the executor's thread at exit, forever. A terminal's Ctrl-C also
reaches the workers (same process group), where it interrupts the job running there.

:func:`run_pool` instead: the workers ignore SIGINT (only the parent decides); on Ctrl-C in the
parent it keeps the results that are complete, cancels the pending jobs, terminates the worker
processes (SIGTERM, then SIGKILL after a grace period), with SIGINT ignored during that bounded
clean-up so that a second Ctrl-C cannot leave the workers behind, and raises
:class:`PoolInterrupted` carrying what finished. The caller reports it and exits 130.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Future, ProcessPoolExecutor, as_completed
from contextlib import contextmanager
from typing import Any, TypeVar

T = TypeVar("T")
R = TypeVar("R")

#: Seconds a terminated worker is given to exit before it is killed.
TERMINATE_GRACE_S = 1.0


class PoolInterrupted(KeyboardInterrupt):
    """Ctrl-C during :func:`run_pool`; the workers are already gone.

    A ``KeyboardInterrupt``, so that a caller that does not look at it still stops.

    Attributes:
        done: The results that were complete, by index of the job.
        total: How many jobs there were.
    """

    def __init__(self, done: dict[int, Any], total: int) -> None:
        super().__init__(f"interrupted: {len(done)} of {total} jobs finished")
        self.done = done
        self.total = total

    @property
    def cancelled(self) -> int:
        """Jobs that did not finish (cancelled before they started, or terminated running)."""
        return self.total - len(self.done)


def _ignore_sigint() -> None:
    """Worker initializer: Ctrl-C is the parent's to handle (it terminates the workers)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


@contextmanager
def _sigint_ignored() -> Iterator[None]:
    """SIGINT ignored for a short, bounded clean-up (only the main thread can set handlers)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def terminate(pool: ProcessPoolExecutor, grace_s: float = TERMINATE_GRACE_S) -> None:
    """Cancel a pool's pending jobs and end its worker processes now.

    Python < 3.14 has no public way to end the workers of a ``ProcessPoolExecutor``
    (3.14: ``terminate_workers``): its ``_processes`` are ``multiprocessing.Process`` objects.
    """
    processes = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in processes:
        if proc.is_alive():
            proc.terminate()
    for proc in processes:
        proc.join(grace_s)
        if proc.is_alive():
            proc.kill()
            proc.join()
    # The executor's manager thread sees its workers gone, marks the pool broken and exits:
    # join it here, so that the interpreter's exit does not wait on it.
    pool.shutdown(wait=True)


def _harvest(futures: dict[Future[Any], int], done: dict[int, Any]) -> None:
    """Results that completed while the parent was interrupted."""
    for fut, i in futures.items():
        if i not in done and fut.done() and not fut.cancelled() and fut.exception() is None:
            done[i] = fut.result()


def run_pool(fn: Callable[[T], R], items: Sequence[T], workers: int | None = None,
             on_done: Callable[[int, R, int], None] | None = None) -> list[R]:
    """``fn`` over ``items`` on a local process pool; results in the order of ``items``.

    Args:
        fn: A picklable function of one item.
        items: The jobs.
        workers: Worker processes (None: one per core); 1, or a single item, runs in this
            process.
        on_done: Called in this process as each result arrives: ``(index, result, n_done)``.

    Returns:
        ``[fn(item) for item in items]``.

    Raises:
        PoolInterrupted: Ctrl-C (``KeyboardInterrupt``): the workers are terminated, the results
            that were complete are in ``done``.
    """
    done: dict[int, R] = {}
    if workers == 1 or len(items) <= 1:
        try:
            for i, item in enumerate(items):
                done[i] = fn(item)
                if on_done is not None:
                    on_done(i, done[i], len(done))
        except KeyboardInterrupt:
            raise PoolInterrupted(done, len(items)) from None
        return [done[i] for i in range(len(items))]
    futures: dict[Future[R], int] = {}
    pool = ProcessPoolExecutor(max_workers=workers, initializer=_ignore_sigint)
    try:
        for i, item in enumerate(items):
            futures[pool.submit(fn, item)] = i
        for fut in as_completed(futures):
            i = futures[fut]
            done[i] = fut.result()
            if on_done is not None:
                on_done(i, done[i], len(done))
    except KeyboardInterrupt:
        with _sigint_ignored():
            _harvest(futures, done)
            terminate(pool)
        raise PoolInterrupted(done, len(items)) from None
    except BaseException:
        with _sigint_ignored():
            terminate(pool)
        raise
    pool.shutdown(wait=True)
    return [done[i] for i in range(len(items))]
