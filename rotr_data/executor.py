"""Pluggable executors that run a stage's pure function over its partitions.

A stage function takes one picklable task and returns a small JSON-able summary; it reads its inputs
and writes its outputs itself and shares no in-process state, so any executor (and any worker count)
produces the same bytes. Results always come back in task order.

Two executors, picked by :func:`make_executor` (``--executor local|ray`` on the command line):

* :class:`LocalProcessExecutor`: a process pool on this machine (``--workers N``).
* :class:`RayExecutor`: Ray core tasks, one per partition, on a local Ray instance or an existing cluster
  (``--ray-address``). Needs ``pip install 'rotr[ray]'``. Every node must have rotr installed and see the
  input and output paths at the same place as the driver (a shared filesystem).
"""

from __future__ import annotations

import multiprocessing as mp
import os
import socket
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any, Protocol, TypeVar

from rotr_data.errors import ConfigError, RotrError
from rotr_data.progress import progress_bar

TaskT = TypeVar("TaskT")


class Executor(Protocol):
    """Maps a stage function over tasks and returns the results in task order."""

    workers: int

    def map(self, fn: Callable[[TaskT], Any], tasks: Sequence[TaskT], *, desc: str) -> list[Any]: ...

    def close(self) -> None: ...


def default_workers() -> int:
    """All cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - non-Linux
        return max(1, os.cpu_count() or 1)


class LocalProcessExecutor:
    """A local process pool (``workers`` processes; 1 runs inline in this process).

    Uses the ``forkserver`` start method where available: children fork from a clean server process,
    so they inherit no threads or state of the caller (pyarrow's thread pools make plain fork unsafe).
    """

    def __init__(self, workers: int | None = None, *, quiet: bool = False, persistent: bool = False) -> None:
        self.workers = workers if workers and workers > 0 else default_workers()
        self.quiet = quiet
        # persistent: one pool serves every map() call until close(), so that a build's stages share their
        # workers (which import pyarrow, lanelet2, shapely, ... once, not once per stage); off, each call owns
        # its pool and nothing is left running between calls.
        self.persistent = persistent
        self._pool: ProcessPoolExecutor | None = None

    def _get_pool(self, n_tasks: int) -> ProcessPoolExecutor:
        method = "forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn"
        ctx = mp.get_context(method)
        if not self.persistent:
            return ProcessPoolExecutor(max_workers=min(self.workers, n_tasks), mp_context=ctx)
        if self._pool is None:
            self._pool = ProcessPoolExecutor(max_workers=self.workers, mp_context=ctx)
        return self._pool

    def map(self, fn: Callable[[TaskT], Any], tasks: Sequence[TaskT], *, desc: str) -> list[Any]:
        tasks = list(tasks)
        if not tasks:
            return []
        bar = progress_bar(total=len(tasks), desc=desc, disable=self.quiet)
        try:
            if self.workers == 1 or len(tasks) == 1:
                out = []
                for t in tasks:
                    out.append(fn(t))
                    bar.update(1)
                return out
            results: list[Any] = [None] * len(tasks)
            pool = self._get_pool(len(tasks))
            futures = {pool.submit(fn, t): i for i, t in enumerate(tasks)}
            try:
                for fut in as_completed(futures):
                    results[futures[fut]] = fut.result()
                    bar.update(1)
            except BaseException:
                # A failed task (or Ctrl-C) ends the call as leaving a `with` block of the pool does: the tasks
                # in flight finish and the pool shuts down (a persistent one is started afresh by the next call).
                self._shutdown(pool)
                raise
            if not self.persistent:
                self._shutdown(pool)
            return results
        finally:
            bar.close()

    def _shutdown(self, pool: ProcessPoolExecutor) -> None:
        pool.shutdown(wait=True)
        if pool is self._pool:
            self._pool = None

    def close(self) -> None:
        """Stop the persistent pool's workers (nothing to release otherwise: each call owned its pool)."""
        if self._pool is not None:
            self._shutdown(self._pool)

    def __enter__(self) -> LocalProcessExecutor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


EXECUTORS = ("local", "ray")
"""The executor kinds of ``--executor``."""


def _run_in_driver_dir(fn: Callable[[Any], Any], cwd: str, task: Any) -> Any:
    """Run ``fn(task)`` in the driver's working directory when this worker sees it, so that relative paths in
    tasks mean what they mean on the driver (the workers of an existing cluster start in its own folder)."""
    before = os.getcwd()
    moved = before != cwd and os.path.isdir(cwd)
    if moved:
        os.chdir(cwd)
    try:
        return fn(task)
    finally:
        if moved:
            os.chdir(before)


def _check_reachable(address: str, timeout_s: float = 5.0) -> None:
    """Fail at once, with one line, on a HOST:PORT where nothing listens (Ray itself would retry for minutes)."""

    host, _, port = address.rpartition(":")
    if not host or not port.isdigit():
        raise ConfigError(f"--ray-address {address}: expected HOST:PORT of a Ray head node, or 'auto'")
    try:
        with socket.create_connection((host, int(port)), timeout=timeout_s):
            pass
    except OSError as exc:
        raise ConfigError(f"--ray-address {address}: no Ray head node answers there ({exc.strerror or exc})") from exc


class RayExecutor:
    """Ray core tasks: one task per partition (1 CPU each), results gathered in task order.

    ``address`` None starts a local Ray instance with ``workers`` CPUs (default: all cores); otherwise it is
    passed to ``ray.init`` (``auto``, ``HOST:PORT`` of a running head node, or ``ray://HOST:10001`` with
    ``ray[client]`` installed) and ``workers``, when given, caps the tasks in flight. A Ray session that is
    already initialised in this process (a test fixture, a notebook) is reused as it is. ``workers`` reports
    the CPUs the tasks may use.

    A task that raises a :class:`~rotr_data.errors.RotrError` re-raises it unchanged on the driver (one
    ``error:`` line in the CLI); other failures keep Ray's remote traceback. Tasks are pure and write
    atomically, so Ray's retries after a lost worker are safe.
    """

    def __init__(self, workers: int | None = None, *, address: str | None = None, quiet: bool = False) -> None:
        try:
            import ray  # local: Ray is optional
        except ImportError as exc:
            raise ConfigError("--executor ray needs the ray package: pip install 'rotr[ray]'") from exc
        self._ray = ray
        self.quiet = quiet
        self.address = address
        self._owns = False
        if not ray.is_initialized():
            if address and address != "auto" and "://" not in address:
                _check_reachable(address)
            kw: dict[str, Any] = {"include_dashboard": False, "log_to_driver": True,
                                  "logging_level": "warning", "configure_logging": True}
            if address is None:
                kw["num_cpus"] = workers if workers and workers > 0 else default_workers()
            try:
                # "local" always starts a new instance: ray.init(address=None) would join any cluster that
                # `ray start` runs on this machine.
                ray.init(address=address or "local", **kw)
            except (ConnectionError, RuntimeError, ValueError) as exc:
                where = f"--ray-address {address}" if address else "a local Ray instance"
                raise ConfigError(f"{where}: cannot start or reach Ray: {str(exc).splitlines()[0]}") from exc
            self._owns = True
        cpus = int(ray.cluster_resources().get("CPU", 0)) or 1
        self.max_in_flight = workers if (workers and workers > 0 and address is not None) else None
        self.workers = min(cpus, self.max_in_flight) if self.max_in_flight else cpus
        self._remote: dict[Any, Any] = {}

    def _remote_fn(self, fn: Callable[[Any], Any]) -> Any:
        if fn not in self._remote:
            self._remote[fn] = self._ray.remote(num_cpus=1)(_run_in_driver_dir).options(
                name=getattr(fn, "__qualname__", "task"))
        return self._remote[fn]

    def map(self, fn: Callable[[TaskT], Any], tasks: Sequence[TaskT], *, desc: str) -> list[Any]:
        ray = self._ray
        tasks = list(tasks)
        if not tasks:
            return []
        remote = self._remote_fn(fn)
        cwd = os.getcwd()
        results: list[Any] = [None] * len(tasks)
        index: dict[Any, int] = {}
        pending: list[Any] = []
        nxt = 0
        limit = self.max_in_flight or len(tasks)
        bar = progress_bar(total=len(tasks), desc=desc, disable=self.quiet)
        try:
            while nxt < len(tasks) or pending:
                while nxt < len(tasks) and len(pending) < limit:
                    ref = remote.remote(fn, cwd, tasks[nxt])
                    index[ref] = nxt
                    pending.append(ref)
                    nxt += 1
                done, pending = ray.wait(pending, num_returns=1)
                if pending:  # and whatever else has finished meanwhile (one wait call per batch, not per task)
                    more, pending = ray.wait(pending, num_returns=len(pending), timeout=0)
                    done += more
                for ref in done:
                    try:
                        results[index.pop(ref)] = ray.get(ref)
                    except ray.exceptions.RayTaskError as exc:
                        for other in pending:
                            ray.cancel(other)
                        cause = getattr(exc, "cause", None)
                        if isinstance(cause, RotrError):
                            raise cause from None
                        raise
                    bar.update(1)
            return results
        finally:
            bar.close()

    def close(self) -> None:
        """Shut down the Ray session when this executor started it."""
        if self._owns and self._ray.is_initialized():
            self._ray.shutdown()
        self._owns = False

    def __enter__(self) -> RayExecutor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def make_executor(kind: str = "local", workers: int | None = None, ray_address: str | None = None,
                  quiet: bool = False, *, persistent: bool = False) -> LocalProcessExecutor | RayExecutor:
    """The executor of ``--executor KIND`` (``local`` or ``ray``); ``ray_address`` only with ``ray``;
    ``persistent`` keeps a local pool's workers for every call until ``close()``."""
    if kind == "local":
        if ray_address:
            raise ConfigError("--ray-address needs --executor ray")
        return LocalProcessExecutor(workers, quiet=quiet, persistent=persistent)
    if kind == "ray":
        return RayExecutor(workers, address=ray_address or None, quiet=quiet)
    raise ConfigError(f"--executor: unknown executor {kind!r}; choose one of {list(EXECUTORS)}")
