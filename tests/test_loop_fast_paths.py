"""The planner-in-the-loop fast paths (issue 12): a plan of the server's own session
computed in the querying thread (``ServiceConfig.compute_own_queries``, ``sgenv run``'s
embedded planner) and the in-process reply whose candidates are made on first read
(``PlanReply.lazy``, :func:`sgenv.loop.ask` with a ``LocalPlanner``).

Real Zenoh sessions on loopback (no scouting), the real planner; the expected answers
are the library's own ``LocalPlanner`` computed directly, not through the code under test.
"""

from __future__ import annotations

import pickle
import threading
import time
from collections.abc import Iterator
from typing import Any

import pytest
import servers
from servers import TIMEOUT_S, client_for

from planner_service.core.local import LocalPlanner
from planner_service.core.scene import load_scene, scene_to_dict
from planner_service.core.wrench_stamping import clear_caches
from planner_service.service.client import (
    PlannerClient,
    PlannerTimeoutError,
    RemoteBadRequestError,
    RemoteDeadlineExceededError,
)
from planner_service.service.messages import ErrorCode, PlanReply, PlanRequest, encode
from planner_service.service.server import PlannerServer
from sgenv.loop import ask

KEY = "test/loop-fast-paths"
SCENES = ("cube-palm", "finger-slide", "finger-pivot")  # bundled, 3-4 contacts: small
SLOW_S = 0.5  # a computation far longer than the short timeout below
SHORT_TIMEOUT_S = 0.1
DEADLINE_MS = 50.0  # shorter than SLOW_S


class _Recording(LocalPlanner):
    """The planner, noting the thread of each computation and how many run at once;
    ``delay_s`` makes each one last at least that long."""

    def __init__(self, delay_s: float = 0.0) -> None:
        self.delay_s = delay_s
        self.threads: list[int] = []
        self._lock = threading.Lock()
        self._running = 0
        self.most_at_once = 0

    def __getstate__(self) -> dict[str, Any]:  # a planner process gets a fresh copy
        return {"delay_s": self.delay_s}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__init__(state["delay_s"])  # type: ignore[misc]

    def plan(self, *args: Any, **kwargs: Any):  # type: ignore[override]
        with self._lock:
            self.threads.append(threading.get_ident())
            self._running += 1
            self.most_at_once = max(self.most_at_once, self._running)
        try:
            if self.delay_s:
                time.sleep(self.delay_s)
            return super().plan(*args, **kwargs)
        finally:
            with self._lock:
                self._running -= 1


@pytest.fixture(scope="module")
def fast() -> Iterator[tuple[PlannerServer, _Recording]]:
    planner = _Recording()
    srv = servers.start_server(key=KEY, planner=planner, workers=1, compute_own_queries=True)
    yield srv, planner
    srv.close()


def _own_client(server: PlannerServer, timeout: float = TIMEOUT_S) -> PlannerClient:
    return PlannerClient(key=server.config.key, timeout=timeout, session=server.session)


def test_own_query_is_planned_in_the_querying_thread_with_the_library_answer(
    fast: tuple[PlannerServer, _Recording],
) -> None:
    server, planner = fast
    local = LocalPlanner()
    with _own_client(server) as client:
        for name in SCENES:
            planner.threads.clear()
            scene = load_scene(name)
            assert client.plan(scene).to_dict() == local.plan(scene).to_dict()
            assert planner.threads == [threading.get_ident()]
        assert client.health().in_flight == 0


def test_remote_query_is_still_planned_in_a_worker_thread(
    fast: tuple[PlannerServer, _Recording],
) -> None:
    server, planner = fast
    planner.threads.clear()
    with client_for(server) as remote:
        scene = load_scene("cube-palm")
        assert remote.plan(scene).to_dict() == LocalPlanner().plan(scene).to_dict()
    assert len(planner.threads) == 1 and planner.threads[0] != threading.get_ident()


def test_own_bad_request_gets_its_error_reply_and_the_server_keeps_serving(
    fast: tuple[PlannerServer, _Recording],
) -> None:
    server, _ = fast
    with _own_client(server) as client:
        with pytest.raises(RemoteBadRequestError) as info:
            client.request_raw("plan", b'{"schema": "sharedgrasp.plan_request.v1"}', PlanReply)
        assert info.value.code == ErrorCode.BAD_REQUEST
        bad = scene_to_dict(load_scene("cube-palm"))
        bad["contacts"]["hand"][0]["friction"] = -1.0
        request = PlanRequest(request_id="bad-1", scene=bad)
        with pytest.raises(RemoteBadRequestError) as info:
            client.request_raw("plan", encode(request, validate=False), PlanReply)
        assert info.value.field == "scene.contacts.hand[0].friction"
        assert info.value.request_id == "bad-1"
        assert client.plan("finger-slide").best is not None


def test_a_big_scene_is_planned_by_a_worker_even_from_the_own_session() -> None:
    planner = _Recording()
    with servers.start_server(
        key=f"{KEY}/big",
        planner=planner,
        compute_own_queries=True,
        inline_max_contacts=2,  # the bundled scenes (3-4 contacts) count as big here
        executor="thread",
    ) as srv:
        with _own_client(srv) as client:
            assert client.plan("cube-palm").best is not None
    assert len(planner.threads) == 1 and planner.threads[0] != threading.get_ident()


def test_without_the_setting_own_queries_are_planned_by_a_worker() -> None:
    planner = _Recording()
    with servers.start_server(key=f"{KEY}/off", planner=planner) as srv:
        with _own_client(srv) as client:
            assert client.plan("cube-palm").best is not None
    assert len(planner.threads) == 1 and planner.threads[0] != threading.get_ident()


def test_own_query_past_its_deadline_is_answered_deadline_exceeded() -> None:
    with servers.start_server(
        key=f"{KEY}/deadline", planner=_Recording(SLOW_S), compute_own_queries=True
    ) as srv:
        with _own_client(srv) as client:
            with pytest.raises(RemoteDeadlineExceededError) as info:
                client.plan("finger-slide", deadline_ms=DEADLINE_MS)
            assert info.value.field == "options.deadline_ms"
            assert "answer ready after" in str(info.value)


def test_own_query_past_the_callers_timeout_is_a_timeout_and_the_server_goes_on() -> None:
    planner = _Recording(SLOW_S)
    with servers.start_server(
        key=f"{KEY}/timeout", planner=planner, compute_own_queries=True
    ) as srv:
        with _own_client(srv, timeout=SHORT_TIMEOUT_S) as client:
            # Computed in this thread: the call returns once it is done, as a timeout.
            with pytest.raises(PlannerTimeoutError, match=r"no answer within 0.1 s"):
                client.plan("finger-slide")
        planner.delay_s = 0.0
        with _own_client(srv) as client:
            assert client.plan("finger-slide").best is not None
            assert client.health().in_flight == 0


def test_own_queries_never_compute_more_at_once_than_workers() -> None:
    n = 3
    planner = _Recording(0.2)  # long enough that unbounded computations would overlap
    with servers.start_server(
        key=f"{KEY}/bound", planner=planner, workers=1, compute_own_queries=True
    ) as srv:
        results: list[Any] = [None] * n
        start = threading.Barrier(n)

        def one(i: int) -> None:
            with _own_client(srv) as client:
                start.wait()
                results[i] = client.plan("finger-slide").best

        threads = [threading.Thread(target=one, args=(i,)) for i in range(n)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(TIMEOUT_S)
    assert all(r is not None for r in results)
    assert len(planner.threads) == n
    assert planner.most_at_once == 1


# ----------------------------------------------------------- lazy in-process reply
def _eager(reply: PlanReply) -> PlanReply:
    return PlanReply(**{name: getattr(reply, name) for name, _ in PlanReply._FIELDS})


def test_lazy_reply_makes_its_candidates_once_on_first_read() -> None:
    doc = LocalPlanner().plan("cube-palm").to_dict()
    calls = []

    def build() -> list[dict[str, Any]]:
        calls.append(1)
        return doc["candidates"]

    meta = {"request_id": "r-1", "compute_ms": 0.25, "planner_version": "0"}
    lazy = PlanReply.lazy(scene=doc["scene"], best=doc["best"], candidates=build, **meta)
    assert calls == [] and lazy.best == doc["best"]
    eager = PlanReply(**meta, **doc)
    assert lazy.candidates is doc["candidates"] and calls == [1]
    assert lazy == eager and encode(lazy) == encode(eager)
    assert lazy.candidates is doc["candidates"] and calls == [1]


def test_lazy_reply_pickles_and_encodes_as_the_eager_one_before_any_read() -> None:
    doc = LocalPlanner().plan("finger-slide").to_dict()
    meta = {"request_id": "r-2", "compute_ms": 0.5, "planner_version": "0"}
    eager = PlanReply(**meta, **doc)
    lazy = PlanReply.lazy(
        scene=doc["scene"], best=doc["best"], candidates=lambda: doc["candidates"], **meta
    )
    assert pickle.loads(pickle.dumps(lazy)) == eager
    lazy = PlanReply.lazy(
        scene=doc["scene"], best=doc["best"], candidates=lambda: doc["candidates"], **meta
    )
    assert encode(lazy) == encode(eager)
    with pytest.raises(AttributeError, match="no attribute 'nothing'"):
        _ = lazy.nothing  # type: ignore[attr-defined]


def test_ask_local_candidates_read_after_later_plans_are_those_of_their_scene() -> None:
    planner = LocalPlanner()
    clear_caches()
    replies = [
        ask(planner, PlanRequest(request_id=f"r-{i}", scene=scene_to_dict(load_scene(name))))
        for i, name in enumerate(SCENES * 2)  # every plan after the first overwrites work
    ]
    for reply, name in zip(replies, SCENES * 2, strict=True):
        clear_caches()
        expected = LocalPlanner().plan(load_scene(name)).to_dict()
        assert _eager(reply).selection_dict() == expected
