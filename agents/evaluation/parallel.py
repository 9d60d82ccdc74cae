"""Run independent jobs in order-preserving parallel: local processes or a Ray cluster.

Both backends speak the ``multiprocessing.Pool`` API (``ray.util.multiprocessing.Pool`` is its
drop-in), and results come back in the order of the inputs, so a caller's output never depends
on the number of workers or on which worker ran which job. Local workers are started with the
``spawn`` method: a fresh interpreter per worker, the same on Linux, macOS and Windows, and safe
with libraries that hold threads (torch). Job functions must therefore be importable module-level
functions and their arguments picklable.
"""

from __future__ import annotations

import multiprocessing
import os
import sys
from collections.abc import Callable, Iterable, Iterator
from typing import TypeVar

from tqdm import tqdm

__all__ = ["BACKENDS", "available_cores", "check_workers", "local_workers", "parallel_map"]

BACKENDS = ("local", "ray")
#: Threads per worker for BLAS / OpenMP / torch: the parallelism is across workers.
_THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")

Job = TypeVar("Job")
Result = TypeVar("Result")


def available_cores() -> int:
    """Cores this process may run on (the affinity mask where the platform has one)."""
    if hasattr(os, "sched_getaffinity"):
        return max(1, len(os.sched_getaffinity(0)))
    return max(1, os.cpu_count() or 1)


def check_workers(workers: int | None) -> int | None:
    """A worker count: ``None`` (all cores) or an integer >= 1.

    :raises ValueError: otherwise.
    """
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int)
                                or workers < 1):
        raise ValueError(f"expected workers >= 1, got {workers!r}")
    return workers


def local_workers(workers: int | None, backend: str = "local") -> int:
    """The worker processes to start: ``workers`` (``None``: all cores), at most the cores this
    process may run on with the local backend, where each worker is a whole interpreter (1,000
    of them on 2 cores only cost memory); a larger count is cut to the cores with a one-line
    warning on stderr. The Ray backend's count is its cluster's business and is kept.

    :raises ValueError: for a worker count below 1.
    """
    cores = available_cores()
    if workers is None:
        return cores
    workers = check_workers(workers)
    assert workers is not None
    if backend == "local" and workers > cores:
        print(f"warning: {workers} workers asked, {cores} cores available: starting {cores} "
              f"(local processes are capped at the cores; --backend ray is not)",
              file=sys.stderr)
        return cores
    return workers


def _single_threaded() -> None:
    """Worker initialiser: one thread per worker, so W workers use W cores."""
    for name in _THREAD_VARIABLES:
        os.environ.setdefault(name, "1")


def parallel_map(
    function: Callable[[Job], Result],
    jobs: Iterable[Job],
    workers: int | None = None,
    backend: str = "local",
    progress: bool = True,
    description: str = "jobs",
    sizes: Callable[[Job], int] | None = None,
    label: Callable[[Job], str] | None = None,
    chunksize: int | None = None,
) -> list[Result]:
    """``[function(job) for job in jobs]``, computed by ``workers`` processes, in input order.

    :param function: a module-level function (it is pickled by reference).
    :param jobs: picklable inputs.
    :param workers: number of worker processes; ``None`` means all available cores. With 1
        (and the local backend) the jobs run in this process. Local workers are capped at the
        cores (:func:`local_workers`, with a warning).
    :param backend: ``"local"`` (``multiprocessing``, spawn) or ``"ray"``
        (``ray.util.multiprocessing.Pool``; connects to ``RAY_ADDRESS`` if set, else starts a
        local Ray instance; needs the ``ray`` extra).
    :param progress: show a tqdm progress bar (on stderr).
    :param description: the progress bar's label.
    :param sizes: how many units (the bar's ``ep``) each job is; 1 each by default.
    :param label: what a job is, shown beside the bar for the job whose result is awaited
        next (results come in input order, so that is the earliest job still running).
    :param chunksize: jobs sent to a worker at a time; by default about a sixteenth of each
        worker's share (small chunks keep workers balanced when jobs vary in length).
    :raises ValueError: for an unknown backend or a worker count below 1.
    :raises ImportError: for ``backend="ray"`` without ray installed.
    """
    if backend not in BACKENDS:
        raise ValueError(f"expected backend in {list(BACKENDS)}, got {backend!r}")
    workers = local_workers(workers, backend)
    items = list(jobs)
    counts = [1] * len(items) if sizes is None else [int(sizes(item)) for item in items]
    labels = None if label is None else [label(item) for item in items]
    bar = tqdm(total=sum(counts), desc=description, disable=not progress, unit="ep")
    ticker = _Ticker(bar, counts, labels)
    try:
        if backend == "local" and (workers == 1 or len(items) <= 1):
            return [ticker.tick(function(item)) for item in items]
        workers = min(workers, max(1, len(items)))
        # Small chunks keep the workers balanced: episodes vary from 0.01 s to seconds.
        chunk = chunksize if chunksize is not None else max(1, len(items) // (workers * 16))
        if backend == "ray":
            return [ticker.tick(r) for r in _ray_imap(function, items, workers, chunk)]
        context = multiprocessing.get_context("spawn")
        with context.Pool(workers, initializer=_single_threaded) as pool:
            return [ticker.tick(r) for r in pool.imap(function, items, chunksize=chunk)]
    finally:
        bar.close()


class _Ticker:
    """Advances the bar by each job's size as its result arrives, and names the next job."""

    def __init__(self, bar: tqdm, counts: list[int], labels: list[str] | None) -> None:
        self.bar = bar
        self.counts = counts
        self.labels = labels
        self.done = 0
        self._show()

    def _show(self) -> None:
        if self.labels is not None and self.done < len(self.labels):
            self.bar.set_postfix_str(self.labels[self.done])

    def tick(self, result: Result) -> Result:
        self.bar.update(self.counts[self.done])
        self.done += 1
        self._show()
        return result


def _ray_imap(
    function: Callable[[Job], Result], items: list[Job], workers: int, chunk: int
) -> Iterator[Result]:
    try:
        from ray.util.multiprocessing import Pool
    except ImportError as error:
        raise ImportError(
            "expected ray for --backend ray, got none installed: pip install 'iapf-gym[ray]'"
        ) from error
    pool = Pool(processes=workers, initializer=_single_threaded)
    try:
        yield from pool.imap(function, items, chunksize=chunk)
    finally:
        pool.terminate()
