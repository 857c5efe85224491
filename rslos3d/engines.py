"""Where per-frame work runs: in this process, in local worker processes, or in Ray actors.

An engine maps a picklable function ``fn(job, item)`` over items and yields the results **in
input order**, with at most ``in_flight`` items submitted ahead of the one being consumed, so a
sweep of any length is streamed (memory stays flat) and the caller journals frames in order.
Workers keep whatever ``fn`` caches in its module (the robot model, the SRN) between items: a
Ray actor, or a worker process, holds the SRN once and labels many frames with it.

Every engine runs the very same ``fn`` on the very same inputs, so 1 worker, N workers and
Ray give identical outputs as long as ``fn`` is deterministic per item (it does not depend on
which items ran before it in the same process).
"""

from __future__ import annotations

import os
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import Any

from .errors import check_choice, check_number

ENGINES = ("local", "ray")


class EngineUnavailable(RuntimeError):
    """The engine asked for cannot run here (Ray not installed, no cluster at the address)."""

IN_FLIGHT_PER_WORKER = 2
"""Items submitted per worker ahead of the one being consumed: enough to keep every worker busy while the
caller writes results, few enough that a long sweep is never held in memory."""


@dataclass(frozen=True)
class EngineConfig:
    """How per-frame work is spread; none of it changes the outputs."""

    engine: str = "local"
    """``local`` (this process for 1 worker, else local processes) or ``ray``."""
    workers: int = 1
    """Worker processes (``local``) or Ray actors (``ray``); 1 with ``local`` runs in this process."""
    threads_per_worker: int | None = None
    """Threads each worker's libraries (torch, OpenCV, Open3D, BLAS) may use; None: the cores divided by the
    workers (at least 1), so N workers do not oversubscribe the machine."""
    ray_address: str | None = None
    """A running Ray cluster to join (``ray.init(address=...)``); None starts a local one for the run."""

    def __post_init__(self) -> None:
        check_choice(self, "engine", self.engine, ENGINES)
        check_number(self, "workers", self.workers, 1, integer=True)
        if self.threads_per_worker is not None:  # None: the cores shared out
            check_number(self, "threads_per_worker", self.threads_per_worker, 1, integer=True)

    @property
    def threads(self) -> int:
        return self.threads_per_worker or max(1, (os.cpu_count() or 1) // self.workers)


def limit_threads(threads: int) -> None:
    """Caps the threads of torch, OpenCV and the BLAS / OpenMP pools of this process (a worker's start)."""
    for variable in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[variable] = str(threads)
    import cv2
    import torch

    torch.set_num_threads(threads)
    cv2.setNumThreads(threads)


class Engine:
    """``map(fn, job, items)`` -> results in order; ``close()`` stops the workers (also on ``with``)."""

    def map(self, fn: Callable[[Any, Any], Any], job: Any, items: Iterable[Any]) -> Iterator[Any]:
        raise NotImplementedError

    def close(self, abort: bool = False) -> None:
        """Stops the workers: after the work is done, or (``abort``) at once, on an error or Ctrl-C."""

    def __enter__(self) -> Engine:
        return self

    def __exit__(self, exc_type, exc, traceback) -> None:
        self.close(abort=exc_type is not None)


class InProcess(Engine):
    """One worker: this process."""

    def map(self, fn, job, items):
        for item in items:
            yield fn(job, item)


class LocalProcesses(Engine):
    """``workers`` spawned processes (spawn, not fork: torch and Open3D hold threads), started on first use."""

    def __init__(self, workers: int, threads: int):
        self.workers, self.threads, self._pool = workers, threads, None

    def map(self, fn, job, items):
        if self._pool is None:
            import multiprocessing
            from concurrent.futures import ProcessPoolExecutor

            self._pool = ProcessPoolExecutor(self.workers, multiprocessing.get_context("spawn"),
                                             initializer=limit_threads, initargs=(self.threads,))
        return self._map(fn, job, items)

    def _map(self, fn, job, items):
        shipped = ShippedJob.of(job)
        try:
            yield from _ordered(lambda item: self._pool.submit(_run_shipped, fn, shipped, item),
                                lambda future: future.result(), items, self.workers * IN_FLIGHT_PER_WORKER)
        finally:
            shipped.remove()

    def close(self, abort: bool = False) -> None:
        if self._pool is not None:
            if abort:  # a worker mid-frame is killed: its files are written atomically, its frame not journaled
                for process in list(getattr(self._pool, "_processes", {}).values()):
                    process.terminate()
            self._pool.shutdown(wait=not abort, cancel_futures=True)
            self._pool = None


class RayActors(Engine):
    """``workers`` Ray actors (one CPU each) on a local Ray instance or the cluster at ``address``; items go to
    the actors in turn, each actor keeping ``fn``'s module caches (its SRN) for the whole run."""

    def __init__(self, workers: int, threads: int, address: str | None):
        try:
            import ray
        except ImportError as error:
            raise EngineUnavailable("collect --engine ray needs Ray: RSLOS3D_EXTRAS=ray scripts/setup.sh "
                               "(or pip install -r requirements-ray.lock)") from error
        self._ray = ray
        self._started = not ray.is_initialized()
        if self._started:
            kwargs = {"address": address} if address else {"num_cpus": workers * threads, "include_dashboard": False}
            ray.init(**kwargs, logging_level="ERROR", log_to_driver=False,
                     runtime_env={"env_vars": {v: str(threads) for v in ("OMP_NUM_THREADS", "MKL_NUM_THREADS")}})
        actor = ray.remote(num_cpus=threads)(_Actor)
        self._actors = [actor.remote(threads) for _ in range(workers)]
        self._turn = 0

    def map(self, fn, job, items):
        ray = self._ray
        job_ref = ray.put(job)

        def submit(item):
            actor = self._actors[self._turn % len(self._actors)]
            self._turn += 1
            return actor.run.remote(fn, job_ref, item)
        return _ordered(submit, ray.get, items, len(self._actors) * IN_FLIGHT_PER_WORKER)

    def close(self, abort: bool = False) -> None:
        for actor in self._actors:
            self._ray.kill(actor)
        self._actors = []
        if self._started:
            self._ray.shutdown()
            self._started = False


class _Actor:
    """A Ray actor: a long-lived worker process with capped threads."""

    def __init__(self, threads: int):
        limit_threads(threads)

    def run(self, fn, job, item):
        return fn(job, item)


SHIP_INLINE_BYTES = 1 << 20
"""A job whose pickle is larger than this (pass 2's object model and the views' free space: tens of MB at 1280x720)
goes to local workers as a file, read once per worker, not with every item."""


@dataclass(frozen=True)
class ShippedJob:
    """A job as local worker processes get it: its pickle inline when small, else the path of a temporary file
    holding it (``SHIP_INLINE_BYTES``), which each worker reads once (``_shipped_job``)."""

    data: bytes | None = None
    path: str | None = None

    @classmethod
    def of(cls, job: Any) -> ShippedJob:
        import pickle
        import tempfile

        data = pickle.dumps(job, protocol=pickle.HIGHEST_PROTOCOL)
        if len(data) <= SHIP_INLINE_BYTES:
            return cls(data=data)
        folder = "/dev/shm" if os.path.isdir("/dev/shm") and os.access("/dev/shm", os.W_OK) else None
        fd, path = tempfile.mkstemp(prefix="rslos3d-job-", suffix=".pickle", dir=folder)
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
        return cls(path=path)

    def remove(self) -> None:
        if self.path is not None:
            try:
                os.unlink(self.path)
            except FileNotFoundError:
                pass


def _run_shipped(fn: Callable[[Any, Any], Any], shipped: ShippedJob, item: Any) -> Any:
    """A local worker's unit: ``fn(job, item)`` with the job unpickled once per worker and shipment."""
    return fn(_shipped_job(shipped), item)


_SHIPPED: dict[ShippedJob, Any] = {}
"""The jobs this worker process unpickled, by shipment (the last two: a sweep's pass 1 and the one before's pass 2
may interleave)."""


def _shipped_job(shipped: ShippedJob) -> Any:
    import pickle

    if shipped not in _SHIPPED:
        if shipped.data is not None:
            job = pickle.loads(shipped.data)
        else:
            assert shipped.path is not None  # ShippedJob.of gives one or the other
            with open(shipped.path, "rb") as handle:
                job = pickle.load(handle)
        while len(_SHIPPED) >= 2:
            _SHIPPED.pop(next(iter(_SHIPPED)))
        _SHIPPED[shipped] = job
    return _SHIPPED[shipped]


def _ordered(submit: Callable[[Any], Any], result: Callable[[Any], Any], items: Iterable[Any],
             in_flight: int) -> Iterator[Any]:
    """Results of ``submit``-ted items in input order, at most ``in_flight`` submitted and not yet consumed."""
    pending: deque = deque()
    iterator = iter(items)
    try:
        for item in iterator:
            pending.append(submit(item))
            if len(pending) >= in_flight:
                yield result(pending.popleft())
        while pending:
            yield result(pending.popleft())
    finally:
        for handle in pending:  # the consumer stopped early (an error, Ctrl-C): drop what was not started
            cancel = getattr(handle, "cancel", None)
            if cancel:
                cancel()


def make_engine(config: EngineConfig) -> Engine:
    """The engine ``config`` names (workers not started until the first ``map``)."""
    if config.engine == "ray":
        return RayActors(config.workers, config.threads, config.ray_address)
    if config.workers == 1:
        if config.threads_per_worker:  # asked for explicitly: this process is the worker
            limit_threads(config.threads_per_worker)
        return InProcess()
    return LocalProcesses(config.workers, config.threads)
