"""Executors and progress bars of the commands that run many evaluations
(``planner-service range``, ``sgenv trials``, ``sgenv robustness``): ``--workers N`` (a
local process pool), ``--dask ADDRESS`` (a running dask.distributed scheduler through
``Client.get_executor()``), else serial; a rich progress bar on stderr for long runs."""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable, Iterator
from concurrent.futures import Executor
from typing import Any

from planner_service.cli.output import fail

#: Seconds to wait for a dask scheduler by default: long enough for a scheduler on
#: another machine of the LAN, short enough that a wrong address fails within 10 s.
DASK_TIMEOUT = 5.0

#: Longest ``--dask-timeout`` accepted (the bad-input rule: fail within 10 s).
MAX_DASK_TIMEOUT = 10.0

#: A run shows a progress bar once it has taken this long (s) and is not done.
PROGRESS_AFTER = 1.0

#: Most ``--workers``: more processes than this on one machine only add start-up time.
MAX_WORKERS = 256


@contextlib.contextmanager
def progress(total: int, enabled: bool) -> Iterator[Callable[[int], None] | None]:
    """A callback for ``on_progress`` that shows a rich bar on stderr once the run has
    taken :data:`PROGRESS_AFTER` seconds (None when not ``enabled``)."""
    if not enabled:
        yield None
        return
    start = time.monotonic()
    state: dict[str, Any] = {}

    def update(done: int) -> None:
        if "bar" not in state:
            if done >= total or time.monotonic() - start < PROGRESS_AFTER:
                return
            from rich.console import Console
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn

            bar = Progress(
                "[progress.description]{task.description}",
                BarColumn(),
                MofNCompleteColumn(),
                TimeElapsedColumn(),
                console=Console(stderr=True),
                transient=True,
            )
            bar.start()
            state["bar"], state["task"] = bar, bar.add_task("map", total=total)
        state["bar"].update(state["task"], completed=done)

    try:
        yield update
    finally:
        if "bar" in state:
            state["bar"].stop()


def check_executor_options(workers: int | None, dask: str | None, dask_timeout: float) -> None:
    """Fail (one line, exit 2) on a bad ``--workers`` / ``--dask`` / ``--dask-timeout``."""
    if workers is not None and not 1 <= workers <= MAX_WORKERS:
        fail(f"--workers: must be in [1, {MAX_WORKERS}], got {workers}")
    if workers is not None and dask is not None:
        fail("--workers, --dask: give one of them, not both")
    if not (math.isfinite(dask_timeout) and 0 < dask_timeout <= MAX_DASK_TIMEOUT):
        fail(f"--dask-timeout: must be in (0, {MAX_DASK_TIMEOUT:g}] s, got {dask_timeout}")


@contextlib.contextmanager
def executor(
    workers: int | None, dask: str | None, dask_timeout: float
) -> Iterator[Executor | None]:
    """The executor of ``--workers`` / ``--dask`` (None: serial), shut down afterwards."""
    if workers is not None:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        # fork where the platform has it: the workers start with this process's loaded
        # kernels (about 1 s sooner per worker than a fresh interpreter). This command
        # runs no threads of its own before the pool exists (the progress bar's starts
        # later), so forking is safe here; elsewhere, spawn.
        method = "fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn"
        if method == "fork":
            from planner_service.core._jit import compile_kernels

            compile_kernels()  # once here, inherited by every forked worker
        with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context(method)) as pool:
            yield pool
        return
    if dask is not None:
        try:
            from distributed import Client
        except ImportError:
            fail("--dask: needs the dask extra (pip install 'sharedgrasp[dask]')")
        try:
            client = Client(dask, timeout=dask_timeout, set_as_default=False)
        except Exception as exc:  # noqa: BLE001 (OSError, TimeoutError, ValueError, ...)
            fail(
                f"--dask: cannot reach the dask scheduler at {dask!r} within {dask_timeout:g} s ({type(exc).__name__})"
            )
        try:
            yield client.get_executor()
        finally:
            client.close()
        return
    yield None


__all__ = [
    "DASK_TIMEOUT",
    "MAX_DASK_TIMEOUT",
    "MAX_WORKERS",
    "PROGRESS_AFTER",
    "check_executor_options",
    "executor",
    "progress",
]
