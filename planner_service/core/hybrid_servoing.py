"""Hybrid servoing: the velocity half of Hou & Mason (ICRA 2019), deterministic
(paper eq. ``hfvc``, ``v command``, line ``hybrid servoing`` of Procedure
WrenchStamping; docs/method.md §6).

Inputs are scaled (docs/method.md §4): natural constraints ``N V = 0`` of the chosen
mode and the goal ``G V = b``. Output: the force-velocity split ``R_a`` (force rows
first), ``n_af + n_av = 3``, and the velocity command ``ω_av``:

1. ``n_av = rank[N; G] − rank N``; ``n_av = 0`` means no HFVC.
2. ``B_c``: orthonormal basis of the vectors of ``rowspace[N; G]`` whose object part
   is zero (hand-only directions); ``P_N`` projects onto ``null(N)``.
3. The velocity-controlled rows ``C = B_c k_i`` use the top ``n_av`` eigenvectors of
   ``B_cᵀ P_N B_c`` — the exact optimum of the ICRA 2019 cost (unit, orthogonal rows
   as far as possible from the natural constraints), where the authors' code
   iterated a random gradient descent.
4. ``R_a = [orthonormal complement of C_a; C_a]`` with ``C_a`` the hand part of ``C``,
   ``ω_av = C V*`` for any solution ``V*``, rows flipped so ``ω_av >= 0``.

The result is the velocity half of an :class:`~planner_service.core.hfvc.Hfvc`: its
force targets are ``η_af = 0`` until Procedure WrenchStamping chooses them
(:mod:`planner_service.core.wrench_stamping`).
"""

from __future__ import annotations

import numpy as np

from planner_service.core._jit import kernel
from planner_service.core.cones import (
    TOL,
    Cone,
    ConeWork,
    Halfspaces,
    MeetScratch,
    _complement,
    _cone_data,
    _cone_work,
    _fit,
    _generated_into,
    _meets_rows,
    _unit_rows_into,
    _work_rows,
)
from planner_service.core.hfvc import Hfvc

#: Relative threshold (Gram-Schmidt residual over the largest row norm) for ranks of
#: the unit-scale, scaled-units constraint matrices; exact dependencies leave ~1e-15,
#: genuine rows are O(1).
RANK_TOL = 1e-9

#: Commanded velocities (scaled m/s) below this count as zero in the velocity cone:
#: such a direction can push both ways (round-off of an exact zero is ~1e-16).
ZERO_VELOCITY_TOL = 1e-9

#: Smallest eigenvalue of B_cᵀ P_N B_c for a velocity row to count as independent of
#: the natural constraints (eigenvalues are squared sines of angles, in [0, 1]).
EIGEN_TOL = 1e-9


# The row operations below are written as loops over one row of scratch, not as array
# expressions (``u - np.sum(u * b) * b``), which allocate a temporary per operation.
# Each sum runs from 0.0 in column order, as numba's ``np.sum`` does, so the compiled
# results are the same bits as the array expressions'.
@kernel(inline=True)
def _row_dot(a: np.ndarray, i: int, b: np.ndarray, j: int) -> float:
    """``a[i] · b[j]``, summed from 0.0 in column order."""
    s = 0.0
    for c in range(a.shape[1]):
        s += a[i, c] * b[j, c]
    return s


@kernel(inline=True)
def _row_subtract(a: np.ndarray, i: int, d: float, b: np.ndarray, j: int) -> None:
    """``a[i] = a[i] - d * b[j]`` in place."""
    for c in range(a.shape[1]):
        a[i, c] = a[i, c] - d * b[j, c]


@kernel(inline=True)
def _row_divide(a: np.ndarray, i: int, d: float) -> None:
    """``a[i] = a[i] / d`` in place."""
    for c in range(a.shape[1]):
        a[i, c] = a[i, c] / d


@kernel(inline=True)
def _orthonormalize_into(out: np.ndarray, k: int, u: np.ndarray, passes: int) -> None:
    """Orthogonalize the row ``u[0]`` against ``out[:k]`` and normalize it, ``passes``
    times, then store it as ``out[k]``."""
    for _ in range(passes):
        for j in range(k):
            _row_subtract(u, 0, _row_dot(u, 0, out, j), out, j)
        _row_divide(u, 0, np.sqrt(_row_dot(u, 0, u, 0)))
    for c in range(u.shape[1]):
        out[k, c] = u[0, c]


@kernel
def _orthonormal_rows(a: np.ndarray, tol: float) -> np.ndarray:
    """Orthonormal basis (rows) of the row space of ``a`` (m, n), by pivoted modified
    Gram-Schmidt with re-orthogonalization; residuals below ``tol`` times the largest
    row norm count as dependent."""
    m, n = a.shape
    work = a.copy()
    scale = 1.0
    for i in range(m):
        scale = max(scale, np.sqrt(_row_dot(work, i, work, i)))
    basis = np.empty((min(m, n), n))
    u = np.empty((1, n))
    k = 0
    for _ in range(min(m, n)):
        best, best_n = -1, tol * scale
        for i in range(m):
            nn = np.sqrt(_row_dot(work, i, work, i))
            if nn > best_n:
                best, best_n = i, nn
        if best < 0:
            break
        for c in range(n):
            u[0, c] = work[best, c] / best_n
        _orthonormalize_into(basis, k, u, 2)  # "twice is enough"
        for i in range(m):
            _row_subtract(work, i, _row_dot(work, i, basis, k), basis, k)
        k += 1
    return basis[:k].copy()


@kernel
def _complement_rows(basis: np.ndarray, n: int) -> np.ndarray:
    """Orthonormal basis (rows) of the orthogonal complement in R^n of orthonormal rows:
    the coordinate axes, orthogonalized, taking the largest residual first."""
    cand = np.eye(n)
    for i in range(n):
        for j in range(basis.shape[0]):
            _row_subtract(cand, i, _row_dot(cand, i, basis, j), basis, j)
    out = np.empty((n - basis.shape[0], n))
    u = np.empty((1, n))
    for k in range(n - basis.shape[0]):
        best, best_n = 0, -1.0
        for i in range(n):
            nn = _row_dot(cand, i, cand, i)
            if nn > best_n:
                best, best_n = i, nn
        root = np.sqrt(best_n)
        for c in range(n):
            u[0, c] = cand[best, c] / root
        _orthonormalize_into(out, k, u, 1)
        for i in range(n):
            _row_subtract(cand, i, _row_dot(cand, i, out, k), out, k)
    return out


@kernel(inline=True)
def _no_hfvc() -> tuple[int, np.ndarray, np.ndarray]:
    """:func:`_servo`'s result when there is no HFVC (``n_av = -1``), made only where
    it is returned."""
    return -1, np.zeros((3, 3)), np.zeros(0)


@kernel
def _servo(N: np.ndarray, G: np.ndarray, b: np.ndarray, rank_tol: float, eigen_tol: float):
    """Steps 1 and 3–5 of docs/method.md §6; ``n_av = -1`` when there is no HFVC."""
    rn = N.shape[0]
    ng = np.empty((rn + G.shape[0], 6))  # [N; G] (numba's np.vstack costs more)
    for i in range(rn):
        for col in range(6):
            ng[i, col] = N[i, col]
    for i in range(G.shape[0]):
        for col in range(6):
            ng[rn + i, col] = G[i, col]
    basis_n = _orthonormal_rows(N, rank_tol)
    basis_ng = _orthonormal_rows(ng, rank_tol)
    n_av = basis_ng.shape[0] - basis_n.shape[0]
    if n_av <= 0 or n_av > 3:
        return _no_hfvc()
    # Hand-only vectors of rowspace[N; G]: y · basis_ng with object part zero, i.e.
    # y orthogonal to the columns of the object part.
    r = basis_ng.shape[0]
    obj = _orthonormal_rows(np.ascontiguousarray(basis_ng[:, :3].T), rank_tol)
    y = _complement_rows(obj, r)
    if y.shape[0] < n_av:
        return _no_hfvc()
    b_c = y @ basis_ng  # (q, 6), orthonormal rows
    p_n = np.eye(6) - basis_n.T @ basis_n
    w, k = np.linalg.eigh(b_c @ p_n @ b_c.T)
    order = np.argsort(-w, kind="mergesort")[:n_av]
    if w[order[n_av - 1]] <= eigen_tol:
        return _no_hfvc()
    c = np.empty((n_av, 6))
    for i in range(n_av):
        v = k[:, order[i]] @ b_c
        big = np.argmax(np.abs(v))  # canonical sign: largest component positive
        c[i] = v if v[big] >= 0 else -v
    rhs = np.zeros(ng.shape[0])
    rhs[rn:] = b
    v_star = np.linalg.lstsq(ng, rhs)[0]
    omega = c @ v_star
    for i in range(n_av):
        if omega[i] < 0:
            c[i] = -c[i]
    # C_a rows are orthonormal in exact arithmetic; re-orthonormalize in order.
    c_a = np.ascontiguousarray(c[:, 3:])
    for i in range(n_av):
        for j in range(i):
            _row_subtract(c_a, i, _row_dot(c_a, i, c_a, j), c_a, j)
        _row_divide(c_a, i, np.sqrt(_row_dot(c_a, i, c_a, i)))
    r_a = np.vstack((_complement(c_a), c_a))
    return n_av, r_a, c_a @ v_star[3:]


def hybrid_servoing(
    N: np.ndarray, G: np.ndarray, b: np.ndarray, characteristic_length: float
) -> Hfvc | None:
    """Velocity half of hybrid servoing (docs/method.md §6, steps 1, 3–5).

    The goal must already be known to be reachable in the mode (step 2,
    :func:`planner_service.core.wrench_stamping.goal_reachable`).

    Parameters
    ----------
    N : (r, 6)
        Natural constraints of the mode, scaled.
    G : (k, 6), b : (k,)
        Goal ``G V = b``, scaled.
    characteristic_length : float
        ``L`` (m) of the scaling, for the HFVC's rows in original units.

    Returns
    -------
    Hfvc or None
        ``R_a``, ``n_af``, ``ω_av`` and ``η_af = 0``; ``None`` when no HFVC exists:
        ``n_av = 0``, or the goal needs more velocity-controlled directions than
        hand-only rows can provide.
    """
    n_av, r_a, omega = _servo(
        np.ascontiguousarray(np.asarray(N, dtype=float).reshape(-1, 6)),
        np.ascontiguousarray(np.asarray(G, dtype=float).reshape(-1, 6)),
        np.ascontiguousarray(np.asarray(b, dtype=float).reshape(-1)),
        RANK_TOL,
        EIGEN_TOL,
    )
    if n_av < 0:
        return None
    return Hfvc.from_scaled(
        r_a, 3 - n_av, omega, np.zeros(3 - n_av), characteristic_length, validate=False
    )  # R_a orthonormal by construction


@kernel
def _velocity_cone_generators(rows: np.ndarray, omega: np.ndarray, zero_tol: float) -> np.ndarray:
    """Generators of ``C_v``: ``−R_a^(av)`` rows, then ``+R_a^(av)`` rows where ``|ω_av| <= zero_tol``."""
    n = rows.shape[0]
    zero = 0
    for i in range(n):
        if abs(omega[i]) <= zero_tol:
            zero += 1
    out = np.empty((n + zero, 3))
    k = n
    for i in range(n):
        for c in range(3):
            out[i, c] = -rows[i, c]
        if abs(omega[i]) <= zero_tol:
            for c in range(3):
                out[k, c] = rows[i, c]
            k += 1
    return out


@kernel
def _crashing(
    all_fixed: Halfspaces, rows: np.ndarray, omega: np.ndarray, zero_tol: float, tol: float
) -> bool:
    """``C_AF ∩ C_v ≠ {0}`` for ``C_AF`` by its halfspaces and ``C_v`` of ``(R_a^(av), ω_av)``."""
    n = all_fixed.inequalities.shape[0] + all_fixed.equalities.shape[0] + 2 * rows.shape[0]
    return _crashing_into(all_fixed, rows, omega, zero_tol, _cone_work(_work_rows(n)), tol)


@kernel
def _crashing_into(
    all_fixed: Halfspaces,
    rows: np.ndarray,
    omega: np.ndarray,
    zero_tol: float,
    w: ConeWork,
    tol: float,
) -> bool:
    """:func:`_crashing` on the buffers ``w``: ``C_v``'s generators (those of
    :func:`_velocity_cone_generators`, in its order) go straight into ``w.gens``.

    ``C_AF ∩ C_v ≠ {0}`` is decided as :func:`~planner_service.core.cones._intersection_into`
    builds the intersection — the same unit rows (``C_AF``'s facets, ``C_v``'s, then both
    complements), the same null-space test and cross products — but stops at the first
    witness (:func:`~planner_service.core.cones._meets_rows`): the intersection is
    non-zero exactly when it has a line or an extreme ray, and the rest of its
    construction (its rays' cone) is not needed for the answer.
    """
    n = rows.shape[0]
    gens = _fit(w.gens, 2 * n)
    k = n
    for i in range(n):
        for c in range(3):
            gens[i, c] = -rows[i, c]
        if abs(omega[i]) <= zero_tol:
            for c in range(3):
                gens[k, c] = rows[i, c]
            k += 1
    facets, _, comp = _generated_into(gens, k, w, tol)
    ge_a, eq_a = all_fixed.inequalities, all_fixed.equalities
    total = ge_a.shape[0] + facets.shape[0] + eq_a.shape[0] + comp.shape[0]
    planes = _fit(w.planes, total)  # not w.facets / w.comp, which hold C_v's rows
    ni = _unit_rows_into(facets, planes, _unit_rows_into(ge_a, planes, 0, tol), tol)
    end = _unit_rows_into(comp, planes, _unit_rows_into(eq_a, planes, ni, tol), tol)
    return _meets_rows(MeetScratch(planes, _fit(w.work, end), w.basis, w.cand), end, ni, tol)


def velocity_cone(servo: Hfvc, zero_tol: float = ZERO_VELOCITY_TOL) -> Cone:
    """``C_v = {−R_a^(av)ᵀ τ : τ >= 0}``, both signs where ``ω_av = 0`` (paper eq. velocity cone)."""
    gens = _velocity_cone_generators(
        np.ascontiguousarray(servo.scaled_velocity_rows, dtype=float),
        np.ascontiguousarray(servo.omega_av, dtype=float),
        zero_tol,
    )
    return Cone(*_cone_data(gens, TOL))


def is_crashing(servo: Hfvc, all_fixed_cone: Cone) -> bool:
    """Crashing check ``C_AF ∩ C_v ≠ {0}`` (paper eq. crashing condition AF, docs/method.md §6.6)."""
    return bool(
        _crashing(
            all_fixed_cone.halfspaces,
            np.ascontiguousarray(servo.scaled_velocity_rows, dtype=float),
            np.ascontiguousarray(servo.omega_av, dtype=float),
            ZERO_VELOCITY_TOL,
            TOL,
        )
    )
