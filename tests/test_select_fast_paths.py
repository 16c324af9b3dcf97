"""The short cuts of a cold ``select`` give the answers of the general paths, bit for bit.

A contact system from its constructors (rows known to be contiguous float64 of the right
shapes: ``ContactSystem.rows_checked``) skips the checks a system built field by field
goes through; the scaled goal of a :class:`Goal`, the force command ``η_af = −K_F a``
entry by entry and the shared scaling matrices of :class:`Hfvc` replace a few small
array operations. Each is compared here with the general path on the same numbers, and
with values worked out by hand.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from strategies import exact_bits

from planner_service.core.cones import circular_distance
from planner_service.core.contacts import ContactSystem
from planner_service.core.hfvc import Hfvc
from planner_service.core.modes import MAX_CONTACTS_PER_GROUP, ModeSpace
from planner_service.core.planner import _scaled_goal
from planner_service.core.scene import Goal, example_names, load_scene
from planner_service.core.wrench_stamping import (
    ModeAnalysis,
    _force_command,
    clear_caches,
    scaled_goal,
    shared_grasping_control,
)


def _field_by_field(s: ContactSystem) -> ContactSystem:
    """The same numbers as ``s``, as Fortran-ordered copies and nested lists."""
    return ContactSystem(
        np.asfortranarray(s.env_normal),
        s.env_tangent.tolist(),
        np.asfortranarray(s.hand_normal),
        s.hand_tangent.tolist(),
        s.env_edges.tolist(),
        np.asfortranarray(s.hand_edges),
        s.characteristic_length,
    )


def _bits(x: float) -> str:
    return float(x).hex()


def test_rows_checked_only_for_constructed_systems():
    s = ContactSystem.from_scene(load_scene("cube-palm"))
    assert s.rows_checked
    assert not _field_by_field(s).rows_checked
    assert not dataclasses.replace(s).rows_checked  # a copy through __init__
    k = MAX_CONTACTS_PER_GROUP + 1
    big = ContactSystem.from_arrays(
        np.zeros(2), 0.0, np.c_[np.arange(k) * 0.01, np.zeros(k)], np.tile([0.0, 1.0], (k, 1)),
        np.full(k, 0.5), np.zeros((1, 2)), np.array([[0.0, -1.0]]), np.ones(1),
    )  # fmt: skip
    assert not big.rows_checked  # too many contacts: ModeSpace checks (and refuses) them


@pytest.mark.parametrize("name", example_names())
def test_checked_and_general_systems_plan_the_same(name):
    scene = load_scene(name)
    G, b = scaled_goal(scene.goal.G_array, scene.goal.b_array, scene.characteristic_length)
    answers = []
    for build in (lambda s: s, _field_by_field):
        clear_caches()  # no group shared between the two systems
        space = ModeSpace(build(ContactSystem.from_scene(scene)))
        sel = shared_grasping_control(ModeAnalysis(space), G, b, scene.force_magnitude)
        answers.append(
            (
                space.modes,
                [np.asarray(space.env.wrench_cones.packed.rays).tobytes()],
                [(c.mode, str(c.status), _bits(c.phi_g), _bits(c.psi)) for c in sel.candidates],
                None if sel.best is None else sel.best.hfvc.to_dict(),
            )
        )
    assert answers[0] == answers[1]


def test_scaled_goal_of_a_goal_by_hand():
    # L = 0.5: the angular columns (2 and 5) are divided by L, the others kept, signs of
    # zero included.
    goal = Goal(
        G=((1.0, -0.0, 2.0, 0.0, 3.0, -3.0), (0.0, 1.0, -0.0, 0.0, 0.0, 1.0)), b=(0.1, -0.2)
    )
    G, b = _scaled_goal(goal, 0.5)
    expected = [[1.0, -0.0, 4.0, 0.0, 3.0, -6.0], [0.0, 1.0, -0.0, 0.0, 0.0, 2.0]]
    assert [[_bits(v) for v in row] for row in G.tolist()] == [
        [_bits(v) for v in row] for row in expected
    ]
    assert b.tolist() == [0.1, -0.2]
    G2, b2 = scaled_goal(goal.G_array, goal.b_array, 0.5)
    assert G.tobytes() == G2.tobytes() and b.tobytes() == b2.tobytes()


def _direction(angle: float, dimension: int) -> np.ndarray:
    """The unit force direction as the array the command was once built from."""
    if dimension == 1:
        return np.array([1.0 if circular_distance(angle, 0.0) < 0.5 * math.pi else -1.0])
    return np.array([math.cos(angle), math.sin(angle)])


@pytest.mark.parametrize("dimension", [1, 2])
def test_force_command_is_minus_kf_times_the_direction(dimension):
    K = 7.5
    for angle in np.linspace(0.0, 2 * math.pi, 37).tolist():
        got = _force_command(angle, dimension, K)
        assert [_bits(v) for v in got] == [_bits(v) for v in (-K * _direction(angle, dimension))]
    # By hand: along 0 the command pushes with K_F against the direction; in R^1 the
    # directions nearer π than 0 are −1.
    assert _force_command(0.0, 2, K) == [-K, -0.0]
    assert _force_command(0.25 * math.pi, 1, K) == [-K]
    assert _force_command(0.75 * math.pi, 1, K) == [K]


def test_hfvc_rows_are_fresh_arrays_of_r_d():
    # L = 0.2: velocity rows R[n_af:] diag(1, 1, L), force rows R[:n_af] diag(1, 1, 1/L),
    # for an orthonormal R turning about the y axis (so both scalings show).
    c, s = math.cos(0.3), math.sin(0.3)
    R = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    a = Hfvc.from_scaled(R, 1, [0.1, 0.2], [-3.0], 0.2)
    b = Hfvc.from_scaled(R, 1, [0.1, 0.2], [-3.0], 0.2)
    assert np.allclose(a.force_rows, [[c, 0.0, s / 0.2]], rtol=0, atol=1e-15)
    assert np.allclose(a.velocity_rows, [[0.0, 1.0, 0.0], [-s, 0.0, 0.2 * c]], rtol=0, atol=1e-15)
    a.velocity_rows[1, 2] = 99.0  # an HFVC's arrays are its own
    a.force_rows[0, 2] = 99.0
    assert math.isclose(b.velocity_rows[1, 2], 0.2 * c, abs_tol=1e-15)
    assert math.isclose(b.force_rows[0, 2], s / 0.2, abs_tol=1e-15)
    fresh = Hfvc.from_scaled(R, 1, [0.1, 0.2], [-3.0], 0.2)
    assert math.isclose(fresh.velocity_rows[1, 2], 0.2 * c, abs_tol=1e-15)


def test_threads_planning_at_once_get_the_sequential_answers():
    # The replan caches (groups, their analyses, scenes) are shared by the service's
    # planner threads: more distinct hand poses than the caches keep, planned by four
    # threads switching as often as the interpreter allows, give the answers of one
    # thread, and no cache operation fails. (Within round-off, not bit for bit: the
    # process may switch from interpreted to compiled kernels in between, and the two
    # tiers differ in the last bits.)
    import sys
    from concurrent.futures import ThreadPoolExecutor

    from planner_service.core.modes import GROUP_CACHE_SIZE
    from planner_service.core.planner import select
    from planner_service.core.scene import scene_from_dict, scene_to_dict

    def moved(k: int):
        d = scene_to_dict(load_scene("finger-pivot"))
        d["hand"]["position"] = [d["hand"]["position"][0] + 1e-4 * k, d["hand"]["position"][1]]
        d["hand"]["angle"] += 1e-3 * k
        return scene_from_dict(d)

    scenes = [moved(k) for k in range(GROUP_CACHE_SIZE + 8)]

    def answer(scene):
        sel = select(scene)
        best = sel.best
        assert best is not None
        statuses = [(c.mode, str(c.status)) for c in sel.candidates]
        numbers = [best.psi, *best.hfvc.R_a.ravel(), *best.hfvc.omega_av, *best.hfvc.eta_af]
        return best.mode, statuses, np.array(numbers)

    clear_caches()
    expected = [answer(s) for s in scenes]
    clear_caches()
    interval = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)
    try:
        with ThreadPoolExecutor(max_workers=4) as pool:
            got = list(pool.map(answer, scenes + scenes[::-1]))
    finally:
        sys.setswitchinterval(interval)
    for (mode, statuses, numbers), (mode_0, statuses_0, numbers_0) in zip(
        got, expected + expected[::-1], strict=True
    ):
        assert (mode, statuses) == (mode_0, statuses_0)
        assert np.allclose(numbers, numbers_0, rtol=1e-9, atol=1e-12)


def _goals(scene, rng):
    """The scene's goal, three random goals of 1-3 rows and one of 4 rows (beyond the
    compiled reachability test: the general path decides it per mode)."""
    yield scene.goal
    for rows in (1, 2, 3, 4):
        G = rng.normal(size=(rows, 6)).round(3)
        b = rng.normal(0.0, 0.1, size=rows).round(3)
        yield Goal(G=tuple(map(tuple, G.tolist())), b=tuple(b.tolist()))


@pytest.mark.parametrize("name", example_names())
def test_first_second_and_later_requests_plan_the_same(name):
    # A geometry seen for the first time is planned in one compiled pass that keeps
    # nothing (select_in_one_pass); the second request builds and keeps its analysis;
    # the third reuses it. All three, and Algorithm 1 on a freshly built analysis, give
    # the same document bit for bit; a goal of more than 3 rows never takes the one pass.
    from planner_service.core.batch import MAX_KERNEL_GOAL_ROWS
    from planner_service.core.planner import _geometry_key, select
    from planner_service.core.wrench_stamping import SCENE_ANALYSES, SEEN_ONCE

    scene = load_scene(name)
    key = _geometry_key(scene, scene.characteristic_length)
    rng = np.random.default_rng(7)
    for goal in _goals(scene, rng):
        clear_caches()
        docs = []
        first = select(scene, goal)
        one_pass = len(goal.G) <= MAX_KERNEL_GOAL_ROWS
        assert (key in SEEN_ONCE) == one_pass
        assert (key in SCENE_ANALYSES) == (not one_pass)
        docs.append(exact_bits(first.to_dict()))
        second = select(scene, goal)
        assert key in SCENE_ANALYSES  # kept from the second request on
        docs.append(exact_bits(second.to_dict()))
        docs.append(exact_bits(select(scene, goal).to_dict()))
        clear_caches()
        G, b = scaled_goal(goal.G_array, goal.b_array, scene.characteristic_length)
        fresh = shared_grasping_control(
            ModeAnalysis(ModeSpace(ContactSystem.from_scene(scene))),
            G,
            b,
            scene.force_magnitude,
            scene.name,
        )
        docs.append(exact_bits(fresh.to_dict()))
        assert docs[0] == docs[1] == docs[2] == docs[3]
        assert (first.best is None) == (fresh.best is None)


def test_warm_up_loads_both_paths_of_algorithm_1():
    # A long-running planner warms up before its first request: the one compiled pass
    # (a geometry seen first), the kernel-by-kernel path (a kept analysis) and the one
    # pass with a kept hand group all ran, so none is loaded inside a control period.
    from planner_service.core import _jit, batch, wrench_stamping
    from planner_service.core.local import LocalPlanner

    clear_caches()
    LocalPlanner().warm_up()
    if _jit._POLICY == "off":  # PLANNER_SERVICE_JIT=off: nothing to load
        assert not _jit.is_compiled()
        return
    assert _jit.is_compiled()
    assert wrench_stamping._select_pass.signatures  # the one pass, compiled
    assert wrench_stamping._select_pass_hand.signatures  # the one pass, hand group kept
    assert batch._stamp_modes_flat.signatures  # the kernel-by-kernel path


def test_candidates_made_without_init_are_those_init_makes():
    # Algorithm 1 makes its candidates by writing the fields straight into the object
    # (_new_candidate): the same fields, repr, document and pickle as Candidate(...).
    import pickle

    from planner_service.core.wrench_stamping import Candidate, Status, _new_candidate

    hfvc = Hfvc.from_scaled(np.eye(3), 1, [0.1, 0.0], [-15.0], 0.1)
    for args in (
        ("ssff", Status.F_INFEASIBLE, 0.0),
        ("sfff", Status.GOAL_UNREACHABLE, 0.07),
        ("slff", Status.SOLUTION, 0.069, math.inf, 0.069, hfvc),
    ):
        made, init = _new_candidate(*args), Candidate(*args)
        assert type(made) is Candidate
        assert made.__dict__ == init.__dict__
        assert repr(made) == repr(init)
        assert made.to_dict() == init.to_dict()
        assert pickle.loads(pickle.dumps(made)).to_dict() == init.to_dict()
        with pytest.raises(dataclasses.FrozenInstanceError):
            made.psi = 1.0  # type: ignore[misc]
