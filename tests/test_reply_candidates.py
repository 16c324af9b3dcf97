"""A plan request's ``options.candidates`` (issue 12): ``solutions`` asks for a reply that
lists only the modes with an HFVC, as a control loop needs, instead of every mode.

The expected lists are derived from the full answer by filtering it on its status (the
definition of a solution), not by the code under test; real Zenoh sessions on loopback
(no scouting) and the real planner.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import servers
from servers import client_for

from planner_service.core.local import LocalPlanner
from planner_service.core.scene import load_scene, scene_to_dict
from planner_service.core.wrench_stamping import Status, clear_caches
from planner_service.service.client import PlannerClient, RemoteBadRequestError
from planner_service.service.messages import MessageError, PlanRequest, decode
from planner_service.service.server import PlannerServer
from sgenv.env import SharedGraspEnv
from sgenv.episode_log import EpisodeLogger
from sgenv.loop import PlannerInTheLoop, ask
from sgenv.tasks import get_task

KEY = "test/reply-candidates"
#: Bundled scenes with one solution (cube-palm, finger scenes) and with two (rough, narrow).
SCENES = ("cube-palm", "cube-palm-rough", "cube-palm-narrow", "finger-slide", "step-crawl")


#: Two requests for one scene may be planned by the interpreted and then by the compiled
#: kernels (the lazy JIT policy switches between them): their floats agree to round-off.
ROUND_OFF = 1e-9


def _solution_docs(docs: list[dict]) -> list[dict]:
    return [d for d in docs if d["status"] == "solution"]


def _same(a: object, b: object) -> bool:
    """Equal documents, floats to :data:`ROUND_OFF`."""
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, float) and isinstance(b, float):
        return abs(a - b) <= ROUND_OFF * max(1.0, abs(a), abs(b))
    return a == b


@pytest.fixture(scope="module")
def server() -> Iterator[PlannerServer]:
    srv = servers.start_server(key=KEY, workers=1)
    yield srv
    srv.close()


@pytest.fixture(scope="module")
def client(server: PlannerServer) -> Iterator[PlannerClient]:
    with client_for(server) as c:
        yield c


@pytest.mark.parametrize("name", SCENES)
def test_solutions_are_the_candidates_with_status_solution_in_their_order(name: str) -> None:
    clear_caches()
    sel = LocalPlanner().plan(load_scene(name))
    expected = [c for c in sel.candidates if c.status == Status.SOLUTION]
    assert list(sel.solutions) == expected and expected  # every bundled scene has one
    assert [c.psi for c in expected] == sorted((c.psi for c in expected), reverse=True)
    full = sel.to_dict()
    short = sel.to_dict("solutions")
    assert short["best"] == full["best"] and short["scene"] == full["scene"]
    assert short["candidates"] == _solution_docs(full["candidates"])


def test_a_scene_without_a_solution_lists_none() -> None:
    # cube-palm asked to move the object up and the hand down at once: no mode reaches it
    scene = load_scene("cube-palm")
    goal = {"G": [[0, 1, 0, 0, 0, 0], [0, 0, 0, 0, 1, 0]], "b": [0.02, -0.02]}
    sel = LocalPlanner().plan(scene, goal=goal)
    assert sel.best is None and all(c.status != Status.SOLUTION for c in sel.candidates)
    assert sel.solutions == () and sel.to_dict("solutions")["candidates"] == []


@pytest.mark.parametrize("name", SCENES)
def test_server_reply_with_solutions_is_the_full_reply_filtered(
    client: PlannerClient, name: str
) -> None:
    scene = load_scene(name)
    full = client.plan_reply(scene)
    short = client.plan_reply(scene, candidates="solutions")
    assert _same(short.best, full.best)
    assert _same(short.candidates, _solution_docs(full.candidates))
    assert len(short.candidates) < len(full.candidates)
    sel = client.plan(scene, candidates="solutions")
    assert [c.mode for c in sel.candidates] == [d["mode"] for d in short.candidates]
    assert sel.best is not None and sel.best.mode == full.best["mode"]


def test_fixed_mode_request_lists_its_mode_only_when_it_solves(client: PlannerClient) -> None:
    scene = load_scene("cube-palm")
    solving = client.plan_reply(scene).best["mode"]
    assert len(client.plan_reply(scene, mode=solving, candidates="solutions").candidates) == 1
    other = "ffff" if solving != "ffff" else "sfff"
    full = client.plan_reply(scene, mode=other)
    assert full.candidates[0]["status"] != "solution"  # ffff cannot move the goal
    assert client.plan_reply(scene, mode=other, candidates="solutions").candidates == []


def test_bad_choice_is_an_error_reply_naming_the_field_and_the_server_goes_on(
    client: PlannerClient,
) -> None:
    request = PlanRequest(
        request_id="bad-candidates-1",
        scene=scene_to_dict(load_scene("cube-palm")),
        options={"candidates": "some"},
    )
    with pytest.raises(MessageError, match="options.candidates"):
        client.request("plan", request, type(client.plan_reply(load_scene("cube-palm"))))
    payload = (
        b'{"schema":"sharedgrasp.plan_request.v1","request_id":"bad-candidates-2",'
        b'"scene":' + _json(scene_to_dict(load_scene("cube-palm"))) + b","
        b'"options":{"candidates":"some"}}'
    )
    with pytest.raises(RemoteBadRequestError, match="options.candidates"):
        client.request_raw("plan", payload, type(client.plan_reply(load_scene("cube-palm"))))
    assert client.plan_reply(load_scene("cube-palm")).best is not None  # still serving


def test_decoding_a_request_checks_the_choice() -> None:
    doc = {
        "schema": "sharedgrasp.plan_request.v1",
        "request_id": "r-1",
        "scene": scene_to_dict(load_scene("cube-palm")),
        "options": {"candidates": "all"},
    }
    assert decode(doc, PlanRequest).option("candidates") == "all"
    with pytest.raises(MessageError, match="options.candidates"):
        decode({**doc, "options": {"candidates": 3}}, PlanRequest)


def test_local_ask_honours_the_choice() -> None:
    scene = scene_to_dict(load_scene("cube-palm-rough"))
    planner = LocalPlanner()
    full = ask(planner, PlanRequest(request_id="l-1", scene=scene))
    short = ask(
        planner, PlanRequest(request_id="l-2", scene=scene, options={"candidates": "solutions"})
    )
    assert _same(short.best, full.best)
    assert _same(short.candidates, _solution_docs(full.candidates))
    assert len(short.candidates) == 2


def _loop(planner, **kwargs) -> PlannerInTheLoop:
    task = get_task("pivot-slide")
    return PlannerInTheLoop(SharedGraspEnv(task.scene, task.name), planner, **kwargs)


def test_loop_asks_for_solutions_unless_it_logs_or_a_mode_is_fixed(tmp_path: Path) -> None:
    planner = LocalPlanner()
    plain = _loop(planner)
    assert plain._candidates() == "solutions"
    assert _loop(planner, reply_candidates="all")._candidates() == "all"
    assert _loop(planner, mode="sfff")._candidates() == "all"
    logged = _loop(planner, logger=EpisodeLogger(tmp_path / "e.mcap"))
    assert logged._candidates() == "all"
    logged.logger.close()
    with pytest.raises(ValueError, match="reply_candidates"):
        _loop(planner, reply_candidates="best")  # type: ignore[arg-type]


def test_loop_acts_alike_with_either_choice(server: PlannerServer) -> None:
    """The loop reads only the best: the same actions and observations either way."""
    runs = []
    for choice in ("all", "solutions"):
        with client_for(server) as planner:
            # a generous deadline: a late answer would be a safe stop, not the plan compared
            loop = _loop(planner, reply_candidates=choice, planner_deadline_s=servers.TIMEOUT_S)
            obs, _ = loop.reset(seed=0)
            trace, asked = [obs], 0
            for _ in range(6):
                obs, _, _, _, info = loop.step()
                trace.append(obs)
                assert info["safe_stop"] is None
                if info["request"] is None:  # a period holding the last plan
                    continue
                asked += 1
                wanted = None if choice == "all" else {"candidates": "solutions"}
                assert info["request"].options == wanted
                listed = [d["status"] for d in info["reply"].candidates]
                assert ("solution" in listed) and (choice == "all") == (len(set(listed)) > 1)
            assert asked >= 1
            runs.append(trace)
            loop.close()
    for a, b in zip(*runs, strict=True):  # round-off apart at most (see ROUND_OFF)
        assert a.keys() == b.keys()
        for k in a:
            np.testing.assert_allclose(a[k], b[k], rtol=1e-6, atol=1e-9, err_msg=k)


def _json(doc: dict) -> bytes:
    import json

    return json.dumps(doc, separators=(",", ":")).encode()


@pytest.mark.parametrize("name", SCENES)
@pytest.mark.parametrize("first", ["solutions", "candidates"])
def test_solutions_built_alone_are_the_objects_of_the_candidates(name: str, first: str) -> None:
    """A batched selection builds its solutions without the other candidates; whichever is
    read first, the two lists share their objects and agree with a fresh selection's."""
    clear_caches()
    reference = LocalPlanner().plan(load_scene(name))
    expected = [c.to_dict() for c in reference.candidates if c.status == Status.SOLUTION]
    clear_caches()
    sel = LocalPlanner().plan(load_scene(name))
    if first == "solutions":
        assert "candidates" not in sel.__dict__  # lazy: nothing else built yet
        solutions = sel.solutions
        assert "candidates" not in sel.__dict__
        candidates = sel.candidates
    else:
        candidates = sel.candidates
        solutions = sel.solutions
    assert _same([c.to_dict() for c in solutions], expected)  # two plannings: ROUND_OFF
    assert all(a is b for a, b in zip(solutions, candidates, strict=False))
    assert sel.best is solutions[0] and sel.solutions is solutions
