"""The replan caches of Algorithm 1 never give a stale answer.

Two caches (planner_service/core/wrench_stamping.py):

* the stamps of a goal kept on a :class:`ModeAnalysis` (the same request again skips
  the stamping and the choice of force): keyed on the goal's exact bytes, bounded by
  ``STAMP_CACHE_SIZE``;
* the hand group kept across pose changes (a replan after the hand moved enumerates the
  environment group only): keyed on the hand rows' exact bytes, met twice before it is
  kept.

Each answer after a cached request is compared, bit for bit, with the answer computed
with every cache cleared; where the request changed, the test also checks that the
answer did change (so a stale answer would fail it) or checks a value worked out by
hand (``|η_af| = K_F``).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from strategies import exact_bits

from planner_service.core.contacts import ContactSystem
from planner_service.core.modes import _GROUP_CACHE, GROUP_CACHE_SIZE, ModeSpace
from planner_service.core.planner import _scaled_goal, select
from planner_service.core.scene import Goal, example_names, load_scene
from planner_service.core.wrench_stamping import (
    HANDS_SEEN_ONCE,
    STAMP_CACHE_SIZE,
    ModeAnalysis,
    clear_caches,
    kept_hand_group,
    shared_grasping_control,
)


def _cold(scene, goal=None, **overrides):
    """``select`` with every cache cleared before and after: nothing reused."""
    clear_caches()
    try:
        return exact_bits(select(scene, goal, **overrides).to_dict())
    finally:
        clear_caches()


def _moved(scene, dx):
    """``scene`` with the hand moved by ``dx`` along x and turned by ``10 dx`` rad: new
    environment rows in H, the same hand rows."""
    x, y = scene.hand.position
    hand = dataclasses.replace(scene.hand, position=(x + dx, y), angle=scene.hand.angle + 10 * dx)
    return dataclasses.replace(scene, hand=hand)


def _with_friction(scene, group, mu):
    """``scene`` with every contact of ``group`` ("environment" or "hand_contacts") at ``mu``."""
    contacts = tuple(dataclasses.replace(c, friction=mu) for c in getattr(scene, group))
    return dataclasses.replace(scene, **{group: contacts})


def _statuses(doc):
    return [(c["mode"], c["status"]) for c in doc["candidates"]]


@pytest.mark.parametrize("name", example_names())
def test_the_same_request_again_gives_the_fresh_answer(name):
    scene = load_scene(name)
    fresh = _cold(scene)
    docs = [exact_bits(select(scene).to_dict()) for _ in range(4)]  # one pass, kept, cached x2
    assert all(d == fresh for d in docs)


def test_a_goal_changed_in_place_is_not_answered_from_the_cache():
    # The caller's own arrays, changed in place between two calls on one analysis: the
    # key is the goal's bytes at the call, not the array object.
    scene = load_scene("cube-palm")
    L = scene.characteristic_length
    analysis = ModeAnalysis(ModeSpace(ContactSystem.from_scene(scene)))
    G, b = _scaled_goal(scene.goal, L)
    first = exact_bits(shared_grasping_control(analysis, G, b, 1.0, "s").to_dict())
    # The hand's x velocity and turn rate fixed instead (as many rows as the scene's goal).
    other = Goal(G=((0.0, 0.0, 0.0, 1.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0, 0.0, 1.0)), b=(0.05, 0.0))
    G2, b2 = _scaled_goal(other, L)
    G[...] = G2
    b[...] = b2
    again = exact_bits(shared_grasping_control(analysis, G, b, 1.0, "s").to_dict())
    clear_caches()
    fresh_analysis = ModeAnalysis(ModeSpace(ContactSystem.from_scene(scene)))
    G3, b3 = _scaled_goal(other, L)
    fresh = exact_bits(shared_grasping_control(fresh_analysis, G3, b3, 1.0, "s").to_dict())
    assert again == fresh
    assert _statuses(again) != _statuses(first)  # the cached answer would have failed


@pytest.mark.parametrize("group", ["environment", "hand_contacts"])
def test_a_changed_friction_after_cached_requests_gives_the_fresh_answer(group):
    scene = load_scene("cube-palm")
    for _ in range(3):  # one pass, kept, cached stamps
        select(scene)
    changed = _with_friction(scene, group, 0.05)
    doc = exact_bits(select(changed).to_dict())
    assert doc == _cold(changed)
    assert doc != _cold(scene)  # the stale answer would have failed


def test_the_force_magnitude_is_applied_to_cached_stamps():
    # K_F is not part of the stamps' key: only the candidates' η_af = −K_F a depend on it,
    # and they are built for each request. |a| = 1, so |η_af| = K_F.
    scene = load_scene("cube-palm")
    for _ in range(3):
        select(scene)
    for kf in (0.5, 7.25):
        sel = select(scene, force_magnitude=kf)
        assert sel.best is not None and sel.best.hfvc.n_af >= 1
        assert np.linalg.norm(sel.best.hfvc.eta_af) == pytest.approx(kf, rel=1e-12)
        assert exact_bits(sel.to_dict()) == _cold(scene, force_magnitude=kf)


def test_the_stamp_cache_is_bounded_and_forgets_the_oldest_goal():
    scene = load_scene("cube-palm")
    L = scene.characteristic_length
    clear_caches()
    analysis = ModeAnalysis(ModeSpace(ContactSystem.from_scene(scene)))
    goals = [
        Goal(G=((1.0, 0.0, 0.0435, 0.0, 0.0, 0.0),), b=(-0.01 * (k + 1),))
        for k in range(STAMP_CACHE_SIZE + 3)
    ]
    docs = []
    for goal in goals:
        G, b = _scaled_goal(goal, L)
        docs.append(exact_bits(shared_grasping_control(analysis, G, b, 1.0, "s").to_dict()))
    assert len(analysis._stamp_cache) == STAMP_CACHE_SIZE
    G, b = _scaled_goal(goals[0], L)  # forgotten: computed again
    assert exact_bits(shared_grasping_control(analysis, G, b, 1.0, "s").to_dict()) == docs[0]
    for goal, doc in zip(goals, docs, strict=True):
        G, b = _scaled_goal(goal, L)
        fresh = ModeAnalysis(ModeSpace(ContactSystem.from_scene(scene)))
        assert exact_bits(shared_grasping_control(fresh, G, b, 1.0, "s").to_dict()) == doc


@pytest.mark.parametrize("name", example_names())
def test_a_replan_after_a_pose_change_reuses_the_hand_group(name):
    scene = load_scene(name)
    moved = [_moved(scene, 0.0003 * k) for k in range(1, 5)]
    expected = [_cold(m) for m in moved]
    system = ContactSystem.from_scene(scene)
    hand_key = (
        system.n_hand,
        system.hand_normal.tobytes(),
        system.hand_tangent.tobytes(),
        system.hand_edges.tobytes(),
    )
    select(scene)  # the hand rows are met once
    assert hand_key in HANDS_SEEN_ONCE and hand_key not in _GROUP_CACHE
    docs = [exact_bits(select(m).to_dict()) for m in moved]  # kept from the first move on
    assert hand_key in _GROUP_CACHE
    assert docs == expected
    assert docs[0] != docs[-1] or name.startswith("finger")  # the poses do matter
    # A new hand friction: other hand rows, computed afresh (and met once).
    changed = _with_friction(_moved(scene, 0.002), "hand_contacts", 0.3)
    assert exact_bits(select(changed).to_dict()) == _cold(changed)


def test_kept_hand_group_is_the_group_of_the_very_rows_and_bounded():
    clear_caches()
    scene = load_scene("cube-palm")
    systems = [
        ContactSystem.from_scene(_with_friction(scene, "hand_contacts", 0.5 + 0.01 * k))
        for k in range(GROUP_CACHE_SIZE + 5)
    ]
    assert all(kept_hand_group(s) is None for s in systems)  # each met once
    assert len(HANDS_SEEN_ONCE) == GROUP_CACHE_SIZE
    last = systems[-1]
    group = kept_hand_group(last)  # met twice: built and kept
    assert group is not None and group is kept_hand_group(last)
    built = ModeSpace(last).hand
    assert group.modes == built.modes
    assert np.array_equal(group.wrench_cones.packed.rays, built.wrench_cones.packed.rays)
    assert kept_hand_group(systems[0]) is None  # forgotten (bounded), met once again
    clear_caches()
