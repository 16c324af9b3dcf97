"""The fast paths of the choice of force (planner_service/core/force_choice.py,
planner_service/core/cones.py) against plain, unpruned re-creations of what they skip.

* ``_choose`` scores a candidate only when it lies on the goal's arcs, and stops its
  margin at the first set within ``best + angle_tol`` of it (such a candidate cannot
  replace the best). The reference here is the plain scan: every candidate of the
  documented order (the goal's arc ends, then both midpoints of every pair ``i <= j``
  of the other sets' ends; 0 and π in R^1), each with its full margin, written in plain
  Python floats. Both must give the same bits (same candidates, same arithmetic).
* ``_mod_two_pi`` is ``x % 2π`` without the division: the same bits for every float.
* ``_pending_projections`` reuses the projection of a cone by rows that are the same
  bits as an earlier pending mode's: every projection must still be the bits of a fresh
  :func:`~planner_service.core.cones._projected` of that cone by that mode's rows.
"""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from planner_service.core import batch as B
from planner_service.core import force_choice as FC
from planner_service.core.cones import (
    FAN_KIND,
    HALF_PLANE_KIND,
    LINE_KIND,
    PLANE_KIND,
    RAY_KIND,
    TOL,
    ZERO_KIND,
    _mod_two_pi,
    _projected,
    _projection_arcs,
    _stack_pm,
)
from planner_service.core.planner import analyze
from planner_service.core.scene import load_scene
from planner_service.core.wrench_stamping import ANGLE_TOL, _stamps, scaled_goal

TWO_PI = 2.0 * math.pi


def _bits(x: float) -> bytes:
    return struct.pack("<d", float(x))


# ------------------------------------------------------------ the plain reference scan
def _py_mod(x: float) -> float:
    return float(x) % TWO_PI


def _py_contain(arcs: list[tuple[float, float]], angle: float, tol: float) -> bool:
    for start, width in arcs:
        d = _py_mod(angle - start)
        if d <= width + tol or d >= TWO_PI - tol:
            return True
    return False


def _py_ends(arcs: list[tuple[float, float]], kind: int) -> list[float]:
    if kind == PLANE_KIND:
        return []
    out: list[float] = []
    for start, width in arcs:
        out.append(start)
        if width > 0:
            out.append(_py_mod(start + width))
    return out


def _py_circular(a: float, b: float) -> float:
    d = _py_mod(abs(a - b))
    return min(d, TWO_PI - d)


def _py_margin(angle: float, sets: list[tuple[list, list]], tol: float) -> float:
    """Φ_c at ``angle``, over every set, never stopping early."""
    best = math.inf
    for arcs, ends in sets:
        if not arcs:
            continue
        if _py_contain(arcs, angle, tol):
            d = 0.0
        else:
            d = min((_py_circular(angle, e) for e in ends), default=math.inf)
        if d < best:
            best = d
    return best


def _py_middle(arcs, kind, dimension, hint, has_hint) -> float:
    if kind in (RAY_KIND, FAN_KIND, HALF_PLANE_KIND):
        return _py_mod(arcs[0][0] + 0.5 * arcs[0][1])
    h = hint if has_hint else 0.0
    if kind == LINE_KIND:
        return min((a for a, _ in arcs), key=lambda a: (_py_circular(a, h), a))
    return 0.0 if dimension == 1 else h


def _reference_choose(goal, goal_kind, dimension, hint, has_hint, others, tol, angle_tol):
    """The unpruned scan: ``others`` is a list of (arcs, kind)."""
    sets = [(arcs, _py_ends(arcs, kind)) for arcs, kind in others]
    if not any(arcs for arcs, _ in sets):
        return True, _py_middle(goal, goal_kind, dimension, hint, has_hint), math.inf
    ends = [e for _, set_ends in sets for e in set_ends]
    if dimension == 1:
        candidates = [0.0, math.pi]
    else:
        goal_ends = _py_ends(goal, goal_kind)
        candidates = []
        if not goal_ends and not ends:
            candidates.append(_py_middle(goal, goal_kind, dimension, hint, has_hint))
        candidates += goal_ends
        for i in range(len(ends)):
            for j in range(i, len(ends)):
                mid = 0.5 * (ends[i] + ends[j])
                candidates += [_py_mod(mid), _py_mod(mid + math.pi)]
    found, best_angle, best_margin = False, 0.0, 0.0
    for theta in candidates:
        if not _py_contain(goal, theta, tol):
            continue
        margin = _py_margin(theta, sets, tol)
        if not found or margin > best_margin + angle_tol:
            found, best_angle, best_margin = True, theta, margin
    if not found or best_margin <= angle_tol:
        return False, best_angle, best_margin
    return True, best_angle, best_margin


# ------------------------------------------------------------ random angular sets
def _random_set(rng: np.random.Generator, dimension: int, grid: bool) -> tuple[int, np.ndarray]:
    """A kind and the (4,) angles of its projected vectors (first ray, second ray, line
    direction, hint), as :func:`~planner_service.core.cones._projection_arcs` takes them.
    On a grid of π/8 steps many candidates tie."""

    def angle() -> float:
        if grid:
            return float(rng.integers(0, 16)) * math.pi / 8
        return float(rng.uniform(0.0, TWO_PI))

    if dimension == 1:
        kind = int(rng.choice([ZERO_KIND, RAY_KIND, RAY_KIND, LINE_KIND]))
        a = math.pi * float(rng.integers(0, 2))
        return kind, np.array([a, a, a, a])
    kinds = [ZERO_KIND, RAY_KIND, LINE_KIND, FAN_KIND, FAN_KIND, HALF_PLANE_KIND, PLANE_KIND]
    kind = int(rng.choice(kinds))
    a0, a2, h = angle(), angle(), angle()
    if grid:
        width = float(rng.integers(1, 8)) * math.pi / 8
    else:
        width = float(rng.uniform(1e-3, math.pi - 1e-3))
    a1 = (a0 + width) % TWO_PI
    if kind == HALF_PLANE_KIND:
        a0 = (a2 + (math.pi / 2 if grid else float(rng.uniform(0.1, math.pi - 0.1)))) % TWO_PI
    return kind, np.array([a0, a1, a2, h])


def _kernel_inputs(goal, others):
    """The packed arrays ``_choose`` takes."""
    g_kind, g_angles = goal
    arcs_list = [_projection_arcs(k, a) for k, a in others]
    offsets = np.zeros(len(others) + 1, np.int64)
    for i, a in enumerate(arcs_list):
        offsets[i + 1] = offsets[i] + a.shape[0]
    arcs = np.concatenate(arcs_list) if arcs_list else np.zeros((0, 2))
    kinds = np.array([k for k, _ in others], np.int64)
    return _projection_arcs(g_kind, g_angles), g_kind, arcs.reshape(-1, 2), offsets, kinds


def _as_list(arcs: np.ndarray) -> list[tuple[float, float]]:
    return [(float(s), float(w)) for s, w in arcs]


@pytest.mark.parametrize("seed", range(60))
def test_choose_is_the_unpruned_scan(seed):
    rng = np.random.default_rng(seed)
    dimension = 1 if seed % 5 == 0 else 2
    grid = seed % 2 == 1
    cases = 0
    for _ in range(40):
        goal = _random_set(rng, dimension, grid)
        if goal[0] == ZERO_KIND:
            continue  # the kernels' callers answer a {0} goal before choosing
        others = [_random_set(rng, dimension, grid) for _ in range(int(rng.integers(0, 7)))]
        goal_arcs, g_kind, arcs, offsets, kinds = _kernel_inputs(goal, others)
        has_hint = bool(rng.integers(0, 2))
        hint = float(goal[1][3])
        got = FC._choose(
            goal_arcs, g_kind, dimension, hint, has_hint, arcs, offsets, kinds, TOL, ANGLE_TOL
        )
        want = _reference_choose(
            _as_list(goal_arcs), g_kind, dimension, hint, has_hint,
            [(_as_list(_projection_arcs(k, a)), k) for k, a in others], TOL, ANGLE_TOL,
        )  # fmt: skip
        assert bool(got[0]) == want[0]
        assert _bits(got[1]) == _bits(want[1]) and _bits(got[2]) == _bits(want[2]), (got, want)
        cases += 1
    assert cases > 20


def test_choose_ties_keep_the_first_candidate():
    """Two symmetric gaps of equal width: both midpoints have the same margin, and the
    earlier candidate (the lower pair of ends) is kept — by hand: others are rays at 0
    and π, goal the whole plane; the ends 0, π give the midpoints π/2 (first) and 3π/2,
    both at margin π/2."""
    goal_arcs = _projection_arcs(PLANE_KIND, np.zeros(4))
    others = [(RAY_KIND, np.zeros(4)), (RAY_KIND, np.full(4, math.pi))]
    _, _, arcs, offsets, kinds = _kernel_inputs((PLANE_KIND, np.zeros(4)), others)
    found, angle, phi = FC._choose(
        goal_arcs, PLANE_KIND, 2, 0.0, False, arcs, offsets, kinds, TOL, ANGLE_TOL
    )
    assert found and angle == pytest.approx(math.pi / 2, abs=1e-15)
    assert phi == pytest.approx(math.pi / 2, abs=1e-15)


def test_choose_pending_is_choose_per_mode():
    """The batched pass (buffers reused across modes) gives each mode the bits of a
    ``_choose`` call on that mode's own arrays, on random packed selections."""
    rng = np.random.default_rng(7)
    status, n_av, comp_off, offsets, kinds, angles, has_hint = [], [], [0], [0], [], [], []
    for m in range(30):
        pending = m % 4 != 3
        status.append(B.PENDING if pending else B.SOLUTION)
        dim = 1 if m % 6 == 0 else 2
        n_av.append(3 - dim)
        n_others = int(rng.integers(0, 7)) if pending else 0
        if pending:
            for t in range(1 + n_others):
                k, a = _random_set(rng, dim, m % 2 == 0)
                if t == 0 and m % 5 == 0:
                    k = ZERO_KIND
                kinds.append(k)
                angles.append(a)
                has_hint.append(bool(rng.integers(0, 2)))
        comp_off.append(comp_off[-1] + n_others)
        offsets.append(offsets[-1] + (1 + n_others if pending else 0))
    args = (
        np.array(status, np.int8), np.array(n_av, np.int64), np.array(comp_off, np.int64),
        np.array(offsets, np.int64), np.array(kinds, np.int64), np.array(angles).reshape(-1, 4),
        np.array(has_hint, np.bool_),
    )  # fmt: skip
    out_status, out_angle, out_phi = FC._choose_pending(*args, TOL, ANGLE_TOL)
    checked = 0
    for m in range(30):
        if status[m] != B.PENDING:
            assert out_status[m] == FC.NOT_CHOSEN
            continue
        j = offsets[m]
        if kinds[j] == ZERO_KIND:
            continue
        others = list(
            zip(kinds[j + 1 : offsets[m + 1]], angles[j + 1 : offsets[m + 1]], strict=True)
        )
        goal_arcs, g_kind, arcs, offs, ks = _kernel_inputs((kinds[j], angles[j]), others)
        found, angle, phi = FC._choose(
            goal_arcs, g_kind, 3 - n_av[m], angles[j][3], has_hint[j], arcs, offs, ks,
            TOL, ANGLE_TOL,
        )  # fmt: skip
        assert out_status[m] == (B.SOLUTION if found else B.F_INDISTINGUISHABLE)
        if found:
            assert _bits(out_angle[m]) == _bits(angle) and _bits(out_phi[m]) == _bits(phi)
        checked += 1
    assert checked > 10


# ------------------------------------------------------------ x % 2π without dividing
def test_mod_two_pi_is_the_floored_remainder():
    rng = np.random.default_rng(3)
    edges = [0.0, -0.0, TWO_PI, -TWO_PI, 2 * TWO_PI, -2 * TWO_PI, math.pi, 3 * math.pi, 1e-300]
    xs = list(edges)
    for e in edges + [TWO_PI, 2 * TWO_PI]:
        xs += [math.nextafter(e, math.inf), math.nextafter(e, -math.inf)]
    xs += list(rng.uniform(-TWO_PI, 2 * TWO_PI, 3000)) + list(rng.uniform(-50, 50, 500))
    xs += [math.inf, -math.inf, 1e17, -1e17]
    for x in xs:
        assert _bits(_mod_two_pi(float(x))) == _bits(float(x) % TWO_PI), x
    assert math.isnan(_mod_two_pi(math.nan))


# ------------------------------------------------------------ reused projections
@pytest.mark.parametrize("scene_name", ["cube-palm-rough", "tall-box", "cube-palm"])
def test_pending_projections_are_fresh_projections(scene_name):
    """Every projection of the pass, reused or made, is the bits of a fresh
    ``_projected`` of that cone by that mode's force rows; on the rough palm some pending
    modes share their rows bit for bit, so reuse happens there."""
    scene = load_scene(scene_name)
    a = analyze(scene)
    G, b = scaled_goal(scene.goal.G_array, scene.goal.b_array, a.system.characteristic_length)
    st = _stamps(a, G, b, np.ones(a.arrays.feasible.shape[0], np.bool_))
    cones = a.arrays.mode_cones
    offsets, kinds, vectors, has_hint = FC._pending_projections(
        st.status, st.n_av, st.R_a, st.compatible, st.compatible_offsets, a.arrays.slot,
        cones.rays, cones.lineality, cones.offsets, TOL,
    )  # fmt: skip
    pending = np.flatnonzero(st.status == B.PENDING)
    assert pending.size >= 1
    rows_seen = {st.R_a[m, : 3 - st.n_av[m]].tobytes() for m in pending}
    if scene_name != "cube-palm":
        assert len(rows_seen) < pending.size  # some rows shared: the reuse is exercised
    co = cones.offsets
    for m in pending:
        rows = np.ascontiguousarray(st.R_a[m, : 3 - st.n_av[m]])
        members = [m, *st.compatible[st.compatible_offsets[m] : st.compatible_offsets[m + 1]]]
        for t, q in enumerate(members):
            s = a.arrays.slot[q]
            if s < 0:
                kind, vec, hint = ZERO_KIND, np.zeros((4, 2)), False
            else:
                gens = _stack_pm(
                    cones.lineality[co[1, s] : co[1, s + 1]], cones.rays[co[0, s] : co[0, s + 1]]
                )
                kind, vec, hint = _projected(gens, rows, TOL)
            j = offsets[m] + t
            assert kinds[j] == kind and bool(has_hint[j]) == bool(hint)
            assert vectors[j].tobytes() == np.asarray(vec).tobytes()
            if t == 0 and kind == ZERO_KIND:
                break
