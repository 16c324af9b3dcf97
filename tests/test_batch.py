"""The batched Algorithm 1 (planner_service.core.batch) against the per-mode path, and
the replan cache against cold plans.

The batched pass (:func:`shared_grasping_control`) must give, mode by mode, exactly
what Procedure WrenchStamping of that one mode gives (:func:`wrench_stamping`), and the
selection must be those candidates sorted as documented (solutions by decreasing Ψ,
then the others by decreasing Φ_g, ties in mode order). A plan that reuses cached
groups after a pose change must equal, bit for bit, a plan made with empty caches.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from strategies import contact_group, core_system, hand_pose_st

from planner_service.core._jit import compile_kernels
from planner_service.core.contacts import ContactSystem
from planner_service.core.modes import GroupModes, ModeSpace
from planner_service.core.planner import select
from planner_service.core.scene import example_names, load_scene, scene_from_dict, scene_to_dict
from planner_service.core.wrench_stamping import (
    Candidate,
    ModeAnalysis,
    Selection,
    Status,
    clear_caches,
    scaled_goal,
    shared_grasping_control,
    wrench_stamping,
)


@pytest.fixture(autouse=True, scope="module")
def _one_kernel_tier():
    """These tests compare two paths bit for bit, so both must run in one kernel tier. A
    lazy process switches from the interpreted to the compiled kernels once its
    interpreted kernel time passes COMPILE_AFTER_SECONDS (planner_service/core/_jit.py),
    possibly between the two halves of a comparison, and the tiers may differ in the last
    bit (cube-palm-narrow's R_a). Switch before the first test: a no-op when already
    compiled, and under PLANNER_SERVICE_JIT=off, which stays interpreted throughout.
    (The tiers are compared with each other by
    test_interpreted_kernels_answer_as_the_compiled_ones.)"""
    compile_kernels()


def same_float(a: float, b: float) -> bool:
    """Bit-for-bit equality of two floats (inf == inf; no NaN expected)."""
    return np.float64(a).tobytes() == np.float64(b).tobytes()


def assert_same_candidate(a: Candidate, b: Candidate) -> None:
    assert a.mode == b.mode
    assert a.status == b.status, a.mode
    for f in ("phi_g", "phi_c", "psi"):
        assert same_float(getattr(a, f), getattr(b, f)), (a.mode, f)
    assert (a.hfvc is None) == (b.hfvc is None), a.mode
    if a.hfvc is not None:
        assert a.hfvc.n_af == b.hfvc.n_af
        for f in ("R_a", "velocity_rows", "omega_av", "force_rows", "eta_af"):
            x, y = getattr(a.hfvc, f), getattr(b.hfvc, f)
            assert x.shape == y.shape and x.tobytes() == y.tobytes(), (a.mode, f)


def assert_same_selection(a: Selection, b: Selection) -> None:
    assert a.scene == b.scene
    assert [c.mode for c in a.candidates] == [c.mode for c in b.candidates]
    for x, y in zip(a.candidates, b.candidates, strict=True):
        assert_same_candidate(x, y)
    assert (a.best is None) == (b.best is None)
    if a.best is not None:
        assert_same_candidate(a.best, b.best)
        assert any(c is a.best for c in a.candidates)  # best is one of the candidates


def check_batched_equals_per_mode(analysis: ModeAnalysis, G, b, kf: float) -> Selection:
    sel = shared_grasping_control(analysis, G, b, kf, "s")
    per_mode = {
        m: wrench_stamping(analysis, m, G, b, kf)
        if m in set(analysis.f_feasible)
        else Candidate(m, Status.F_INFEASIBLE, 0.0)
        for m in analysis.space.modes
    }
    by_mode = {c.mode: c for c in sel.candidates}
    assert set(by_mode) == set(analysis.space.modes)
    for m, c in per_mode.items():
        assert_same_candidate(by_mode[m], c)
    # The documented order, rebuilt from the per-mode candidates with Python's stable sort.
    index = {m: i for i, m in enumerate(analysis.space.modes)}
    expected = sorted(
        per_mode.values(),
        key=lambda c: (c.status != Status.SOLUTION, -c.psi, -c.phi_g, index[c.mode]),
    )
    assert [c.mode for c in sel.candidates] == [c.mode for c in expected]
    best = next((c for c in expected if c.status == Status.SOLUTION and c.psi > 0), None)
    assert (sel.best is None) == (best is None)
    if best is not None:
        assert sel.best.mode == best.mode
    return sel


@pytest.mark.parametrize("name", example_names())
def test_batched_equals_per_mode_on_bundled_scenes(name):
    scene = load_scene(name)
    a = select(scene)  # through the planner entry point
    analysis = ModeAnalysis(ModeSpace(ContactSystem.from_scene(scene)))
    G, b = scaled_goal(scene.goal.G_array, scene.goal.b_array, scene.characteristic_length)
    sel = check_batched_equals_per_mode(analysis, G, b, scene.force_magnitude)
    assert [c.mode for c in a.candidates] == [c.mode for c in sel.candidates]
    for x, y in zip(a.candidates, sel.candidates, strict=True):
        assert_same_candidate(x, y)
    assert a.best is not None  # every bundled scene has a solution


goal_rows = st.integers(1, 4).flatmap(
    lambda k: st.tuples(
        st.lists(
            st.lists(st.integers(-2, 2).map(float), min_size=6, max_size=6),
            min_size=k,
            max_size=k,
        ),
        st.lists(st.integers(-3, 3).map(lambda i: 0.1 * i), min_size=k, max_size=k),
    )
)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    env=contact_group(1, 3),
    hand=contact_group(1, 2),
    pose=hand_pose_st,
    goal=goal_rows,
    kf=st.sampled_from([1.0, 15.0]),
)
def test_batched_equals_per_mode_on_random_scenes(env, hand, pose, goal, kf):
    system = core_system(env, hand, pose)
    G, b = scaled_goal(np.array(goal[0]), np.array(goal[1]), system.characteristic_length)
    check_batched_equals_per_mode(ModeAnalysis(ModeSpace(system)), G, b, kf)


def test_lazy_candidates_pickle_and_repeat():
    import pickle

    scene = load_scene("cube-palm")
    sel = select(scene)
    copy = pickle.loads(pickle.dumps(sel))
    assert_same_selection(copy, sel)
    assert sel.candidates is sel.candidates  # built once


def _moved(scene, dx: float, dangle: float):
    d = scene_to_dict(scene)
    d["hand"]["position"] = [d["hand"]["position"][0] + dx, d["hand"]["position"][1]]
    d["hand"]["angle"] = d["hand"]["angle"] + dangle
    return scene_from_dict(d)


@pytest.mark.parametrize("name", example_names())
def test_replan_after_pose_change_equals_cold_plan(name):
    scene = load_scene(name)
    moved = _moved(scene, 0.01, 0.05)
    clear_caches()
    cold = select(moved)
    clear_caches()
    select(scene)  # warms the caches with the old pose
    warm = select(moved)  # same contacts and μ: the hand group is reused
    assert_same_selection(warm, cold)
    again = select(moved)  # same everything: the analysis is reused too
    assert_same_selection(again, cold)


def test_replan_cache_reuses_the_hand_group_and_keys_on_mu_and_contacts():
    scene = load_scene("cube-palm")
    clear_caches()
    a = ModeSpace(ContactSystem.from_scene(scene))
    b_space = ModeSpace(ContactSystem.from_scene(_moved(scene, 0.01, 0.05)))
    assert b_space.hand is a.hand  # the hand contacts in H did not move
    assert b_space.env is not a.env  # the environment rows in H did

    d = scene_to_dict(scene)
    d["contacts"]["hand"][0]["friction"] = 0.7  # a change of μ
    other_mu = scene_from_dict(d)
    d = scene_to_dict(scene)
    d["contacts"]["hand"] = d["contacts"]["hand"][:1]  # a change of the contact count
    fewer = scene_from_dict(d)
    for changed in (other_mu, fewer):
        space = ModeSpace(ContactSystem.from_scene(changed))
        assert space.hand is not a.hand
        warm = select(changed)
        clear_caches()
        cold = select(changed)
        assert_same_selection(warm, cold)
        select(scene)  # re-warm with the original contacts


def test_group_cache_is_bounded():
    from planner_service.core import modes

    clear_caches()
    rows = np.array([[0.0, 1.0, 0.0]])
    for k in range(modes.GROUP_CACHE_SIZE + 5):
        t = np.array([[-1.0, 0.0, 0.01 * k]])
        edges = np.array([[[0.6, 0.8, 0.0], [-0.6, 0.8, 0.0]]])
        GroupModes.cached(rows, t, edges)
    assert len(modes._GROUP_CACHE) == modes.GROUP_CACHE_SIZE


# Every answer of the bundled scenes: Algorithm 1, the mode table, WrenchStamping of
# each F-feasible mode, as JSON (floats written by repr, which round-trips exactly).
_ANSWERS = """
import json
from planner_service.core.planner import analyze, mode_table, select, stamp
from planner_service.core.scene import example_names, load_scene
out = {}
for name in example_names():
    s = load_scene(name)
    a = analyze(s)
    feasible = [m for m, f in zip(a.space.modes, a.arrays.feasible.tolist()) if f]
    out[name] = [select(s).to_dict(), mode_table(s).to_dict(), [stamp(s, m).to_dict() for m in feasible]]
from planner_service.core._jit import is_compiled
print(json.dumps({"compiled": is_compiled(), "answers": out}, default=repr))
"""


# Interpreted and compiled kernels sum some small matrix products in another order
# (numba's loops against numpy's BLAS), so a float of an answer may differ in its last
# bit: at most this many units in the last place of max(|x|, |y|, 1) (the hybrid
# servoing's R_a and velocity rows; a margin differs by a few ulps at most).
TIER_ULPS = 4


def _same_answers(x: object, y: object, path: str = "") -> None:
    """Assert ``x`` and ``y`` (decoded JSON answers) agree: every mode, status and count
    exactly, floats within :data:`TIER_ULPS`."""
    if isinstance(x, float) and isinstance(y, float):
        assert abs(x - y) <= TIER_ULPS * math.ulp(max(abs(x), abs(y), 1.0)), (path, x, y)
        return
    assert type(x) is type(y), (path, x, y)
    if isinstance(x, dict):
        assert isinstance(y, dict) and x.keys() == y.keys(), path
        for k in x:
            _same_answers(x[k], y[k], f"{path}.{k}")
        return
    if isinstance(x, list):
        assert isinstance(y, list) and len(x) == len(y), path
        for i, (p, q) in enumerate(zip(x, y, strict=True)):
            _same_answers(p, q, f"{path}[{i}]")
        return
    assert x == y, (path, x, y)


def test_interpreted_kernels_answer_as_the_compiled_ones():
    # A process runs its kernels interpreted until it compiles them
    # (planner_service/core/_jit.py): both tiers must give the same modes, statuses and
    # margins, floats to the last bit or within TIER_ULPS. Each tier in a process of its
    # own (PLANNER_SERVICE_JIT off and eager), whatever this process's policy.
    import json
    import os
    import subprocess
    import sys

    def answers(policy: str) -> tuple[bool, dict, str]:
        env = dict(os.environ, PLANNER_SERVICE_JIT=policy)
        text = subprocess.run(
            [sys.executable, "-c", _ANSWERS], env=env, capture_output=True, text=True, check=True
        ).stdout
        doc = json.loads(text)
        return doc["compiled"], doc["answers"], text

    interpreted_flag, a, text = answers("off")
    compiled_flag, b, _ = answers("eager")
    assert not interpreted_flag
    # NUMBA_DISABLE_JIT=1 runs the kernels as Python under every policy
    assert compiled_flag or os.environ.get("NUMBA_DISABLE_JIT", "0") != "0"
    assert set(a) == set(example_names())  # every bundled scene answered
    _same_answers(a, b)
    assert '"best"' in text  # the answers are there (not an empty run)


def test_contact_rows_are_the_array_formulas_bit_for_bit():
    # ContactSystem builds its rows on Python floats; the array formulas of
    # contacts.py (left_tangent, friction_edges, contact_screw) and planar.py
    # (adjoint, scale_wrench) must give the very same bits.
    from planner_service.core.contacts import contact_screw, friction_edges, left_tangent
    from planner_service.core.planar import adjoint, scale_wrench

    rng = np.random.default_rng(3)
    for k in range(40):
        d = scene_to_dict(load_scene(example_names()[k % len(example_names())]))
        d["hand"]["position"] = [float(x) for x in rng.normal(0.0, 0.05, 2)]
        d["hand"]["angle"] = float(rng.uniform(-3.0, 3.0))
        for group in ("environment", "hand"):
            for c in d["contacts"][group]:
                a = rng.uniform(0.0, 2 * np.pi)
                c["normal"] = [float(np.cos(a)), float(np.sin(a))]
                c["friction"] = float(rng.uniform(0.0, 2.0))
        scene = scene_from_dict(d)
        system = ContactSystem.from_scene(scene)
        L = scene.characteristic_length

        def rows(p, n, mu):
            left, right = friction_edges(n, mu)
            return [contact_screw(p, x) for x in (n, left_tangent(n), left, right)]

        ad = adjoint(np.asarray(scene.hand.position), scene.hand.angle)
        env = [
            scale_wrench(r @ ad, L)
            for r in rows(
                scene.environment_positions, scene.environment_normals, scene.environment_friction
            )
        ]
        hand = [
            scale_wrench(r, L)
            for r in rows(scene.hand_positions, scene.hand_normals, scene.hand_friction)
        ]
        expected = {
            "env_normal": env[0],
            "env_tangent": env[1],
            "env_edges": np.stack((env[2], env[3]), axis=1),
            "hand_normal": hand[0],
            "hand_tangent": hand[1],
            "hand_edges": -np.stack((hand[2], hand[3]), axis=1),
        }
        for field, want in expected.items():
            got = getattr(system, field)
            assert got.shape == want.shape and got.tobytes() == want.tobytes(), field


def test_same_geometry_reuses_the_analysis_and_any_bit_of_change_does_not():
    from planner_service.core.planner import analyze

    clear_caches()
    scene = load_scene("cube-palm")
    a = analyze(scene)
    assert analyze(load_scene("cube-palm")) is a  # equal geometry, another Scene object
    d = scene_to_dict(scene)
    d["contacts"]["environment"][0]["normal"] = [-0.0, 1.0]  # 0.0 == -0.0, other bits
    signed = scene_from_dict(d)
    assert analyze(signed) is not a
    assert analyze(scene, characteristic_length=0.2) is not a
    warm = select(signed)
    clear_caches()
    assert_same_selection(warm, select(signed))
