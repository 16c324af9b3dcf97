"""The request side's fast paths give what the plain paths give.

* A request decoded from bytes keeps its scene's checked ``SceneDoc``
  (``checked_scene_doc``): the very document ``msgspec.convert`` makes of its
  ``scene`` dict; a message built in Python has none.
* ``run_job`` with that document (the server's inline path) gives the result, and the
  error replies, of ``run_job`` building the scene from the dict; with a goal override
  it uses the dict (the document is the scene's without the override).
* ``encode(request, plain=True)`` of a ``scene_to_dict`` request gives the bytes of
  ``encode(request)``, and still refuses what ``encode`` refuses.
"""

from __future__ import annotations

import copy
import math
from typing import Any

import msgspec
import pytest

from planner_service.core.local import LocalPlanner
from planner_service.core.scene import SceneDoc, load_scene, scene_to_dict
from planner_service.service.messages import (
    MessageError,
    ModesRequest,
    PlanRequest,
    checked_scene_doc,
    decode,
    encode,
)
from planner_service.service.worker import run_job

SCENES = ("cube-palm", "finger-pivot", "step-crawl")
NO_KWARGS = {"mode": None, "characteristic_length": None, "force_magnitude": None}


@pytest.fixture(scope="module")
def planner() -> LocalPlanner:
    return LocalPlanner()


def _request(name: str, **changes: Any) -> PlanRequest:
    scene = scene_to_dict(load_scene(name))
    return PlanRequest(request_id=f"z-{name}", scene=scene, **changes)


@pytest.mark.parametrize("name", SCENES)
def test_decoded_request_keeps_the_checked_document_of_its_scene(name: str) -> None:
    request = _request(name, options={"candidates": "solutions"})
    assert checked_scene_doc(request) is None  # made in Python: never checked
    decoded = decode(encode(request), PlanRequest)
    doc = checked_scene_doc(decoded)
    assert type(doc) is SceneDoc
    assert doc == msgspec.convert(decoded.scene, SceneDoc)
    assert decoded == request  # the document is not a field: equality is unchanged
    modes = decode(encode(ModesRequest(request_id="m", scene=request.scene)), ModesRequest)
    assert checked_scene_doc(modes) == doc


@pytest.mark.parametrize("name", SCENES)
def test_run_job_from_the_checked_document_equals_run_job_from_the_dict(
    name: str, planner: LocalPlanner
) -> None:
    decoded = decode(encode(_request(name)), PlanRequest)
    doc = checked_scene_doc(decoded)
    for method, kwargs in (("plan", NO_KWARGS), ("modes", {})):
        plain = run_job(planner, method, decoded.scene, None, kwargs)
        fast = run_job(planner, method, decoded.scene, None, kwargs, scene_doc=doc)
        assert plain[0] == fast[0] == "ok"
        assert plain[1] == fast[1]


def test_a_goal_override_is_applied_whatever_the_document(planner: LocalPlanner) -> None:
    decoded = decode(encode(_request("cube-palm")), PlanRequest)
    doc = checked_scene_doc(decoded)
    goal = {"G": [[1.0, 0.0, 0.0]], "b": [0.05]}  # slide along x instead
    plain = run_job(planner, "plan", decoded.scene, goal, NO_KWARGS)
    fast = run_job(planner, "plan", decoded.scene, goal, NO_KWARGS, scene_doc=doc)
    unchanged = run_job(planner, "plan", decoded.scene, None, NO_KWARGS)
    assert plain == fast
    assert plain[1] != unchanged[1]  # the override changed the plan


def test_a_zero_normal_gets_the_same_error_on_both_paths(planner: LocalPlanner) -> None:
    request = _request("cube-palm")
    scene = copy.deepcopy(request.scene)
    scene["contacts"]["hand"][0]["normal"] = [0.0, 0.0]
    decoded = decode(encode(PlanRequest(request_id="z", scene=scene)), PlanRequest)
    doc = checked_scene_doc(decoded)
    assert doc is not None  # the declaration allows it: only the scene builder refuses it
    plain = run_job(planner, "plan", decoded.scene, None, NO_KWARGS)
    fast = run_job(planner, "plan", decoded.scene, None, NO_KWARGS, scene_doc=doc)
    assert plain == fast
    assert plain[:3] == ("error", "bad_request", "scene.contacts.hand[0].normal")


@pytest.mark.parametrize("name", SCENES)
def test_plain_request_encoding_gives_the_same_bytes(name: str) -> None:
    for options in (None, {"candidates": "solutions"}, {"mode": "ss", "candidates": "all"}):
        request = _request(name, options=options)
        assert encode(request, plain=True) == encode(request)


@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_plain_request_encoding_still_refuses_a_non_finite_number(bad: float) -> None:
    request = _request("cube-palm")
    scene = copy.deepcopy(request.scene)
    scene["contacts"]["environment"][0]["position"][0] = bad
    broken = PlanRequest(request_id="z", scene=scene)
    with pytest.raises(MessageError) as plain:
        encode(broken, plain=True)
    with pytest.raises(MessageError) as exact:
        encode(broken)
    assert str(plain.value) == str(exact.value)
