"""Algorithm 1 as batched compiled passes over all modes of a scene (docs/method.md §5–7).

Two kernels do the per-mode work of Procedure WrenchStamping for every mode at once,
so Python touches only their result arrays:

* :func:`_analyze`: F-feasibility (``C_m = C_e^(m) ∩ C_h^(m) ≠ {0}``), the packed
  ``C_m`` and Φ_g of every mode, from the two groups' packed cones
  (:class:`~planner_service.core.modes.GroupData`);
* :func:`_stamp_modes`: for the F-feasible modes asked for, goal reachability, hybrid
  servoing, the crashing check and V-feasibility of the other F-feasible modes; the
  modes that need the choice of force (``n_af >= 1``) are left ``PENDING`` with their
  velocity command and their compatible modes, and
  :mod:`planner_service.core.force_choice` finishes them (a handful per scene).

The per-mode entry points (:func:`~planner_service.core.wrench_stamping.goal_reachable`,
:func:`~planner_service.core.wrench_stamping.velocity_compatible`,
:func:`~planner_service.core.hybrid_servoing.is_crashing`, ...) call the same
kernels (:func:`_relint_test`,
:func:`~planner_service.core.hybrid_servoing._crashing_into`, ...), so each formula
has one implementation and the batched and per-mode answers agree bit for bit.

Speed: a batched pass builds its cones one after another in one set of scratch
buffers (:class:`~planner_service.core.cones.ConeWork`) instead of allocating arrays per
cone, and Python calls it through :func:`analyze_groups` / :func:`stamp_modes`, which
pass the structures' arrays one by one (numba types a NamedTuple argument in Python).
The tests with a one-dimensional cone (a one-row goal, ``n_av = 1``: most of them) are
decided from the signs of the products (:func:`_relint_products_1`), the same answers
as building the cone.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from planner_service.core._jit import borrowed, keep_alive, kernel
from planner_service.core.cones import (
    _ORIGIN,
    ConeArrays,
    ConeWork,
    Halfspaces,
    PackedCones,
    _add_crosses,
    _borrowed_cones,
    _borrowed_work,
    _cone_work,
    _fit,
    _gram_schmidt,
    _intersection_into,
    _meet_scratch,
    _most_rows,
    _new_buffers,
    _pack,
    _packed_result,
    _relint_products,
    _work_owner,
    _work_rows,
)
from planner_service.core.hybrid_servoing import _crashing_into, _servo
from planner_service.core.margins import _phi_g_into
from planner_service.core.modes import _F, _S

#: Status codes of the kernels: the order of
#: :class:`~planner_service.core.wrench_stamping.Status`, then the two the kernels
#: leave to Python.
SOLUTION, F_INFEASIBLE, GOAL_UNREACHABLE, NO_HFVC, CRASHING, F_INDISTINGUISHABLE = range(6)
PENDING = 6
"""Velocity half found, no crash, ``n_af >= 1``: the force choice remains
(:func:`planner_service.core.force_choice.choose_forces`)."""
NOT_ASKED = 7
"""An F-feasible mode the caller did not ask to stamp."""

#: Goal reachability decided by the kernel (:func:`_stamp_modes` ``reach`` input).
REACH_UNKNOWN = -1
#: Largest goal row count whose reachability the kernel decides exactly (a cone in R^3);
#: larger goals are decided by :func:`~planner_service.core.cones.relint_contains_generated`.
MAX_KERNEL_GOAL_ROWS = 3


class Analysis(NamedTuple):
    """F-feasibility, ``C_m`` and Φ_g of every mode (mode ``i * n_hand_modes + j``)."""

    slot: np.ndarray
    """(n_modes,) int64: index of the mode's ``C_m`` in ``mode_cones``; -1 for ``C_m = {0}``
    found without intersecting (the groups' cones do not meet)."""
    mode_cones: PackedCones
    """``C_m`` of the modes whose groups' cones meet."""
    feasible: np.ndarray
    """(n_modes,) bool: ``C_m ≠ {0}``."""
    phi_g: np.ndarray
    """(n_modes,) Φ_g, 0 for F-infeasible modes."""


class Stamps(NamedTuple):
    """What :func:`_stamp_modes` decided for each mode."""

    status: np.ndarray
    """(n_modes,) int8 status code (module constants)."""
    n_av: np.ndarray
    """(n_modes,) int64 velocity-controlled dimensions (0 unless servoing succeeded)."""
    R_a: np.ndarray
    """(n_modes, 3, 3) scaled ``R_a`` (force rows first)."""
    omega_av: np.ndarray
    """(n_modes, 3): ``ω_av`` in the first ``n_av`` entries."""
    compatible: np.ndarray
    """Concatenated indices of the V-feasible competitors of each pending mode."""
    compatible_offsets: np.ndarray
    """(n_modes + 1,) offsets into ``compatible``."""


@kernel(inline=True)
def _cone_at(p: PackedCones, i: int) -> ConeArrays:
    """Cone ``i`` of a packed set as :class:`ConeArrays` (views)."""
    o = p.offsets
    return ConeArrays(
        p.rays[o[0, i] : o[0, i + 1]],
        p.lineality[o[1, i] : o[1, i + 1]],
        p.facets[o[2, i] : o[2, i + 1]],
        p.span[o[3, i] : o[3, i + 1]],
        p.complement[o[4, i] : o[4, i + 1]],
    )


@kernel(inline=True)
def _halfspaces_of(p: PackedCones, i: int) -> Halfspaces:
    """Facets and complement of cone ``i`` of a packed set (views)."""
    o = p.offsets
    return Halfspaces(p.facets[o[2, i] : o[2, i + 1]], p.complement[o[4, i] : o[4, i + 1]])


@kernel
def _times_transpose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a @ b.T`` by plain loops (the same sums in the same order on every path)."""
    out = np.zeros((a.shape[0], b.shape[0]))
    for i in range(a.shape[0]):
        for j in range(b.shape[0]):
            s = 0.0
            for c in range(a.shape[1]):
                s += a[i, c] * b[j, c]
            out[i, j] = s
    return out


@kernel(inline=True)
def _relint_products_1(a: np.ndarray, c0: int, b: np.ndarray, x: np.ndarray, tol: float) -> bool:
    """:func:`~planner_service.core.cones._relint_products` for one row ``b`` (d = 1): the
    same answer from the signs of the products, without building their cone
    (:func:`_relint_products_1_rows` over all rows of ``a``)."""
    return _relint_products_1_rows(a, 0, a.shape[0], c0, b, x, tol)


@kernel(inline=True)
def _relint_products_1_rows(
    a: np.ndarray, lo: int, hi: int, c0: int, b: np.ndarray, x: np.ndarray, tol: float
) -> bool:
    """:func:`_relint_products_1` of the rows ``a[lo:hi]``, read by index (a batch kernel
    calls it in its loops over modes on one packed array of rows: a view per call costs
    reference-count updates, the same products either way).

    With ``d = 1`` the zero-padded products are ``(s_i, 0, 0)``: each with
    ``sqrt(s_i²) > tol`` becomes a unit row ``(±1, 0, 0)`` of the sign of ``s_i``, the others
    are dropped (the same test as there: ``s_i² + 0 + 0`` is ``s_i²``). Their span is the
    x axis if any row is kept (the Gram-Schmidt residuals are round-off, far below
    ``tol``), else ``{0}``; the one facet is the first kept row's direction when every kept
    row has its sign (every dot product is then about +1, else one is about -1; which
    kept row the Gram-Schmidt pivots on does not matter), none otherwise (a line). The relative-interior test of ``x = (x_0, 0, 0)`` then reads:
    ``sqrt(x_0²) <= tol``: true iff there is no facet; else false with no kept row (the
    complement ``I`` rejects it), true for a line, and for a ray true iff ``x_0`` has
    the ray's sign (the facet's dot product is about ±1 against ``tol``).
    """
    first = 0.0  # sign of the first kept row (0: none kept)
    mixed = False
    for i in range(lo, hi):
        s = 0.0
        for c in range(b.shape[1]):
            s += a[i, c0 + c] * b[0, c]
        if np.sqrt(s * s) > tol:
            sign = 1.0 if s > 0 else -1.0
            if first == 0.0:
                first = sign
            elif sign != first:
                mixed = True
    x0 = x[0]
    if np.sqrt(x0 * x0) <= tol:
        return first == 0.0 or mixed
    return first != 0.0 and (mixed or (x0 > 0) == (first > 0))


@kernel(inline=True)
def _relint_test(
    a: np.ndarray, c0: int, b: np.ndarray, x: np.ndarray, w: ConeWork, tol: float
) -> bool:
    """:func:`~planner_service.core.cones._relint_products` (``x`` in the relative interior
    of the cone of ``a[:, c0:c0 + p] @ b.T``), by :func:`_relint_products_1` when ``b`` has
    one row (a one-row goal, ``n_av = 1``: most tests of a selection)."""
    if b.shape[0] == 1:
        return _relint_products_1(a, c0, b, x, tol)
    return _relint_products(a, c0, b, x, w, tol)


@kernel(inline=True)
def _equality_rows_into(
    normal: np.ndarray, tangent: np.ndarray, code: np.ndarray, hand: bool, out: np.ndarray, k: int
) -> int:
    """Append one group mode's velocity-face equalities ``E v = 0`` (the normals of
    ``f``, ``l``, ``r`` contacts, each ``f`` contact's tangent after its normal), as rows
    on scaled ``V`` (``[e, 0]``, or ``[h, −h]`` with ``hand``), to ``out[k:]``; returns the
    end. The rows of ``N_m`` of :func:`~planner_service.core.modes._natural_constraints`
    (its ``_face_rows``, then ``_scaled_rows``), in their order, without its arrays."""
    for i in range(code.shape[0]):
        c = code[i]
        if c == _S:
            continue
        for t in range(2 if c == _F else 1):
            src = normal if t == 0 else tangent
            for col in range(3):
                out[k, col] = src[i, col]
                out[k, 3 + col] = -src[i, col] if hand else 0.0
            k += 1
    return k


@kernel
def _goal_reachable(face_generators: np.ndarray, G: np.ndarray, b: np.ndarray, tol: float) -> bool:
    """docs/method.md §6.2 for at most :data:`MAX_KERNEL_GOAL_ROWS` goal rows: ``b`` in the
    relative interior of the cone of ``G Γᵀ`` (Γ: the face's generators, rows)."""
    w = _cone_work(_work_rows(face_generators.shape[0]))
    return _relint_test(face_generators, 0, G, b, w, tol)


@kernel
def _velocity_compatible(
    face_generators: np.ndarray, velocity_rows: np.ndarray, omega: np.ndarray, tol: float
) -> bool:
    """V-feasibility (docs/method.md §7 step 3): ``ω_av`` in the relative interior of the
    cone of ``R_a^(av)`` applied to the hand part of the face's generators (scaled V)."""
    w = _cone_work(_work_rows(face_generators.shape[0]))
    return _relint_test(face_generators, 3, velocity_rows, omega, w, tol)


@kernel
def _packed_velocity_generators(
    env_faces: PackedCones, hand_faces: PackedCones, feasible: np.ndarray, nh: int
) -> tuple[np.ndarray, np.ndarray]:
    """Velocity-face generators (rows of 6, scaled ``V``) of every mode with ``feasible``,
    packed: mode ``m``'s are ``rows[offsets[m]:offsets[m + 1]]``.

    The rows of :func:`~planner_service.core.modes._velocity_generators` on the faces'
    canonical generators (``+lineality, −lineality, rays``), written in place: ``(e, e)``
    per environment generator ``e``, ``(0, −h)`` per hand generator ``h``.
    """
    n = feasible.shape[0]
    eo, ho = env_faces.offsets, hand_faces.offsets
    offsets = np.zeros(n + 1, np.int64)
    for m in range(n):
        count = 0
        if feasible[m]:
            i, j = m // nh, m % nh
            count = 2 * (eo[1, i + 1] - eo[1, i]) + eo[0, i + 1] - eo[0, i]
            count += 2 * (ho[1, j + 1] - ho[1, j]) + ho[0, j + 1] - ho[0, j]
        offsets[m + 1] = offsets[m] + count
    rows = np.zeros((offsets[n], 6))
    # The faces' rows read by index in the packed arrays (field 0: rays, 1: lineality),
    # not through per-mode views (each costs reference-count updates).
    e_rays, e_lin = env_faces.rays, env_faces.lineality
    h_rays, h_lin = hand_faces.rays, hand_faces.lineality
    for m in range(n):
        if not feasible[m]:
            continue
        r = offsets[m]
        i, j = m // nh, m % nh
        for part in range(3):  # +lineality, −lineality, rays of the environment face
            src = e_rays if part == 2 else e_lin
            f = 0 if part == 2 else 1
            sign = -1.0 if part == 1 else 1.0
            for q in range(eo[f, i], eo[f, i + 1]):
                for c in range(3):
                    e = sign * src[q, c]
                    rows[r, c] = e
                    rows[r, 3 + c] = e
                r += 1
        for part in range(3):  # the hand face's, negated
            src = h_rays if part == 2 else h_lin
            f = 0 if part == 2 else 1
            sign = -1.0 if part == 1 else 1.0
            for q in range(ho[f, j], ho[f, j + 1]):
                for c in range(3):
                    rows[r, 3 + c] = -(sign * src[q, c])
                r += 1
    return rows, offsets


@kernel
def _analyze(
    env: PackedCones, hand: PackedCones, env_af: int, hand_af: int, tol: float
) -> Analysis:
    """F-feasibility, ``C_m`` and Φ_g of all ``n_e × n_h`` modes (environment-major).

    ``C_e^(m) ⊆ C_e^AF`` and ``C_h^(m) ⊆ C_h^AF``: a group mode whose cone misses the
    other group's all-fixed cone misses all its modes' cones, so those pairs are never
    intersected.

    The meet tests are :func:`~planner_service.core.cones._pair_meets` written out in
    one loop (test ``t``: environment mode ``t`` against the hand's all-fixed cone, then
    each hand mode against the environment's, then the pairs in mode order), copying
    the packed rows by index: views of the packed arrays and inlined helpers taking
    them cost reference-count updates per test. The same rows in the same order, so
    the same answers.
    """
    env = _borrowed_cones(env)  # arguments: alive for the whole call
    hand = _borrowed_cones(hand)
    ne = env.offsets.shape[1] - 1
    nh = hand.offsets.shape[1] - 1
    most = _most_rows(env.offsets[2], env.offsets[4]) + _most_rows(hand.offsets[2], hand.offsets[4])
    s = _meet_scratch(most)
    rows, work = borrowed(s.rows), borrowed(s.work)
    basis, found = borrowed(s.basis), borrowed(s.found)
    e_ge, e_eq, eo = env.facets, env.complement, env.offsets
    h_ge, h_eq, ho = hand.facets, hand.complement, hand.offsets
    e_ok = np.zeros(ne, np.bool_)
    h_ok = np.zeros(nh, np.bool_)
    n = ne * nh
    slot = np.full(n, -1, np.int64)
    pairs = 0
    for t in range(ne + nh + n):
        if t < ne:
            i, j = t, hand_af
        elif t < ne + nh:
            i, j = env_af, t - ne
        else:
            i, j = (t - ne - nh) // nh, (t - ne - nh) % nh
            if not (e_ok[i] and h_ok[j]):
                continue
        # _pair_meets' rows: both groups' inequalities, then both groups' equalities
        # (four copy loops written out: a helper, even inlined, would pay reference-count
        # updates on its two array arguments four times per pair; _jit.py's docstring).
        m = 0
        for r in range(eo[2, i], eo[2, i + 1]):
            for c in range(3):
                rows[m, c] = e_ge[r, c]
            m += 1
        for r in range(ho[2, j], ho[2, j + 1]):
            for c in range(3):
                rows[m, c] = h_ge[r, c]
            m += 1
        n_ge = m
        for r in range(eo[4, i], eo[4, i + 1]):
            for c in range(3):
                rows[m, c] = e_eq[r, c]
            m += 1
        for r in range(ho[4, j], ho[4, j + 1]):
            for c in range(3):
                rows[m, c] = h_eq[r, c]
            m += 1
        # _meets_rows: a line in the cone, else a valid cross product of two rows.
        for r in range(m):
            for c in range(3):
                work[r, c] = rows[r, c]
        met = _gram_schmidt(work, m, basis, tol) < 3
        if not met:
            met = _add_crosses(found, 0, _ORIGIN, False, rows, m, n_ge, tol, True) > 0
        if t < ne:
            e_ok[i] = met
        elif t < ne + nh:
            h_ok[j] = met
        elif met:
            slot[t - ne - nh] = pairs
            pairs += 1
    keep_alive(s)  # the scratch borrowed above, to its last use
    packed_owned, counts, offsets = _new_buffers(pairs)
    # packed through borrowed views (offsets are returned: owned outside the loop)
    packed, counts_b, offsets_b = borrowed(packed_owned), borrowed(counts), borrowed(offsets)
    feasible = np.zeros(n, np.bool_)
    phi_g = np.zeros(n)
    owner = _work_owner(_work_rows(most))
    w = _borrowed_work(owner)  # every C_m is built in w, packed, then replaced
    for m in range(n):
        k = slot[m]
        if k < 0:
            continue
        i, j = m // nh, m % nh
        cm = _intersection_into(_halfspaces_of(env, i), _halfspaces_of(hand, j), w, tol)
        packed = _pack(cm, packed, counts_b, offsets_b, k)
        if cm.span.shape[0] > 0:
            feasible[m] = True
            # w.gens is free once C_m is built: it takes C_m's generators for Φ_g.
            buf = _fit(w.gens, 2 * cm.lineality.shape[0] + cm.rays.shape[0])
            phi_g[m] = _phi_g_into(_cone_at(env, i), _cone_at(hand, j), cm, buf, tol)
    keep_alive(owner)
    mode_cones = _packed_result(packed, counts, offsets)
    keep_alive(packed_owned)  # a grown buffer replaced it in packed, or packed viewed it
    return Analysis(slot, mode_cones, feasible, phi_g)


@kernel
def _stamp_modes(
    env_faces: PackedCones,
    hand_faces: PackedCones,
    env_codes: np.ndarray,
    hand_codes: np.ndarray,
    env_normal: np.ndarray,
    env_tangent: np.ndarray,
    hand_normal: np.ndarray,
    hand_tangent: np.ndarray,
    analysis: Analysis,
    all_fixed: int,
    G: np.ndarray,
    b: np.ndarray,
    asked: np.ndarray,
    reach: np.ndarray,
    tol: float,
    rank_tol: float,
    eigen_tol: float,
    zero_velocity_tol: float,
) -> Stamps:
    """Procedure WrenchStamping up to the choice of force for every mode with ``asked``.

    ``reach[m]`` is 0 or 1 when goal reachability was decided by the caller (goals of
    more than :data:`MAX_KERNEL_GOAL_ROWS` rows), :data:`REACH_UNKNOWN` to decide it here.
    """
    nh = hand_codes.shape[0]
    n = env_codes.shape[0] * nh
    env_codes, hand_codes = borrowed(env_codes), borrowed(hand_codes)  # arguments
    env_normal, env_tangent = borrowed(env_normal), borrowed(env_tangent)
    hand_normal, hand_tangent = borrowed(hand_normal), borrowed(hand_tangent)
    feasible = borrowed(analysis.feasible)
    pc = _borrowed_cones(analysis.mode_cones)
    vg_owned, vg_off_owned = _packed_velocity_generators(env_faces, hand_faces, feasible, nh)
    vg, vg_off = borrowed(vg_owned), borrowed(vg_off_owned)
    most = 0
    for m in range(n):
        most = max(most, vg_off[m + 1] - vg_off[m])
    owner = _work_owner(_work_rows(most))
    w = _borrowed_work(owner)  # the cones of the tests below, one at a time
    status = np.full(n, F_INFEASIBLE, np.int8)
    n_av = np.zeros(n, np.int64)
    r_all = np.zeros((n, 3, 3))
    omega_all = np.zeros((n, 3))
    comp_off = np.zeros(n + 1, np.int64)
    comp = np.empty(n * n, np.int64)
    af_slot = analysis.slot[all_fixed]
    af_feasible = feasible[all_fixed]
    # N_m of the mode at hand: at most two rows per contact (an f contact's).
    n_rows_owned = np.empty((2 * (env_codes.shape[1] + hand_codes.shape[1]), 6))
    n_rows = borrowed(n_rows_owned)
    one_goal = G.shape[0] == 1
    for m in range(n):
        comp_off[m + 1] = comp_off[m]
        if not feasible[m]:
            continue
        if not asked[m]:
            status[m] = NOT_ASKED
            continue
        if reach[m] != REACH_UNKNOWN:
            ok = reach[m] == 1
        elif one_goal:  # _relint_test's two cases, the one-row case on rows by index
            ok = _relint_products_1_rows(vg, vg_off[m], vg_off[m + 1], 0, G, b, tol)
        else:
            ok = _relint_products(vg[vg_off[m] : vg_off[m + 1]], 0, G, b, w, tol)
        if not ok:
            status[m] = GOAL_UNREACHABLE
            continue
        i, j = m // nh, m % nh
        r = _equality_rows_into(env_normal, env_tangent, env_codes[i], False, n_rows, 0)
        r = _equality_rows_into(hand_normal, hand_tangent, hand_codes[j], True, n_rows, r)
        nav, r_a, omega = _servo(n_rows[:r], G, b, rank_tol, eigen_tol)
        if nav < 0:
            status[m] = NO_HFVC
            continue
        naf = 3 - nav
        r_av = np.ascontiguousarray(r_a[naf:])
        if af_feasible and _crashing_into(
            _halfspaces_of(pc, af_slot), r_av, omega, zero_velocity_tol, w, tol
        ):
            status[m] = CRASHING
            continue
        n_av[m] = nav
        r_all[m] = r_a
        omega_all[m, :nav] = omega
        k = comp_off[m]
        for q in range(n):  # _relint_test's two cases, as for the goal above
            if q == m or not feasible[q]:
                continue
            if nav == 1:
                compatible = _relint_products_1_rows(
                    vg, vg_off[q], vg_off[q + 1], 3, r_av, omega, tol
                )
            else:
                compatible = _relint_products(vg[vg_off[q] : vg_off[q + 1]], 3, r_av, omega, w, tol)
            if compatible:
                comp[k] = q
                k += 1
        if naf == 0:
            status[m] = F_INDISTINGUISHABLE if k > comp_off[m] else SOLUTION
            continue  # a solution's competitors are none: nothing to keep
        status[m] = PENDING
        comp_off[m + 1] = k
    keep_alive(owner)
    keep_alive(vg_owned)
    keep_alive(vg_off_owned)
    keep_alive(n_rows_owned)
    return Stamps(status, n_av, r_all, omega_all, comp[: comp_off[n]].copy(), comp_off)


# Entry points from Python. numba's dispatcher types a NamedTuple argument in Python
# (about 1 µs per structure) but an array argument in C, so these spell the
# structures' arrays out and rebuild them inside the compiled call.
def analyze_groups(
    env: PackedCones, hand: PackedCones, env_af: int, hand_af: int, tol: float
) -> Analysis:
    """:func:`_analyze` (F-feasibility, ``C_m`` and Φ_g of every mode) from Python."""
    return _analyze_flat(*env, *hand, env_af, hand_af, tol)


@kernel
def _analyze_flat(
    e_rays, e_lineality, e_facets, e_span, e_complement, e_offsets,
    h_rays, h_lineality, h_facets, h_span, h_complement, h_offsets,
    env_af: int, hand_af: int, tol: float,
) -> Analysis:  # fmt: skip
    """:func:`_analyze` with the two :class:`PackedCones` as their arrays."""
    env = PackedCones(e_rays, e_lineality, e_facets, e_span, e_complement, e_offsets)
    hand = PackedCones(h_rays, h_lineality, h_facets, h_span, h_complement, h_offsets)
    return _analyze(env, hand, env_af, hand_af, tol)


def stamp_modes(
    env_faces: PackedCones,
    hand_faces: PackedCones,
    env_codes: np.ndarray,
    hand_codes: np.ndarray,
    env_normal: np.ndarray,
    env_tangent: np.ndarray,
    hand_normal: np.ndarray,
    hand_tangent: np.ndarray,
    analysis: Analysis,
    all_fixed: int,
    G: np.ndarray,
    b: np.ndarray,
    asked: np.ndarray,
    reach: np.ndarray,
    tol: float,
    rank_tol: float,
    eigen_tol: float,
    zero_velocity_tol: float,
) -> Stamps:
    """:func:`_stamp_modes` (the same arguments) from Python."""
    return _stamp_modes_flat(
        *env_faces,
        *hand_faces,
        env_codes,
        hand_codes,
        env_normal,
        env_tangent,
        hand_normal,
        hand_tangent,
        analysis.slot,
        *analysis.mode_cones,
        analysis.feasible,
        analysis.phi_g,
        all_fixed,
        G,
        b,
        asked,
        reach,
        tol,
        rank_tol,
        eigen_tol,
        zero_velocity_tol,
    )


@kernel
def _stamp_modes_flat(
    e_rays, e_lineality, e_facets, e_span, e_complement, e_offsets,
    h_rays, h_lineality, h_facets, h_span, h_complement, h_offsets,
    env_codes, hand_codes, env_normal, env_tangent, hand_normal, hand_tangent,
    slot, m_rays, m_lineality, m_facets, m_span, m_complement, m_offsets, feasible, phi_g,
    all_fixed: int, G, b, asked, reach,
    tol: float, rank_tol: float, eigen_tol: float, zero_velocity_tol: float,
) -> Stamps:  # fmt: skip
    """:func:`_stamp_modes` with its structures (:class:`PackedCones`, :class:`Analysis`)
    as their arrays."""
    mode_cones = PackedCones(m_rays, m_lineality, m_facets, m_span, m_complement, m_offsets)
    return _stamp_modes(
        PackedCones(e_rays, e_lineality, e_facets, e_span, e_complement, e_offsets),
        PackedCones(h_rays, h_lineality, h_facets, h_span, h_complement, h_offsets),
        env_codes,
        hand_codes,
        env_normal,
        env_tangent,
        hand_normal,
        hand_tangent,
        Analysis(slot, mode_cones, feasible, phi_g),
        all_fixed,
        G,
        b,
        asked,
        reach,
        tol,
        rank_tol,
        eigen_tol,
        zero_velocity_tol,
    )
