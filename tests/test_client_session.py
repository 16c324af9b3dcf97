"""A PlannerClient on the server's own Zenoh session (``session=``; sgenv's embedded planner)
and the msgspec fast path of ``encode`` (real sessions on loopback, no scouting)."""

from __future__ import annotations

import json
import math
import time
from collections.abc import Iterator
from typing import Any

import pytest
import servers
from servers import TIMEOUT_S, client_for

from planner_service.core.local import LocalPlanner
from planner_service.core.scene import load_scene
from planner_service.service.client import (
    IN_PROCESS,
    PlannerClient,
    PlannerServiceError,
    PlannerTimeoutError,
    RemoteBadRequestError,
)
from planner_service.service.messages import (
    ErrorCode,
    Health,
    MessageError,
    PlanReply,
    decode,
    encode,
)
from planner_service.service.server import PlannerServer, ServiceConfig, ServiceError

KEY = "test/client-session"


@pytest.fixture(scope="module")
def server() -> Iterator[PlannerServer]:
    srv = servers.start_server(key=KEY, workers=1, queue_limit=2)
    yield srv
    srv.close()


def _local_client(server: PlannerServer, **kw: Any) -> PlannerClient:
    return PlannerClient(key=KEY, timeout=TIMEOUT_S, session=server.session, **kw)


def test_in_process_answers_equal_the_local_planner(server: PlannerServer) -> None:
    local = LocalPlanner()
    with _local_client(server) as client:
        for name in ("cube-palm", "finger-slide"):
            scene = load_scene(name)
            assert client.plan(scene).to_dict() == local.plan(scene).to_dict()
            assert client.modes(scene).to_dict() == local.modes(scene).to_dict()
        assert client.endpoints == (IN_PROCESS,)


def test_in_process_bad_request_gets_its_error_reply(server: PlannerServer) -> None:
    with _local_client(server) as client:
        with pytest.raises(RemoteBadRequestError) as info:
            client.request_raw("plan", b"{not json", PlanReply)
        assert info.value.code == ErrorCode.BAD_REQUEST and info.value.field == "payload"
        assert client.plan("finger-slide").best is not None  # still serving


def test_in_process_requests_are_counted_once_each(server: PlannerServer) -> None:
    n = 5
    with _local_client(server) as client, client_for(server) as remote:
        before = client.health()
        for _ in range(n):
            client.plan("cube-palm")
        remote.plan("cube-palm")
        after = remote.health()
    assert isinstance(after, Health)
    assert after.requests_served - before.requests_served == n + 1
    assert after.in_flight == 0


def test_closing_the_client_leaves_the_server_session_open(server: PlannerServer) -> None:
    client = _local_client(server)
    client.plan("cube-palm")
    client.close()
    client.close()  # idempotent
    assert not server.session.is_closed()
    with pytest.raises(PlannerServiceError, match="closed"):
        client.plan("cube-palm")
    with client_for(server) as remote:  # the server still answers over the network
        assert remote.plan("cube-palm").best is not None
    with _local_client(server) as again:  # and in process
        assert again.plan("cube-palm").best is not None


class _SlowPlanner(LocalPlanner):
    def plan(self, *args: Any, **kwargs: Any):  # type: ignore[override]
        time.sleep(0.5)
        return super().plan(*args, **kwargs)


def test_in_process_client_timeout_still_holds() -> None:
    # The query is only queued in the querying thread: the client gives up at its
    # timeout while the server is still computing.
    with servers.start_server(key=f"{KEY}/slow", planner=_SlowPlanner()) as srv:
        with PlannerClient(key=f"{KEY}/slow", timeout=0.1, session=srv.session) as client:
            t0 = time.monotonic()
            with pytest.raises(PlannerTimeoutError, match=r"no answer within 0.1 s"):
                client.plan("finger-slide")
            assert time.monotonic() - t0 < 0.45  # well before the 0.5 s computation ends


def test_session_argument_is_checked(server: PlannerServer) -> None:
    with pytest.raises(ValueError, match="^mode: not with session="):
        PlannerClient(session=server.session, mode="peer")
    with pytest.raises(ValueError, match="^session: expected an open zenoh.Session"):
        PlannerClient(session="tcp/127.0.0.1:7447")  # type: ignore[arg-type]
    unstarted = PlannerServer(ServiceConfig(key=KEY, listen=()))
    with pytest.raises(ServiceError, match="not started"):
        _ = unstarted.session


# ----------------------------------------------------------- encode fast path
def _reply(**extra: Any) -> PlanReply:
    doc = LocalPlanner().plan("cube-palm").to_dict()
    fields = {"request_id": "r-1", "compute_ms": 0.25, "planner_version": "0", **doc, **extra}
    return PlanReply(**fields)


def test_encode_is_compact_json_of_the_message() -> None:
    reply = _reply()
    data = encode(reply, validate=False)
    # The same document as the standard library's compact encoding of to_dict().
    assert json.loads(data) == reply.to_dict()
    assert b": " not in data and b", " not in data
    assert decode(data, PlanReply) == reply


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_encode_still_refuses_non_finite_numbers_without_validation(bad: float) -> None:
    reply = _reply(compute_ms=bad)
    with pytest.raises(MessageError) as info:
        encode(reply, validate=False)
    assert info.value.field == "payload" and info.value.request_id == "r-1"


def test_encode_keeps_tuples_and_text_exact() -> None:
    # A tuple (which msgspec's round trip does not give back) takes the json.dumps
    # path, to the same document; non-ASCII text is written as UTF-8.
    reply = _reply(planner_version="v\u00e9-\u2028")
    data = encode(reply, validate=False)
    assert "v\u00e9-\u2028".encode() in data
    assert json.loads(data)["planner_version"] == "v\u00e9-\u2028"
    as_tuple = _reply(planner_version="v\u00e9-\u2028", candidates=tuple(reply.candidates))
    assert json.loads(encode(as_tuple, validate=False)) == json.loads(data)
