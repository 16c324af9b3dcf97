"""The choice of force of Procedure WrenchStamping, compiled (docs/method.md §7 steps 4–5;
paper §IV-B, "choice of force").

For a mode ``m*`` whose velocity half is found with ``n_af >= 1`` force-controlled
directions (left ``PENDING`` by the batched stamping, :mod:`planner_service.core.batch`), the
cone ``C_m*`` and the cones ``C_m`` of its compatible modes are projected onto the
force-controlled rows ``P = R_a^(af)``; the unit force direction ``a ∈ P(C_m*)``
farthest in angle from the union of the other projections is chosen, and that angle
is ``Φ_c`` (+∞ when no other projection is non-trivial). When every direction of
``P(C_m*)`` is covered the mode is F-indistinguishable.

:func:`choose_forces` does this for every pending mode of a selection in two compiled
passes with one numpy call between them:

1. :func:`_pending_projections`: every projection's kind and the 2-vectors whose
   angles its arcs need (:func:`~planner_service.core.cones._projected`);
2. the angles, by numpy's ``arctan2`` (:func:`~planner_service.core.cones.projection_angles`):
   on CPUs with AVX-512 numpy's ``arctan2`` differs from the C library's (what
   compiled code calls) in the last bit for a few per cent of arguments (7 % of
   random ones on this project's machine); numpy's keeps both tiers, and the
   Python API (:func:`~planner_service.core.cones.angular_projection`), on the same bits;
3. :func:`_choose_pending`: the arcs, the candidate angles, the choice and ``Φ_c``.

The per-set kernels (:func:`_choose`, :func:`_margin` here, the arc kernels of
:mod:`planner_service.core.cones`) are also what the public Python functions call
(:func:`~planner_service.core.wrench_stamping.choose_force_direction`,
:func:`~planner_service.core.wrench_stamping.control_margin`,
:class:`~planner_service.core.cones.AngularSet`), so each formula has one implementation.

Speed, with the same bits: pass 1 makes a projection once per cone and force rows
(pending modes of one family often share ``R_a`` bit for bit and each other as
competitors: :func:`_projected_before`); pass 3 builds every mode's arcs in buffers
kept across modes, scores only the candidates on the goal's arcs, and stops a
candidate's margin at the first set that keeps it from replacing the best
(:func:`_consider`). tests/test_force_choice_pruning.py checks both against the plain ways.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from planner_service.core._jit import borrowed, keep_alive, kernel
from planner_service.core.batch import F_INDISTINGUISHABLE, PENDING, SOLUTION
from planner_service.core.cones import (
    ZERO_KIND,
    _arcs_boundary,
    _arcs_boundary_into,
    _arcs_contain_rows,
    _arcs_distance_rows,
    _arcs_middle,
    _borrowed_work,
    _copy_rows,
    _mod_two_pi,
    _projected_into,
    _projection_arcs_into,
    _work_owner,
    _work_rows,
    projection_angles,
)

#: ``status`` of a mode that was not pending (no choice of force made); the others are
#: :data:`~planner_service.core.batch.SOLUTION` and ``F_INDISTINGUISHABLE``.
NOT_CHOSEN = -1


class ForceChoices(NamedTuple):
    """The choice of force of every mode of a selection (mode order)."""

    status: np.ndarray
    """(n_modes,) int8: ``SOLUTION``, ``F_INDISTINGUISHABLE`` or ``NOT_CHOSEN``."""
    angle: np.ndarray
    """(n_modes,) angle of the force direction of a solution, NaN when the mode's
    projection is ``{0}`` (``η_af = 0``)."""
    phi_c: np.ndarray
    """(n_modes,) Φ_c of a solution (+∞ when nothing competes)."""


@kernel
def _boundaries(
    arcs: np.ndarray, offsets: np.ndarray, kinds: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The arc ends (:func:`~planner_service.core.cones._arcs_boundary`) of the angular
    sets ``arcs[offsets[i]:offsets[i + 1]]`` (kinds ``kinds[i]``), packed: set ``i``'s are
    ``ends[end_offsets[i]:end_offsets[i + 1]]``."""
    n = kinds.shape[0]
    ends = np.empty(2 * arcs.shape[0])
    end_offsets = np.zeros(n + 1, np.int64)
    for i in range(n):
        end_offsets[i + 1] = _arcs_boundary_into(
            arcs, offsets[i], offsets[i + 1], kinds[i], ends, end_offsets[i]
        )
    return ends[: end_offsets[n]], end_offsets


@kernel(inline=True)
def _margin_rows(
    angle: float,
    arcs: np.ndarray,
    offsets: np.ndarray,
    ends: np.ndarray,
    end_offsets: np.ndarray,
    n_sets: int,
    tol: float,
    floor: float,
) -> float:
    """:func:`_margin` over the first ``n_sets`` sets, stopping at the first set within
    ``floor`` of ``angle``: the result is Φ_c when it is above ``floor``, else some
    distance ``<= floor`` that Φ_c does not exceed either (``floor = -∞``: always Φ_c)."""
    best = np.inf
    for i in range(n_sets):
        d = _arcs_distance_rows(
            arcs, offsets[i], offsets[i + 1], ends, end_offsets[i], end_offsets[i + 1], angle, tol
        )
        if d < best:
            best = d
            if best <= floor:
                break
    return best


@kernel(inline=True)
def _margin(
    angle: float,
    arcs: np.ndarray,
    offsets: np.ndarray,
    ends: np.ndarray,
    end_offsets: np.ndarray,
    tol: float,
) -> float:
    """Φ_c of the direction at ``angle``: its angle to the nearest of the angular sets
    ``arcs[offsets[i]:offsets[i + 1]]`` with their ends (:func:`_boundaries`); +∞ when
    all are empty."""
    return _margin_rows(angle, arcs, offsets, ends, end_offsets, offsets.shape[0] - 1, tol, -np.inf)


@kernel(inline=True)
def _consider(
    theta: float,
    arcs: np.ndarray,
    offsets: np.ndarray,
    ends: np.ndarray,
    end_offsets: np.ndarray,
    n_sets: int,
    tol: float,
    angle_tol: float,
    found: bool,
    best_angle: float,
    best_margin: float,
) -> tuple[bool, float, float]:
    """One candidate angle of :func:`_choose`, already known to be in the goal's arcs:
    the new best (found, angle, margin).

    A later candidate replaces the best only with a margin above ``best_margin +
    angle_tol``, so its margin is needed only when it is above that: :func:`_margin_rows`
    stops at the first set within it (most candidates, once a good one is found), and
    then the candidate is passed over, as its full margin would have it."""
    floor = best_margin + angle_tol if found else -np.inf
    margin = _margin_rows(theta, arcs, offsets, ends, end_offsets, n_sets, tol, floor)
    if not found or margin > floor:
        return True, theta, margin
    return found, best_angle, best_margin


@kernel
def _choose(
    goal_arcs: np.ndarray,
    goal_kind: int,
    dimension: int,
    hint: float,
    has_hint: bool,
    arcs: np.ndarray,
    offsets: np.ndarray,
    kinds: np.ndarray,
    tol: float,
    angle_tol: float,
) -> tuple[bool, float, float]:
    """The direction of the goal's arcs farthest in angle from the other sets (packed
    like :func:`_boundaries`; empty ones exclude nothing): ``(found, angle, Φ_c)``.

    ``min_k dist(θ, S_k)`` is piecewise linear in ``θ`` with slopes ±1, so its maximum
    over the goal's arcs is at an arc end or where two boundary distances balance: a
    midpoint of two boundary angles (either way round the circle). The candidates, in
    order: the goal's arc ends, then for each pair ``i <= j`` of the others' ends the
    two midpoints; a later candidate wins only by more than ``angle_tol``. In R^1 the
    candidates are the two directions 0 and π. Not found: every goal direction is
    within ``angle_tol`` of another set. (:func:`_choose_rows` on whole arrays.)
    """
    if offsets[-1] == 0:  # no other set has a direction
        return True, _arcs_middle(goal_arcs, goal_kind, dimension, hint, has_hint), np.inf
    ends, end_offsets = _boundaries(arcs, offsets, kinds)
    goal_ends = _arcs_boundary(goal_arcs, goal_kind)
    return _choose_rows(
        goal_arcs, goal_arcs.shape[0], goal_kind, goal_ends, goal_ends.shape[0],
        dimension, hint, has_hint, arcs, offsets, ends, end_offsets, offsets.shape[0] - 1,
        tol, angle_tol,
    )  # fmt: skip


@kernel
def _choose_rows(
    goal_arcs: np.ndarray,
    n_goal: int,
    goal_kind: int,
    goal_ends: np.ndarray,
    n_goal_ends: int,
    dimension: int,
    hint: float,
    has_hint: bool,
    arcs: np.ndarray,
    offsets: np.ndarray,
    ends: np.ndarray,
    end_offsets: np.ndarray,
    n_sets: int,
    tol: float,
    angle_tol: float,
) -> tuple[bool, float, float]:
    """:func:`_choose` on buffers: the goal's arcs ``goal_arcs[:n_goal]`` and ends
    ``goal_ends[:n_goal_ends]``, the first ``n_sets`` other sets with their ends
    (:func:`_boundaries`, ``offsets`` and ``end_offsets`` of ``n_sets + 1`` entries).

    The same candidates in the same order as there; each is first tested against the
    goal's arcs (most midpoints miss a ray or a narrow fan), then scored
    (:func:`_consider`)."""
    if offsets[n_sets] == 0:  # no other set has a direction
        return True, _arcs_middle(goal_arcs[:n_goal], goal_kind, dimension, hint, has_hint), np.inf
    # The candidates in order, then one pass that tests each against the goal's arcs
    # and scores the ones on them.
    k = end_offsets[n_sets]
    candidates = np.empty(2 + n_goal_ends + k * (k + 1))
    n_candidates = 0
    if dimension == 1:
        candidates[0], candidates[1] = 0.0, math.pi
        n_candidates = 2
    else:
        if n_goal_ends == 0 and k == 0:  # goal and others are whole planes
            candidates[0] = _arcs_middle(goal_arcs[:n_goal], goal_kind, dimension, hint, has_hint)
            n_candidates = 1
        for t in range(n_goal_ends):
            candidates[n_candidates] = goal_ends[t]
            n_candidates += 1
        for i in range(k):
            for j in range(i, k):
                mid = 0.5 * (ends[i] + ends[j])
                candidates[n_candidates] = _mod_two_pi(mid)
                candidates[n_candidates + 1] = _mod_two_pi(mid + math.pi)
                n_candidates += 2
    found, best_angle, best_margin = False, 0.0, 0.0
    for c in range(n_candidates):
        theta = candidates[c]
        if _arcs_contain_rows(goal_arcs, 0, n_goal, theta, tol):
            found, best_angle, best_margin = _consider(
                theta, arcs, offsets, ends, end_offsets, n_sets, tol, angle_tol,
                found, best_angle, best_margin,
            )  # fmt: skip
    if not found or best_margin <= angle_tol:
        return False, best_angle, best_margin
    return True, best_angle, best_margin


@kernel
def _pending_projections(
    status: np.ndarray,
    n_av: np.ndarray,
    r_a: np.ndarray,
    compatible: np.ndarray,
    compatible_offsets: np.ndarray,
    slot: np.ndarray,
    rays: np.ndarray,
    lineality: np.ndarray,
    cone_offsets: np.ndarray,
    tol: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Pass 1 of :func:`choose_forces`: the projections by ``R_a^(af)`` of each pending
    mode's ``C_m`` and then its compatible modes' (none after a goal projection ``{0}``:
    nothing is chosen then).

    Returns ``offsets`` (projections of mode ``k``: ``offsets[k]:offsets[k + 1]``),
    and per projection its kind, its (4, 2) vectors and whether its hint is defined
    (:func:`~planner_service.core.cones._projected`). The packed cones are
    ``C_m`` of the analysis (``slot[m] < 0``: ``C_m = {0}``).
    """
    status, n_av, r_a = borrowed(status), borrowed(n_av), borrowed(r_a)
    compatible, compatible_offsets = borrowed(compatible), borrowed(compatible_offsets)
    slot, rays, lineality = borrowed(slot), borrowed(rays), borrowed(lineality)
    cone_offsets = borrowed(cone_offsets)  # arguments: alive for the whole call
    n = status.shape[0]
    offsets = np.zeros(n + 1, np.int64)
    for m in range(n):
        count = 0
        if status[m] == PENDING:
            count = 1 + compatible_offsets[m + 1] - compatible_offsets[m]
        offsets[m + 1] = offsets[m] + count
    total = offsets[n]
    kinds = np.zeros(total, np.int64)
    vectors = np.zeros((total, 4, 2))
    has_hint = np.zeros(total, np.bool_)
    most = 0  # generator rows of the largest packed cone: the projections' buffers
    for s in range(cone_offsets.shape[1] - 1):
        lin = cone_offsets[1, s + 1] - cone_offsets[1, s]
        most = max(most, 2 * lin + cone_offsets[0, s + 1] - cone_offsets[0, s])
    owner = _work_owner(_work_rows(most))
    w = _borrowed_work(owner)
    gens_owned = np.empty((most, 3))
    gens = borrowed(gens_owned)  # each cone's canonical generators (+lin, -lin, rays)
    done = np.zeros(total, np.bool_)  # projections made (those after a {0} goal are not)
    for m in range(n):
        if status[m] != PENDING:
            continue
        rows = np.ascontiguousarray(r_a[m, : 3 - n_av[m]])  # R_a^(af), the scaled force rows
        j = offsets[m]
        for t in range(offsets[m + 1] - offsets[m]):
            q = m if t == 0 else compatible[compatible_offsets[m] + t - 1]
            src = _projected_before(
                status, n_av, r_a, compatible, compatible_offsets, offsets, done, m, q
            )
            if src >= 0:
                kinds[j + t] = kinds[src]
                vectors[j + t] = vectors[src]
                has_hint[j + t] = has_hint[src]
            elif slot[q] >= 0:
                s = slot[q]
                lin = lineality[cone_offsets[1, s] : cone_offsets[1, s + 1]]
                count = _copy_rows(
                    gens,
                    _copy_rows(gens, _copy_rows(gens, 0, lin, 1.0), lin, -1.0),
                    rays[cone_offsets[0, s] : cone_offsets[0, s + 1]],
                    1.0,
                )  # _stack_pm's rows, in place
                kind, vec, hint = _projected_into(gens[:count], rows, w, tol)
                kinds[j + t] = kind
                vectors[j + t] = vec
                has_hint[j + t] = hint
            done[j + t] = True
            if t == 0 and kinds[j] == ZERO_KIND:
                break  # the goal's wrenches have no force-controlled component
    keep_alive(owner)
    keep_alive(gens_owned)
    return offsets, kinds, vectors, has_hint


@kernel(inline=True)
def _same_bits(a: float, b: float) -> bool:
    """Whether two floats are the same bits (``==`` but telling 0.0 from -0.0; NaN never)."""
    return a == b and math.copysign(1.0, a) == math.copysign(1.0, b)


@kernel(inline=True)
def _projected_before(
    status: np.ndarray,
    n_av: np.ndarray,
    r_a: np.ndarray,
    compatible: np.ndarray,
    compatible_offsets: np.ndarray,
    offsets: np.ndarray,
    done: np.ndarray,
    m: int,
    q: int,
) -> int:
    """The index of a projection of mode ``q``'s cone already made by
    :func:`_pending_projections` for an earlier pending mode whose force rows are the
    same bits as mode ``m``'s; -1 if none.

    A projection is a function of the cone and the rows alone (its buffers are
    overwritten before they are read), so it is the same bits when made again. Modes of
    one contact-mode family often share ``R_a``, and each other as competitors: on the
    rough and narrow palm scenes three of the five pending modes project the same five
    cones by the same rows."""
    d = 3 - n_av[m]
    for p in range(m):
        if status[p] != PENDING or n_av[p] != n_av[m]:
            continue
        same = True
        for r in range(d):
            for c in range(3):
                if not _same_bits(r_a[p, r, c], r_a[m, r, c]):
                    same = False
        if not same:
            continue
        for t in range(offsets[p + 1] - offsets[p]):
            if done[offsets[p] + t] and q == (
                p if t == 0 else compatible[compatible_offsets[p] + t - 1]
            ):
                return offsets[p] + t
    return -1


@kernel
def _choose_pending(
    status: np.ndarray,
    n_av: np.ndarray,
    compatible_offsets: np.ndarray,
    offsets: np.ndarray,
    kinds: np.ndarray,
    angles: np.ndarray,
    has_hint: np.ndarray,
    tol: float,
    angle_tol: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pass 3 of :func:`choose_forces`: the arcs of every projection of pass 1 (with the
    angles of its vectors) and the choice of force of every pending mode."""
    n = status.shape[0]
    out_status = np.full(n, NOT_CHOSEN, np.int8)
    out_angle = np.full(n, np.nan)
    out_phi = np.zeros(n)
    most = 0  # other sets of the mode with the most: the buffers' size
    for m in range(n):
        if status[m] == PENDING:
            most = max(most, offsets[m + 1] - offsets[m] - 1)
    # At most two arcs per set and two ends per arc; the goal's after the others'.
    arcs = np.empty((2 * most + 2, 2))
    ends = np.empty(4 * most + 4)
    goal, goal_ends = arcs[2 * most :], ends[4 * most :]
    both_offsets = np.zeros((2, most + 1), np.int64)
    arc_offsets, end_offsets = both_offsets[0], both_offsets[1]
    for m in range(n):
        if status[m] != PENDING:
            continue
        j = offsets[m]
        if kinds[j] == ZERO_KIND:
            # The goal's wrenches have no force-controlled component: only η_af = 0,
            # which every other compatible mode's cone contains as well.
            if compatible_offsets[m + 1] > compatible_offsets[m]:
                out_status[m] = F_INDISTINGUISHABLE
            else:
                out_status[m] = SOLUTION
                out_phi[m] = np.inf
            continue
        n_others = offsets[m + 1] - j - 1
        for t in range(n_others):
            q = j + 1 + t
            lo = arc_offsets[t]
            arc_offsets[t + 1] = lo + _projection_arcs_into(kinds[q], angles[q], arcs, lo)
            end_offsets[t + 1] = _arcs_boundary_into(
                arcs, lo, arc_offsets[t + 1], kinds[q], ends, end_offsets[t]
            )
        n_goal = _projection_arcs_into(kinds[j], angles[j], goal, 0)
        found, angle, phi_c = _choose_rows(
            goal, n_goal, kinds[j], goal_ends,
            _arcs_boundary_into(goal, 0, n_goal, kinds[j], goal_ends, 0),
            3 - n_av[m], angles[j, 3], has_hint[j],
            arcs, arc_offsets, ends, end_offsets, n_others, tol, angle_tol,
        )  # fmt: skip
        if found:
            out_status[m] = SOLUTION
            out_angle[m] = angle
            out_phi[m] = phi_c
        else:
            out_status[m] = F_INDISTINGUISHABLE
    return out_status, out_angle, out_phi


def choose_forces(
    status: np.ndarray,
    n_av: np.ndarray,
    r_a: np.ndarray,
    compatible: np.ndarray,
    compatible_offsets: np.ndarray,
    slot: np.ndarray,
    rays: np.ndarray,
    lineality: np.ndarray,
    cone_offsets: np.ndarray,
    tol: float,
    angle_tol: float,
) -> ForceChoices:
    """The choice of force of every pending mode of a selection (module docstring).

    Parameters
    ----------
    status, n_av, r_a, compatible, compatible_offsets : np.ndarray
        The fields of :class:`~planner_service.core.batch.Stamps`.
    slot, rays, lineality, cone_offsets : np.ndarray
        ``C_m`` of every mode: :class:`~planner_service.core.batch.Analysis` ``slot`` and
        its packed ``mode_cones`` (``rays``, ``lineality``, ``offsets``).
    tol : float
        Zero threshold of the cone kernels (:data:`~planner_service.core.cones.TOL`).
    angle_tol : float
        Margin below which a direction counts as covered
        (:data:`~planner_service.core.wrench_stamping.ANGLE_TOL`).
    """
    offsets, kinds, vectors, has_hint = _pending_projections(
        status, n_av, r_a, compatible, compatible_offsets, slot, rays, lineality, cone_offsets, tol
    )
    return finish_choices(
        status, n_av, compatible_offsets, offsets, kinds, vectors, has_hint, tol, angle_tol
    )


def finish_choices(
    status: np.ndarray,
    n_av: np.ndarray,
    compatible_offsets: np.ndarray,
    offsets: np.ndarray,
    kinds: np.ndarray,
    vectors: np.ndarray,
    has_hint: np.ndarray,
    tol: float,
    angle_tol: float,
) -> ForceChoices:
    """Passes 2 and 3 of :func:`choose_forces` (the angles, then the choices) from the
    results of pass 1, :func:`_pending_projections` (``offsets``, ``kinds``,
    ``vectors``, ``has_hint``)."""
    return ForceChoices(
        *_choose_pending(
            status,
            n_av,
            compatible_offsets,
            offsets,
            kinds,
            projection_angles(vectors),
            has_hint,
            tol,
            angle_tol,
        )
    )
