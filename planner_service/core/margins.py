"""Geometric stability margin Φ_g (paper eqs. ``distance function``, ``cone depth``,
``stability margin``; docs/method.md §5).

* ``Δ(F, E) = arcsin(n_F · E)``: angle of the unit ray ``E`` above the facet ``F``
  (inward unit normal ``n_F``), in radians for every cone (the authors' code
  returned the sine for 3+ generator cones; we do not).
* For a planar outer cone (a fan), the facets are its two boundary rays and ``Δ`` is
  the in-plane angle from the facet ray towards ``E`` (atan2, valid past π/2); a
  half-plane's facet is its boundary line, where the angle is ``arcsin``.
* ``σ(C_a, C_b) = min_j max_i Δ(F_j, E_i)`` over facets of ``C_a`` and edges
  (canonical generators) of ``C_b ⊆ C_a``. A single-generator ``C_a`` gives 0; a
  subspace (line, plane, whole space) has no facet to rotate across and gives +∞.
* ``Φ_g = min(σ(C_e, C_m), σ(C_h, C_m))`` with ``C_m = C_e ∩ C_h``, except that when
  ``C_m`` equals ``C_e`` (as a set) ``C_e`` cannot lose the intersection by rotating
  and ``Φ_g = σ(C_h, C_m)``; likewise when ``C_m`` equals ``C_h``.
"""

from __future__ import annotations

import math

import numpy as np

from planner_service.core._jit import kernel
from planner_service.core.cones import (
    TOL,
    Cone,
    ConeArrays,
    Halfspaces,
    _cone_subset,
    _dot3,
    _generators_into,
    _intersection_data,
)
from planner_service.core.contacts import ContactSystem
from planner_service.core.modes import mode_wrench_cones


def facet_distance(facet_normal: np.ndarray, ray: np.ndarray) -> float:
    """``Δ(F, E) = arcsin(n_F · E)`` for unit ``n_F`` and unit ``E`` (paper eq. distance function)."""
    return math.asin(max(-1.0, min(1.0, float(np.dot(facet_normal, ray)))))


@kernel
def _facet_ray(q: np.ndarray, rays: np.ndarray, planar_fan: bool) -> np.ndarray:
    """A fan's facet ``F`` is its boundary ray ``r`` with ``q · r = 0`` (``q`` points into
    the fan); other cones' facets are planes and need no ray (``q`` is returned)."""
    r = rays[0] if rays.shape[0] > 0 else q
    if planar_fan:
        best = np.inf
        for k in range(rays.shape[0]):
            d = abs(_dot3(rays[k], q))
            if d < best:
                best, r = d, rays[k]
    return r


@kernel(inline=True)
def _facet_delta(q, r, planar_fan: bool, e) -> float:
    """``Δ(F, E)``: ``arcsin(q · E)`` for a facet plane with inward unit normal ``q``; for a
    fan's boundary ray ``r`` the in-plane angle ``atan2(q · E, r · E)`` (3-vectors: array
    rows or 3-tuples)."""
    qe = _dot3(q, e)
    if planar_fan:
        return math.atan2(qe, _dot3(r, e))
    return math.asin(min(1.0, max(-1.0, qe)))


@kernel
def _facet_depth(q: np.ndarray, rays: np.ndarray, planar_fan: bool, edges: np.ndarray) -> float:
    """``max_i Δ(F, E_i)`` for the facet with inward normal ``q`` of a cone with ``rays``."""
    r = _facet_ray(q, rays, planar_fan)
    # 3-tuples, not array rows: a compiled call per edge taking arrays would pay
    # reference-count updates for each (the same products either way).
    qt, rt = (q[0], q[1], q[2]), (r[0], r[1], r[2])
    worst = -np.inf
    for i in range(edges.shape[0]):
        e = (edges[i, 0], edges[i, 1], edges[i, 2])
        worst = max(worst, _facet_delta(qt, rt, planar_fan, e))
    return worst


@kernel
def _depth(facets: np.ndarray, rays: np.ndarray, planar_fan: bool, edges: np.ndarray) -> float:
    """``min_j max_i Δ(F_j, E_i)`` over facet normals and unit edges (see :func:`cone_depth`).

    :func:`_facet_depth` of each facet written out over 3-tuples and row indices: a
    compiled call per facet taking array rows (views) paid atomic reference-count
    updates per row, which cost more than the arithmetic. The products, their order
    and the ties (the first ray of least ``|q · r|``) are those of :func:`_facet_ray`
    and :func:`_facet_depth`.
    """
    depth = np.inf
    for j in range(facets.shape[0]):
        qt = (facets[j, 0], facets[j, 1], facets[j, 2])
        rt = qt
        if rays.shape[0] > 0:
            rt = (rays[0, 0], rays[0, 1], rays[0, 2])
        if planar_fan:
            best = np.inf
            for k in range(rays.shape[0]):
                d = abs(_dot3((rays[k, 0], rays[k, 1], rays[k, 2]), qt))
                if d < best:
                    best, rt = d, (rays[k, 0], rays[k, 1], rays[k, 2])
        worst = -np.inf
        for i in range(edges.shape[0]):
            e = (edges[i, 0], edges[i, 1], edges[i, 2])
            worst = max(worst, _facet_delta(qt, rt, planar_fan, e))
        depth = min(depth, worst)
    return depth


@kernel(inline=True)
def _sigma(outer: ConeArrays, inner_gens: np.ndarray) -> float:
    """σ of an outer cone over the inner cone's canonical generators."""
    n_lin = outer.lineality.shape[0]
    if 2 * n_lin + outer.rays.shape[0] == 1:
        return 0.0
    if outer.facets.shape[0] == 0:
        return np.inf
    planar_fan = outer.span.shape[0] == 2 and n_lin == 0
    return _depth(outer.facets, outer.rays, planar_fan, inner_gens)


@kernel(inline=True)
def _is_same_cone(outer: ConeArrays, mode: ConeArrays, tol: float) -> bool:
    """Whether ``C_m`` equals ``outer``; as ``C_m ⊆ outer`` always, iff ``outer ⊆ C_m``."""
    return outer.span.shape[0] == mode.span.shape[0] and _cone_subset(
        outer, Halfspaces(mode.facets, mode.complement), tol
    )


@kernel(inline=True)
def _phi_g(env: ConeArrays, hand: ConeArrays, mode: ConeArrays, tol: float) -> float:
    """Φ_g from the arrays of ``C_e``, ``C_h`` and ``C_m = C_e ∩ C_h`` (docs/method.md §5)."""
    n = 2 * mode.lineality.shape[0] + mode.rays.shape[0]
    return _phi_g_into(env, hand, mode, np.empty((n, 3)), tol)


@kernel(inline=True)
def _phi_g_into(
    env: ConeArrays, hand: ConeArrays, mode: ConeArrays, buf: np.ndarray, tol: float
) -> float:
    """:func:`_phi_g` with ``C_m``'s canonical generators written to ``buf`` (enough rows)."""
    if mode.rays.shape[0] == 0 and mode.lineality.shape[0] == 0:
        return 0.0
    mg = buf[: _generators_into(mode, buf)]
    if _is_same_cone(env, mode, tol):
        return _sigma(hand, mg)
    if _is_same_cone(hand, mode, tol):
        return _sigma(env, mg)
    return min(_sigma(env, mg), _sigma(hand, mg))


@kernel
def _phi_g_of(env: ConeArrays, hand: ConeArrays, tol: float) -> float:
    """:func:`_phi_g` computing ``C_m`` first (one compiled call)."""
    mode = _intersection_data(
        Halfspaces(env.facets, env.complement), Halfspaces(hand.facets, hand.complement), tol
    )
    return _phi_g(env, hand, mode, tol)


@kernel
def _phi_g_flat(
    env_rays,
    env_lineality,
    env_facets,
    env_span,
    env_complement,
    hand_rays,
    hand_lineality,
    hand_facets,
    hand_span,
    hand_complement,
    mode_rays,
    mode_lineality,
    mode_facets,
    mode_span,
    mode_complement,
    tol: float,
) -> float:
    """:func:`_phi_g` with the three cones' :class:`ConeArrays` fields as separate arrays.

    This entry point exists for speed only: numba's dispatcher types array arguments
    in C but NamedTuple arguments in Python (about 1 µs each), and Φ_g is evaluated
    for every F-feasible mode. It is the one place the fields are spelled out.
    """
    env = ConeArrays(env_rays, env_lineality, env_facets, env_span, env_complement)
    hand = ConeArrays(hand_rays, hand_lineality, hand_facets, hand_span, hand_complement)
    mode = ConeArrays(mode_rays, mode_lineality, mode_facets, mode_span, mode_complement)
    return _phi_g(env, hand, mode, tol)


def cone_depth(outer: Cone, inner: Cone) -> float:
    """``σ(C_a, C_b)``: depth of ``inner`` inside ``outer`` (paper eq. cone depth).

    Parameters
    ----------
    outer : Cone
        ``C_a``.
    inner : Cone
        ``C_b ⊆ C_a``, non-trivial.

    Returns
    -------
    float
        Radians; 0 for a single-generator ``outer``, +∞ when ``outer`` is a subspace.
    """
    return float(_sigma(outer.arrays, inner.generators))


def geometric_margin(env_cone: Cone, hand_cone: Cone, mode_cone: Cone | None = None) -> float:
    """``Φ_g(C_e, C_h)`` (paper eq. stability margin, with the equality rule of docs/method.md §5).

    ``C_m = C_e ∩ C_h ⊆ C_e`` always, so ``C_m`` equals ``C_e`` exactly when it has
    the same dimension and contains ``C_e``'s generators.

    Parameters
    ----------
    env_cone, hand_cone : Cone
        ``C_e^(m)`` and ``C_h^(m)``.
    mode_cone : Cone, optional
        ``C_m = C_e ∩ C_h`` if already computed.

    Returns
    -------
    float
        Radians; 0 when the mode is F-infeasible (``C_m = {0}``).
    """
    if mode_cone is None:
        return float(_phi_g_of(env_cone.arrays, hand_cone.arrays, TOL))
    e, h, m = env_cone, hand_cone, mode_cone
    return float(
        _phi_g_flat(
            e.rays,
            e.lineality,
            e.facets,
            e.span,
            e.complement,
            h.rays,
            h.lineality,
            h.facets,
            h.span,
            h.complement,
            m.rays,
            m.lineality,
            m.facets,
            m.span,
            m.complement,
            TOL,
        )
    )


def mode_margin(system: ContactSystem, mode: str) -> float:
    """Φ_g of one mode of a contact system (docs/method.md §5), without enumerating the
    other modes: 0 when the mode is F-infeasible.

    Raises
    ------
    ModeError
        If the mode string does not fit the contact system.
    """
    env, hand = mode_wrench_cones(system, mode)
    return float(_phi_g_of(env.arrays, hand.arrays, TOL))


__all__ = ["TOL", "cone_depth", "facet_distance", "geometric_margin", "mode_margin"]
