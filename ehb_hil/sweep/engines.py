"""Where the runs of a sweep are computed: a local process pool, or a Dask cluster (no ROS).

An engine takes a :class:`Batch` (the base configuration, the overrides of every run in run order,
the thresholds), cuts it into chunks of consecutive runs, has each chunk evaluated by its
``evaluate`` function (``--runner``: the compiled batch engine's
:func:`~ehb_hil.sweep.evaluate.evaluate_chunk_batch` or the offline runner's
:func:`~ehb_hil.sweep.evaluate.evaluate_chunk`), and returns the rows in run order, whatever order the
chunks finished in. The runs' values are fixed before (:mod:`ehb_hil.sweep.plan`), so the rows do not
depend on the engine, the number of workers or the chunking.

* :class:`LocalEngine` (``--engine local``): ``concurrent.futures.ProcessPoolExecutor`` with the
  ``spawn`` start method (a fresh interpreter per worker), ``--workers N`` processes.
* :class:`DaskEngine` (``--engine dask``): one Dask task per chunk on a ``distributed.LocalCluster``
  of N single-threaded worker processes, or on the cluster of ``--scheduler ADDRESS``
  (``distributed.Client``), closed when the sweep ends. distributed is imported only here, when used.
"""

from __future__ import annotations

import contextlib
import math
import multiprocessing
import os
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from typing import Any, Protocol

from ehb_hil.bag.score import Thresholds
from ehb_hil.sweep import SweepError
from ehb_hil.sweep.evaluate import RUNNERS, Evaluate, evaluate_chunk

__all__ = ["Batch", "Engine", "LocalEngine", "DaskEngine", "ENGINES", "chunk_bounds", "make_engine"]

#: The engines by ``--engine`` name.
ENGINES = ("local", "dask")
#: Chunks per worker: enough for an even finish, few enough that a chunk outweighs its overhead.
CHUNKS_PER_WORKER = 4
#: How long a Dask client waits for the scheduler and for its first worker (s).
CONNECT_TIMEOUT = 30.0

#: Called with the number of runs just finished.
ProgressCallback = Callable[[int], None]


@dataclass(frozen=True)
class Batch:
    """What an engine computes: the runs of a sweep.

    Attributes
    ----------
    base_config : dict
        The base test's complete parameters, node -> {name -> value}.
    overrides : list of dict
        Per run, in run order, its overrides node -> {name -> value}.
    thresholds : Thresholds
        The base test's pass/fail limits.
    """

    base_config: Mapping[str, Mapping[str, Any]]
    overrides: Sequence[Mapping[str, Mapping[str, Any]]]
    thresholds: Thresholds


class Engine(Protocol):
    """An engine: ``name``, ``workers`` (after :meth:`run`: how many worked), ``runner`` and :meth:`run`."""

    name: str
    workers: int
    runner: str

    def run(self, batch: Batch, progress: ProgressCallback) -> list[dict[str, Any]]:
        """The rows of every run of ``batch``, in run order."""


def chunk_bounds(total: int, workers: int, per_worker: int = CHUNKS_PER_WORKER) -> list[tuple[int, int]]:
    """[start, stop) of consecutive chunks covering ``total`` runs: about ``per_worker`` per worker."""
    if total <= 0:
        return []
    size = max(1, math.ceil(total / (max(1, workers) * per_worker)))
    return [(start, min(start + size, total)) for start in range(0, total, size)]


def _assemble(total: int, done: Mapping[tuple[int, int], list[dict[str, Any]]]) -> list[dict[str, Any]]:
    rows: list[dict[str, Any]] = [None] * total  # type: ignore[list-item]
    for (start, stop), chunk in done.items():
        if len(chunk) != stop - start:
            raise SweepError(f"the engine returned {len(chunk)} rows for runs {start}..{stop - 1}")
        rows[start:stop] = chunk
    return rows


@dataclass
class LocalEngine:
    """Chunks of runs over a pool of local processes (``spawn``: no state inherited)."""

    workers: int = field(default_factory=lambda: os.cpu_count() or 1)
    evaluate: Evaluate = evaluate_chunk
    runner: str = "offline"  # what evaluate is, by its --runner name
    name: str = "local"

    def run(self, batch: Batch, progress: ProgressCallback) -> list[dict[str, Any]]:
        total = len(batch.overrides)
        bounds = chunk_bounds(total, self.workers)
        self.workers = max(1, min(self.workers, len(bounds)))
        context = multiprocessing.get_context("spawn")
        pool = ProcessPoolExecutor(max_workers=self.workers, mp_context=context)
        done: dict[tuple[int, int], list[dict[str, Any]]] = {}
        try:
            pending = {pool.submit(self.evaluate, dict(batch.base_config), list(batch.overrides[a:b]),
                                   batch.thresholds): (a, b) for a, b in bounds}
            while pending:
                finished, _ = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)  # Ctrl-C gets through
                for future in finished:
                    a, b = pending.pop(future)
                    done[(a, b)] = future.result()
                    progress(b - a)
        except BaseException:
            pool.shutdown(wait=False, cancel_futures=True)
            raise
        pool.shutdown(wait=True)
        return _assemble(total, done)


@dataclass
class DaskEngine:
    """One Dask task per chunk: on a LocalCluster of ``workers`` processes, or on ``scheduler``'s cluster."""

    workers: int = field(default_factory=lambda: os.cpu_count() or 1)
    scheduler: str | None = None
    evaluate: Evaluate = evaluate_chunk
    runner: str = "offline"  # what evaluate is, by its --runner name
    name: str = "dask"

    @contextlib.contextmanager
    def client(self) -> Any:
        """A connected ``distributed.Client`` (and its LocalCluster), closed on exit."""
        from distributed import Client, LocalCluster

        with contextlib.ExitStack() as stack:
            if self.scheduler:
                try:
                    client = stack.enter_context(Client(self.scheduler, timeout=CONNECT_TIMEOUT))
                except (OSError, TimeoutError, ValueError) as exc:
                    raise SweepError(f"--scheduler {self.scheduler}: cannot connect: "
                                     f"{' '.join(str(exc).split()) or type(exc).__name__}") from None
            else:
                cluster = stack.enter_context(LocalCluster(n_workers=self.workers, threads_per_worker=1,
                                                           processes=True, dashboard_address=None))
                client = stack.enter_context(Client(cluster))
            try:
                client.wait_for_workers(1, timeout=CONNECT_TIMEOUT)
            except TimeoutError:
                where = f"--scheduler {self.scheduler}" if self.scheduler else "the Dask LocalCluster"
                raise SweepError(f"{where}: no worker joined within {CONNECT_TIMEOUT:g} s (start some: "
                                 "dask worker ADDRESS --nworkers 2 --nthreads 1)") from None
            yield client

    def run(self, batch: Batch, progress: ProgressCallback) -> list[dict[str, Any]]:
        from distributed import as_completed

        total = len(batch.overrides)
        with self.client() as client:
            self.workers = max(1, sum(client.nthreads().values()))
            bounds = chunk_bounds(total, self.workers)
            futures = {client.submit(self.evaluate, dict(batch.base_config), list(batch.overrides[a:b]),
                                     batch.thresholds, pure=False): (a, b) for a, b in bounds}
            done: dict[tuple[int, int], list[dict[str, Any]]] = {}
            try:
                for future in as_completed(list(futures)):
                    a, b = futures[future]
                    done[(a, b)] = future.result()
                    progress(b - a)
            except BaseException:
                client.cancel(list(futures))
                raise
        return _assemble(total, done)


def make_engine(name: str, *, workers: int | None = None, scheduler: str | None = None,
                runner: str = "batch") -> Engine:
    """The engine of ``--engine NAME`` with ``--workers`` (default: every core) and ``--scheduler``, its
    chunks computed by ``--runner`` (:data:`~ehb_hil.sweep.evaluate.RUNNERS`: the compiled batch engine,
    or the offline runner one run at a time)."""
    count = workers or os.cpu_count() or 1
    if runner not in RUNNERS:
        raise SweepError(f"--runner: expected one of {', '.join(RUNNERS)}, got {runner!r}")
    evaluate = RUNNERS[runner]
    if name == "local":
        if scheduler:
            raise SweepError("--scheduler: only with --engine dask")
        return LocalEngine(workers=count, evaluate=evaluate, runner=runner)
    if name == "dask":
        return DaskEngine(workers=count, scheduler=scheduler, evaluate=evaluate, runner=runner)
    raise SweepError(f"--engine: expected one of {', '.join(ENGINES)}, got {name!r}")
