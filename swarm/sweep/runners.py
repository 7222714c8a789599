"""Where a sweep's missions run: in this process, in local worker processes, or as Ray tasks.

Every runner takes the tasks and a callback that receives each ``(task, row)`` as soon as the mission
finishes (the sweep appends it to the journal there), and produces the same rows for the same tasks: each
mission is a pure function of its task (scenario, seed, variant), whichever process runs it.

* :class:`SerialRunner` - one after the other in this process (the benchmark's baseline; debugging).
* :class:`ProcessRunner` - a ``ProcessPoolExecutor`` with the ``spawn`` context (Drake and ``fork`` do not mix).
  A worker that dies breaks the pool: the pool is rebuilt and the missions that were in flight run again, one at
  a time, so the one that kills its worker is identified; it is retried up to ``max_retries`` times and then
  recorded as failed.
* :class:`RayRunner` - one Ray task per mission on a local Ray started on demand (``num_cpus=workers``) or on an
  existing cluster (``address``: ``auto`` or ``ray://host:10001``); Ray retries a task whose worker died
  (``max_retries``) and the row is recorded as failed when the retries run out.
"""

from __future__ import annotations

import multiprocessing
import sys
from collections import Counter, deque
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any, Protocol

from swarm.sweep.grid import MissionTask
from swarm.sweep.task import failed_row, run_task

OnRow = Callable[[MissionTask, dict[str, Any]], None]


class Runner(Protocol):
    """Runs tasks and reports every row through ``on_row`` as it finishes."""

    name: str

    def run(self, tasks: list[MissionTask], on_row: OnRow) -> None: ...


def _one_line(text: str, limit: int = 400) -> str:
    text = " ".join(str(text).split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


class SerialRunner:
    """Every mission in this process, in order."""

    name = "serial"

    def __init__(self, task_fn: Callable[[MissionTask], dict[str, Any]] = run_task) -> None:
        self.task_fn = task_fn

    def run(self, tasks: list[MissionTask], on_row: OnRow) -> None:
        for task in tasks:
            on_row(task, self.task_fn(task))


class ProcessRunner:
    """Local worker processes (``spawn`` or ``forkserver``), rebuilt and retried when a worker dies.

    Attributes:
        workers: Number of worker processes.
        max_retries: How many times a mission whose worker died is run again before it is recorded as failed.
        context: ``spawn`` or ``forkserver``.
        restarts: Pool rebuilds in the last :meth:`run` (a worker died).
    """

    name = "processes"

    def __init__(
        self,
        workers: int,
        *,
        max_retries: int = 2,
        context: str = "spawn",
        task_fn: Callable[[MissionTask], dict[str, Any]] = run_task,
    ) -> None:
        if context not in ("spawn", "forkserver"):
            raise ValueError(
                f"context must be spawn or forkserver (Drake and fork do not mix), not {context!r}"
            )
        self.workers = int(workers)
        self.max_retries = int(max_retries)
        self.context = context
        self.task_fn = task_fn
        self.restarts = 0

    def run(self, tasks: list[MissionTask], on_row: OnRow) -> None:
        ctx = multiprocessing.get_context(self.context)
        queue: deque[MissionTask] = deque(tasks)
        suspects: deque[MissionTask] = deque()  # in flight when a worker died: rerun alone
        deaths: Counter[int] = Counter()
        self.restarts = 0
        while queue or suspects:
            pool = ProcessPoolExecutor(max_workers=self.workers, mp_context=ctx)
            inflight: dict[Any, MissionTask] = {}
            broken: list[MissionTask] = []
            pool_broken = False  # a worker died before we noticed it through a future (submit refused)

            def submit(task: MissionTask, pool=pool, inflight=inflight) -> bool:
                try:
                    inflight[pool.submit(self.task_fn, task)] = task
                except BrokenProcessPool:
                    return False
                return True

            try:
                while (queue or suspects or inflight) and not broken:
                    if not pool_broken:
                        if suspects:
                            if not inflight:
                                task = suspects.popleft()
                                if not submit(task):
                                    suspects.appendleft(task)
                                    pool_broken = True
                        else:
                            while queue and len(inflight) < self.workers:
                                task = queue.popleft()
                                if not submit(task):
                                    queue.appendleft(task)  # never ran: not a suspect
                                    pool_broken = True
                                    break
                    if not inflight:
                        break
                    done, _ = wait(inflight, return_when=FIRST_COMPLETED)
                    for fut in done:
                        task = inflight.pop(fut)
                        exc = fut.exception()
                        if exc is None:
                            on_row(task, fut.result())
                        elif isinstance(exc, BrokenProcessPool):
                            broken.append(task)
                        else:  # the task could not be sent or its row not returned
                            on_row(task, failed_row(task, _one_line(f"{type(exc).__name__}: {exc}")))
            except BaseException:
                pool.shutdown(wait=False, cancel_futures=True)
                raise
            pool.shutdown(wait=True, cancel_futures=True)
            if not broken and not pool_broken:
                continue
            self.restarts += 1
            for fut, task in inflight.items():  # finished in the race with the break, or broken too
                if fut.done() and not fut.cancelled() and fut.exception() is None:
                    on_row(task, fut.result())
                else:
                    broken.append(task)
            if not broken:  # the dead worker's mission was already recorded: just rebuild the pool
                continue
            if len(broken) == 1:  # it ran alone: it is the one whose worker died
                task = broken[0]
                deaths[task.index] += 1
                if deaths[task.index] > self.max_retries:
                    on_row(task, failed_row(task, f"WorkerDied: the worker process died on each of "
                                                  f"{deaths[task.index]} attempts"))  # fmt: skip
                else:
                    suspects.appendleft(task)
            else:
                suspects.extend(broken)


def ray_available() -> bool:
    """Whether Ray can be imported."""
    try:
        import ray  # noqa: F401
    except ImportError:
        return False
    return True


#: Ray (2.x) cannot keep a local head private: its GCS, raylet and worker gRPC servers listen on every
#: interface, and ``ray.init(_node_ip_address="127.0.0.1")`` is rewritten to the machine's routable address. So
#: ``--backend auto`` runs local sweeps in processes (no server at all), and a local Ray head starts only when
#: asked for (``--backend ray``), with this warning.
RAY_EXPOSED_WARNING = (
    "swarm sweep: warning: a local Ray head listens on every network interface (Ray cannot bind it to "
    "localhost); use --backend processes on an untrusted network"
)


class RayRunner:
    """One Ray task per mission.

    Attributes:
        workers: ``num_cpus`` of the local Ray this runner starts (ignored on a cluster).
        address: ``None`` (a local Ray, started unless one is already initialised), ``auto`` or ``ray://...``.
        max_retries: Ray's ``max_retries`` (reruns of a task whose worker died).
    """

    name = "ray"

    def __init__(self, workers: int, *, address: str | None = None, max_retries: int = 2) -> None:
        self.workers = int(workers)
        self.address = address
        self.max_retries = int(max_retries)

    def run(self, tasks: list[MissionTask], on_row: OnRow) -> None:
        import ray

        started = False
        if not ray.is_initialized():
            if self.address:
                try:
                    ray.init(address=self.address, log_to_driver=False)
                except (ConnectionError, RuntimeError, ValueError) as exc:
                    from swarm.errors import SwarmInputError

                    raise SwarmInputError("--address", f"cannot connect to Ray at {self.address!r} "
                                          f"({_one_line(exc, 160)})", "start the cluster or check the address",
                                          ) from None  # fmt: skip
            else:
                print(RAY_EXPOSED_WARNING, file=sys.stderr, flush=True)
                ray.init(address="local", num_cpus=self.workers, include_dashboard=False, log_to_driver=False)
            started = True
        try:
            remote = ray.remote(num_cpus=1, max_retries=self.max_retries, retry_exceptions=False)(run_task)
            pending = {remote.remote(task): task for task in tasks}
            try:
                while pending:
                    done, _ = ray.wait(list(pending), num_returns=1)
                    for ref in done:
                        task = pending.pop(ref)
                        try:
                            row = ray.get(ref)
                        except ray.exceptions.RayError as exc:  # worker died on every attempt, or lost
                            row = failed_row(task, _one_line(f"{type(exc).__name__}: {exc}"))
                        on_row(task, row)
            except BaseException:
                for ref in pending:
                    ray.cancel(ref, force=True)
                raise
        finally:
            if started:
                ray.shutdown()


def make_runner(backend: str, workers: int, *, address: str | None = None, max_retries: int = 2) -> Runner:
    """The runner for ``backend`` (``auto``: Ray for an ``address``, else local processes, which open no port)."""
    from swarm.errors import SwarmInputError

    if backend == "auto":
        backend = "ray" if address else "processes"
    if backend == "ray":
        if not ray_available():
            raise SwarmInputError("--address" if address else "--backend", "Ray is not installed",
                                  "pip install 'swarm[ray]', or use --backend processes")  # fmt: skip
        return RayRunner(workers, address=address, max_retries=max_retries)
    if address:
        raise SwarmInputError("--address", f"only the Ray backend uses an address, not {backend!r}",
                              "drop --address or use --backend ray")  # fmt: skip
    if backend == "processes":
        return ProcessRunner(workers, max_retries=max_retries)
    if backend == "serial":
        return SerialRunner()
    raise SwarmInputError("--backend", f"unknown backend {backend!r}", "use auto, ray, processes or serial")
