"""Where the cases of a batch run: here, in a process pool, or on a Dask cluster.

``Executor`` is the one choice that ``lasersteer run`` (a sweep) and ``lasersteer study``
share (``--workers N``, ``--cluster tcp://HOST:PORT``); ``run_jobs`` runs the jobs on it:

- in this process (``workers = 1``), one job after the other;
- in a pool of spawned worker processes (fresh interpreters: no forked FMU state). A job whose
  worker dies is not lost with the others: the jobs of a broken pool are rerun one at a time,
  so that only the job that kills its worker is recorded as lost. The workers die with the
  process that started them, even if it is killed (``kill -9``): on Linux through
  ``prctl(PR_SET_PDEATHSIG, SIGKILL)`` (armed against the thread that started the worker:
  ``run_jobs``'s caller, which outlives the pool), elsewhere a thread that watches the
  parent's pid;
- on an existing Dask distributed cluster (``pip install -e ".[cluster]"``).

At most a few jobs per worker are in flight, so that memory stays flat whatever the number of
jobs. The results come back to this process, in any order, through ``done``.
"""

from __future__ import annotations

import ctypes
import multiprocessing
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from typing import Any

__all__ = ["Executor", "run_jobs"]

IN_FLIGHT = 4                    # jobs in flight per worker
WORKER_TIMEOUT = 60.0            # s to wait for a Dask cluster's first worker
PARENT_POLL = 1.0                # s between two looks at the parent (where prctl is missing)
_PR_SET_PDEATHSIG = 1            # linux/prctl.h

Run = Callable[[Any], dict]
Done = Callable[[int, dict], None]
Lost = Callable[[int, str], dict]


@dataclass(frozen=True)
class Executor:
    """Where a batch's jobs run.

    Parameters
    ----------
    workers : int, optional
        Local worker processes (default ``os.cpu_count()``; 1 runs the jobs in this process).
        Ignored with ``cluster``.
    cluster : str, optional
        The address of a running Dask distributed scheduler, ``tcp://HOST:PORT``.

    Raises
    ------
    ValueError
        ``workers`` < 1.
    """

    workers: int | None = None
    cluster: str | None = None

    def __post_init__(self) -> None:
        if self.workers is not None and (isinstance(self.workers, bool)
                                         or not isinstance(self.workers, int)
                                         or self.workers < 1):
            raise ValueError(f"workers must be >= 1, got {self.workers}")

    def for_jobs(self, count: int) -> Executor:
        """No more local workers than ``count`` jobs (at least one)."""
        if self.cluster is not None:
            return self
        return Executor(workers=min(self.workers or os.cpu_count() or 1, max(count, 1)))


def run_jobs(run: Run, jobs: Sequence[Any], indices: Sequence[int], done: Done, lost: Lost,
             executor: Executor = Executor(), shipped: Any = None) -> None:
    """Run ``run(jobs[i])`` for each ``i`` in ``indices`` on ``executor`` and call
    ``done(i, record)`` as each finishes (in any order, in this process).

    A job whose worker dies, or that cannot be sent to it, gets ``done(i, lost(i, message))``;
    ``message`` starts with ``worker process died`` for a worker that died. ``shipped`` goes to
    the jobs on a cluster only, sent once to every worker: ``run(jobs[i], shipped)`` there
    (e.g. the built FMUs, for workers that cannot build them).
    """
    indices = list(indices)
    if executor.cluster is not None:
        _run_dask(run, jobs, indices, done, lost, executor.cluster, shipped)
        return
    workers = executor.for_jobs(len(indices)).workers or 1
    if workers == 1:
        for index in indices:
            done(index, run(jobs[index]))
        return
    while indices:
        broken, indices = _run_pool(run, jobs, indices, workers, done, lost)
        for index in broken:  # alone in a fresh pool: a crash now is this job's own
            errors, _ = _run_pool(run, jobs, [index], 1, done, lost)
            for error in errors.values():
                done(index, lost(index, f"worker process died: {error}"))


# ---- the process pool ----

def _die_with_parent(parent: int) -> None:
    """Worker initializer: end this worker when the process that started it ends."""
    if _parent_death_signal():
        if os.getppid() != parent:  # the parent died before the signal was armed
            os._exit(1)
        return
    threading.Thread(target=_watch_parent, args=(parent,), daemon=True,
                     name="lasersteer-parent-watch").start()


def _parent_death_signal() -> bool:
    """Ask Linux to SIGKILL this process when its parent dies; False where unavailable."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def _watch_parent(parent: int) -> None:
    while os.getppid() == parent:
        time.sleep(PARENT_POLL)
    os._exit(1)


def _run_pool(run: Run, jobs: Sequence[Any], indices: Sequence[int], workers: int, done: Done,
              lost: Lost) -> tuple[dict[int, BaseException], list[int]]:
    """Run ``jobs[indices]`` in a spawn process pool; returns the jobs lost to a broken pool
    and those never submitted because it broke."""
    context = multiprocessing.get_context("spawn")  # fresh interpreters: no forked FMU state
    broken: dict[int, BaseException] = {}
    pending = iter(indices)
    with ProcessPoolExecutor(max_workers=workers, mp_context=context,
                             initializer=_die_with_parent, initargs=(os.getpid(),)) as pool:
        futures: dict[Future, int] = {}

        def fill() -> None:
            while len(futures) < IN_FLIGHT * workers and not broken:
                index = next(pending, None)
                if index is None:
                    return
                try:
                    futures[pool.submit(run, jobs[index])] = index
                except BrokenProcessPool as error:
                    broken[index] = error

        fill()
        while futures:
            finished, _ = wait(futures, return_when=FIRST_COMPLETED)
            for future in finished:
                _collect(futures.pop(future), future, done, lost, broken)
            fill()
    return dict(sorted(broken.items())), list(pending)


def _collect(index: int, future: Future, done: Done, lost: Lost,
             broken: dict[int, BaseException]) -> None:
    try:
        record = future.result()
    except BrokenProcessPool as error:
        broken[index] = error
        return
    except Exception as error:  # e.g. the job could not be sent to the worker
        record = lost(index, f"{type(error).__name__}: {error}")
    done(index, record)


# ---- Dask ----

def _run_dask(run: Run, jobs: Sequence[Any], indices: Sequence[int], done: Done, lost: Lost,
              address: str, shipped: Any = None) -> None:
    """``run_jobs`` on an existing Dask distributed cluster."""
    from distributed import Client, as_completed

    with Client(address) as client:
        client.wait_for_workers(1, timeout=WORKER_TIMEOUT)
        extra = () if shipped is None else (client.scatter(shipped, broadcast=True),)
        pending = iter(indices)
        futures: dict[str, int] = {}

        def top_up(queue: as_completed) -> None:
            """Keep a few jobs per worker in flight (workers may join or leave meanwhile)."""
            while len(futures) < IN_FLIGHT * max(len(client.nthreads()), 1):
                index = next(pending, None)
                if index is None:
                    return
                future = client.submit(run, jobs[index], *extra, pure=False)
                futures[future.key] = index
                queue.add(future)

        queue = as_completed()
        top_up(queue)
        for future in queue:
            index = futures.pop(future.key)
            try:
                record = future.result()
            except Exception as error:  # KilledWorker, or the job did not pickle
                record = lost(index, f"{type(error).__name__}: {error}")
            done(index, record)
            future.release()
            top_up(queue)
