"""The service's fast paths give what the plain paths give (real sessions on loopback).

* A query from the server's own session is dispatched in the querying thread, one
  from another session in Zenoh's callback thread: either way it gets exactly one
  reply (each key has one queryable per origin).
* ``PlannerClient.plan`` builds its candidates on first access: the result is
  ``Selection.from_dict`` of the reply.
* Replies decode through twins of their declared types without the mode pattern: the
  result, and every error, are those of the declared types (the exact path).
* ``encode(..., plain=True)`` (the server's stock-planner replies) gives the bytes of
  ``encode`` and still refuses a non-finite number wherever it is.
"""

from __future__ import annotations

import copy
import json
import math
from collections.abc import Iterator
from typing import Any

import pytest
import servers
import zenoh
from servers import TIMEOUT_S

from planner_service.core.local import LocalPlanner
from planner_service.core.scene import load_scene, scene_to_dict
from planner_service.core.wrench_stamping import Selection
from planner_service.service.client import PlannerClient
from planner_service.service.messages import (
    Message,
    MessageError,
    ModesReply,
    PlanReply,
    PlanRequest,
    decode,
    encode,
)
from planner_service.service.transport import zenoh_config

KEY = "test/fast-paths"
SCENES = ("cube-palm", "finger-slide", "finger-pivot", "step-crawl")


@pytest.fixture(scope="module")
def server() -> Iterator[Any]:
    srv = servers.start_server(key=KEY, workers=1, queue_limit=2)
    yield srv
    srv.close()


def _all_replies(session: zenoh.Session, selector: str, payload: bytes | None) -> list[Any]:
    """Every reply of every queryable (no consolidation), until the query is finished."""
    return list(
        session.get(
            selector,
            payload=payload,
            timeout=TIMEOUT_S,
            target=zenoh.QueryTarget.ALL,
            consolidation=zenoh.ConsolidationMode.NONE,
        )
    )


# ------------------------------------------------------------------ dispatch
def test_each_query_gets_one_reply_from_the_own_and_from_another_session(server: Any) -> None:
    request = encode(PlanRequest(request_id="one-1", scene=scene_to_dict(load_scene("cube-palm"))))
    config = zenoh_config("client", (), (server.config.listen[0],))
    with zenoh.open(config) as other:
        for session in (server.session, other):
            for suffix, payload in (("plan", request), ("health", None), ("plan", b"{bad")):
                for prefix in (KEY, f"{KEY}/servers/{server.server_id}"):
                    replies = _all_replies(session, f"{prefix}/{suffix}", payload)
                    assert len(replies) == 1, (session is other, prefix, suffix)
                    if payload == b"{bad":
                        assert replies[0].err is not None
                    else:
                        assert replies[0].ok is not None


def test_own_session_query_is_answered_within_the_querying_thread(server: Any) -> None:
    # A malformed request is answered by the dispatch itself: dispatched in the
    # querying thread, its error reply is already waiting when `get` returns.
    replies = server.session.get(f"{KEY}/plan", payload=b"{not json", timeout=TIMEOUT_S)
    first = replies.try_recv()
    assert first is not None and first.err is not None
    assert b'"code":"bad_request"' in first.err.payload.to_bytes()


# ------------------------------------------------------------ lazy selection
def test_remote_plan_equals_local_plan_and_best_is_one_of_the_candidates(server: Any) -> None:
    local = LocalPlanner()
    with PlannerClient(key=KEY, timeout=TIMEOUT_S, session=server.session) as client:
        for name in SCENES:
            got = client.plan(name)
            assert got.to_dict() == local.plan(name).to_dict()
            assert got.best is not None
            same_mode = [c for c in got.candidates if c.mode == got.best.mode]
            assert same_mode and same_mode[0] is got.best


def _reply(name: str = "cube-palm", **changes: Any) -> PlanReply:
    doc = {**LocalPlanner().plan(name).to_dict(), **changes}
    return PlanReply(request_id="r-1", compute_ms=0.5, planner_version="0", **doc)


@pytest.mark.parametrize(
    "case", ["as sent", "best not among candidates", "no best", "no candidates"]
)
def test_lazy_selection_of_a_reply_is_selection_from_dict(case: str) -> None:
    reply = _reply()
    assert reply.best is not None
    if case == "best not among candidates":
        reply = _reply(candidates=[c for c in reply.candidates if c["mode"] != reply.best["mode"]])
    elif case == "no best":
        reply = _reply(best=None)
    elif case == "no candidates":
        reply = _reply(candidates=[])
    expected = Selection.from_dict(copy.deepcopy(reply.selection_dict()))
    got = Selection.from_dict(reply.selection_dict(), lazy=True)  # what PlannerClient.plan returns
    assert got.to_dict() == expected.to_dict()
    if expected.best is None:
        assert got.best is None
    else:
        assert got.best is not None
        assert (got.best in got.candidates) == (expected.best in expected.candidates)
        assert [c is got.best for c in got.candidates] == [
            c is expected.best for c in expected.candidates
        ]


# --------------------------------------------------------------- reply decoding
def _exact(payload: bytes, cls: type[Message]) -> Message | str:
    """The declared types' verdict (a parsed document takes the exact path)."""
    try:
        return decode(json.loads(payload), cls)
    except MessageError as exc:
        return f"MessageError: {exc}"


def _fast(payload: bytes, cls: type[Message]) -> Message | str:
    try:
        return decode(payload, cls, reject_duplicate_keys=False)
    except MessageError as exc:
        return f"MessageError: {exc}"


def _replies() -> list[tuple[type[Message], dict[str, Any]]]:
    local = LocalPlanner()
    out: list[tuple[type[Message], dict[str, Any]]] = []
    for name in SCENES:
        scene = load_scene(name)
        meta = {"request_id": "r-1", "compute_ms": 0.5, "planner_version": "0"}
        out.append((PlanReply, PlanReply(**meta, **local.plan(scene).to_dict()).to_dict()))
        out.append((ModesReply, ModesReply(**meta, **local.modes(scene).to_dict()).to_dict()))
    return out


def _mutations(cls: type[Message], doc: dict[str, Any]) -> Iterator[dict[str, Any]]:
    """``doc`` and variants of it, valid and not, around the mode strings."""
    yield doc
    rows = "candidates" if cls is PlanReply else "modes"
    for bad in ("sfx", "", "sf\n", "SF", " s", 7, None, "s" * 40):
        for where in (0, -1):
            out = copy.deepcopy(doc)
            out[rows][where]["mode"] = bad
            yield out
        if cls is PlanReply and doc["best"] is not None:
            out = copy.deepcopy(doc)
            out["best"]["mode"] = bad
            yield out
    out = copy.deepcopy(doc)
    out[rows][0]["extra"] = 1
    yield out
    if cls is PlanReply:  # the candidates' own cross-field rule (hfvc exactly with a solution)
        out = copy.deepcopy(doc)
        out["candidates"][0]["hfvc"] = None
        yield out
        out = copy.deepcopy(doc)
        out["candidates"][-1]["status"] = "solution"
        yield out
    else:  # the message's own rule (num_modes)
        out = copy.deepcopy(doc)
        out["num_modes"] += 1
        yield out


def test_reply_decoding_agrees_with_the_declared_types() -> None:
    checked = 0
    for cls, doc in _replies():
        for variant in _mutations(cls, doc):
            payload = json.dumps(variant, separators=(",", ":")).encode()
            exact, fast = _exact(payload, cls), _fast(payload, cls)
            assert fast == exact, (cls.NAME, variant.get("best"), exact)
            checked += 1
    assert checked > 100


def test_valid_replies_decode_to_the_document_sent() -> None:
    for cls, doc in _replies():
        got = decode(json.dumps(doc).encode(), cls, reject_duplicate_keys=False)
        assert got.to_dict() == doc


# ------------------------------------------------------------- reply encoding
def _float_paths(node: Any, path: tuple[Any, ...] = ()) -> Iterator[tuple[Any, ...]]:
    """The path of every float in a JSON document."""
    if isinstance(node, dict):
        for key, value in node.items():
            yield from _float_paths(value, path + (key,))
    elif isinstance(node, list):
        for i, value in enumerate(node):
            yield from _float_paths(value, path + (i,))
    elif isinstance(node, float):
        yield path


def _message(cls: type[Message], doc: dict[str, Any]) -> Message:
    return cls(**{k: v for k, v in doc.items() if k != "schema"})


def test_plain_encoding_gives_the_same_bytes() -> None:
    for cls, doc in _replies():
        for name in (doc["scene"], "null", "null-null", 'a "null" scene'):
            msg = _message(cls, {**copy.deepcopy(doc), "scene": name, "request_id": "null"})
            data = encode(msg, validate=False, plain=True)
            assert data == encode(msg, validate=False)
            assert json.loads(data) == msg.to_dict()


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_plain_encoding_refuses_a_non_finite_number_anywhere(bad: float) -> None:
    checked = 0
    for cls, doc in _replies():
        doc = copy.deepcopy(doc)
        for path in _float_paths(doc):
            *parents, last = path
            node: Any = doc
            for key in parents:
                node = node[key]
            good, node[last] = node[last], bad
            with pytest.raises(MessageError):
                encode(_message(cls, doc), validate=False, plain=True)
            node[last] = good
            checked += 1
    assert checked > 200
