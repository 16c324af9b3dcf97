"""Planner processes: where the server computes, so a deadline can really stop a request.

A plan or modes computation runs in a separate *planner process* fed through a pipe
(:class:`PlannerProcess`). A computation that outlasts its deadline (or the server's
compute limit) is stopped by killing that process, which is then replaced; a
computation that crashes its process (a fault in a compiled kernel) costs that one
request an ``internal`` reply, never the server. The network side (Zenoh, logging,
admission) stays in the server process.

Planner processes are forked from the multiprocessing *forkserver*, which loads the
compiled kernels once (:mod:`planner_service.service._preload`), so a replacement is
ready in milliseconds; where there is no forkserver they are spawned (and warm up by
themselves). Each one dies with the server: its parent's death kills it
(``PR_SET_PDEATHSIG`` on Linux) and a closed pipe ends its loop.

The module does not import Zenoh, so the forkserver and the planner processes stay
free of its runtime threads. :func:`run_job` is also what the server's ``thread``
executor calls in-process, so both executors classify errors the same way.
"""

from __future__ import annotations

import contextlib
import ctypes
import multiprocessing
import os
import signal
import sys
import time
import traceback
from multiprocessing.connection import Connection
from typing import Any

from planner_service.core.errors import InputError
from planner_service.core.local import LocalPlanner
from planner_service.core.planner import InfeasibleModeError, PlannerError
from planner_service.core.scene import SceneDoc, scene_from_dict, scene_from_doc
from planner_service.core.wrench_stamping import CandidateChoice

NS_PER_MS = 1e6
PRELOAD_MODULE = "planner_service.service._preload"  # imported once by the forkserver
READY = "ready"
# A fresh planner process has this long to report ready (import, kernel warm-up)
# before it is killed and replaced: spawning without a forkserver and loading the
# compiled kernels takes ~1 s on an idle core; 60 s covers a machine under load and
# a first run that compiles the kernels.
START_TIMEOUT_S = 60.0
# After SIGKILL the kernel reaps a process in microseconds; this only bounds the
# join so a zombie can never block the server.
REAP_TIMEOUT_S = 1.0
_PR_SET_PDEATHSIG = 1  # <linux/prctl.h>

# Request fields behind the planner's input-error fields (PlannerError.field names the
# planner's argument: the mode, the goal, or an override of L or K_F).
PLANNER_FIELDS = {
    "mode": "options.mode",
    "goal": "goal",
    "characteristic_length": "options.characteristic_length",
    "force_magnitude": "options.force_magnitude",
}

#: ``run_job`` result: ("ok", result dict, compute ms) or
#: ("error", code, field or None, message, traceback text or None).
JobResult = tuple[Any, ...]


# --------------------------------------------------------------------- the job
def run_job(
    planner: Any,
    method: str,
    scene: dict[str, Any],
    goal: dict[str, Any] | None,
    kwargs: dict[str, Any],
    candidates: CandidateChoice = "all",
    *,
    scene_doc: SceneDoc | None = None,
) -> JobResult:
    """Build the scene and run ``planner.<method>`` on it; never raises.

    Parameters
    ----------
    planner : LocalPlanner
        The planner (or a test double with its interface).
    method : {"plan", "modes"}
    scene : dict
        The request's scene (``scene_to_dict`` form, already schema-checked).
    goal : dict or None
        The request's goal, overriding the scene's.
    kwargs : dict
        ``mode``, ``characteristic_length``, ``force_magnitude`` for ``plan``.
    candidates : {"all", "solutions"}
        Which candidates a plan's result lists (``options.candidates``).
    scene_doc : SceneDoc, optional
        ``scene`` already checked (the request's own, from decoding it:
        :func:`~planner_service.service.messages.checked_scene_doc`); without ``goal``
        the scene is built from it without checking ``scene`` again (the same scene).

    Returns
    -------
    tuple
        ``("ok", result.to_dict(), compute_ms)``, or ``("error", code, field,
        message, traceback)`` with ``code`` ``bad_request``/``infeasible`` for input
        errors (``field`` the request field) and ``internal`` for anything else
        (``traceback`` the formatted exception, for the server's log).
    """
    data = scene
    if goal is not None:
        data = {**scene, "goal": goal}
    try:
        if scene_doc is not None and goal is None:
            built = scene_from_doc(scene_doc, data, source="request")  # = scene_from_dict(data)
        else:
            built = scene_from_dict(dict(data), source="request")
    except Exception as exc:  # noqa: BLE001 - every failure becomes a reply
        return _error_result(exc, stage="scene", goal_given=goal is not None)
    try:
        t0 = time.perf_counter_ns()
        result = getattr(planner, method)(built, **kwargs)
        compute_ms = (time.perf_counter_ns() - t0) / NS_PER_MS
        doc = result.to_dict() if candidates == "all" else result.to_dict(candidates)
        return ("ok", doc, compute_ms)
    except Exception as exc:  # noqa: BLE001
        return _error_result(exc, stage="planner", goal_given=goal is not None)


def _error_result(exc: BaseException, *, stage: str, goal_given: bool) -> JobResult:
    """Classify ``exc`` by its type and ``field`` attribute (never by its text)."""
    named = _field_and_problem(exc)
    if named is None:
        detail = "".join(traceback.format_exception(type(exc), exc, exc.__traceback__))
        what = "scene construction" if stage == "scene" else "planner"
        return ("error", "internal", None, f"{what} failure: {type(exc).__name__}: {exc}", detail)
    field, problem = named
    if stage == "planner" and isinstance(exc, PlannerError):  # names a planner argument
        request_field = PLANNER_FIELDS.get(field, field)
    else:  # a scene field (from building the scene, or named by the planner)
        request_field = scene_field(field, goal_given)
    code = "infeasible" if isinstance(exc, InfeasibleModeError) else "bad_request"
    return ("error", code, request_field, f"{request_field}: {problem}", None)


def _field_and_problem(exc: BaseException) -> tuple[str, str] | None:
    """``(field, problem)`` of an input error (:class:`InputError`), else None: anything
    else is a failure of the planner."""
    if isinstance(exc, InputError) and exc.field:
        return exc.field, exc.problem
    return None


def scene_field(path: str, goal_given: bool) -> str:
    """The request field behind a scene path (``goal...`` is the request's own goal)."""
    top = path.split(".", 1)[0].split("[", 1)[0]
    if top == "goal" and goal_given:
        return path
    return "scene" if path in ("(top level)", "") else f"scene.{path}"


# ------------------------------------------------------------ planner process
def _die_with_parent() -> None:
    """Ask Linux to SIGKILL this process when its parent dies (no-op elsewhere)."""
    if not sys.platform.startswith("linux"):
        return
    with contextlib.suppress(Exception):
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)


def _process_main(conn: Connection, planner: Any, warm_up: bool) -> None:
    """Entry point of a planner process: answer jobs from ``conn`` until it closes."""
    parent = os.getppid()
    _die_with_parent()
    if os.getppid() != parent:  # the parent died before the request took effect
        os._exit(0)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the server's to handle
    if warm_up:
        with contextlib.suppress(Exception):  # a failing warm-up shows in the first reply
            planner.warm_up()
    try:
        conn.send((READY, os.getpid()))
        while True:
            job = conn.recv()
            if job is None:
                return
            out = run_job(planner, *job)
            try:
                conn.send(out)
            except (OSError, EOFError):
                raise
            except Exception as exc:  # noqa: BLE001 - e.g. an unpicklable result
                conn.send(
                    (
                        "error",
                        "internal",
                        None,
                        f"planner result could not be sent: {type(exc).__name__}: {exc}",
                        None,
                    )
                )
    except (OSError, EOFError):  # the server closed the pipe or died
        return


class ProcessOverrun(Exception):
    """The computation outlasted its time; the process was killed."""


class ProcessDied(Exception):
    """The planner process ended while computing (e.g. a crash in a kernel)."""


class ProcessNotReady(Exception):
    """The (new) planner process did not report ready within the time available."""


def _context() -> multiprocessing.context.BaseContext:
    """Forkserver with the kernels preloaded where available, else spawn (never fork:
    the server has Zenoh runtime threads)."""
    if "forkserver" in multiprocessing.get_all_start_methods():
        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload([PRELOAD_MODULE])
        return ctx
    return multiprocessing.get_context("spawn")


class PlannerProcess:
    """One planner process and the server's end of its pipe (used by one thread at a time).

    Parameters
    ----------
    planner : LocalPlanner
        Sent (pickled) to the process once, at start.
    warm_up : bool
        Plan once in the process before reporting ready.
    """

    def __init__(self, planner: Any, warm_up: bool) -> None:
        ctx = _context()
        self._conn, child = ctx.Pipe(duplex=True)
        self._process = ctx.Process(  # type: ignore[attr-defined]
            target=_process_main,
            args=(child, planner, warm_up),
            name="sharedgrasp-planner",
            daemon=True,
        )
        self._process.start()
        child.close()
        self._started = time.monotonic()
        self.ready = False
        self.pid = self._process.pid

    def wait_ready(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` for the process to report ready; True when it has.

        Raises
        ------
        ProcessDied
            The process ended before reporting ready.
        """
        if self.ready:
            return True
        try:
            if not self._conn.poll(max(0.0, timeout_s)):
                return False
            message = self._conn.recv()
        except (OSError, EOFError):
            raise ProcessDied(self._exit_text()) from None
        self.ready = message[0] == READY
        return self.ready

    def overdue(self) -> bool:
        """True when the process has not become ready within :data:`START_TIMEOUT_S`."""
        return not self.ready and time.monotonic() - self._started > START_TIMEOUT_S

    def run(self, job: tuple[Any, ...], timeout_s: float) -> JobResult:
        """Send ``job`` (``run_job`` arguments after the planner) and wait for its result.

        Raises
        ------
        ProcessOverrun
            No result within ``timeout_s``: the process has been killed.
        ProcessDied
            The process ended before answering (its exit status in the message).
        """
        try:
            self._conn.send(job)
            if not self._conn.poll(max(0.0, timeout_s)):
                self.kill()
                raise ProcessOverrun()
            return self._conn.recv()
        except (OSError, EOFError):
            raise ProcessDied(self._exit_text()) from None

    def kill(self) -> None:
        """SIGKILL the process (idempotent) and reap it."""
        with contextlib.suppress(Exception):
            self._process.kill()
        with contextlib.suppress(Exception):
            self._process.join(REAP_TIMEOUT_S)

    def stop(self) -> None:
        """Ask an idle process to exit; kill it if it does not at once; release the pipe."""
        with contextlib.suppress(Exception):
            self._conn.send(None)
        with contextlib.suppress(Exception):
            self._process.join(0.05)
        self.kill()
        with contextlib.suppress(Exception):
            self._conn.close()
        with contextlib.suppress(Exception):
            self._process.close()

    def _exit_text(self) -> str:
        with contextlib.suppress(Exception):
            self._process.join(REAP_TIMEOUT_S)
        code = self._process.exitcode
        if code is None:
            return "the planner process closed its pipe"
        if code < 0:
            with contextlib.suppress(ValueError):
                return f"the planner process was killed by {signal.Signals(-code).name}"
        return f"the planner process exited with status {code}"


def new_planner(planner: Any | None) -> Any:
    """The planner a process computes with (default :class:`LocalPlanner`)."""
    return planner if planner is not None else LocalPlanner()


__all__ = [
    "JobResult",
    "PlannerProcess",
    "ProcessDied",
    "ProcessNotReady",
    "ProcessOverrun",
    "run_job",
    "scene_field",
]
