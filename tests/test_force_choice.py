"""The compiled choice of force (planner_service/core/force_choice.py; docs/method.md §7
steps 4–5) against an independent brute force, and on degenerate projections.

The brute force never looks at arcs: a direction ``u`` is in the projection
``P(C) = cone(P g_i)`` when it is a non-negative combination of one or two projected
generators (Carathéodory in R^2), and its angle to ``P(C)`` otherwise is the angle to the
nearest projected generator (the nearest point of an arc not containing ``u`` is an end,
and the ends are generator directions). ``Φ(θ) = min_k dist(θ, P(C_k))`` is then
maximized over a dense sampling of the goal's directions.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner_service.core import batch as B
from planner_service.core import force_choice as FC
from planner_service.core.cones import (
    TOL,
    AngularSet,
    angular_projection,
    circular_distance,
    cone_from_generators,
)
from planner_service.core.wrench_stamping import (
    ANGLE_TOL,
    choose_force_direction,
    control_margin,
)

#: Angle samples of the brute force; Φ is 1-Lipschitz in θ, so the sampled maximum is
#: within one step of the true one.
SAMPLES = 4096
STEP = 2 * math.pi / SAMPLES
#: Slack of the brute force's membership test (λ >= -MEMBER_EPS, unit generators) and
#: of comparing its Φ with the kernel's: round-off of 2x2 solves, far below STEP.
MEMBER_EPS = 1e-7
#: Projected generators shorter than this are the zero vector (they are O(1) or exact
#: cancellations ~1e-16).
ZERO_NORM = 1e-9

e1, e2, e3 = np.eye(3)


# ------------------------------------------------------------------ the brute force
def _units(g2: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(g2, axis=1)
    return g2[n > ZERO_NORM] / n[n > ZERO_NORM, None]


def _inside(g: np.ndarray, u: np.ndarray) -> np.ndarray:
    """(n,) whether each unit row of ``u`` is in cone(rows of ``g``, unit 2-vectors)."""
    inside = np.zeros(u.shape[0], bool)
    for i in range(g.shape[0]):
        cross = g[i, 0] * u[:, 1] - g[i, 1] * u[:, 0]
        inside |= (np.abs(cross) <= MEMBER_EPS) & (u @ g[i] > 0)
        for j in range(i + 1, g.shape[0]):
            det = g[i, 0] * g[j, 1] - g[i, 1] * g[j, 0]
            if abs(det) <= 1e-12:
                continue
            li = (u[:, 0] * g[j, 1] - u[:, 1] * g[j, 0]) / det
            lj = (g[i, 0] * u[:, 1] - g[i, 1] * u[:, 0]) / det
            inside |= (li >= -MEMBER_EPS) & (lj >= -MEMBER_EPS)
    return inside


def _dist(g: np.ndarray, u: np.ndarray) -> np.ndarray:
    """(n,) angle from each unit row of ``u`` to cone(g) (g: non-empty unit rows)."""
    angles = np.arccos(np.clip(u @ g.T, -1.0, 1.0)).min(axis=1)
    return np.where(_inside(g, u), 0.0, angles)


def _projected(generators: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """Unit projected generators as 2-vectors (R^1 embedded as the x-axis)."""
    g = np.asarray(generators, float).reshape(-1, 3) @ rows.T
    if rows.shape[0] == 1:
        g = np.hstack((g, np.zeros((g.shape[0], 1))))
    return _units(g)


def _unit(theta):
    theta = np.atleast_1d(np.asarray(theta, float))
    return np.stack((np.cos(theta), np.sin(theta)), axis=1)


def brute_force(goal: np.ndarray, others: list[np.ndarray], d: int):
    """(max sampled Φ over the goal's directions, Φ as a function) for unit projected
    generators ``goal`` (non-empty) and ``others`` (empty ones exclude nothing)."""
    others = [o for o in others if o.shape[0]]

    def phi(u):
        if not others:
            return np.full(u.shape[0], np.inf)
        return np.min([_dist(o, u) for o in others], axis=0)

    if d == 1:
        thetas = np.array([0.0, math.pi])
    else:  # the grid and the goal's generator directions (a ray has no grid point)
        thetas = np.concatenate(
            (np.arange(SAMPLES) * STEP, np.arctan2(goal[:, 1], goal[:, 0]) % (2 * math.pi))
        )
    u = _unit(thetas)
    u = u[_inside(goal, u)]
    return float(phi(u).max()) if u.shape[0] else -np.inf, phi


def check_choice(found, angle, phi_c, goal, others, d):
    """The kernel's answer against the brute force of the same projections."""
    best, phi = brute_force(goal, others, d)
    if not any(o.shape[0] for o in others):
        assert found and phi_c == math.inf
        assert _inside(goal, _unit(angle))[0]
        return
    if not found:
        assert best <= MEMBER_EPS, best
        return
    assert phi_c > ANGLE_TOL
    assert _inside(goal, _unit(angle))[0], angle  # a direction of the goal ...
    assert abs(float(phi(_unit(angle))[0]) - phi_c) <= MEMBER_EPS  # ... whose Φ it reports
    assert phi_c >= best - MEMBER_EPS  # the maximum: no sample does better
    assert phi_c <= best + STEP + MEMBER_EPS
    if d == 1:
        assert angle in (0.0, math.pi)


# ------------------------------------------------------------------ random cones
def _random_generators(rng, rows: np.ndarray) -> np.ndarray:
    """A few generators in R^3, often degenerate after projecting by ``rows``: exact
    combinations of the rows and of a direction they annihilate (projections that are
    {0}, rays, lines, half-planes, planes), or generic ones."""
    d = rows.shape[0]
    basis = np.vstack((rows, np.linalg.svd(rows)[2][d:]))  # rows, then their complement
    k = int(rng.integers(1, 6))
    if rng.random() < 0.5:
        coef = rng.integers(-1, 2, size=(k, 3)).astype(float)
        g = coef @ basis
    else:
        g = rng.standard_normal((k, 3))
    if rng.random() < 0.2:  # a line of lineality
        g = np.vstack((g, -g[:1]))
    return g


def _random_case(rng, n_modes: int):
    """Synthetic inputs of :func:`FC.choose_forces`: random cones, R_a, n_av and
    compatible sets; returns the inputs and each mode's raw generators."""
    Q = [np.linalg.qr(rng.standard_normal((3, 3)))[0] for _ in range(n_modes)]
    n_av = rng.integers(1, 3, size=n_modes).astype(np.int64)
    raw = [_random_generators(rng, Q[m][: 3 - n_av[m]]) for m in range(n_modes)]
    cones = [cone_from_generators(g) for g in raw]
    status = np.where(rng.random(n_modes) < 0.7, B.PENDING, B.NO_HFVC).astype(np.int8)
    comp, comp_off = [], [0]
    for m in range(n_modes):
        if status[m] == B.PENDING:
            others = [q for q in range(n_modes) if q != m and rng.random() < 0.2]
            comp += others
        comp_off.append(len(comp))
    slot = np.arange(n_modes, dtype=np.int64)
    slot[[c.is_zero for c in cones]] = -1  # as the analysis: {0} has no packed cone
    rays = np.vstack([np.zeros((0, 3))] + [c.rays for c in cones])
    lin = np.vstack([np.zeros((0, 3))] + [c.lineality for c in cones])
    offsets = np.zeros((5, n_modes + 1), np.int64)
    offsets[0, 1:] = np.cumsum([c.rays.shape[0] for c in cones])
    offsets[1, 1:] = np.cumsum([c.lineality.shape[0] for c in cones])
    inputs = (
        status,
        n_av,
        np.ascontiguousarray(np.stack(Q)),
        np.array(comp, np.int64),
        np.array(comp_off, np.int64),
        slot,
        rays,
        lin,
        offsets,
        TOL,
        ANGLE_TOL,
    )
    return inputs, raw


def test_batched_choice_when_the_goal_projects_to_zero():
    # Mode 0's cone is the ray along its rows' complement: P(C_0) = {0}, so only
    # η_af = 0, which the compatible mode 1's cone holds too (F-indistinguishable); mode 2
    # likewise but without competitors: a solution with η_af = 0 and Φ_c = +∞.
    rng = np.random.default_rng(7)
    inputs, _ = _random_case(rng, 3)
    status, n_av, r_a = inputs[0].copy(), inputs[1].copy(), inputs[2].copy()
    r_a[1] = r_a[0]  # mode 1 projects onto mode 0's rows
    status[:] = B.PENDING
    n_av[:] = 1
    zero_ray = [cone_from_generators(np.cross(r_a[m, 0], r_a[m, 1])[None, :]) for m in (0, 2)]
    cones = [zero_ray[0], cone_from_generators(np.eye(3)), zero_ray[1]]
    rays = np.vstack([c.rays for c in cones])
    lin = np.zeros((0, 3))
    offsets = np.zeros((5, 4), np.int64)
    offsets[0, 1:] = np.cumsum([c.rays.shape[0] for c in cones])
    comp, comp_off = np.array([1, 0], np.int64), np.array([0, 1, 2, 2], np.int64)
    slot = np.arange(3, dtype=np.int64)
    choices = FC.choose_forces(
        status, n_av, r_a, comp, comp_off, slot, rays, lin, offsets, TOL, ANGLE_TOL
    )
    assert choices.status[0] == B.F_INDISTINGUISHABLE
    assert choices.status[2] == B.SOLUTION
    assert math.isnan(choices.angle[2]) and choices.phi_c[2] == math.inf
    # Mode 1 (the orthant) against mode 0's cone, {0} on the same rows: nothing
    # competes, Φ_c = +∞.
    assert choices.status[1] == B.SOLUTION and choices.phi_c[1] == math.inf


@pytest.mark.parametrize("seed", range(10))
def test_batched_choice_matches_brute_force(seed):
    rng = np.random.default_rng(seed)
    inputs, raw = _random_case(rng, 8)
    status, n_av, r_a, comp, comp_off = inputs[:5]
    choices = FC.choose_forces(*inputs)
    for m in range(status.shape[0]):
        if status[m] != B.PENDING:
            assert choices.status[m] == FC.NOT_CHOSEN
            continue
        rows = r_a[m, : 3 - n_av[m]]
        d = rows.shape[0]
        goal = _projected(raw[m], rows)
        others = [_projected(raw[q], rows) for q in comp[comp_off[m] : comp_off[m + 1]]]
        found = choices.status[m] == B.SOLUTION
        if goal.shape[0] == 0:  # P(C_m*) = {0}: only η_af = 0, which every other C_m holds
            assert found == (len(others) == 0)
            if found:
                assert math.isnan(choices.angle[m]) and choices.phi_c[m] == math.inf
            continue
        assert found or choices.status[m] == B.F_INDISTINGUISHABLE
        check_choice(found, float(choices.angle[m]), float(choices.phi_c[m]), goal, others, d)


@pytest.mark.parametrize("seed", range(40))
def test_choose_force_direction_matches_brute_force(seed):
    rng = np.random.default_rng(1000 + seed)
    d = 1 + seed % 2
    rows = np.linalg.qr(rng.standard_normal((3, 3)))[0][:d]
    raw_goal = _random_generators(rng, rows)
    raw_others = [_random_generators(rng, rows) for _ in range(int(rng.integers(0, 4)))]
    goal = angular_projection(cone_from_generators(raw_goal), rows)
    others = [angular_projection(cone_from_generators(g), rows) for g in raw_others]
    if goal.is_empty:
        assert _projected(raw_goal, rows).shape[0] == 0
        return
    choice = choose_force_direction(goal, others)
    found = choice is not None
    angle, phi_c = choice if found else (0.0, 0.0)
    goal_g = _projected(raw_goal, rows)
    check_choice(found, angle, phi_c, goal_g, [_projected(g, rows) for g in raw_others], d)
    if found:  # the margin of the chosen direction, by the public function too
        assert control_margin(angle, others) == phi_c


# ------------------------------------------------------------------ degenerate projections
P2 = np.array([e1, e2])  # onto the xy-plane
P1 = np.array([e2])  # onto the y-axis (R^1)


@pytest.mark.parametrize(
    ("generators", "rows", "kind", "arcs"),
    [
        ([e3], P2, "zero", ()),
        ([e1 + e3], P2, "ray", ((0.0, 0.0),)),
        ([e1, -e1, e3], P2, "line", ((0.0, 0.0), (math.pi, 0.0))),
        ([e1, e2], P2, "fan", ((0.0, math.pi / 2),)),
        ([e1, -e1, e2], P2, "half-plane", ((0.0, math.pi),)),
        ([e1, -e1, -e2], P2, "half-plane", ((math.pi, math.pi),)),
        ([e1, -e1, e2, -e2], P2, "plane", ((0.0, 2 * math.pi),)),
        (np.eye(3).tolist() + (-np.eye(3)).tolist(), P2, "plane", ((0.0, 2 * math.pi),)),
        ([e1], P1, "zero", ()),
        ([e2 + e3], P1, "ray", ((0.0, 0.0),)),
        ([-e2], P1, "ray", ((math.pi, 0.0),)),
        ([e2, -e2], P1, "line", ((0.0, 0.0), (math.pi, 0.0))),
    ],
)
def test_projection_kinds_and_arcs(generators, rows, kind, arcs):
    s = angular_projection(cone_from_generators(np.array(generators, float)), rows)
    assert s.kind == kind
    assert s.dimension == rows.shape[0]
    assert len(s.arcs) == len(arcs)
    for (a, w), (ea, ew) in zip(s.arcs, arcs, strict=True):
        assert circular_distance(a, ea) == pytest.approx(0.0, abs=1e-12)
        assert w == pytest.approx(ew, abs=1e-12)


def _set(generators, rows=P2):
    return angular_projection(cone_from_generators(np.array(generators, float)), rows)


@pytest.mark.parametrize(
    ("goal", "others", "expected"),
    [
        # The plane against a ray at 0: the opposite direction, π away.
        ([e1, -e1, e2, -e2], [[e1]], (math.pi, math.pi)),
        # The upper half-plane against a ray at π/2: both ends are π/2 away; the first
        # candidate (the arc start, 0) wins the tie.
        ([e1, -e1, e2], [[e2]], (0.0, math.pi / 2)),
        # A line (0 and π) against the quarter fan [0, π/2]: π, π/2 from the fan.
        ([e1, -e1], [[e1, e2]], (math.pi, math.pi / 2)),
        # The quarter fan against the rays at 0 and π/2: its bisector, π/4 from both.
        ([e1, e2], [[e1], [e2]], (math.pi / 4, math.pi / 4)),
        # A ray inside the other's fan: covered.
        ([e1 + e2], [[e1, e2]], None),
        # The plane against the plane: covered.
        ([e1, -e1, e2, -e2], [[e1, -e1, e2, -e2]], None),
        # Others that project to {0} exclude nothing: Φ_c = +∞, the fan's bisector.
        ([e1, e2], [[e3]], (math.pi / 4, math.inf)),
        # A ray alone: itself.
        ([e2 + e3], [], (math.pi / 2, math.inf)),
    ],
)
def test_choice_on_degenerate_projections(goal, others, expected):
    choice = choose_force_direction(_set(goal), [_set(o) for o in others])
    if expected is None:
        assert choice is None
        return
    assert choice is not None
    assert circular_distance(choice[0], expected[0]) == pytest.approx(0.0, abs=1e-12)
    assert choice[1] == pytest.approx(expected[1], abs=1e-12)


def test_choice_in_one_dimension():
    # R^1: directions 0 (+y) and π (−y).
    up, down, both = _set([e2], P1), _set([-e2], P1), _set([e2, -e2], P1)
    assert choose_force_direction(both, [up]) == (math.pi, math.pi)
    assert choose_force_direction(both, [down]) == (0.0, math.pi)
    assert choose_force_direction(up, [both]) is None
    assert choose_force_direction(up, [up]) is None
    assert choose_force_direction(up, [down]) == (0.0, math.pi)
    # A line alone: the direction its unit generators' sum points to (the hint): the
    # rays (1, 3, 0)/√10 and (1, −1, 0)/√2 sum to y = 0.95 − 0.71 > 0, (1, 1, 0)/√2
    # and (1, −3, 0)/√10 to y = 0.71 − 0.95 < 0.
    line = _set([e1 + 3 * e2, e1 - e2], P1)
    assert line.kind == "line" and choose_force_direction(line, []) == (0.0, math.inf)
    line = _set([e1 + e2, e1 - 3 * e2], P1)
    assert line.kind == "line" and choose_force_direction(line, []) == (math.pi, math.inf)


def test_margin_and_distance_by_hand():
    fan = AngularSet(arcs=((0.0, math.pi / 2),), kind="fan", dimension=2)
    ray = AngularSet(arcs=((math.pi, 0.0),), kind="ray", dimension=2)
    empty = AngularSet(arcs=(), kind="zero", dimension=2)
    assert fan.distance(math.pi / 4) == 0.0
    assert fan.distance(3 * math.pi / 2) == pytest.approx(math.pi / 2)
    assert fan.distance(-0.3 % (2 * math.pi)) == pytest.approx(0.3)
    assert empty.distance(1.0) == math.inf
    assert control_margin(3 * math.pi / 4, [fan, ray]) == pytest.approx(math.pi / 4)
    assert control_margin(1.0, [empty]) == math.inf
    assert control_margin(1.0, []) == math.inf
    assert fan.boundary() == [0.0, math.pi / 2]
    assert AngularSet(((0.0, 2 * math.pi),), "plane", 2).boundary() == []
    assert fan.middle() == pytest.approx(math.pi / 4)


def test_batched_answer_is_the_per_mode_answer():
    # On the bundled scenes with a choice of force, each pending mode's batched choice is
    # choose_force_direction of its projections (the public per-set path).
    from planner_service.core.planner import analyze
    from planner_service.core.scene import load_scene
    from planner_service.core.wrench_stamping import _choices, _stamps, scaled_goal

    checked = 0
    for name in ("cube-palm", "cube-palm-rough", "cube-palm-narrow"):
        scene = load_scene(name)
        analysis = analyze(scene)
        G, b = scaled_goal(
            scene.goal.G_array, scene.goal.b_array, analysis.system.characteristic_length
        )
        n = analysis.arrays.feasible.shape[0]
        st = _stamps(analysis, G, b, np.ones(n, np.bool_))
        choices = _choices(analysis, st)
        for k in np.flatnonzero(st.status == B.PENDING).tolist():
            p = np.array(st.R_a[k])[: 3 - int(st.n_av[k])]
            goal = angular_projection(analysis._cone_at(k), p)
            compatible = st.compatible[st.compatible_offsets[k] : st.compatible_offsets[k + 1]]
            if goal.is_empty:
                assert choices.status[k] == (
                    B.F_INDISTINGUISHABLE if compatible.size else B.SOLUTION
                )
                continue
            others = [angular_projection(analysis._cone_at(q), p) for q in compatible.tolist()]
            choice = choose_force_direction(goal, others)
            if choice is None:
                assert choices.status[k] == B.F_INDISTINGUISHABLE
            else:
                assert choices.status[k] == B.SOLUTION
                assert (float(choices.angle[k]), float(choices.phi_c[k])) == choice
            checked += 1
    assert checked > 0
