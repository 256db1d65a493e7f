"""Where ``fslam bench`` and ``fslam sweep`` jobs run: the local process pool (default) or a Ray cluster.

A job is a module-level function of one small, picklable task dict that returns a small JSON-ready dict
with a ``status`` (see :mod:`fslam.bench.jobs`). It is a pure function of its inputs (the log, recipe,
config and fslam version that make up its cache key), so where it runs cannot change what it returns: the
executors differ only in how many jobs run at once and on which machines.

* :class:`LocalExecutor`: today's pool of spawned worker processes (or the calling process for one worker).
* :class:`RayExecutor`: Ray tasks, one CPU each, on a Ray instance this process starts on this machine or on
  a running cluster (``address="auto"`` or ``"ray://host:port"``). A task whose worker process dies is
  retried (``max_retries``); at most ``max_parallel`` tasks are handed to Ray at a time. Tasks get the log
  *path* and return the evaluation: no MCAP bytes travel through Ray's object store, so every node must see
  the logs and the cache at the same paths (shared storage; ``docs/sweep.md``).

Both are :class:`concurrent.futures.Executor` s, so a scheduler waits on their futures the same way, and
both count submitted / running / completed / failed jobs for a progress bar (:class:`JobCounts`).
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import enum
import os
import threading
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from fslam.bench.suites import BenchError

__all__ = [
    "CLUSTER_INSTALL",
    "ExecutorError",
    "ExecutorKind",
    "ExecutorSpec",
    "ExecutorUnavailableError",
    "JobCounts",
    "JobExecutor",
    "LocalExecutor",
    "RayExecutor",
    "ensure_available",
    "open_executor",
]

#: How to install the optional Ray dependency.
CLUSTER_INSTALL = 'pip install -e ".[cluster]"'


class ExecutorError(BenchError):
    """An executor cannot start or was given settings it cannot use."""


class ExecutorUnavailableError(ExecutorError):
    """The executor's optional dependency is not installed (a usage error: the CLI exits 2)."""


class ExecutorKind(enum.Enum):
    """Where jobs run."""

    LOCAL = "local"
    RAY = "ray"


@dataclass(frozen=True)
class JobCounts:
    """Jobs an executor was given so far, by state.

    Attributes:
        submitted: Jobs handed to the executor.
        running: Jobs started and not finished (Ray: handed to Ray and not finished).
        completed: Jobs finished, failed ones included.
        failed: Finished jobs that raised (a dead worker after its retries, too) or returned
            ``status = "failed"``.
    """

    submitted: int = 0
    running: int = 0
    completed: int = 0
    failed: int = 0


@dataclass(frozen=True)
class ExecutorSpec:
    """How and where to run jobs (``--executor``, ``--address``, ``--max-parallel``, ``--dashboard``).

    Attributes:
        kind: ``LOCAL`` (a pool of local worker processes) or ``RAY``.
        address: Ray only. Empty: start a Ray instance on this machine for the run (stopped afterwards);
            ``auto``: the cluster this machine is part of (``ray start``); ``ray://host:port``: a cluster's
            Ray client server. A Ray instance already running in this process is used as it is.
        max_parallel: Jobs at a time; 0: the caller's worker count (local) or every CPU of the Ray
            cluster. For a Ray instance started here it is also its CPU count.
        dashboard: Ray only: start Ray's dashboard, bound to 127.0.0.1 (needs ``ray[default]``). Off by
            default; on a cluster the dashboard is the head node's (``ray start --include-dashboard``).
        max_retries: Ray only: times a task is re-run after its worker process died.
        on_counts: Called with the :class:`JobCounts` after every change (from the thread that saw it);
            not part of the spec's identity.
    """

    kind: ExecutorKind = ExecutorKind.LOCAL
    address: str = ""
    max_parallel: int = 0
    dashboard: bool = False
    max_retries: int = 3
    on_counts: Callable[[JobCounts], None] | None = field(default=None, compare=False, repr=False)

    def __post_init__(self) -> None:
        if self.max_parallel < 0:
            raise ExecutorError(f"--max-parallel must be ≥ 0 (0: the default), not {self.max_parallel}")
        if self.max_retries < 0:
            raise ExecutorError(f"executor max_retries must be ≥ 0, not {self.max_retries}")
        if self.kind is ExecutorKind.LOCAL and (self.address or self.dashboard):
            what = "--address" if self.address else "--dashboard"
            raise ExecutorError(f"{what} is for --executor ray; the local executor takes only --max-parallel")
        if self.address and self.dashboard:
            raise ExecutorError(
                "--dashboard starts a dashboard with the Ray instance fslam starts; a cluster's (--address) "
                "is its head node's: ray start --head --include-dashboard=true"
            )

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (for ``results.json``)."""
        return {
            "kind": self.kind.value,
            "address": self.address,
            "max_parallel": self.max_parallel,
            "dashboard": self.dashboard,
            "max_retries": self.max_retries,
        }


def _import_ray() -> Any:
    try:
        import ray
    except ImportError:
        raise ExecutorUnavailableError(
            f"--executor ray needs Ray, which is not installed: {CLUSTER_INSTALL}"
        ) from None
    return ray


def ensure_available(spec: ExecutorSpec | None) -> None:
    """Raise before any work starts when ``spec``'s executor cannot run here.

    Raises:
        ExecutorUnavailableError: ``--executor ray`` without Ray installed (the message names the extra).
    """
    if spec is not None and spec.kind is ExecutorKind.RAY:
        _import_ray()


def _is_failure(fut: cf.Future[Any]) -> bool:
    if fut.cancelled():
        return True
    if fut.exception() is not None:
        return True
    res = fut.result()
    return isinstance(res, dict) and res.get("status") == "failed"


class JobExecutor(cf.Executor):
    """An executor of bench jobs that counts them (base of :class:`LocalExecutor` and :class:`RayExecutor`)."""

    def __init__(self, on_counts: Callable[[JobCounts], None] | None = None) -> None:
        self._lock = threading.RLock()
        self._on_counts = on_counts
        self._submitted = 0
        self._running = 0
        self._completed = 0
        self._failed = 0

    #: Jobs that run at once.
    parallel: int = 1

    def describe(self) -> str:
        """One line: what runs the jobs."""
        return f"{type(self).__name__} ({self.parallel} at a time)"

    def counts(self) -> JobCounts:
        """The jobs so far, by state."""
        with self._lock:
            return JobCounts(self._submitted, self._running, self._completed, self._failed)

    def _notify(self) -> None:
        if self._on_counts is not None:
            self._on_counts(self.counts())

    def _count_finished(self, fut: cf.Future[Any]) -> None:
        """Count a finished job (holding the lock)."""
        self._completed += 1
        self._failed += int(_is_failure(fut))

    def info(self) -> dict[str, Any]:
        """What ran the jobs (for ``results.json``)."""
        return {"executor": type(self).__name__, "parallel": self.parallel}


class LocalExecutor(JobExecutor):
    """Jobs in ``workers`` spawned local worker processes (one OpenCV thread each); 1 runs them inline.

    This is the harness's pool as it always was: the same processes, the same initialiser, so the same
    results.
    """

    def __init__(self, workers: int, *, on_counts: Callable[[JobCounts], None] | None = None) -> None:
        super().__init__(on_counts)
        from fslam.bench.jobs import _Inline, _pool

        self.parallel = max(1, workers)
        self._inner: cf.Executor = _Inline() if self.parallel <= 1 else _pool(self.parallel)
        self._inflight = 0

    def submit(self, fn: Callable[..., Any], /, *args: Any, **kwargs: Any) -> cf.Future[Any]:  # type: ignore[override]
        with self._lock:
            self._submitted += 1
            self._inflight += 1
            self._running = min(self._inflight, self.parallel)
        self._notify()
        fut = self._inner.submit(fn, *args, **kwargs)
        fut.add_done_callback(self._local_done)
        return fut

    def _local_done(self, fut: cf.Future[Any]) -> None:
        with self._lock:
            self._inflight -= 1
            self._running = min(self._inflight, self.parallel)
            self._count_finished(fut)
        self._notify()

    def describe(self) -> str:
        """One line: the pool or this process."""
        if self.parallel <= 1:
            return "this process (local, one job at a time)"
        return f"a local pool of {self.parallel} worker processes"

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        """Stop the worker processes (``cancel_futures``: drop the jobs not started)."""
        self._inner.shutdown(wait=wait, cancel_futures=cancel_futures)

    def info(self) -> dict[str, Any]:
        """What ran the jobs."""
        return {"executor": "local", "parallel": self.parallel}


def _ray_call(fn: Callable[..., Any], args: tuple[Any, ...], kwargs: dict[str, Any]) -> Any:
    """A job inside a Ray worker process: the local pool's worker set-up, then the job."""
    from fslam.bench.jobs import _init_worker

    _init_worker()
    return fn(*args, **kwargs)


class RayExecutor(JobExecutor):
    """Jobs as Ray tasks (one CPU each), at most :attr:`parallel` handed to Ray at a time.

    Jobs wait in a local queue until a slot frees up, so "running" counts tasks Ray holds, and a sweep of
    thousands of jobs does not flood the cluster's scheduler. A task whose worker died is retried by Ray up
    to ``max_retries`` times; an exception raised by the job itself is not retried (a job is
    deterministic: it would fail again) and comes back as the future's exception.
    """

    def __init__(self, spec: ExecutorSpec, *, on_counts: Callable[[JobCounts], None] | None = None) -> None:
        super().__init__(on_counts if on_counts is not None else spec.on_counts)
        ray = _import_ray()
        self._ray = ray
        self._started_ray = False
        if not ray.is_initialized():
            # Ray reports usage statistics to its maintainers unless told not to; a sweep tool must not.
            os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
            kwargs: dict[str, Any] = {"log_to_driver": False, "configure_logging": False}
            try:
                if spec.address:
                    ray.init(address=spec.address, **kwargs)
                else:
                    ray.init(
                        num_cpus=spec.max_parallel or os.cpu_count() or 1,
                        include_dashboard=spec.dashboard,
                        dashboard_host="127.0.0.1",
                        **kwargs,
                    )
            except Exception as exc:
                where = spec.address or "a local Ray instance"
                hint = ' (--dashboard needs pip install "ray[default]")' if spec.dashboard else ""
                raise ExecutorError(
                    f"ray: cannot start or reach {where}: {type(exc).__name__}: {exc}{hint}"
                ) from None
            self._started_ray = True
        cpus = int(ray.cluster_resources().get("CPU", 0)) or 1
        self.parallel = spec.max_parallel or cpus
        self._cluster_cpus = cpus
        self._address = spec.address
        self._remote = ray.remote(num_cpus=1, max_retries=spec.max_retries, retry_exceptions=False)(_ray_call)
        self._queue: deque[tuple[cf.Future[Any], Callable[..., Any], tuple[Any, ...], dict[str, Any]]] = (
            deque()
        )
        self._refs: dict[int, Any] = {}
        self._closed = False

    def describe(self) -> str:
        """One line: the cluster and the parallelism."""
        where = self._address or "a local Ray instance"
        return f"Ray ({where}, {self._cluster_cpus} CPUs, {self.parallel} tasks at a time)"

    def info(self) -> dict[str, Any]:
        """What ran the jobs."""
        return {
            "executor": "ray",
            "ray": str(getattr(self._ray, "__version__", "?")),
            "address": self._address or "local",
            "cluster_cpus": self._cluster_cpus,
            "parallel": self.parallel,
        }

    def submit(self, fn: Callable[..., Any], /, *args: Any, **kwargs: Any) -> cf.Future[Any]:  # type: ignore[override]
        outer: cf.Future[Any] = cf.Future()
        with self._lock:
            if self._closed:
                raise ExecutorError("ray executor: submit after shutdown")
            self._submitted += 1
            self._queue.append((outer, fn, args, kwargs))
            self._pump()
        self._notify()
        return outer

    def _pump(self) -> None:
        """Hand queued jobs to Ray while slots are free (holding the lock)."""
        while self._queue and self._running < self.parallel and not self._closed:
            outer, fn, args, kwargs = self._queue.popleft()
            if not outer.set_running_or_notify_cancel():
                self._completed += 1
                self._failed += 1
                continue
            self._running += 1
            try:
                ref = self._remote.remote(fn, args, kwargs)
            except Exception as exc:
                self._running -= 1
                self._completed += 1
                self._failed += 1
                outer.set_exception(exc)
                continue
            self._refs[id(outer)] = ref
            ref.future().add_done_callback(lambda inner, outer=outer: self._ray_done(outer, inner))

    def _ray_done(self, outer: cf.Future[Any], inner: cf.Future[Any]) -> None:
        with self._lock:
            self._refs.pop(id(outer), None)
            self._running -= 1
            self._count_finished(inner)
            self._pump()
        try:
            outer.set_result(inner.result())
        except BaseException as exc:
            outer.set_exception(exc)
        self._notify()

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        """Stop handing out jobs; ``cancel_futures`` cancels queued and running ones. Stops a Ray it started."""
        with self._lock:
            self._closed = True
            if cancel_futures:
                while self._queue:
                    outer, *_ = self._queue.popleft()
                    outer.cancel()
                for ref in list(self._refs.values()):
                    with contextlib.suppress(Exception):  # already finished, or its worker is gone
                        self._ray.cancel(ref, force=True)
            pending = [] if cancel_futures else list(self._refs.values())
        if wait and pending:
            self._ray.wait(pending, num_returns=len(pending))
        if self._started_ray:
            self._ray.shutdown()
            self._started_ray = False


def open_executor(
    spec: ExecutorSpec | None, workers: int, *, on_counts: Callable[[JobCounts], None] | None = None
) -> JobExecutor:
    """The executor ``spec`` names (None: local), with ``workers`` as the local default parallelism.

    Raises:
        ExecutorUnavailableError: Ray is asked for and not installed.
        ExecutorError: Ray cannot start or its cluster cannot be reached.
    """
    spec = spec if spec is not None else ExecutorSpec()
    cb = on_counts if on_counts is not None else spec.on_counts
    if spec.kind is ExecutorKind.RAY:
        return RayExecutor(spec, on_counts=cb)
    return LocalExecutor(spec.max_parallel or workers, on_counts=cb)
