"""Where per-frame work runs: in this process, in local worker processes, or in Ray actors.

An engine maps a picklable function ``fn(job, item)`` over items and yields the results **in
input order**, with at most ``in_flight`` items submitted ahead of the one being consumed, so a
sweep of any length is streamed (memory stays flat) and the caller journals frames in order.
Workers keep whatever ``fn`` caches in its module (the robot model, the SRN) between items: a
Ray actor, or a worker process, holds the SRN once and labels many frames with it.

Every engine runs the very same ``fn`` on the very same inputs, so 1 worker, N workers and
Ray give identical outputs as long as ``fn`` is deterministic per item (it does not depend on
which items ran before it in the same process).

Workers get lost: killed, out of memory, their node preempted or removed from the cluster. An item whose worker
was lost runs again on a new (or another) worker, alone, up to ``EngineConfig.frame_retries`` times; beyond that
its result is a ``WorkerLost`` (the caller skips the frame and says why), never the run's end. Lost workers are
replaced up to ``EngineConfig.worker_restarts`` times each; only when every worker is gone for good does the run
stop (``EngineFailed``; its outputs resume). Workers return what they made; they write nothing, and with Ray every
node checks at start that it can read the inputs (``check_inputs``): one that cannot is left out, and said so.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

from .errors import check_choice, check_number

ENGINES = ("local", "ray")


class EngineUnavailable(RuntimeError):
    """The engine asked for cannot run here (Ray not installed, no cluster at the address, no node can read the
    inputs)."""


class EngineFailed(RuntimeError):
    """Every worker of the run was lost and none could be started again (``EngineConfig.worker_restarts``): the
    run stops; what was written is whole and journaled, the same command resumes."""


@dataclass(frozen=True)
class WorkerLost:
    """The result of an item whose worker was lost on every attempt (``attempts``: 1 + the retries): ``reason``
    says so. The caller reports the item as skipped; a rerun tries it again."""

    attempts: int
    reason: str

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
    frame_retries: int = 2
    """Times an item whose worker was lost runs again (alone, on a new or another worker) before it is given up as
    ``WorkerLost``: 2 rides out a preempted node and a worker killed once, and a frame that kills every worker it
    runs on (a crash in a library, memory) costs 3 worker starts, not the run."""
    worker_restarts: int = 3
    """New workers started in the place of each lost one over the run (Ray actors; local process pools count each
    pool restart against every slot); beyond it the slot is given up, and a run with none left stops
    (``EngineFailed``)."""
    node_check_timeout_s: float = 60.0
    """Ray: a node that has not answered the input check (``check_inputs``) in this long is left out, s."""

    def __post_init__(self) -> None:
        check_choice(self, "engine", self.engine, ENGINES)
        check_number(self, "workers", self.workers, 1, integer=True)
        check_number(self, "frame_retries", self.frame_retries, 0, integer=True)
        check_number(self, "worker_restarts", self.worker_restarts, 0, integer=True)
        check_number(self, "node_check_timeout_s", self.node_check_timeout_s, 0, low_open=True)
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


def _start_worker(threads: int) -> None:
    """A local worker process's start: capped threads, and Ctrl-C / SIGTERM left to the main process, which stops
    its workers itself (a terminal's Ctrl-C and a scheduler's SIGTERM reach the whole process group)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    limit_threads(threads)


@dataclass
class EngineEvents:
    """What happened to an engine's workers over a run (report.json's ``engine``)."""

    workers_lost: int = 0
    """Workers (processes, actors) that died under the run."""
    workers_started_again: int = 0
    """Workers started in the place of lost ones."""
    items_retried: int = 0
    """Runs of an item again after its worker was lost."""
    items_given_up: int = 0
    """Items returned as ``WorkerLost``."""
    nodes: dict[str, str] = field(default_factory=dict)
    """Ray: every node at start, by node id -> 'used' or why it was left out."""
    notes: list[str] = field(default_factory=list)
    """One line per loss, in order: what was lost and what the engine did."""

    def to_dict(self) -> dict:
        return asdict(self)


class Engine:
    """``map(fn, job, items)`` -> results in order; ``close()`` stops the workers (also on ``with``)."""

    events: EngineEvents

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

    def __init__(self) -> None:
        self.events = EngineEvents()

    def map(self, fn, job, items):
        for item in items:
            yield fn(job, item)


class LocalProcesses(Engine):
    """``workers`` spawned processes (spawn, not fork: torch and Open3D hold threads), started on first use. A
    worker that dies breaks the pool (``BrokenProcessPool`` on every item in flight): a new pool is started and
    those items run again, one at a time."""

    def __init__(self, workers: int, threads: int, retries: int = 2, restarts: int = 3):
        self.workers, self.threads, self.retries, self.restarts = workers, threads, retries, restarts
        self.events = EngineEvents()
        self._pool: Any = None
        self._generation = 0
        self._pools_started = 0
        self._guard = threading.Lock()
        self._closed = False

    def _current_pool(self) -> tuple[int, Any]:
        with self._guard:
            if self._closed:
                raise EngineClosed("the engine was closed")
            if self._pool is None:
                import multiprocessing
                from concurrent.futures import ProcessPoolExecutor

                self._pool = ProcessPoolExecutor(self.workers, multiprocessing.get_context("spawn"),
                                                 initializer=_start_worker, initargs=(self.threads,))
                self._pools_started += 1
            return self._generation, self._pool

    def map(self, fn, job, items):
        self._current_pool()
        return self._map(fn, job, items)

    def _map(self, fn, job, items):
        shipped = ShippedJob.of(job)

        def submit(item):
            generation, pool = self._current_pool()
            return generation, pool.submit(_run_shipped, fn, shipped, item)

        try:
            yield from _ordered(submit, lambda handle: handle[1].result(), items, self.workers * IN_FLIGHT_PER_WORKER,
                                self.retries, self._lost, self.events)
        finally:
            shipped.remove()

    def _lost(self, handle: tuple[int, Any], error: BaseException) -> str | None:
        """Whether ``error`` means the item's worker died; if so a new pool replaces the broken one (once, whichever
        item finds it broken first)."""
        from concurrent.futures.process import BrokenProcessPool

        if not isinstance(error, BrokenProcessPool):
            return None
        with self._guard:
            if self._closed:
                raise EngineClosed("the engine was closed") from error
            if handle[0] == self._generation:  # the first to find this pool broken replaces it
                self.events.workers_lost += 1
                self._discard_pool()
                self._generation += 1
                if self._pools_started > self.restarts:
                    raise EngineFailed(f"the local worker processes died {self._pools_started} times "
                                       f"(worker_restarts {self.restarts}): {error}") from error
                self.events.workers_started_again += self.workers
                self.events.notes.append(f"a worker process died ({error}); {self.workers} started again")
        return "a worker process died"

    def _discard_pool(self) -> None:
        pool, self._pool = self._pool, None
        if pool is not None:
            for process in list(getattr(pool, "_processes", {}).values()):
                process.kill()
            pool.shutdown(wait=False, cancel_futures=True)

    def close(self, abort: bool = False) -> None:
        with self._guard:
            self._closed = True
            if self._pool is not None:
                if abort:  # a worker mid-frame is killed: it writes nothing, its frame is not journaled
                    self._discard_pool()
                else:
                    self._pool.shutdown(wait=True, cancel_futures=True)
                    self._pool = None


class EngineClosed(RuntimeError):
    """An item was submitted to, or found lost on, an engine already closed (the run is stopping)."""


class RayActors(Engine):
    """``workers`` Ray actors (one CPU each) on a local Ray instance or the cluster at ``address``; items go to
    the actors in turn, each actor keeping ``fn``'s module caches (its SRN) for the whole run.

    ``inputs``: (path, sha256 or None) of the files the workers read; every alive node checks them at start
    (``check_inputs``) and only the nodes that can read them get actors. Actors are spread over the nodes; a lost
    actor (killed, its node removed) is replaced, up to ``restarts`` times per slot, and its items run again."""

    def __init__(self, workers: int, threads: int, address: str | None, inputs: Sequence[tuple[str, str | None]] = (),
                 retries: int = 2, restarts: int = 3, node_check_timeout_s: float = 60.0):
        try:
            import ray
        except ImportError as error:
            raise EngineUnavailable("collect --engine ray needs Ray: RSLOS3D_EXTRAS=ray scripts/setup.sh "
                                    "(or pip install -r requirements-ray.lock)") from error
        self._ray = ray
        self.events = EngineEvents()
        self.threads, self.retries, self.restarts = threads, retries, restarts
        self._guard = threading.Lock()
        self._closed = False
        self._started = not ray.is_initialized()
        if self._started:
            kwargs = {"address": address} if address else {"num_cpus": workers * threads, "include_dashboard": False}
            in_main = threading.current_thread() is threading.main_thread()
            on_sigterm = signal.getsignal(signal.SIGTERM) if in_main else None
            ray.init(**kwargs, logging_level="ERROR", log_to_driver=False,
                     runtime_env={"env_vars": {v: str(threads) for v in ("OMP_NUM_THREADS", "MKL_NUM_THREADS")}})
            if in_main and on_sigterm is not None:  # Ray's core installs its own, which ends the driver at once
                signal.signal(signal.SIGTERM, on_sigterm)
        try:
            self._nodes = self._check_nodes(inputs, node_check_timeout_s)
        except BaseException:
            if self._started:  # a Ray this engine started goes with it
                ray.shutdown()
            raise
        self._actor = ray.remote(num_cpus=threads, max_restarts=0, max_task_retries=0)(_Actor)  # the engine restarts
        self._slots = [self._new_actor(i) for i in range(workers)]
        self._restarts = [0] * workers
        self._turn = 0

    def _check_nodes(self, inputs: Sequence[tuple[str, str | None]], timeout_s: float) -> list[str]:
        """The ids of the alive nodes that can read every input (``check_inputs`` run on each); the others are left
        out, said so on stderr and in ``events.nodes``; ``EngineUnavailable`` when none can."""
        ray = self._ray
        from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

        nodes = [n["NodeID"] for n in ray.nodes() if n.get("Alive")]
        check = ray.remote(num_cpus=0)(check_inputs)
        refs = {node: check.options(scheduling_strategy=NodeAffinitySchedulingStrategy(node, soft=False)).remote(
            list(inputs)) for node in nodes}
        ready, _ = ray.wait(list(refs.values()), num_returns=len(refs), timeout=timeout_s)
        good = []
        for node, ref in refs.items():
            if ref not in ready:
                verdict = f"left out: did not answer the input check in {timeout_s:g} s"
            else:
                try:
                    problems = ray.get(ref)
                except ray.exceptions.RayError as error:
                    problems = [f"the check failed there: {type(error).__name__}"]
                verdict = "used" if not problems else "left out: " + "; ".join(problems[:3]) + (
                    f" (+{len(problems) - 3} more)" if len(problems) > 3 else "")
            self.events.nodes[node] = verdict
            if verdict == "used":
                good.append(node)
            else:
                print(f"warning: Ray node {node[:12]} {verdict}", file=sys.stderr)
        if not good:
            raise EngineUnavailable("no Ray node can read the inputs: " + "; ".join(
                f"{node[:12]} {verdict}" for node, verdict in self.events.nodes.items()))
        return good

    def _new_actor(self, index: int) -> Any:
        ray, actor = self._ray, self._actor
        if len(self._nodes) == len(self.events.nodes):  # every node can: Ray spreads the actors
            return actor.options(scheduling_strategy="SPREAD").remote(self.threads)
        from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

        alive = {n["NodeID"] for n in ray.nodes() if n.get("Alive")}
        nodes = [n for n in self._nodes if n in alive] or self._nodes
        return actor.options(scheduling_strategy=NodeAffinitySchedulingStrategy(nodes[index % len(nodes)],
                                                                                soft=False)).remote(self.threads)

    def map(self, fn, job, items):
        ray = self._ray
        job_ref = ray.put(job)

        def submit(item):
            with self._guard:
                if self._closed:
                    raise EngineClosed("the engine was closed")
                live = [i for i, actor in enumerate(self._slots) if actor is not None]
                index = live[self._turn % len(live)]
                self._turn += 1
                actor = self._slots[index]
            return index, actor, actor.run.remote(fn, job_ref, item)
        return _ordered(submit, lambda handle: ray.get(handle[2]), items, len(self._slots) * IN_FLIGHT_PER_WORKER,
                        self.retries, self._lost, self.events)

    def _lost(self, handle: tuple[int, Any, Any], error: BaseException) -> str | None:
        """Whether ``error`` means the item's actor (or its node) was lost; if so the actor is replaced (once)."""
        exceptions = self._ray.exceptions
        if not isinstance(error, (exceptions.RayActorError, exceptions.WorkerCrashedError, exceptions.ObjectLostError,
                                  exceptions.NodeDiedError)):
            return None
        index, actor, _ = handle
        reason = str(error).strip().splitlines()[0][:200] if str(error).strip() else type(error).__name__
        with self._guard:
            if self._closed:
                raise EngineClosed("the engine was closed") from error
            if self._slots[index] is actor:  # the first to find this actor lost replaces it
                self.events.workers_lost += 1
                try:
                    self._ray.kill(actor, no_restart=True)
                except Exception:  # noqa: BLE001  # gone already
                    pass
                if self._restarts[index] < self.restarts:
                    self._restarts[index] += 1
                    self._slots[index] = self._new_actor(index)
                    self.events.workers_started_again += 1
                    self.events.notes.append(f"Ray actor {index} lost ({type(error).__name__}); started again")
                else:
                    self._slots[index] = None
                    self.events.notes.append(f"Ray actor {index} lost ({type(error).__name__}) after "
                                             f"{self.restarts} restarts; given up")
                    if all(a is None for a in self._slots):
                        raise EngineFailed(f"every Ray actor was lost and restarted {self.restarts} times: "
                                           f"{reason}") from error
        return f"{type(error).__name__}: {reason}"

    def close(self, abort: bool = False) -> None:
        with self._guard:
            self._closed = True
            for actor in self._slots:
                if actor is not None:
                    try:
                        self._ray.kill(actor, no_restart=True)
                    except Exception:  # noqa: BLE001  # its node is gone
                        pass
            self._slots = []
        if self._started:
            self._ray.shutdown()
            self._started = False


class _Actor:
    """A Ray actor: a long-lived worker process with capped threads."""

    def __init__(self, threads: int):
        limit_threads(threads)

    def run(self, fn, job, item):
        return fn(job, item)


def check_inputs(inputs: Sequence[tuple[str, str | None]]) -> list[str]:
    """What this machine cannot read of ``inputs`` ((path, sha256 of its bytes or None: only its presence), e.g.
    a sweep.json, its camera file, the URDF, a frame's images): one line per problem, [] when it reads them all as
    the driver does. Run on every Ray node at start (a node without the shared file system, or with another copy of
    the data, is left out)."""
    import hashlib

    problems = []
    for path, digest in inputs:
        try:
            if digest is None:
                if not os.path.exists(path):
                    problems.append(f"cannot read {path} (no such file)")
                continue
            with open(path, "rb") as handle:
                if hashlib.sha256(handle.read()).hexdigest() != digest:
                    problems.append(f"{path} differs from the driver's copy")
        except OSError as error:
            problems.append(f"cannot read {path} ({error.strerror or error})")
    return problems


def input_digest(path: str | os.PathLike) -> tuple[str, str]:
    """(path, sha256 of its bytes): an input ``check_inputs`` compares byte for byte on every node."""
    import hashlib

    with open(path, "rb") as handle:
        return str(path), hashlib.sha256(handle.read()).hexdigest()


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


def _ordered(submit: Callable[[Any], Any], result: Callable[[Any], Any], items: Iterable[Any], in_flight: int,
             retries: int = 0, lost: Callable[[Any, BaseException], str | None] | None = None,
             events: EngineEvents | None = None) -> Iterator[Any]:
    """Results of ``submit``-ted items in input order, at most ``in_flight`` submitted and not yet consumed.

    ``lost(handle, error)``: why ``error`` (raised by ``result(handle)``) means the item's worker was lost (the engine
    has replaced it), or None for any other error (raised). A lost item is submitted again and waited for before
    anything else is consumed (alone, as far as this map goes: an item that kills every worker it runs on is told
    from its neighbours), up to ``retries`` times; then its result is ``WorkerLost``.
    """
    pending: deque = deque()
    iterator = iter(items)

    def settle(item: Any, handle: Any) -> Any:
        attempts = 1
        while True:
            try:
                return result(handle)
            except Exception as error:
                why = lost(handle, error) if lost is not None else None
                if why is None:
                    raise
                if attempts > retries:
                    if events is not None:
                        events.items_given_up += 1
                    return WorkerLost(attempts, f"its worker was lost {attempts} times (the last: {why})")
                attempts += 1
                if events is not None:
                    events.items_retried += 1
                handle = submit(item)

    try:
        for item in iterator:
            pending.append((item, submit(item)))
            if len(pending) >= in_flight:
                yield settle(*pending.popleft())
        while pending:
            yield settle(*pending.popleft())
    finally:
        for _, handle in pending:  # the consumer stopped early (an error, Ctrl-C): drop what was not started
            future = handle[-1]
            cancel = getattr(future, "cancel", None)
            if cancel:
                cancel()


def make_engine(config: EngineConfig, inputs: Sequence[tuple[str, str | None]] = ()) -> Engine:
    """The engine ``config`` names (local workers not started until the first ``map``); ``inputs``: the files every
    Ray node must read (``check_inputs``)."""
    if config.engine == "ray":
        return RayActors(config.workers, config.threads, config.ray_address, inputs, config.frame_retries,
                         config.worker_restarts, config.node_check_timeout_s)
    if config.workers == 1:
        if config.threads_per_worker:  # asked for explicitly: this process is the worker
            limit_threads(config.threads_per_worker)
        return InProcess()
    return LocalProcesses(config.workers, config.threads, config.frame_retries, config.worker_restarts)
