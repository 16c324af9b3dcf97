"""The planner service: a Zenoh queryable answering plan, modes and health queries.

Key expressions (``<key>`` defaults to ``sharedgrasp/planner``):

* ``<key>/plan``   -- :class:`~planner_service.service.messages.PlanRequest` ->
  :class:`~planner_service.service.messages.PlanReply`
* ``<key>/modes``  -- :class:`~planner_service.service.messages.ModesRequest` ->
  :class:`~planner_service.service.messages.ModesReply`
* ``<key>/health`` -- (no payload) -> :class:`~planner_service.service.messages.Health`

Each server is also a member of a planner pool (:mod:`planner_service.service.pool`):
the same three queryables under ``<key>/servers/<zid>/`` (``<zid>``: its Zenoh session
id) and a liveliness token ``<key>/servers/<zid>``, so a
:class:`~planner_service.service.pool.PlannerPool` client can find the live servers of
a key space and address each request to one of them.

A client in the server's own process can query the server's session
(``PlannerClient(session=server.session)``, e.g. ``sgenv run``'s embedded planner):
Zenoh then routes the query inside the process, without a network link. Each key has
two queryables: one for queries from other sessions, whose callback runs in Zenoh's
callback thread (so a slow callback never holds up Zenoh's network threads), and one
for queries from the server's own session, whose callback (decode, admit, hand to a
worker: tens of microseconds, never blocking) runs in the querying thread itself
(``Callback(..., indirect=False)``, an unstable zenoh-python option: without it, the
plain callback). That saves the thread hand-off into Zenoh's callback thread: a bare
query on the server's own session is answered in ~0.01 ms instead of ~0.1 ms on a
loaded 2-core machine.

With ``compute_own_queries`` (``sgenv run``'s embedded planner) a plan/modes query
from the server's own session whose scene is small (at most ``inline_max_contacts``
contacts, as the bundled ones) is also computed in the querying thread, when a worker's
turn is free (at most ``workers`` requests compute at once, worker threads and querying
threads together): that saves the hand-off to a worker thread and back (two thread
switches, ~0.1-0.3 ms on a loaded 2-core machine). Its deadline is checked as a worker
checks it (``deadline_exceeded`` when it waited, or its answer was ready, past
``deadline_ms``), and a bad request is answered ``bad_request`` before any computation.
What differs is the caller's own timeout (``PlannerClient(timeout=...)``,
``request(timeout=...)``): the querying thread is busy computing, so the call returns
only once the computation ends (a small scene: milliseconds), with the answer, or with
the timeout error when Zenoh's query timeout expired meanwhile (the late answer is then
dropped). A bigger scene, a query from another session or no free turn -- and every
query without ``compute_own_queries`` -- is computed by a worker thread, and the
caller's timeout holds while it computes. Where zenoh-python lacks ``indirect=False``,
own-session queries take the remote queries' path.

Errors are sent as a Zenoh error reply whose payload is an
:class:`~planner_service.service.messages.ErrorReply`. The network layer never does any
of the method itself: it decodes, calls :class:`~planner_service.service.client.LocalPlanner`
(``planner.select`` / ``stamp`` / ``mode_table``) and encodes.

Every plan/modes query gets exactly one reply with a stable ``code`` (``bad_request``,
``infeasible``, ``deadline_exceeded``, ``internal``); nothing a request contains can
raise out of the handler or keep a worker for good:

* a payload is size-checked before it is parsed (``MAX_PAYLOAD_BYTES``; Zenoh itself
  drops anything beyond ``ZENOH_MAX_MESSAGE_BYTES``) and decoded on arrival; any
  failure to decode is ``bad_request`` and is logged as a bounded excerpt with the
  payload's size and SHA-256 (``RejectedRequest.of``), never in full;
* with the ``process`` executor (default) a scene with more than ``inline_max_contacts``
  contacts is computed in a planner process (:mod:`planner_service.service.worker`)
  that is killed and replaced when it outlasts the request's ``deadline_ms`` or the
  server's ``compute_limit_ms`` -- the client gets ``deadline_exceeded`` at that
  moment -- or when it crashes (``internal``). Smaller scenes (the bundled ones: 3-4
  contacts, ~1-2 ms) take the fast path in the worker thread, which saves the
  process hop (~0.5 ms on a loaded 2-core machine; benchmarks/bench_service.py);
* concurrency is bounded: ``workers`` requests compute, at most ``queue_limit``
  further ones wait (a watchdog answers ``deadline_exceeded`` for one whose deadline
  passes while it waits); beyond that: ``deadline_exceeded`` ("server busy");
* a reply that cannot be encoded is replaced by an ``internal`` error that can;
* :func:`run_server` stops within about a second of SIGINT/SIGTERM, whatever is
  being computed.
"""

from __future__ import annotations

import collections
import heapq
import itertools
import json
import logging
import math
import queue
import signal
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from types import FrameType
from typing import Any

import zenoh

from planner_service import __version__
from planner_service.core.errors import InputError
from planner_service.core.local import LocalPlanner
from planner_service.service.mcap_log import McapLogError, McapLogWriter
from planner_service.service.messages import (
    MAX_PAYLOAD_BYTES,
    MAX_REQUEST_ID_LENGTH,
    ErrorCode,
    ErrorReply,
    Health,
    Message,
    MessageError,
    ModesReply,
    ModesRequest,
    PlanReply,
    PlanRequest,
    RejectedRequest,
    SceneDoc,
    checked_scene_doc,
    decode,
    encode,
    peek_request_id,
)
from planner_service.service.pool import BUSY, SHUTTING_DOWN, member_key
from planner_service.service.settings import (
    DEFAULT_KEY,
    DEFAULT_LISTEN,
    ServiceConfig,
    ServiceError,
    load_service_config,
)
from planner_service.service.transport import zenoh_config
from planner_service.service.worker import (
    REAP_TIMEOUT_S,
    START_TIMEOUT_S,
    JobResult,
    PlannerProcess,
    ProcessDied,
    ProcessNotReady,
    ProcessOverrun,
    run_job,
)

LOGGER = logging.getLogger("planner_service.service.server")

PLAN_SUFFIX, MODES_SUFFIX, HEALTH_SUFFIX = "plan", "modes", "health"
LATENCY_WINDOW = 4096  # recent requests kept for the health percentiles
LATENCY_PERCENTILES = (("p50", 50.0), ("p90", 90.0), ("p99", 99.0))
JSON_ENCODING = zenoh.Encoding.APPLICATION_JSON
NS_PER_MS = 1e6
PLANNER_VERSION = __version__
MAX_ERROR_MESSAGE_CHARS = 1000  # an error message quoting a huge value is cut here
# Zenoh drops any message bigger than this before buffering more of it, so an
# oversized request costs at most this much memory (and gets no reply: the client
# times out). Requests up to it reach the server; those above MAX_PAYLOAD_BYTES are
# answered bad_request without being parsed. 4x the payload limit.
ZENOH_MAX_MESSAGE_KEY = "transport/link/rx/max_message_size"
ZENOH_MAX_MESSAGE_BYTES = 4 * MAX_PAYLOAD_BYTES
# On close, requests being computed get this long to finish before their planner
# processes are killed (SIGTERM must stop the server within a second).
CLOSE_GRACE_S = 0.3
STOP_POLL_S = 0.05  # run_server notices SIGINT/SIGTERM within this


# Settings (ServiceConfig, load_service_config) live in planner_service.service.settings.


# ---------------------------------------------------------------------- server
class _Stats:
    """Counters and a window of recent latencies (thread-safe)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.served = 0
        self.errors = 0
        self._latency_ms: collections.deque[float] = collections.deque(maxlen=LATENCY_WINDOW)

    def record(self, latency_ms: float, error: bool) -> None:
        with self._lock:
            self.served += 1
            self.errors += int(error)
            self._latency_ms.append(latency_ms)

    def snapshot(self) -> tuple[int, int, dict[str, float | None]]:
        with self._lock:
            values = sorted(self._latency_ms)
            served, errors = self.served, self.errors
        out: dict[str, float | None] = {}
        for name, q in LATENCY_PERCENTILES:
            out[name] = _percentile(values, q) if values else None
        out["max"] = values[-1] if values else None
        return served, errors, out


def _percentile(sorted_values: list[float], q: float) -> float:
    """Linear-interpolated percentile ``q`` (0-100) of a sorted, non-empty list."""
    pos = (len(sorted_values) - 1) * q / 100.0
    lo = math.floor(pos)
    hi = min(lo + 1, len(sorted_values) - 1)
    return sorted_values[lo] + (sorted_values[hi] - sorted_values[lo]) * (pos - lo)


def _clean_text(text: str) -> str:
    """``text`` as one line that always encodes as UTF-8 (lone surrogates escaped), bounded."""
    line = " ".join(str(text).split())
    try:
        line.encode("utf-8")
    except UnicodeEncodeError:
        line = line.encode("utf-8", "backslashreplace").decode("utf-8")
    if len(line) > MAX_ERROR_MESSAGE_CHARS:
        line = line[: MAX_ERROR_MESSAGE_CHARS - 1] + "…"
    return line


def _clean_id(request_id: Any) -> str | None:
    """A request id fit to echo (a valid, encodable id), else None."""
    if isinstance(request_id, str) and 0 < len(request_id) <= MAX_REQUEST_ID_LENGTH:
        try:
            request_id.encode("utf-8")
        except UnicodeEncodeError:
            return None
        return request_id
    return None


def _error(
    code: ErrorCode, message: str, request_id: str | None = None, field: str | None = None
) -> ErrorReply:
    """An :class:`ErrorReply` that always encodes (text cleaned and bounded)."""
    return ErrorReply(
        request_id=_clean_id(request_id),
        code=code.value,
        message=_clean_text(message) or code.value,
        field=_clean_text(field) if field else None,
        planner_version=PLANNER_VERSION,
    )


# The last resort when even a cleaned error reply cannot be encoded: fixed bytes.
_FALLBACK_REPLY = ErrorReply(
    request_id=None,
    code=ErrorCode.INTERNAL.value,
    message="internal: the reply could not be encoded",
    planner_version=PLANNER_VERSION,
)
_FALLBACK_BYTES = encode(_FALLBACK_REPLY)


def _in_querying_thread(callback: Any) -> tuple[Any, bool]:
    """``callback`` as a Zenoh handler that runs in the thread delivering the query (for
    the server's own session: the querying thread), without a hand-off to Zenoh's
    callback thread, and True; where zenoh-python lacks that (unstable) option,
    ``callback`` itself (run in the callback thread, as for remote queries) and False."""
    try:
        return zenoh.handlers.Callback(callback, indirect=False), True
    except TypeError:  # no `indirect` in this zenoh-python: the plain callback
        return callback, False


def _safe_peek(payload: bytes) -> str | None:
    """``peek_request_id`` that cannot raise (whatever the payload)."""
    try:
        return _clean_id(peek_request_id(payload))
    except Exception:  # noqa: BLE001 - a best-effort look only
        return None


# -------------------------------------------------------------- pending requests
_QUEUED, _RUNNING, _DONE = 0, 1, 2


# An overrun counts as the deadline's (not the compute limit's) when the deadline had
# passed, give or take the time the kill and the clock reads take.
_CLOCK_SLACK_S = 1e-3


class _Pending:
    """One admitted request on its way to exactly one reply.

    ``begin`` (a worker takes it), ``expire`` (its deadline passed in the queue, or
    shutdown) and ``finish`` (the reply is about to be sent) move it forward once;
    whoever wins ``expire``/``finish`` sends the one reply.
    """

    __slots__ = (
        "query",
        "key",
        "request",
        "t_recv",
        "deadline_ms",
        "deadline_ns",
        "_state",
        "_lock",
        "answered",
    )

    def __init__(
        self,
        query: zenoh.Query,
        key: str,
        request: PlanRequest | ModesRequest,
        t_recv: int,
        deadline_ms: float | None,
    ) -> None:
        self.query = query
        self.key = key
        self.request = request
        self.t_recv = t_recv
        self.deadline_ms = deadline_ms
        self.deadline_ns = None if deadline_ms is None else t_recv + int(deadline_ms * NS_PER_MS)
        self._state = _QUEUED
        self._lock = threading.Lock()
        self.answered = False  # its reply is about to be sent; the slot is not yet free

    def _move(self, allowed: tuple[int, ...], new: int) -> bool:
        with self._lock:
            if self._state not in allowed:
                return False
            self._state = new
            return True

    def begin(self) -> bool:
        return self._move((_QUEUED,), _RUNNING)

    def expire(self) -> bool:
        return self._move((_QUEUED,), _DONE)

    def finish(self) -> bool:
        return self._move((_QUEUED, _RUNNING), _DONE)

    @property
    def queued(self) -> bool:
        return self._state == _QUEUED

    def waited_ms(self) -> float:
        return (time.perf_counter_ns() - self.t_recv) / NS_PER_MS


class _Watchdog:
    """Answers ``deadline_exceeded`` for requests whose deadline passes while they wait
    for a worker (a running request's worker enforces its own deadline)."""

    def __init__(self, on_expire: Any, live_bound: int) -> None:
        self._on_expire = on_expire
        self._heap: list[tuple[int, int, _Pending]] = []
        self._seq = itertools.count()
        self._cond = threading.Condition()
        self._stopped = False
        # Entries of answered requests are dropped lazily; compact when the heap
        # grows past this (at most workers + queue_limit requests are ever queued).
        self._compact_at = 2 * live_bound + 64
        self._thread = threading.Thread(target=self._run, name="planner-deadlines", daemon=True)
        self._thread.start()

    def add(self, pending: _Pending) -> None:
        assert pending.deadline_ns is not None
        with self._cond:
            heapq.heappush(self._heap, (pending.deadline_ns, next(self._seq), pending))
            if len(self._heap) > self._compact_at:
                self._heap = [e for e in self._heap if e[2].queued]
                heapq.heapify(self._heap)
            if self._heap[0][2] is pending:
                self._cond.notify()

    def stop(self) -> None:
        with self._cond:
            self._stopped = True
            self._cond.notify()
        self._thread.join(REAP_TIMEOUT_S)

    def _run(self) -> None:
        while True:
            due: list[_Pending] = []
            with self._cond:
                while not self._stopped and not due:
                    now = time.perf_counter_ns()
                    while self._heap and self._heap[0][0] <= now:
                        due.append(heapq.heappop(self._heap)[2])
                    if not due:
                        wait = (self._heap[0][0] - now) / 1e9 if self._heap else None
                        self._cond.wait(wait)
                if self._stopped:
                    return
            for pending in due:
                try:
                    self._on_expire(pending)
                except Exception:  # noqa: BLE001 - the watchdog must keep running
                    LOGGER.exception("deadline watchdog: could not answer an expired request")


class PlannerServer:
    """A running planner service.

    Parameters
    ----------
    config : ServiceConfig
        Endpoints, key, limits, log, executor.
    planner : LocalPlanner, optional
        The planner doing the work (default ``LocalPlanner()``); with the
        ``process`` executor it is sent (pickled) to each planner process.

    Examples
    --------
    >>> with PlannerServer(ServiceConfig(listen=("tcp/127.0.0.1:7447",))) as server:
    ...     server.wait()            # until close() or a signal handler sets it
    """

    def __init__(self, config: ServiceConfig, *, planner: LocalPlanner | None = None) -> None:
        self.config = config
        self.planner = planner if planner is not None else LocalPlanner()
        # LocalPlanner's results are to_dict() documents of JSON types only (lists from
        # ndarray.tolist(), Python floats, ints, str, None); another planner's may not be.
        self._plain_results = type(self.planner) is LocalPlanner
        self._stats = _Stats()
        self._slots = threading.BoundedSemaphore(config.workers + config.queue_limit)
        # Turns to compute: a worker thread's or a querying thread's (own session).
        self._computing = threading.BoundedSemaphore(config.workers)
        self._in_flight = 0  # admitted and holding a slot
        self._answered = 0  # of those, the ones whose reply is decided (health excludes them)
        self._in_flight_lock = threading.Lock()
        self._live: set[_Pending] = set()
        self._pool: ThreadPoolExecutor | None = None
        self._idle: queue.SimpleQueue[PlannerProcess] = queue.SimpleQueue()
        self._processes: set[PlannerProcess] = set()
        self._processes_lock = threading.Lock()
        self._watchdog: _Watchdog | None = None
        self._session: zenoh.Session | None = None
        self._queryables: list[Any] = []
        self._token: zenoh.LivelinessToken | None = None
        self.server_id: str | None = None  # the Zenoh id of its session, once started
        self._log: McapLogWriter | None = None
        self._started_at = time.monotonic()
        self._stopped = threading.Event()
        self._closing = False
        self._close_lock = threading.Lock()

    # ---------------------------------------------------------------- lifecycle
    def start(self) -> PlannerServer:
        """Open the Zenoh session and the log, start the planner processes, declare the queryables.

        Raises
        ------
        ServiceError
            When the log file, the Zenoh session or the planner processes cannot be started.
        """
        cfg = self.config
        try:
            zcfg = zenoh_config(
                cfg.mode,
                cfg.listen,
                cfg.connect,
                cfg.multicast_scouting,
                config_file=getattr(cfg, "zenoh_config_file", None),
            )
            # Zenoh itself drops any bigger message before buffering more of it.
            zcfg.insert_json5(ZENOH_MAX_MESSAGE_KEY, json.dumps(ZENOH_MAX_MESSAGE_BYTES))
            self._session = zenoh.open(zcfg)
        except zenoh.ZError as exc:
            where = ", ".join(cfg.listen or cfg.connect) or "(no endpoint)"
            raise ServiceError(
                f"zenoh: cannot open a {cfg.mode} session on {where}: {str(exc).split(' at ')[0]}"
            ) from None
        if cfg.log_path:
            try:
                self._log = McapLogWriter(
                    cfg.log_path,
                    chunk_size=cfg.log_chunk_size,
                    flush_interval_s=cfg.log_flush_interval_s,
                    compression=cfg.log_compression,
                    metadata={"planner_version": PLANNER_VERSION, "key": cfg.key},
                )
            except McapLogError as exc:
                self._session.close()
                raise ServiceError(str(exc)) from None
        try:
            if cfg.executor == "process":
                t0 = time.perf_counter()
                self._start_processes()
                LOGGER.info(
                    "started %d planner processes (%.2f s)", cfg.workers, time.perf_counter() - t0
                )
            if cfg.warm_up:  # the in-thread planner (thread executor, small scenes)
                LOGGER.info("warming up the planner (%.2f s)", self.planner.warm_up())
        except BaseException:
            self._stop_processes()
            self._close_log()
            self._session.close()
            raise
        self._pool = ThreadPoolExecutor(max_workers=cfg.workers, thread_name_prefix="planner")
        self._watchdog = _Watchdog(self._expire, cfg.workers + cfg.queue_limit)
        self._started_at = time.monotonic()
        self.server_id = str(self._session.zid())
        member = member_key(cfg.key, self.server_id)
        for prefix in (cfg.key, member):
            for suffix in (PLAN_SUFFIX, MODES_SUFFIX, HEALTH_SUFFIX):
                key = f"{prefix}/{suffix}"
                on_query = self._callback(key, suffix)
                # The server's own session: in the querying thread, where a small scene
                # is also computed (see the module docstring); else as a remote query.
                own, direct = _in_querying_thread(
                    self._callback(key, suffix, compute_here=cfg.compute_own_queries)
                )
                for origin, handler in (
                    (zenoh.Locality.REMOTE, on_query),
                    (zenoh.Locality.SESSION_LOCAL, own if direct else on_query),
                ):
                    self._queryables.append(
                        self._session.declare_queryable(
                            key, handler, complete=True, allowed_origin=origin
                        )
                    )
        # Declared after its queryables: a pool client that sees the token can reach them.
        self._token = self._session.liveliness().declare_token(member)
        LOGGER.info(
            "serving %s/{plan,modes,health} as pool member %s (%s, listen %s, connect %s, "
            "%d %s workers)",
            cfg.key,
            self.server_id,
            cfg.mode,
            list(cfg.listen),
            list(cfg.connect),
            cfg.workers,
            cfg.executor,
        )
        return self

    def close(self) -> None:
        """Stop answering and shut down within about a second, whatever is computing.

        Waiting requests are answered ``deadline_exceeded`` ("server shutting down");
        requests being computed get :data:`CLOSE_GRACE_S` to finish, then their
        planner processes are killed and they are answered the same way. Then the
        log and the session are closed. (With the ``thread`` executor a computation
        in progress cannot be stopped: it finishes in the background.)
        """
        with self._close_lock:
            if self._closing:
                return
            self._closing = True
        if self._token is not None:  # first: pool clients stop sending here
            try:
                self._token.undeclare()
            except zenoh.ZError:
                pass
            self._token = None
        for queryable in self._queryables:
            try:
                queryable.undeclare()
            except zenoh.ZError:
                pass
        self._queryables.clear()
        self._answer_waiting()
        end = time.monotonic() + CLOSE_GRACE_S
        while time.monotonic() < end:
            with self._in_flight_lock:
                if self._in_flight == 0:
                    break
            time.sleep(0.01)
        self._stop_processes()
        if self._pool is not None:
            self._pool.shutdown(wait=self.config.executor == "process", cancel_futures=True)
        self._answer_waiting()  # any admitted just before closing began (their work was cancelled)
        if self._watchdog is not None:
            self._watchdog.stop()
        self._close_log()
        if self._session is not None:
            try:
                self._session.close()
            except zenoh.ZError as exc:
                LOGGER.error("zenoh: could not close the session cleanly: %s", exc)
        served, errors, _ = self._stats.snapshot()
        LOGGER.info(
            "stopped after %d requests (%d errors)%s",
            served,
            errors,
            f"; log {self.config.log_path} closed" if self._log is not None else "",
        )
        self._stopped.set()

    def _answer_waiting(self) -> None:
        """Answer every request still waiting for a worker: the server is shutting down."""
        with self._in_flight_lock:
            live = list(self._live)
        for pending in live:
            if pending.expire():
                self._mark_answered(pending)
                self._respond(
                    pending.query,
                    pending.key,
                    _error(
                        ErrorCode.DEADLINE_EXCEEDED,
                        SHUTTING_DOWN,
                        pending.request.request_id,
                    ),
                    pending.t_recv,
                    pending.request,
                )

    def _close_log(self) -> None:
        if self._log is not None:
            try:
                self._log.close()
            except OSError as exc:
                LOGGER.error("log %s: could not close cleanly: %s", self._log.path, exc)

    def wait(self, timeout: float | None = None) -> bool:
        """Block until :meth:`close` has finished (or ``timeout`` s); True when closed."""
        return self._stopped.wait(timeout)

    def __enter__(self) -> PlannerServer:
        return self.start() if self._session is None else self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def session(self) -> zenoh.Session:
        """The server's open Zenoh session (for a
        :class:`~planner_service.service.client.PlannerClient` in this process:
        ``PlannerClient(session=server.session)`` queries it without a network link).

        Raises
        ------
        ServiceError
            Before :meth:`start`.
        """
        if self._session is None:
            raise ServiceError("server: not started (no Zenoh session yet)")
        return self._session

    # ------------------------------------------------------------------- health
    def health(self) -> Health:
        """Current counters and latency percentiles."""
        served, errors, latency = self._stats.snapshot()
        with self._in_flight_lock:
            in_flight = self._in_flight - self._answered
        return Health(
            planner_version=PLANNER_VERSION,
            key=self.config.key,
            uptime_s=time.monotonic() - self._started_at,
            requests_served=served,
            error_count=errors,
            in_flight=in_flight,
            workers=self.config.workers,
            queue_limit=self.config.queue_limit,
            latency_ms=latency,
        )

    # ------------------------------------------------------------------ queries
    def _callback(self, key: str, suffix: str, *, compute_here: bool = False):
        """The query handler of ``key``; ``compute_here``: it runs in the querying thread
        (the server's own session), which then computes a small scene itself."""

        def on_query(query: zenoh.Query) -> None:
            # Runs on a Zenoh thread: never raises, and every query gets exactly one
            # reply -- here (health, bad request, busy) or from a worker (_work).
            t_recv = time.perf_counter_ns()
            t_wall = time.time_ns()
            request: Message | None = None
            reply: Message | None
            try:
                if suffix == HEALTH_SUFFIX:
                    self._respond(query, key, self.health(), t_recv, None, count=False)
                    return
                payload = query.payload.to_bytes() if query.payload is not None else b""
                request, reply = self._admit(
                    query, key, suffix, payload, t_recv, t_wall, compute_here
                )
                if reply is None:
                    return  # answered by a worker, or by _work in this thread
            except Exception as exc:  # noqa: BLE001 - never into the Zenoh runtime
                LOGGER.exception("query on %s: unexpected failure while dispatching", key)
                reply = _error(
                    ErrorCode.INTERNAL,
                    f"dispatch failed: {type(exc).__name__}: {exc}",
                    getattr(request, "request_id", None),
                )
            self._respond(query, key, reply, t_recv, request)

        return on_query

    def _admit(
        self,
        query: zenoh.Query,
        key: str,
        suffix: str,
        payload: bytes,
        t_recv: int,
        t_wall: int,
        compute_here: bool = False,
    ) -> tuple[Message | None, Message | None]:
        """Decode and admit a plan/modes request: (request, reply now) or (request, None)
        when it is queued for a worker or (``compute_here``: the querying thread of the
        server's own session, a small scene, a free worker) already answered here."""
        try:
            request = self._decode(suffix, payload)
        except Exception as exc:  # noqa: BLE001 - whatever the payload does, it is bad input
            if isinstance(exc, InputError):  # MessageError, or any input error naming its field
                field, problem = exc.field or "payload", exc.problem
                rid = getattr(exc, "request_id", None) or _safe_peek(payload)
            else:  # a decoder failure that is not a MessageError: still the payload's fault
                LOGGER.error(
                    "request on %s: payload not decodable: %s: %s",
                    key,
                    type(exc).__name__,
                    _clean_text(str(exc)),
                )
                field, problem = "payload", f"cannot be decoded ({type(exc).__name__}: {exc})"
                rid = _safe_peek(payload)
            message = f"{field}: {problem}"
            if self._log is not None:
                self._log_message(
                    RejectedRequest.of(payload, rid, _clean_text(message)), None, t_wall
                )
            return None, _error(ErrorCode.BAD_REQUEST, message, rid, field)
        if self._log is not None:
            self._log_message(request, payload, t_wall)
        rid = request.request_id
        if self._closing:
            return request, _error(ErrorCode.DEADLINE_EXCEEDED, SHUTTING_DOWN, rid)
        if not self._slots.acquire(blocking=False):
            limit = self.config.workers + self.config.queue_limit
            return request, _error(
                ErrorCode.DEADLINE_EXCEEDED,
                f"{BUSY}: {limit} requests in flight (workers + queue_limit); retry later",
                rid,
            )
        here = compute_here and self._small(request)  # before it holds anything
        pending = _Pending(query, key, request, t_recv, self._deadline(request))
        with self._in_flight_lock:
            self._in_flight += 1
            self._live.add(pending)
        if here and self._computing.acquire(blocking=False):
            # In the querying thread: no hand-off to a worker thread and back. It takes a
            # worker's turn (at most ``workers`` requests compute at once), begins at
            # once (no wait for the watchdog to cut short) and checks its deadline as a
            # worker does; the caller's own timeout cannot interrupt it (see the docstring).
            self._work(pending, computing=True)
            return request, None
        try:
            assert self._pool is not None and self._watchdog is not None
            if pending.deadline_ns is not None:
                self._watchdog.add(pending)
            self._pool.submit(self._work, pending)
        except BaseException:
            self._release(pending)
            if pending.expire():
                raise
            return request, None  # the watchdog already answered it
        return request, None

    def _decode(self, suffix: str, payload: bytes) -> PlanRequest | ModesRequest:
        """The request in ``payload``, checked before it is parsed.

        Raises
        ------
        MessageError
            Too large (before any parsing), not valid Unicode, or off-schema.
        """
        if len(payload) > MAX_PAYLOAD_BYTES:
            raise MessageError(
                "payload", f"{len(payload)} bytes exceeds the limit of {MAX_PAYLOAD_BYTES} bytes"
            )
        if suffix == PLAN_SUFFIX:
            return decode(payload, PlanRequest)
        return decode(payload, ModesRequest)

    def _mark_answered(self, pending: _Pending) -> None:
        """Its reply is decided: out of health's ``in_flight`` (it keeps its slot until
        its worker thread lets go of it)."""
        with self._in_flight_lock:
            pending.answered = True
            self._answered += 1

    def _release(self, pending: _Pending) -> None:
        with self._in_flight_lock:
            self._in_flight -= 1
            if pending.answered:
                self._answered -= 1
            self._live.discard(pending)
        self._slots.release()

    def _expire(self, pending: _Pending) -> None:
        """Watchdog: the deadline passed while the request waited for a worker."""
        if pending.expire():
            self._mark_answered(pending)
            deadline = pending.deadline_ms
            self._respond(
                pending.query,
                pending.key,
                _error(
                    ErrorCode.DEADLINE_EXCEEDED,
                    f"options.deadline_ms: waited {pending.waited_ms():.3f} ms for a worker, "
                    f"past the deadline of {deadline:g} ms",
                    pending.request.request_id,
                    "options.deadline_ms",
                ),
                pending.t_recv,
                pending.request,
            )

    def _small(self, request: PlanRequest | ModesRequest) -> bool:
        """The scene has at most ``inline_max_contacts`` contacts (planned in a thread,
        not in a planner process)."""
        contacts = request.scene.get("contacts", {})
        return sum(map(len, contacts.values())) <= self.config.inline_max_contacts

    def _work(self, pending: _Pending, *, computing: bool = False) -> None:
        """Compute and answer one admitted request (never raises): in a worker thread,
        or (``computing``: its worker's turn already taken) in the querying thread."""
        if not computing:
            self._computing.acquire()  # a worker's turn (one may be computing in a query)
        try:
            if not pending.begin():
                return  # answered while it waited (deadline, shutdown)
            try:
                reply = self._answer(pending)
            except Exception as exc:  # noqa: BLE001 - a server bug: answer internal, keep serving
                LOGGER.exception("request on %s: server failure", pending.key)
                reply = _error(
                    ErrorCode.INTERNAL,
                    f"server failure: {type(exc).__name__}: {exc}",
                    pending.request.request_id,
                )
            if pending.finish():
                # Out of health's count before the reply leaves: a client that has its
                # reply and asks for health next never sees its own request in flight.
                self._mark_answered(pending)
                self._respond(pending.query, pending.key, reply, pending.t_recv, pending.request)
        except Exception:  # noqa: BLE001
            LOGGER.exception("request on %s: could not be answered", pending.key)
        finally:
            self._computing.release()
            self._release(pending)

    def _deadline(self, request: Message) -> float | None:
        deadline = request.option("deadline_ms") if isinstance(request, PlanRequest) else None
        return deadline if deadline is not None else self.config.default_deadline_ms

    def _answer(self, pending: _Pending) -> Message:
        """Compute the reply of one request within its deadline and the compute limit."""
        request = pending.request
        rid = request.request_id
        deadline = pending.deadline_ms
        waited_ms = pending.waited_ms()
        if deadline is not None and waited_ms > deadline:
            return _error(
                ErrorCode.DEADLINE_EXCEEDED,
                f"options.deadline_ms: waited {waited_ms:.3f} ms for a worker, "
                f"past the deadline of {deadline:g} ms",
                rid,
                "options.deadline_ms",
            )
        if isinstance(request, PlanRequest):
            method, goal = "plan", request.goal
            kwargs = {
                "mode": request.option("mode"),
                "characteristic_length": request.option("characteristic_length"),
                "force_magnitude": request.option("force_magnitude"),
            }
        else:
            method, goal, kwargs = "modes", None, {}
        limit_ms = self.config.compute_limit_ms
        left_ms = None if deadline is None else deadline - waited_ms
        # the deadline bounds the whole request; the compute limit only the computation
        # (not the wait for a planner process that is being started)
        deadline_end = None if left_ms is None else time.monotonic() + left_ms / 1e3
        job: tuple[Any, ...] = (method, request.scene, goal, kwargs)
        if isinstance(request, PlanRequest) and request.option("candidates") is not None:
            job += (request.option("candidates"),)  # run_job's candidates
        inline = self.config.executor != "process" or self._small(request)
        try:
            outcome = self._execute(job, limit_ms, deadline_end, inline, checked_scene_doc(request))
        except ProcessOverrun:
            if deadline_end is not None and time.monotonic() >= deadline_end - _CLOCK_SLACK_S:
                return _error(
                    ErrorCode.DEADLINE_EXCEEDED,
                    f"options.deadline_ms: still computing at the deadline of "
                    f"{deadline:g} ms; stopped",
                    rid,
                    "options.deadline_ms",
                )
            return _error(
                ErrorCode.DEADLINE_EXCEEDED,
                f"still computing after the server's compute limit of {limit_ms:g} ms; stopped",
                rid,
            )
        except ProcessNotReady:
            return _error(
                ErrorCode.DEADLINE_EXCEEDED,
                "no planner process ready in time (one is starting); retry",
                rid,
                "options.deadline_ms" if deadline_end is not None else None,
            )
        except ProcessDied as exc:
            if self._closing:
                return _error(ErrorCode.DEADLINE_EXCEEDED, SHUTTING_DOWN, rid)
            return _error(ErrorCode.INTERNAL, f"planner failure: {exc} while computing", rid)
        if outcome[0] == "error":
            _, code, field, message, detail = outcome
            if detail:
                LOGGER.error("request %s on %s: %s\n%s", rid, pending.key, message, detail.rstrip())
            return _error(ErrorCode(code), message, rid, field)
        _, result, compute_ms = outcome
        total_ms = pending.waited_ms()
        if deadline is not None and total_ms > deadline:
            return _error(
                ErrorCode.DEADLINE_EXCEEDED,
                f"options.deadline_ms: answer ready after {total_ms:.3f} ms, "
                f"past the deadline of {deadline:g} ms",
                rid,
                "options.deadline_ms",
            )
        if method == "plan":
            return PlanReply(
                request_id=rid,
                scene=result["scene"],
                best=result["best"],
                candidates=result["candidates"],
                compute_ms=compute_ms,
                planner_version=PLANNER_VERSION,
            )
        return ModesReply(
            request_id=rid,
            scene=result["scene"],
            num_modes=result["num_modes"],
            modes=result["modes"],
            compute_ms=compute_ms,
            planner_version=PLANNER_VERSION,
        )

    # ------------------------------------------------------------------ compute
    def _execute(
        self,
        job: tuple[Any, ...],
        limit_ms: float,
        deadline_end: float | None,
        inline: bool,
        scene_doc: SceneDoc | None = None,
    ) -> JobResult:
        """Run ``job`` in this thread (``inline``: a small scene, or the ``thread``
        executor; not stoppable) or in a planner process: it waits for the process to
        be ready until ``deadline_end`` (``time.monotonic()``; None: up to
        :data:`START_TIMEOUT_S`), then kills it after ``limit_ms`` of computing or at
        ``deadline_end``, whichever comes first.

        Raises
        ------
        ProcessOverrun, ProcessDied, ProcessNotReady
            See :class:`~planner_service.service.worker.PlannerProcess`.
        """
        if inline:  # the request's checked scene document saves checking it again
            return run_job(self.planner, *job, scene_doc=scene_doc)
        proc = self._idle.get()  # as many processes as worker threads: never waits
        try:
            wait_s = (
                START_TIMEOUT_S
                if deadline_end is None
                else max(0.0, deadline_end - time.monotonic())
            )
            try:
                ready = proc.wait_ready(wait_s)
            except ProcessDied:
                proc = self._replace(proc)
                raise
            if not ready:
                if proc.overdue():
                    proc = self._replace(proc)
                raise ProcessNotReady()
            end = time.monotonic() + limit_ms / 1e3
            if deadline_end is not None:
                end = min(end, deadline_end)
            try:
                return proc.run(job, end - time.monotonic())
            except (ProcessOverrun, ProcessDied):
                proc = self._replace(proc)
                raise
        finally:
            self._idle.put(proc)

    def _start_processes(self) -> None:
        procs = [self._new_process() for _ in range(self.config.workers)]
        for proc in procs:
            self._idle.put(proc)
        # Wait for every process (forked from the warm forkserver: milliseconds), so
        # the first requests' deadlines do not include a process start.
        for proc in procs:
            try:
                ready = proc.wait_ready(START_TIMEOUT_S)
            except ProcessDied as exc:
                raise ServiceError(
                    f"executor: {exc} while starting (a script that starts a server needs an "
                    f'`if __name__ == "__main__":` guard; the planner must be picklable)'
                ) from None
            if not ready:
                raise ServiceError(
                    f"executor: planner process {proc.pid} did not start within "
                    f"{START_TIMEOUT_S:g} s"
                )

    def _new_process(self) -> PlannerProcess:
        try:
            proc = PlannerProcess(self.planner, self.config.warm_up)
        except Exception as exc:  # noqa: BLE001 - e.g. an unpicklable planner
            raise ServiceError(
                f"executor: cannot start a planner process: {type(exc).__name__}: {exc}"
            ) from None
        with self._processes_lock:
            self._processes.add(proc)
        return proc

    def _replace(self, proc: PlannerProcess) -> PlannerProcess:
        """Kill ``proc`` and start its successor (not while closing)."""
        proc.kill()
        with self._processes_lock:
            if self._closing:
                return proc
            self._processes.discard(proc)
        LOGGER.warning("planner process %s stopped; starting a new one", proc.pid)
        try:
            return self._new_process()
        except ServiceError as exc:
            LOGGER.error("%s", exc)
            return proc  # dead: its next request fails and retries the replacement

    def _stop_processes(self) -> None:
        with self._processes_lock:
            procs = list(self._processes)
            self._processes.clear()
        for proc in procs:
            proc.stop()

    # ------------------------------------------------------------------ replies
    def _respond(
        self,
        query: zenoh.Query,
        key: str,
        reply: Message,
        t_recv: int,
        request: Message | None,
        *,
        count: bool = True,
    ) -> None:
        """Send ``reply`` (or, if it cannot be encoded, an error that can), drop the query,
        log. Never raises. ``count``: include it in the health counters (not health itself)."""
        data = b""
        try:
            reply, data = self._encode_reply(key, reply, request)
            is_error = isinstance(reply, ErrorReply)
            # Count before sending, so a health query issued after this reply sees it.
            if count:
                self._stats.record((time.perf_counter_ns() - t_recv) / NS_PER_MS, is_error)
            if isinstance(reply, ErrorReply) and reply.code == ErrorCode.INTERNAL:
                LOGGER.error("request %s on %s: %s", reply.request_id, key, reply.message)
            self._send(query, key, reply, data)
        except Exception:  # noqa: BLE001
            LOGGER.exception("request on %s: could not send the reply", key)
        finally:
            try:
                query.drop()
            except Exception:  # noqa: BLE001
                LOGGER.exception("request on %s: could not finish the query", key)
        if self._log is not None and data and count:
            self._log_message(reply, data, time.time_ns())

    def _encode_reply(
        self, key: str, reply: Message, request: Message | None
    ) -> tuple[Message, bytes]:
        try:
            # Plan/modes replies are the library's to_dict() output: the hot path skips
            # re-validating their shape (the client validates every reply it receives,
            # and the tests validate the replies of every bundled scene); a non-finite
            # number still cannot be sent (encode never emits NaN/inf). The stock
            # planner's results hold JSON types only (``plain``: a cheaper NaN check).
            if isinstance(reply, (PlanReply, ModesReply)):
                return reply, encode(reply, validate=False, plain=self._plain_results)
            return reply, encode(reply)
        except Exception as exc:  # noqa: BLE001 - e.g. text that is not valid Unicode
            LOGGER.error(
                "reply on %s could not be encoded (%s): %s: %s",
                key,
                reply.SCHEMA,
                type(exc).__name__,
                _clean_text(str(exc)),
            )
            fallback = _error(
                ErrorCode.INTERNAL,
                f"the reply could not be encoded: {type(exc).__name__}: {exc}",
                getattr(request, "request_id", None),
            )
            try:
                return fallback, encode(fallback)
            except Exception:  # noqa: BLE001
                return _FALLBACK_REPLY, _FALLBACK_BYTES

    @staticmethod
    def _send(query: zenoh.Query, key: str, reply: Message, data: bytes) -> None:
        if isinstance(reply, ErrorReply):
            query.reply_err(data, encoding=JSON_ENCODING)
        else:
            query.reply(key, data, encoding=JSON_ENCODING)

    def _log_message(self, msg: Message, data: bytes | None, t_ns: int) -> None:
        assert self._log is not None
        try:
            self._log.write(msg, log_time_ns=t_ns, topic=f"{self.config.key}/{msg.NAME}", data=data)
        except Exception:  # logging must never take the service down
            LOGGER.exception("log %s: write failed", self._log.path)


# ----------------------------------------------------------------------- run
def run_server(config: ServiceConfig, *, planner: LocalPlanner | None = None) -> int:
    """Serve until SIGINT or SIGTERM, then shut down (within about a second). Returns 0.

    Raises
    ------
    ServiceError
        When the server cannot start.
    """
    server = PlannerServer(config, planner=planner)
    stop: list[int] = []

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.append(signum)  # only a flag: the main loop below notices within STOP_POLL_S

    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        server.start()
        while not stop:
            time.sleep(STOP_POLL_S)
    finally:
        server.close()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return 0


__all__ = [
    "DEFAULT_KEY",
    "DEFAULT_LISTEN",
    "PlannerServer",
    "ServiceConfig",
    "ServiceError",
    "load_service_config",
    "run_server",
]
