"""Planner clients: :class:`PlannerClient` (remote, over Zenoh) and :class:`LocalPlanner`.

Both have the same interface and return the library's own result objects::

    with PlannerClient(endpoint="tcp/127.0.0.1:7447") as planner:   # or LocalPlanner()
        selection = planner.plan(load_scene("cube-palm"))
        print(selection.best.mode, selection.best.hfvc.eta_af)

``plan(scene, goal=None, mode=None)`` runs Algorithm 1 (or, with ``mode``, Procedure
WrenchStamping of that mode) and returns a
:class:`~planner_service.core.wrench_stamping.Selection`; ``modes(scene)`` returns a
:class:`~planner_service.core.planner.ModeTable`.
"""

from __future__ import annotations

import itertools
import json
import logging
import math
import re
import threading
import time
import uuid
from collections.abc import Sequence
from typing import Self

import zenoh

from planner_service.core.local import (
    DeadlineExceededError,
    GoalLike,
    LocalPlanner,
    SceneLike,
    as_scene,
    goal_to_dict,
)
from planner_service.core.planner import ModeTable
from planner_service.core.scene import scene_to_dict
from planner_service.core.wrench_stamping import CandidateChoice, Selection
from planner_service.service.messages import (
    MAX_PAYLOAD_BYTES,
    ErrorCode,
    ErrorReply,
    Health,
    M,
    Message,
    MessageError,
    ModesReply,
    ModesRequest,
    PlanReply,
    PlanRequest,
    decode,
    encode,
)
from planner_service.service.transport import check_key, session_settings, zenoh_config

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
DEFAULT_KEY = "sharedgrasp/planner"
DEFAULT_TIMEOUT_S = 5.0
CLIENT_MODES = ("client", "peer")
RETRY_SLEEP_S = (0.005, 0.01, 0.02, 0.05, 0.1)  # back-off while no planner is matched yet
# Zenoh drops a received message bigger than this (a reply from a misbehaving server
# cannot make the client buffer more). A plan reply at the contact bound (16 contacts)
# is far smaller; the Zenoh default is 1 GiB.
ZENOH_MAX_MESSAGE_KEY = "transport/link/rx/max_message_size"
ZENOH_MAX_REPLY_BYTES = 64 << 20
ZID_PATTERN = re.compile(r"[0-9a-f]{1,32}")  # a Zenoh id: up to 16 bytes, printed as hex
LOGGER = logging.getLogger("planner_service.service.client")
IN_PROCESS = "in-process"  # how a client on a caller's session (session=) names its planner


class PlannerServiceError(RuntimeError):
    """A remote planner could not be reached or answered unusably."""


class PlannerUnavailableError(PlannerServiceError):
    """No planner answers on the key (none running, or not reachable)."""


class PlannerTimeoutError(PlannerServiceError, TimeoutError):
    """The planner did not answer within the client's timeout."""


class RemotePlannerError(PlannerServiceError):
    """The planner answered with an :class:`~planner_service.service.messages.ErrorReply`.

    Attributes
    ----------
    code : str
        ``bad_request``, ``infeasible``, ``deadline_exceeded`` or ``internal``.
    field : str or None
        The offending request field, when the server named one.
    request_id : str or None
    """

    def __init__(self, reply: ErrorReply, where: str) -> None:
        self.code = reply.code
        self.field = reply.field
        self.request_id = reply.request_id
        self.reply = reply
        super().__init__(f"planner {where}: {reply.code}: {reply.message}")


class RemoteBadRequestError(RemotePlannerError, ValueError):
    """The planner rejected the request as malformed (``bad_request``).

    A ``ValueError``, like the :class:`~planner_service.core.planner.PlannerError` and
    :class:`~planner_service.core.scene.SceneError` the local planner raises.
    """


class RemoteInfeasibleError(RemotePlannerError, ValueError):
    """The requested mode cannot occur in the scene (``infeasible``), as the local
    planner's :class:`~planner_service.core.planner.InfeasibleModeError`."""


class RemoteDeadlineExceededError(RemotePlannerError, DeadlineExceededError):
    """The planner answered ``deadline_exceeded`` (busy, or past ``deadline_ms``)."""


_REMOTE_ERRORS: dict[str, type[RemotePlannerError]] = {
    ErrorCode.BAD_REQUEST.value: RemoteBadRequestError,
    ErrorCode.INFEASIBLE.value: RemoteInfeasibleError,
    ErrorCode.DEADLINE_EXCEEDED.value: RemoteDeadlineExceededError,
}


def _replier(reply: zenoh.Reply) -> str | None:
    """The Zenoh id of the session that sent ``reply`` (None when Zenoh does not say)."""
    rid = reply.replier_id
    return None if rid is None else str(rid.zid)


def _zids(value: str | Sequence[str] | None) -> frozenset[str] | None:
    """Validate Zenoh ids (1-32 lowercase hex digits, as ``str(session.zid())`` prints)."""
    if value is None:
        return None
    items = (value,) if isinstance(value, str) else tuple(value)
    for zid in items:
        if not (isinstance(zid, str) and ZID_PATTERN.fullmatch(zid)):
            raise ValueError(
                f"expected_responder: {zid!r} is not a Zenoh id (1-32 lowercase hex digits)"
            )
    if not items:
        raise ValueError("expected_responder: at least one Zenoh id is needed")
    return frozenset(items)


# ------------------------------------------------------------ remote client
class PlannerClient:
    """Client of a planner server (``planner-service serve``) over Zenoh.

    Parameters
    ----------
    endpoint : str or sequence of str, optional
        Zenoh endpoint(s) of the server (or of a router), e.g. ``tcp/127.0.0.1:7447``;
        None: those of ``zenoh_config_file``, else ``tcp/127.0.0.1:7447``.
    key : str
        The server's key prefix.
    timeout : float
        Seconds to wait for an answer (including waiting for a planner to appear).
    mode : {"client", "peer"}, optional
        Zenoh session mode. ``client`` (default, unless the Zenoh file sets one)
        fails at once if the endpoint is unreachable; ``peer`` keeps retrying the
        connection in the background.
    multicast_scouting : bool, optional
        Zenoh multicast scouting (off unless the Zenoh file turns it on).
    zenoh_config_file : str, optional
        Zenoh JSON5 configuration (TLS certificates, user/password; see
        ``docs/security.md``); explicit arguments win over it.
    expected_responder : str or sequence of str, optional
        Zenoh id(s) of the planner(s) whose replies are accepted (see
        :meth:`pin_responder`). Queries then go to every matching queryable
        without consolidation, and a reply from any other session is dropped,
        counted in :attr:`rejected_replies` and logged as a warning.
    session : zenoh.Session, optional
        An open Zenoh session to query through instead of opening one, e.g. the
        session of a :class:`~planner_service.service.server.PlannerServer` in this
        process (``server.session``): Zenoh then routes the queries inside the
        process, without a network link (``sgenv run``'s embedded planner). The
        client never closes it. ``endpoint`` then only names the planner in
        :attr:`endpoints` and messages (default ``"in-process"``); ``mode``,
        ``multicast_scouting`` and ``zenoh_config_file`` must not be given.

    Raises
    ------
    PlannerUnavailableError
        In ``client`` mode, when the endpoint cannot be reached.

    Notes
    -----
    Thread-safe: one client may be used from several threads at once.
    """

    def __init__(
        self,
        endpoint: str | Sequence[str] | None = None,
        key: str = DEFAULT_KEY,
        timeout: float = DEFAULT_TIMEOUT_S,
        *,
        mode: str | None = None,
        multicast_scouting: bool | None = None,
        zenoh_config_file: str | None = None,
        expected_responder: str | Sequence[str] | None = None,
        session: zenoh.Session | None = None,
    ) -> None:
        given = (
            None
            if endpoint is None
            else (endpoint,)
            if isinstance(endpoint, str)
            else tuple(endpoint)
        )
        if given is not None and not given:
            raise ValueError("endpoint: at least one Zenoh endpoint is needed")
        if session is not None:
            self._init_on_session(
                session,
                given,
                key,
                timeout,
                expected_responder,
                mode,
                multicast_scouting,
                zenoh_config_file,
            )
            return
        if mode is not None and mode not in CLIENT_MODES:
            raise ValueError(f"mode: {mode!r} is not one of {', '.join(CLIENT_MODES)}")
        settings = session_settings(  # ZenohConfigError (a ValueError): "<file>: ..."
            zenoh_config_file,
            mode=mode,
            connect=given,
            multicast_scouting=multicast_scouting,
            default_mode="client",
            default_connect=(DEFAULT_ENDPOINT,),
            modes=CLIENT_MODES,
        )
        endpoints = settings.connect
        if not endpoints:
            raise ValueError("endpoint: at least one Zenoh endpoint is needed")
        if not (timeout > 0 and math.isfinite(timeout)):
            raise ValueError(f"timeout: must be a positive number of seconds, got {timeout}")
        check_key(key)
        self.expected_responders = _zids(expected_responder)
        self.endpoints = endpoints
        self.key = key
        self.timeout = float(timeout)
        self._where = f"at {', '.join(endpoints)} key {key}"
        try:
            zcfg = settings.config()
            zcfg.insert_json5(ZENOH_MAX_MESSAGE_KEY, json.dumps(ZENOH_MAX_REPLY_BYTES))
            self._session = zenoh.open(zcfg)
        except zenoh.ZError as exc:
            raise PlannerUnavailableError(
                f"no planner reachable {self._where}: {str(exc).split(' at ')[0]}"
            ) from None
        self._owns_session = True
        self._init_state()

    def _init_state(self) -> None:
        self.rejected_replies = 0  # replies dropped: not from an expected responder
        self._ids = itertools.count(1)
        self._prefix = uuid.uuid4().hex[:12]
        self._lock = threading.Lock()
        self._queriers: dict[str, zenoh.Querier] = {}
        self._closed = False

    def _init_on_session(
        self,
        session: zenoh.Session,
        given: tuple[str, ...] | None,
        key: str,
        timeout: float,
        expected_responder: str | Sequence[str] | None,
        mode: str | None,
        multicast_scouting: bool | None,
        zenoh_config_file: str | None,
    ) -> None:
        """``__init__`` with a caller's open session (see ``session``)."""
        for name, value in (
            ("mode", mode),
            ("multicast_scouting", multicast_scouting),
            ("zenoh_config_file", zenoh_config_file),
        ):
            if value is not None:
                raise ValueError(f"{name}: not with session= (the session is already open)")
        if not isinstance(session, zenoh.Session) or session.is_closed():
            raise ValueError("session: expected an open zenoh.Session")
        if not (timeout > 0 and math.isfinite(timeout)):
            raise ValueError(f"timeout: must be a positive number of seconds, got {timeout}")
        check_key(key)
        self.expected_responders = _zids(expected_responder)
        self.endpoints = given if given is not None else (IN_PROCESS,)
        self.key = key
        self.timeout = float(timeout)
        self._where = f"at {', '.join(self.endpoints)} key {key}"
        self._session = session
        self._owns_session = False
        self._init_state()

    # ----------------------------------------------------------- public API
    def plan(
        self,
        scene: SceneLike,
        goal: GoalLike = None,
        mode: str | None = None,
        *,
        characteristic_length: float | None = None,
        force_magnitude: float | None = None,
        deadline_ms: float | None = None,
        candidates: CandidateChoice | None = None,
    ) -> Selection:
        """Algorithm 1 on ``scene`` (or WrenchStamping of ``mode``), computed remotely.

        Same parameters and result as :meth:`LocalPlanner.plan`; ``candidates=
        "solutions"`` asks for a reply listing only the modes with an HFVC (the result's
        ``candidates`` are then its :attr:`~Selection.solutions`).

        Raises
        ------
        MessageError
            The request cannot be encoded (e.g. a NaN in the scene) or is larger than
            ``MAX_PAYLOAD_BYTES``, before sending.
        RemoteBadRequestError
            The planner rejected the request (a ``ValueError``), naming the field.
        RemoteDeadlineExceededError
            The planner was busy or missed ``deadline_ms``.
        RemotePlannerError
            Any other error reply (``internal``, ``infeasible``).
        PlannerTimeoutError, PlannerUnavailableError
            No answer within ``timeout`` / no planner on the key.
        PlannerServiceError
            A planner took the query but sent no reply (the query is not resent).
        """
        reply = self.plan_reply(
            scene,
            goal,
            mode,
            characteristic_length=characteristic_length,
            force_magnitude=force_magnitude,
            deadline_ms=deadline_ms,
            candidates=candidates,
        )
        # Only best is built now, the other candidates on first access (as a local result).
        return Selection.from_dict(reply.selection_dict(), lazy=True)

    def plan_reply(
        self,
        scene: SceneLike,
        goal: GoalLike = None,
        mode: str | None = None,
        *,
        characteristic_length: float | None = None,
        force_magnitude: float | None = None,
        deadline_ms: float | None = None,
        candidates: CandidateChoice | None = None,
    ) -> PlanReply:
        """Like :meth:`plan` but returns the :class:`PlanReply` (with ``compute_ms``)."""
        options = {
            name: value
            for name, value in (
                ("mode", mode),
                ("characteristic_length", characteristic_length),
                ("force_magnitude", force_magnitude),
                ("deadline_ms", deadline_ms),
                ("candidates", candidates),
            )
            if value is not None
        }
        request = PlanRequest(
            request_id=self.new_request_id(),
            scene=scene_to_dict(as_scene(scene)),
            goal=goal_to_dict(goal),
            options=options or None,
        )
        reply = self.request("plan", request, PlanReply)
        assert isinstance(reply, PlanReply)
        return reply

    def modes(self, scene: SceneLike) -> ModeTable:
        """Every contact mode of ``scene`` with F-feasibility and Phi_g, computed remotely."""
        request = ModesRequest(
            request_id=self.new_request_id(), scene=scene_to_dict(as_scene(scene))
        )
        reply = self.request("modes", request, ModesReply)
        assert isinstance(reply, ModesReply)
        return ModeTable.from_dict(reply.table_dict())

    def health(self) -> Health:
        """The server's :class:`Health` (version, uptime, counters, latency percentiles)."""
        reply = self.request("health", None, Health)
        assert isinstance(reply, Health)
        return reply

    def wait_for_planner(self, timeout: float | None = None) -> Health:
        """Block until a planner answers ``health`` (or raise after ``timeout`` s)."""
        return self._query("health", None, Health, timeout if timeout is not None else self.timeout)

    def new_request_id(self) -> str:
        """A request id unique to this client (``<random prefix>-<counter>``)."""
        return f"{self._prefix}-{next(self._ids)}"

    # ------------------------------------------------------------- transport
    def request(
        self,
        suffix: str,
        msg: Message | None,
        expected: type[M],
        *,
        timeout: float | None = None,
        plain: bool = False,
    ) -> M:
        """Send ``msg`` to ``<key>/<suffix>`` and return the validated reply.

        The low-level call behind :meth:`plan`, :meth:`modes` and :meth:`health`
        (also usable with raw, deliberately malformed bytes via :meth:`request_raw`).
        ``timeout`` (s) overrides the client's for this request (e.g. a control
        period's deadline in a control loop). ``plain``: the caller guarantees that
        ``msg`` holds JSON types only (lists, not tuples; e.g. ``scene_to_dict`` output),
        which makes encoding it cheaper (:func:`~planner_service.service.messages.encode`;
        the same bytes, and the same check of the message).
        """
        payload = None if msg is None else encode(msg, plain=plain)
        if payload is not None and len(payload) > MAX_PAYLOAD_BYTES:
            raise MessageError(
                "payload",
                f"{len(payload)} bytes exceeds the limit of {MAX_PAYLOAD_BYTES} bytes (not sent)",
                getattr(msg, "request_id", None),
            )
        wait = self.timeout if timeout is None else float(timeout)
        if not (wait > 0 and math.isfinite(wait)):
            raise ValueError(f"timeout: must be a positive number of seconds, got {timeout}")
        reply = self._query(suffix, payload, expected, wait)
        rid = getattr(msg, "request_id", None)
        if rid is not None and getattr(reply, "request_id", rid) != rid:
            raise PlannerServiceError(
                f"planner {self._where}: reply for request {getattr(reply, 'request_id', None)!r}, "
                f"expected {rid!r}"
            )
        return reply

    def request_raw(self, suffix: str, payload: bytes | str, expected: type[M]) -> M:
        """Send raw bytes to ``<key>/<suffix>``; the validated reply, or raise on an error reply."""
        data = payload.encode("utf-8") if isinstance(payload, str) else bytes(payload)
        return self._query(suffix, data, expected, self.timeout)

    def _query(self, suffix: str, payload: bytes | None, expected: type[M], timeout: float) -> M:
        if self._closed:
            raise PlannerServiceError(f"planner client {self._where}: closed")
        selector = f"{self.key}/{suffix}"
        deadline = time.monotonic() + timeout
        for attempt in itertools.count():
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                break
            pinned = self.expected_responders
            matched = self._planner_matched(selector)
            replies = self._session.get(  # type: ignore[call-overload]  # target/consolidation by **kwargs
                selector,
                payload=payload,
                timeout=remaining,
                encoding=zenoh.Encoding.APPLICATION_JSON if payload is not None else None,
                # Pinned: ask every queryable and see every reply, so a nearer
                # impostor can neither take the query nor win the consolidation.
                **(
                    {}
                    if pinned is None
                    else {
                        "target": zenoh.QueryTarget.ALL,
                        "consolidation": zenoh.ConsolidationMode.NONE,
                    }
                ),
            )
            received = 0
            for reply in replies:
                received += 1
                if pinned is not None and _replier(reply) not in pinned:
                    self._reject(reply, selector)
                    continue
                return self._unpack(reply, expected, selector, timeout)
            if matched and not received:
                # A planner was there and took the query but sent nothing back: sending
                # it again would only repeat the computation (and the failure).
                raise PlannerServiceError(
                    f"planner {selector} at {', '.join(self.endpoints)}: the query reached a "
                    f"planner but it sent no reply (not resent)"
                )
            # No queryable matched (yet): the planner is not running or its
            # declaration has not reached us; retry until the timeout.
            time.sleep(
                min(
                    RETRY_SLEEP_S[min(attempt, len(RETRY_SLEEP_S) - 1)],
                    max(0.0, deadline - time.monotonic()),
                )
            )
        raise PlannerUnavailableError(
            f"no planner answers on {selector} at {', '.join(self.endpoints)} (waited {timeout:g} s)"
        )

    def _planner_matched(self, selector: str) -> bool:
        """True when a queryable on ``selector`` is known to this session right now."""
        try:
            querier = self._queriers.get(selector)
            if querier is None:
                with self._lock:
                    querier = self._queriers.get(selector)
                    if querier is None:
                        querier = self._queriers[selector] = self._session.declare_querier(selector)
            status = querier.matching_status  # a MatchingStatus (a bool in older stubs)
            return bool(getattr(status, "matching", status))
        except zenoh.ZError:
            return False  # unknown: keep the retry behaviour of an unmatched query

    def pin_responder(self, zid: str | None = None, timeout: float | None = None) -> str:
        """Accept replies only from the session ``zid`` from now on (see ``expected_responder``).

        Without ``zid``, the replier of a ``health`` query is pinned (trust on first
        use: only as good as the network at that moment, see ``docs/security.md``).
        Returns the pinned Zenoh id.
        """
        if zid is None:
            zid = self._health_replier(timeout if timeout is not None else self.timeout)
        pinned = _zids(zid)
        assert pinned is not None
        self.expected_responders = pinned
        return zid

    def _health_replier(self, timeout: float) -> str:
        selector = f"{self.key}/health"
        deadline = time.monotonic() + timeout
        while (remaining := deadline - time.monotonic()) > 0:
            for reply in self._session.get(selector, timeout=remaining):
                zid = _replier(reply)
                if reply.ok is not None and zid is not None:
                    return zid
            time.sleep(RETRY_SLEEP_S[-1])
        raise PlannerUnavailableError(
            f"no planner answers on {selector} at {', '.join(self.endpoints)} (waited {timeout:g} s)"
        )

    def _reject(self, reply: zenoh.Reply, selector: str) -> None:
        with self._lock:
            self.rejected_replies += 1
        LOGGER.warning(
            "planner client: dropped a reply on %s from %s (expected %s)",
            selector,
            _replier(reply) or "an unknown session",
            ", ".join(sorted(self.expected_responders or ())),
        )

    def _unpack(self, reply: zenoh.Reply, expected: type[M], selector: str, timeout: float) -> M:
        sample = reply.ok
        if sample is not None:
            try:  # replies come from encode(), which cannot repeat a key: skip that check
                return decode(sample.payload.to_bytes(), expected, reject_duplicate_keys=False)
            except MessageError as exc:
                where = f"{selector} at {', '.join(self.endpoints)}"
                raise PlannerServiceError(f"planner {where}: invalid reply: {exc}") from None
        where = f"{selector} at {', '.join(self.endpoints)}"  # only on the way to an error
        err = reply.err
        data = err.payload.to_bytes() if err is not None else b""
        try:
            error = decode(data, ErrorReply)
        except MessageError:
            text = data.decode("utf-8", "replace").strip() or "no details"
            if text.lower().startswith("timeout"):
                raise PlannerTimeoutError(
                    f"planner {where}: no answer within {timeout:g} s"
                ) from None
            raise PlannerServiceError(f"planner {where}: transport error: {text}") from None
        assert isinstance(error, ErrorReply)
        raise _REMOTE_ERRORS.get(error.code, RemotePlannerError)(error, where)

    # ------------------------------------------------------------- lifecycle
    def close(self) -> None:
        """Close the Zenoh session, unless it is the caller's (``session=``; idempotent)."""
        with self._lock:
            if not self._closed:
                self._closed = True
                if self._owns_session:
                    self._session.close()
                    return
                for querier in self._queriers.values():  # the session is the caller's
                    try:
                        querier.undeclare()
                    except zenoh.ZError:
                        pass
                self._queriers.clear()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


__all__ = [
    "DEFAULT_ENDPOINT",
    "DEFAULT_KEY",
    "DEFAULT_TIMEOUT_S",
    "DeadlineExceededError",
    "LocalPlanner",
    "PlannerClient",
    "PlannerServiceError",
    "PlannerTimeoutError",
    "PlannerUnavailableError",
    "RemoteBadRequestError",
    "RemoteDeadlineExceededError",
    "RemoteInfeasibleError",
    "RemotePlannerError",
    "as_scene",
    "check_key",
    "goal_to_dict",
    "zenoh_config",
]
