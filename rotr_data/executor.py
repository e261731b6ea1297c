"""Pluggable executors that run a stage's pure function over its partitions.

A stage function takes one picklable task and returns a small JSON-able summary; it reads its inputs
and writes its outputs itself and shares no in-process state, so any executor (and any worker count)
produces the same bytes. Results always come back in task order.
"""

from __future__ import annotations

import multiprocessing as mp
import os
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any, Protocol, TypeVar

from rotr_data.progress import progress_bar

TaskT = TypeVar("TaskT")


class Executor(Protocol):
    """Maps a stage function over tasks and returns the results in task order."""

    workers: int

    def map(self, fn: Callable[[TaskT], Any], tasks: Sequence[TaskT], *, desc: str) -> list[Any]: ...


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

    def __init__(self, workers: int | None = None, *, quiet: bool = False) -> None:
        self.workers = workers if workers and workers > 0 else default_workers()
        self.quiet = quiet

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
            method = "forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn"
            results: list[Any] = [None] * len(tasks)
            ctx = mp.get_context(method)
            with ProcessPoolExecutor(max_workers=min(self.workers, len(tasks)), mp_context=ctx) as pool:
                futures = {pool.submit(fn, t): i for i, t in enumerate(tasks)}
                for fut in as_completed(futures):
                    results[futures[fut]] = fut.result()
                    bar.update(1)
            return results
        finally:
            bar.close()
