"""Exact polyhedral convex cones in the 3-D planar wrench (or twist) space.

The paper's wrench-space analysis (eq. ``h cone and e cone``, ``eq: cone depth``)
needs, for cones of a handful of generators: both representations (generators and
inward facet normals), intersection, equality, membership of a point in the cone and
in its relative interior, and projection onto 1-D/2-D subspaces. In R^3 all of these
have exact combinatorial answers through cross products, so no LP is needed. Every
degenerate cone is handled (docs/method.md §5): ``{0}``, a ray, a line, a planar fan,
a half-plane, a whole plane, a pointed 3-D cone, a wedge (3-D with a line of
lineality), a half-space and the whole space.

Representation of a cone ``C`` (all rows unit vectors):

* ``span``: orthonormal basis of the linear hull of ``C``; ``complement`` its
  orthogonal complement, so ``complement @ x == 0`` for ``x`` in the hull;
* ``facets``: inward normals, lying in the span, so that
  ``C = {x in span : facets @ x >= 0}`` (for a planar cone the facets are its
  boundary rays and the normals are in-plane, "dimension reduced" as in the paper);
* ``lineality``: orthonormal basis of the largest subspace in ``C``;
* ``rays``: extreme rays of the pointed part ``C ∩ lineality^⊥``;
* ``generators``: ``±lineality`` then ``rays`` — a canonical generating set.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import NamedTuple

import numpy as np

from planner_service.core._jit import borrowed, kernel

#: Zero threshold for dot products and cross-product norms of unit vectors. Scene
#: data are O(1) after scaling (docs/method.md §4); exact degeneracies such as
#: parallel table normals leave residuals near 1e-16, generic geometry is separated
#: by far more than 1e-6, so 1e-9 splits the two with margin on both sides.
TOL = 1e-9

_EMPTY = np.zeros((0, 3))
_ORIGIN = (0.0, 0.0, 0.0)  # the unused ``u`` of :func:`_add_crosses` over pairs of rows


# ------------------------------------------------------------- named array structures
# The compiled kernels pass these NamedTuples of arrays to each other (numba compiles
# them to plain structs, so naming costs nothing inside compiled code).
class ConeArrays(NamedTuple):
    """Both representations of one cone as arrays (the fields of :class:`Cone`).

    See the module docstring for the meaning of each field; every row is a unit vector.
    """

    rays: np.ndarray
    lineality: np.ndarray
    facets: np.ndarray
    span: np.ndarray
    complement: np.ndarray


#: Field names of :class:`ConeArrays` (and :class:`Cone`), in their packed order.
CONE_FIELDS = ConeArrays._fields


class Halfspaces(NamedTuple):
    """The cone ``{x : inequalities @ x >= 0, equalities @ x == 0}`` by its rows (k, 3)."""

    inequalities: np.ndarray
    equalities: np.ndarray


class PackedCones(NamedTuple):
    """Many cones' :class:`ConeArrays` stacked field by field.

    Cone ``i``'s rows of field ``j`` (in :data:`CONE_FIELDS` order) are
    ``self[j][offsets[j, i]:offsets[j, i + 1]]``.
    """

    rays: np.ndarray
    lineality: np.ndarray
    facets: np.ndarray
    span: np.ndarray
    complement: np.ndarray
    offsets: np.ndarray


class PackedHalfspaces(NamedTuple):
    """The :class:`Halfspaces` (facets, complement) of many cones, stacked.

    Cone ``i``: ``inequalities[inequality_offsets[i]:inequality_offsets[i + 1]]``, and
    likewise for the equalities.
    """

    inequalities: np.ndarray
    inequality_offsets: np.ndarray
    equalities: np.ndarray
    equality_offsets: np.ndarray


class ConeWork(NamedTuple):
    """Scratch rows for building cones one after another without allocating
    (:func:`_cone_work`).

    The cone built last (:func:`_generated_cone`, :func:`_halfspace_into`, ...) lives in
    these buffers, as views, until the next one is built; a batch kernel packs or uses
    it before building the next. A buffer with too few rows for a cone is replaced by a
    fresh array for that cone only (:func:`_fit`), so any size is correct and the sizes
    only decide how often that happens (:func:`_work_rows`).
    """

    planes: np.ndarray
    """(R, 3): the constraint rows of a ray search, then the lineality it finds."""
    work: np.ndarray
    """(R, 3): the Gram-Schmidt work copy."""
    cand: np.ndarray
    """(R, 3): the cross-product directions kept by a ray search (its rays)."""
    gens: np.ndarray
    """(R, 3): generators given to the second stage (raw)."""
    unit: np.ndarray
    """(R, 3): those generators as unit rows."""
    facets: np.ndarray
    """(R, 3): facet normals."""
    basis: np.ndarray
    """(3, 3): the Gram-Schmidt basis of a ray search."""
    span: np.ndarray
    """(3, 3): the span of the cone."""
    comp: np.ndarray
    """(3, 3): the orthogonal complement of the span."""


# --------------------------------------------------------------------------- kernels
@kernel(inline=True)
def _dot3(a, b) -> float:
    """``a · b`` of two 3-vectors (array rows or 3-tuples), unrolled."""
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@kernel(inline=True)
def _cross3(a, b) -> tuple[float, float, float]:
    """``a × b`` of two 3-vectors as a 3-tuple (no allocation)."""
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


@kernel(inline=True)
def _norm3(x) -> float:
    """Euclidean norm of a 3-vector."""
    return np.sqrt(_dot3(x, x))


@kernel(inline=True)
def _same3(a, b, tol: float) -> bool:
    """Whether two 3-vectors agree within ``tol`` in every component."""
    return abs(a[0] - b[0]) <= tol and abs(a[1] - b[1]) <= tol and abs(a[2] - b[2]) <= tol


@kernel(inline=True)
def _set_row(out: np.ndarray, i: int, x) -> None:
    """``out[i] = x`` for a 3-vector ``x`` (array row or 3-tuple)."""
    out[i, 0] = x[0]
    out[i, 1] = x[1]
    out[i, 2] = x[2]


@kernel(inline=True)
def _copy_rows(out: np.ndarray, start: int, rows: np.ndarray, sign: float) -> int:
    """``out[start:start + len(rows)] = sign * rows`` for (k, 3) rows; returns the end."""
    for i in range(rows.shape[0]):
        for c in range(3):
            out[start + i, c] = sign * rows[i, c]
    return start + rows.shape[0]


@kernel
def _stack(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``np.vstack((a, b))`` of (k, 3) rows (numba's vstack costs twice as much here)."""
    out = np.empty((a.shape[0] + b.shape[0], 3))
    _copy_rows(out, _copy_rows(out, 0, a, 1.0), b, 1.0)
    return out


@kernel
def _stack_pm(lin: np.ndarray, rays: np.ndarray) -> np.ndarray:
    """``np.vstack((lin, -lin, rays))`` of (k, 3) rows: canonical generators."""
    out = np.empty((2 * lin.shape[0] + rays.shape[0], 3))
    _copy_rows(out, _copy_rows(out, _copy_rows(out, 0, lin, 1.0), lin, -1.0), rays, 1.0)
    return out


@kernel(inline=True)
def _unit_rows_into(x: np.ndarray, out: np.ndarray, start: int, tol: float) -> int:
    """Rows of ``x`` normalized into ``out[start:]`` (rows of norm <= tol dropped);
    returns the end. ``out`` needs ``start + len(x)`` rows."""
    k = start
    for i in range(x.shape[0]):
        n = _norm3((x[i, 0], x[i, 1], x[i, 2]))
        if n > tol:
            for c in range(3):
                out[k, c] = x[i, c] / n
            k += 1
    return k


@kernel
def _unit_rows(x: np.ndarray, tol: float) -> np.ndarray:
    """Rows of ``x`` normalized; rows of norm <= tol dropped."""
    out = np.empty((x.shape[0], 3))
    return out[: _unit_rows_into(x, out, 0, tol)]


@kernel(inline=True)
def _fit(buf: np.ndarray, rows: int) -> np.ndarray:
    """``buf`` when it has at least ``rows`` rows, else a new (rows, 3) array."""
    if buf.shape[0] >= rows:
        return buf
    return np.empty((rows, 3))


@kernel(inline=True)
def _work_rows(n: int) -> int:
    """Rows of a :class:`ConeWork` for cones of ``n`` input rows: what the ray search of
    ``n`` rows plus a 3-D lineality needs for its cross products (``2 m² + 2``)."""
    return 2 * (n + 3) * (n + 3) + 2


@kernel(inline=True)
def _cone_work(rows: int) -> ConeWork:
    """A :class:`ConeWork` of ``rows`` rows per buffer."""
    return ConeWork(
        np.empty((rows, 3)),
        np.empty((rows, 3)),
        np.empty((rows, 3)),
        np.empty((rows, 3)),
        np.empty((rows, 3)),
        np.empty((rows, 3)),
        np.empty((3, 3)),
        np.empty((3, 3)),
        np.empty((3, 3)),
    )


@kernel(inline=True)
def _borrowed_work(owner: np.ndarray) -> ConeWork:
    """A :class:`ConeWork` whose buffers are :func:`~planner_service.core._jit.borrowed`
    views of consecutive rows of ``owner`` (:func:`_work_owner`): a batch kernel builds
    its cones in them without a reference-count update per view, slice or call.

    The caller keeps ``owner`` alive (``keep_alive(owner)`` after the last cone is
    used) and copies out what it keeps (:func:`_pack`): no cone built in these buffers
    may be returned. Each buffer has the rows of :func:`_cone_work`'s, so a cone is
    built with the same arithmetic in either.
    """
    rows = (owner.shape[0] - 9) // 6
    o = borrowed(owner)
    return ConeWork(
        o[0:rows],
        o[rows : 2 * rows],
        o[2 * rows : 3 * rows],
        o[3 * rows : 4 * rows],
        o[4 * rows : 5 * rows],
        o[5 * rows : 6 * rows],
        o[6 * rows : 6 * rows + 3],
        o[6 * rows + 3 : 6 * rows + 6],
        o[6 * rows + 6 : 6 * rows + 9],
    )


@kernel(inline=True)
def _borrowed_cones(p: PackedCones) -> PackedCones:
    """``p`` with every array :func:`~planner_service.core._jit.borrowed`: for a packed
    set that is an argument of the kernel reading it (alive for the whole call)."""
    return PackedCones(
        borrowed(p.rays),
        borrowed(p.lineality),
        borrowed(p.facets),
        borrowed(p.span),
        borrowed(p.complement),
        borrowed(p.offsets),
    )


@kernel(inline=True)
def _work_owner(rows: int) -> np.ndarray:
    """The memory of a :func:`_borrowed_work` of ``rows`` rows per buffer: six (rows, 3)
    buffers and three (3, 3), in :class:`ConeWork`'s field order."""
    return np.empty((6 * rows + 9, 3))


@kernel(inline=True)
def _gram_schmidt(work: np.ndarray, m: int, basis: np.ndarray, tol: float) -> int:
    """Pivoted Gram-Schmidt of the rows ``work[:m]`` in place: the orthonormal basis of
    their span goes to ``basis[:k]`` (a (3, 3) buffer); returns the rank ``k``."""
    k = 0
    for _ in range(3):
        best, best_n = -1, tol
        for i in range(m):
            n = _norm3((work[i, 0], work[i, 1], work[i, 2]))
            if n > best_n:
                best, best_n = i, n
        if best < 0:
            break
        for c in range(3):
            basis[k, c] = work[best, c] / best_n
        for i in range(m):
            d = work[i, 0] * basis[k, 0] + work[i, 1] * basis[k, 1] + work[i, 2] * basis[k, 2]
            for c in range(3):
                work[i, c] -= d * basis[k, c]
        k += 1
    return k


@kernel
def _span_basis(x: np.ndarray, tol: float) -> np.ndarray:
    """Orthonormal basis of the row span of ``x`` (pivoted Gram-Schmidt)."""
    work = x.copy()
    basis = np.empty((3, 3))
    return basis[: _gram_schmidt(work, work.shape[0], basis, tol)]


@kernel(inline=True)
def _span_into(x: np.ndarray, m: int, work: np.ndarray, basis: np.ndarray, tol: float) -> int:
    """:func:`_span_basis` of the rows ``x[:m]`` into ``basis`` (3, 3), on a copy in
    ``work`` (a new one when it has fewer than ``m`` rows); returns the rank."""
    w = _fit(work, m)
    _copy_rows(w, 0, x[:m], 1.0)
    return _gram_schmidt(w, m, basis, tol)


@kernel
def _complement(basis: np.ndarray) -> np.ndarray:
    """Orthonormal basis of the orthogonal complement of an orthonormal ``basis``."""
    out = np.empty((3, 3))
    return out[: _complement_into(basis, basis.shape[0], out, 0)]


@kernel(inline=True)
def _complement_into(basis: np.ndarray, k: int, out: np.ndarray, start: int) -> int:
    """:func:`_complement` of the orthonormal rows ``basis[:k]`` written to
    ``out[start:]`` (room for ``3 - k`` rows); returns the end."""
    if k == 0:
        _set_row(out, start, (1.0, 0.0, 0.0))
        _set_row(out, start + 1, (0.0, 1.0, 0.0))
        _set_row(out, start + 2, (0.0, 0.0, 1.0))
        return start + 3
    if k == 3:
        return start
    if k == 2:
        c = _cross3(basis[0], basis[1])
        n = _norm3(c)
        _set_row(out, start, (c[0] / n, c[1] / n, c[2] / n))
        return start + 1
    u = basis[0]
    j = 0  # the axis least aligned with u, first on ties: deterministic
    for i in range(1, 3):
        if abs(u[i]) < abs(u[j]):
            j = i
    # v = e_j - u_j u, normalized (component by component: no temporary arrays)
    uj = u[j]
    v0 = (1.0 if j == 0 else 0.0) - uj * u[0]
    v1 = (1.0 if j == 1 else 0.0) - uj * u[1]
    v2 = (1.0 if j == 2 else 0.0) - uj * u[2]
    n = np.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
    v = (v0 / n, v1 / n, v2 / n)
    _set_row(out, start, v)
    _set_row(out, start + 1, _cross3(u, v))
    return start + 2


@kernel(inline=True)
def _add_if_inside(buf: np.ndarray, k: int, x, cone: Halfspaces, tol: float) -> int:
    """Append the unit 3-tuple ``x`` to ``buf[:k]`` if it lies in ``cone`` (within
    ``tol``) and no equal direction is there; return the new count."""
    ge, eq = cone.inequalities, cone.equalities
    for r in range(ge.shape[0]):
        if _dot3(ge[r], x) < -tol:
            return k
    for r in range(eq.shape[0]):
        if abs(_dot3(eq[r], x)) > tol:
            return k
    for i in range(k):
        if _same3(buf[i], x, tol):
            return k
    _set_row(buf, k, x)
    return k + 1


@kernel
def _add_crosses(
    buf: np.ndarray,
    k: int,
    u: tuple[float, float, float],
    with_u: bool,
    rows: np.ndarray,
    m: int,
    ni: int,
    tol: float,
    first: bool,
) -> int:
    """Both directions ``±(a × b)/|a × b|`` of many pairs ``(a, b)``, each appended
    like :func:`_add_if_inside` (in the cone ``{rows[:ni] x >= 0, rows[ni:m] x = 0}``
    within ``tol``, no equal direction already in ``buf[:k]``); returns the new count.

    The pairs, in order: ``(u, rows[j])`` for each ``j < m`` when ``with_u``, else
    ``(rows[i], rows[j])`` for each ``i < j < m``. With ``first``, return
    ``k + 1`` at the first direction inside the cone (nothing written), or ``k``.

    The tests are written out here rather than calling :func:`_add_if_inside` per
    direction: an inlined helper taking arrays (or a NamedTuple of them) in the
    innermost loop costs atomic reference-count updates per array per call, which
    made these loops several times slower; for the same reason the constraint rows are
    ``rows`` itself (by count), not views of it. The arithmetic is the same, term by
    term. Both directions are tested in one pass over the rows: each product of
    ``−x`` is the exact negation of that of ``x`` (IEEE rounding is symmetric), so
    ``(−x)·g < −tol`` is ``x·g > tol`` and ``|(−x)·e| = |x·e|``.
    """
    pairs = not with_u
    for i in range(m if pairs else 1):
        a = (rows[i, 0], rows[i, 1], rows[i, 2]) if pairs else u
        for j in range(i + 1 if pairs else 0, m):
            c = _cross3(a, (rows[j, 0], rows[j, 1], rows[j, 2]))
            cn = _norm3(c)
            if cn <= tol:
                continue
            x = (c[0] / cn, c[1] / cn, c[2] / cn)
            pos, neg = True, True  # x, −x inside the inequalities so far
            for r in range(ni):
                d = rows[r, 0] * x[0] + rows[r, 1] * x[1] + rows[r, 2] * x[2]
                if d < -tol:
                    pos = False
                    if not neg:
                        break
                elif d > tol:
                    neg = False
                    if not pos:
                        break
            if not (pos or neg):
                continue
            for r in range(ni, m):
                if abs(rows[r, 0] * x[0] + rows[r, 1] * x[1] + rows[r, 2] * x[2]) > tol:
                    pos, neg = False, False
                    break
            for side in range(2):
                inside = pos if side == 0 else neg
                if side == 1:
                    x = (-x[0], -x[1], -x[2])
                if not inside:
                    continue
                if first:
                    return k + 1
                for q in range(k):
                    if (
                        abs(buf[q, 0] - x[0]) <= tol
                        and abs(buf[q, 1] - x[1]) <= tol
                        and abs(buf[q, 2] - x[2]) <= tol
                    ):
                        inside = False
                        break
                if inside:
                    buf[k, 0] = x[0]
                    buf[k, 1] = x[1]
                    buf[k, 2] = x[2]
                    k += 1
    return k


@kernel(inline=True)
def _facets_into(g: np.ndarray, span: np.ndarray, buf: np.ndarray, tol: float) -> int:
    """Inward unit facet normals (within ``span``) of the cone of unit rows ``g``, written
    to ``buf`` (at least ``2 n² + 2`` rows for ``n`` rows of ``g``); returns their count.

    In the span's dimension d: d = 1, the direction the generators share (none for a
    line); d = 2, in-plane normals ``±ν × g_i`` of the generators (ν the plane's normal);
    d = 3, normals ``±g_i × g_j`` of planes through two generators. A candidate is a
    facet normal when every generator is on its non-negative side.
    """
    d = span.shape[0]
    n = g.shape[0]
    k = 0
    if d == 1:
        dual = Halfspaces(g, g[:0])  # directions on the non-negative side of all g
        u = span[0]
        k = _add_if_inside(buf, k, (u[0], u[1], u[2]), dual, tol)
        if k == 0:
            k = _add_if_inside(buf, k, (-u[0], -u[1], -u[2]), dual, tol)
    elif d == 2:
        nu = _cross3(span[0], span[1])
        k = _add_crosses(buf, k, nu, True, g, n, n, tol, False)
    elif d == 3:
        k = _add_crosses(buf, k, _ORIGIN, False, g, n, n, tol, False)
    return k


@kernel(inline=True)
def _rays_into(
    planes: np.ndarray, ni: int, ne: int, w: ConeWork, tol: float
) -> tuple[np.ndarray, np.ndarray]:
    """Extreme rays and lineality of the cone ``{planes[:ni] x >= 0, planes[ni:ni + ne] x = 0}``
    of unit rows; ``planes`` has room for 3 more rows.

    The lineality space is the null space of all rows; its basis is appended to
    ``planes`` (and returned as a view of it). The pointed part adds it as equalities;
    each of its extreme rays is where two independent constraint planes meet, i.e. along
    a cross product of two rows (kept in ``w.cand``, or a new array if too small).
    """
    n_rows = ni + ne
    m = _complement_into(w.basis, _span_into(planes, n_rows, w.work, w.basis, tol), planes, n_rows)
    buf = _fit(w.cand, 2 * m * m + 2)
    k = _add_crosses(buf, 0, _ORIGIN, False, planes, m, ni, tol, False)
    return buf[:k], planes[n_rows:m]


@kernel(inline=True)
def _generated_into(
    raw: np.ndarray, n: int, w: ConeWork, tol: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Facets, span and complement of the cone of the rows ``raw[:n]`` (no rays), as
    views into ``w`` (``raw`` is read first, so it may be ``w.gens``)."""
    unit = _fit(w.unit, n)
    ng = _unit_rows_into(raw[:n], unit, 0, tol)
    g = unit[:ng]
    span = w.span[: _span_into(g, ng, w.work, w.span, tol)]
    fb = _fit(w.facets, 2 * ng * ng + 2)
    facets = fb[: _facets_into(g, span, fb, tol)]
    comp = w.comp[: _complement_into(span, span.shape[0], w.comp, 0)]
    return facets, span, comp


@kernel
def _generated_cone(raw: np.ndarray, n: int, w: ConeWork, tol: float) -> ConeArrays:
    """:class:`ConeArrays` of the cone of the rows ``raw[:n]``, as views into ``w``."""
    facets, span, comp = _generated_into(raw, n, w, tol)
    nf, nc = facets.shape[0], comp.shape[0]
    planes = _fit(w.planes, nf + nc + 3)
    _copy_rows(planes, _copy_rows(planes, 0, facets, 1.0), comp, 1.0)
    rays, lin = _rays_into(planes, nf, nc, w, tol)
    return ConeArrays(rays, lin, facets, span, comp)


@kernel(inline=True)
def _halfspace_cone(planes: np.ndarray, ni: int, ne: int, w: ConeWork, tol: float) -> ConeArrays:
    """:class:`ConeArrays` of ``{planes[:ni] x >= 0, planes[ni:ni + ne] x = 0}`` (unit rows,
    room for 3 more), as views into ``w``: its canonical generators, then their cone."""
    rays, lin = _rays_into(planes, ni, ne, w, tol)
    gens = _fit(w.gens, 2 * lin.shape[0] + rays.shape[0])
    n = _copy_rows(gens, _copy_rows(gens, _copy_rows(gens, 0, lin, 1.0), lin, -1.0), rays, 1.0)
    return _generated_cone(gens, n, w, tol)


@kernel
def _halfspace_into(
    inequalities: np.ndarray, equalities: np.ndarray, w: ConeWork, tol: float
) -> ConeArrays:
    """:class:`ConeArrays` of ``{A x >= 0, E x = 0}`` (rows of any non-zero length), as
    views into ``w``."""
    planes = _fit(w.planes, inequalities.shape[0] + equalities.shape[0] + 3)
    ni = _unit_rows_into(inequalities, planes, 0, tol)
    return _halfspace_cone(planes, ni, _unit_rows_into(equalities, planes, ni, tol) - ni, w, tol)


@kernel
def _intersection_into(a: Halfspaces, b: Halfspaces, w: ConeWork, tol: float) -> ConeArrays:
    """:class:`ConeArrays` of ``a ∩ b`` (both sets of rows), as views into ``w``; the rows
    of ``a`` and ``b`` are read first, so they may be views into ``w`` themselves."""
    ge_a, ge_b, eq_a, eq_b = a.inequalities, b.inequalities, a.equalities, b.equalities
    planes = _fit(w.planes, ge_a.shape[0] + ge_b.shape[0] + eq_a.shape[0] + eq_b.shape[0] + 3)
    ni = _unit_rows_into(ge_b, planes, _unit_rows_into(ge_a, planes, 0, tol), tol)
    end = _unit_rows_into(eq_b, planes, _unit_rows_into(eq_a, planes, ni, tol), tol)
    return _halfspace_cone(planes, ni, end - ni, w, tol)


@kernel
def _generated_halfspaces(generators: np.ndarray, tol: float) -> Halfspaces:
    """:class:`Halfspaces` (facets, complement) of the cone of ``generators``: what a
    membership test needs, without the rays of :func:`_cone_data`."""
    n = generators.shape[0]
    facets, _, comp = _generated_into(generators, n, _cone_work(_work_rows(n)), tol)
    return Halfspaces(facets, comp)


@kernel
def _cone_data(generators: np.ndarray, tol: float) -> ConeArrays:
    """:class:`ConeArrays` of the cone of ``generators``."""
    n = generators.shape[0]
    return _generated_cone(generators, n, _cone_work(_work_rows(n)), tol)


@kernel
def _generators(c: ConeArrays) -> np.ndarray:
    """Canonical generators ``+lineality, −lineality, rays`` of a cone."""
    return _stack_pm(c.lineality, c.rays)


@kernel(inline=True)
def _generators_into(c: ConeArrays, out: np.ndarray) -> int:
    """:func:`_generators` written to ``out`` (enough rows); returns their count."""
    lin = c.lineality
    return _copy_rows(out, _copy_rows(out, _copy_rows(out, 0, lin, 1.0), lin, -1.0), c.rays, 1.0)


@kernel
def _halfspace_data(cone: Halfspaces, tol: float) -> ConeArrays:
    """:class:`ConeArrays` of a cone given by halfspaces (rows of any non-zero length)."""
    n = cone.inequalities.shape[0] + cone.equalities.shape[0]
    return _halfspace_into(cone.inequalities, cone.equalities, _cone_work(_work_rows(n)), tol)


@kernel
def _intersection_data(a: Halfspaces, b: Halfspaces, tol: float) -> ConeArrays:
    """:class:`ConeArrays` of the intersection of two cones given by their halfspaces."""
    n = a.inequalities.shape[0] + b.inequalities.shape[0]
    n += a.equalities.shape[0] + b.equalities.shape[0]
    return _intersection_into(a, b, _cone_work(_work_rows(n)), tol)


@kernel
def _subset(gens: np.ndarray, cone: Halfspaces, tol: float) -> bool:
    """Whether every unit row of ``gens`` lies in ``cone`` (within ``tol``)."""
    return _signed_subset(gens, 1.0, cone, tol)


@kernel(inline=True)
def _cone_subset(c: ConeArrays, cone: Halfspaces, tol: float) -> bool:
    """:func:`_subset` of the canonical generators of ``c`` (:func:`_generators`) without
    stacking them: ``+lineality``, ``−lineality``, rays (the same products)."""
    return (
        _signed_subset(c.lineality, 1.0, cone, tol)
        and _signed_subset(c.lineality, -1.0, cone, tol)
        and _signed_subset(c.rays, 1.0, cone, tol)
    )


@kernel(inline=True)
def _signed_subset(gens: np.ndarray, sign: float, cone: Halfspaces, tol: float) -> bool:
    """Whether every row of ``sign * gens`` lies in ``cone`` (within ``tol``)."""
    ge, eq = cone.inequalities, cone.equalities
    for i in range(gens.shape[0]):
        # rows as tuples: no views in the loops
        g = (sign * gens[i, 0], sign * gens[i, 1], sign * gens[i, 2])
        for r in range(ge.shape[0]):
            if ge[r, 0] * g[0] + ge[r, 1] * g[1] + ge[r, 2] * g[2] < -tol:
                return False
        for r in range(eq.shape[0]):
            if abs(eq[r, 0] * g[0] + eq[r, 1] * g[1] + eq[r, 2] * g[2]) > tol:
                return False
    return True


@kernel(inline=True)
def _relint_point(cone: Halfspaces, x: np.ndarray, tol: float) -> bool:
    """Relative-interior membership of ``x`` in a cone given by its facets and complement."""
    n = _norm3(x)
    if n <= tol:
        return cone.inequalities.shape[0] == 0
    u = (x[0] / n, x[1] / n, x[2] / n)
    ge, eq = cone.inequalities, cone.equalities
    for r in range(eq.shape[0]):
        if abs(eq[r, 0] * u[0] + eq[r, 1] * u[1] + eq[r, 2] * u[2]) > tol:
            return False
    for r in range(ge.shape[0]):
        if ge[r, 0] * u[0] + ge[r, 1] * u[1] + ge[r, 2] * u[2] <= tol:
            return False
    return True


@kernel
def _relint_generated(g: np.ndarray, x: np.ndarray, tol: float) -> bool:
    """Whether ``x`` is a strictly positive combination of the rows of ``g`` (in R^d,
    d <= 3, embedded in R^3 by zero padding, which is exact)."""
    d = x.shape[0]
    g3 = np.zeros((g.shape[0], 3))
    g3[:, :d] = g
    x3 = np.zeros(3)
    x3[:d] = x
    return _relint_point(_generated_halfspaces(g3, tol), x3, tol)


@kernel
def _relint_products(
    a: np.ndarray, c0: int, b: np.ndarray, x: np.ndarray, w: ConeWork, tol: float
) -> bool:
    """:func:`_relint_generated` of ``g = a[:, c0:c0 + p] @ b.T`` (``b`` (d, p), d <= 3) and
    ``x`` (d,), on the buffers ``w``: the products go straight into the zero-padded rows.

    Each product is summed by a plain loop in column order from 0.0 (the same sums on
    every path: batched, per mode, compiled and interpreted).
    """
    n, d = a.shape[0], b.shape[0]
    g3 = _fit(w.gens, n)
    for i in range(n):
        for j in range(3):
            if j < d:
                s = 0.0
                for c in range(b.shape[1]):
                    s += a[i, c0 + c] * b[j, c]
                g3[i, j] = s
            else:
                g3[i, j] = 0.0
    facets, _, comp = _generated_into(g3, n, w, tol)
    x3 = (x[0] if d > 0 else 0.0, x[1] if d > 1 else 0.0, x[2] if d > 2 else 0.0)
    return _relint_point(Halfspaces(facets, comp), x3, tol)


class MeetScratch(NamedTuple):
    """Work buffers of :func:`_meets_rows`, allocated once for many tests."""

    rows: np.ndarray
    """(n, 3): the rows of the cone tested, inequalities first."""
    work: np.ndarray
    """(n, 3): Gram-Schmidt work copy of ``rows``."""
    basis: np.ndarray
    """(3, 3): Gram-Schmidt basis."""
    found: np.ndarray
    """(2, 3): the witness directions."""


@kernel(inline=True)
def _meet_scratch(n: int) -> MeetScratch:
    """:class:`MeetScratch` for cones of at most ``n`` rows."""
    return MeetScratch(np.empty((n, 3)), np.empty((n, 3)), np.empty((3, 3)), np.empty((2, 3)))


@kernel(inline=True)
def _meets_rows(s: MeetScratch, m: int, n_inequalities: int, tol: float) -> bool:
    """Whether the cone ``{x : rows[:n_ineq] @ x >= 0, rows[n_ineq:m] @ x == 0}`` of unit
    rows ``s.rows`` contains a non-zero point.

    As :func:`_rays_into`, stopping at the first witness: a non-trivial null space of
    all rows (a line in the cone), or a valid cross product of two rows.
    """
    rows, work = s.rows, s.work
    for i in range(m):
        for c in range(3):
            work[i, c] = rows[i, c]
    if _gram_schmidt(work, m, s.basis, tol) < 3:
        return True
    return _add_crosses(s.found, 0, _ORIGIN, False, rows, m, n_inequalities, tol, True) > 0


@kernel
def _meets(cone: Halfspaces, tol: float) -> bool:
    """Whether a cone given by unit-row halfspaces contains a non-zero point."""
    n = cone.inequalities.shape[0]
    m = n + cone.equalities.shape[0]
    s = _meet_scratch(m)
    _copy_rows(s.rows, _copy_rows(s.rows, 0, cone.inequalities, 1.0), cone.equalities, 1.0)
    return _meets_rows(s, m, n, tol)


@kernel(inline=True)
def _pair_meets(a: Halfspaces, b: Halfspaces, s: MeetScratch, tol: float) -> bool:
    """:func:`_meets` of ``a ∩ b`` (both sets of rows) on the buffers ``s``,
    which must hold all their rows: no allocation."""
    n = _copy_rows(s.rows, _copy_rows(s.rows, 0, a.inequalities, 1.0), b.inequalities, 1.0)
    m = _copy_rows(s.rows, _copy_rows(s.rows, n, a.equalities, 1.0), b.equalities, 1.0)
    return _meets_rows(s, m, n, tol)


@kernel(inline=True)
def _most_rows(o_ge: np.ndarray, o_eq: np.ndarray) -> int:
    """Most rows (inequalities + equalities) of one cone of a packed set, by offsets."""
    most = 0
    for i in range(o_ge.shape[0] - 1):
        most = max(most, o_ge[i + 1] - o_ge[i] + o_eq[i + 1] - o_eq[i])
    return most


@kernel
def _halfspaces_at(p: PackedHalfspaces, i: int) -> Halfspaces:
    """The :class:`Halfspaces` of cone ``i`` of a packed set (views, no copy)."""
    o, q = p.inequality_offsets, p.equality_offsets
    return Halfspaces(p.inequalities[o[i] : o[i + 1]], p.equalities[q[i] : q[i + 1]])


@kernel
def _pairs_meet(
    a: PackedHalfspaces, b: PackedHalfspaces, ia: np.ndarray, ib: np.ndarray, tol: float
) -> np.ndarray:
    """``out[k]``: whether cone ``ia[k]`` of set a meets cone ``ib[k]`` of set b beyond {0}."""
    out = np.zeros(ia.shape[0], np.bool_)
    s = _meet_scratch(
        _most_rows(a.inequality_offsets, a.equality_offsets)
        + _most_rows(b.inequality_offsets, b.equality_offsets)
    )
    for k in range(ia.shape[0]):
        out[k] = _pair_meets(_halfspaces_at(a, ia[k]), _halfspaces_at(b, ib[k]), s, tol)
    return out


@kernel(inline=True)
def _put(
    buf: np.ndarray, j: int, counts: np.ndarray, offsets: np.ndarray, i: int, rows: np.ndarray
) -> None:
    """Append ``rows`` to field ``j`` of the packed buffer ``buf`` (room already made) as
    cone ``i``, element by element (no view of ``buf[j]``)."""
    count = counts[j]
    for r in range(rows.shape[0]):
        for c in range(3):
            buf[j, count + r, c] = rows[r, c]
    counts[j] = count + rows.shape[0]
    offsets[j, i + 1] = counts[j]


@kernel(inline=True)
def _pack(
    cone: ConeArrays, buf: np.ndarray, counts: np.ndarray, offsets: np.ndarray, i: int
) -> np.ndarray:
    """Append the arrays of cone ``i`` to the packed buffer of :func:`_new_buffers`;
    returns the buffer to use from now on (``buf = _pack(cone, buf, counts, offsets, i)``:
    a new one, every field copied, when it had too few rows for a field).

    The room is checked once for all fields, so ``buf`` is rebound at most once per cone
    (each rebinding of an array costs reference-count updates); the rows packed do not
    depend on when the buffer grows.
    """
    need = max(
        counts[0] + cone.rays.shape[0],
        counts[1] + cone.lineality.shape[0],
        counts[2] + cone.facets.shape[0],
        counts[3] + cone.span.shape[0],
        counts[4] + cone.complement.shape[0],
    )
    if need > buf.shape[1]:
        grown = np.empty((buf.shape[0], max(need, 2 * buf.shape[1]), 3))
        for f in range(buf.shape[0]):
            _copy_rows(grown[f], 0, buf[f, : counts[f]], 1.0)
        buf = grown
    _put(buf, 0, counts, offsets, i, cone.rays)
    _put(buf, 1, counts, offsets, i, cone.lineality)
    _put(buf, 2, counts, offsets, i, cone.facets)
    _put(buf, 3, counts, offsets, i, cone.span)
    _put(buf, 4, counts, offsets, i, cone.complement)
    return buf


@kernel
def _new_buffers(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A growable packed buffer for ``n`` cones: the rows (5, R, 3), one plane per field
    of :data:`CONE_FIELDS` (one array, not a list of five: a numba list costs reference
    counting and bounds checks per access, which made packing cost more than building
    the cones it packs), the row count of each field (5,) and the offsets (5, n + 1)."""
    return np.empty((5, 8 * n + 8, 3)), np.zeros(5, np.int64), np.zeros((5, n + 1), np.int64)


@kernel
def _packed_result(buf: np.ndarray, counts: np.ndarray, offsets: np.ndarray) -> PackedCones:
    """The filled buffer of :func:`_new_buffers` as :class:`PackedCones`."""
    return PackedCones(
        buf[0, : counts[0]].copy(),
        buf[1, : counts[1]].copy(),
        buf[2, : counts[2]].copy(),
        buf[3, : counts[3]].copy(),
        buf[4, : counts[4]].copy(),
        offsets,
    )


@kernel
def _batch_intersections(
    a: PackedHalfspaces, b: PackedHalfspaces, ia: np.ndarray, ib: np.ndarray, tol: float
) -> PackedCones:
    """Cone data of ``A[ia[k]] ∩ B[ib[k]]`` for every k, packed."""
    n = ia.shape[0]
    buf, counts, offsets = _new_buffers(n)
    for k in range(n):
        buf = _pack(
            _intersection_data(_halfspaces_at(a, ia[k]), _halfspaces_at(b, ib[k]), tol),
            buf,
            counts,
            offsets,
            k,
        )
    return _packed_result(buf, counts, offsets)


# --------------------------------------------------------------------------- the Cone
@dataclass(frozen=True, eq=False)
class Cone:
    """A closed polyhedral convex cone in R^3 in both representations.

    Build one with :func:`cone_from_generators` or :func:`cone_from_halfspaces`;
    see the module docstring for the meaning of the fields. Compare cones with
    :func:`cones_equal` (``==`` is identity).
    """

    rays: np.ndarray
    lineality: np.ndarray
    facets: np.ndarray
    span: np.ndarray
    complement: np.ndarray

    @property
    def arrays(self) -> ConeArrays:
        """The fields as :class:`ConeArrays` (what the compiled kernels take)."""
        return ConeArrays(self.rays, self.lineality, self.facets, self.span, self.complement)

    @property
    def halfspaces(self) -> Halfspaces:
        """``{x : facets @ x >= 0, complement @ x == 0}``: the cone by its halfspaces."""
        return Halfspaces(self.facets, self.complement)

    @cached_property
    def generators(self) -> np.ndarray:
        """Canonical generators: ``+lineality``, ``-lineality``, then the rays."""
        return np.vstack((self.lineality, -self.lineality, self.rays))

    @property
    def dim(self) -> int:
        """Dimension of the linear hull."""
        return int(self.span.shape[0])

    @property
    def is_zero(self) -> bool:
        """True for the trivial cone ``{0}``."""
        return self.span.shape[0] == 0

    @property
    def kind(self) -> str:
        """One of ``zero ray line fan half-plane plane pointed wedge half-space space``."""
        names = {
            (0, 0): "zero",
            (1, 0): "ray",
            (1, 1): "line",
            (2, 0): "fan",
            (2, 1): "half-plane",
            (2, 2): "plane",
            (3, 0): "pointed",
            (3, 1): "wedge",
            (3, 2): "half-space",
            (3, 3): "space",
        }
        return names[(self.dim, int(self.lineality.shape[0]))]

    def contains(self, x: np.ndarray, tol: float = TOL) -> bool:
        """Whether ``x`` lies in the cone (``tol`` relative to ``|x|``)."""
        x = np.asarray(x, dtype=float)
        n = float(np.linalg.norm(x))
        if n <= tol:
            return True
        u = x / n
        return bool(np.all(np.abs(self.complement @ u) <= tol) and np.all(self.facets @ u >= -tol))

    def relint_contains(self, x: np.ndarray, tol: float = TOL) -> bool:
        """Whether ``x`` lies in the relative interior of the cone.

        The relative interior of ``cone(g_1..g_k)`` is ``{sum λ_i g_i : λ > 0}``; it
        contains 0 only when the cone is a linear subspace (no facets).
        """
        x = np.ascontiguousarray(x, dtype=float).reshape(3)
        return bool(_relint_point(self.halfspaces, x, tol))


@dataclass(frozen=True, eq=False)
class ConeSet:
    """Many cones packed in arrays (one compiled call builds them all).

    ``cones[i]`` is a :class:`Cone` whose fields are views into the packed arrays.
    """

    packed: PackedCones

    def __len__(self) -> int:
        return int(self.packed.offsets.shape[1] - 1)

    @cached_property
    def _cones(self) -> list[Cone | None]:
        return [None] * len(self)

    def __getitem__(self, i: int) -> Cone:
        cone = self._cones[i]
        if cone is None:
            p, o = self.packed, self.packed.offsets
            cone = Cone(
                p.rays[o[0, i] : o[0, i + 1]],
                p.lineality[o[1, i] : o[1, i + 1]],
                p.facets[o[2, i] : o[2, i + 1]],
                p.span[o[3, i] : o[3, i + 1]],
                p.complement[o[4, i] : o[4, i + 1]],
            )
            self._cones[i] = cone
        return cone

    def field(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """Packed rows and offsets of one field (``facets``, ``complement``, ...)."""
        j = CONE_FIELDS.index(name)
        return self.packed[j], self.packed.offsets[j]

    @cached_property
    def halfspaces(self) -> PackedHalfspaces:
        """Every cone's facets and complement, packed (for the pairwise kernels)."""
        return PackedHalfspaces(*self.field("facets"), *self.field("complement"))


def intersect_pairs(a: ConeSet, ia: np.ndarray, b: ConeSet, ib: np.ndarray) -> ConeSet:
    """``a[ia[k]] ∩ b[ib[k]]`` for every k, in one compiled pass."""
    return ConeSet(
        _batch_intersections(
            a.halfspaces,
            b.halfspaces,
            np.asarray(ia, dtype=np.int64),
            np.asarray(ib, dtype=np.int64),
            TOL,
        )
    )


def pairs_meet(a: ConeSet, ia: np.ndarray, b: ConeSet, ib: np.ndarray) -> np.ndarray:
    """``out[k]``: whether ``a[ia[k]] ∩ b[ib[k]] ≠ {0}``, in one compiled pass."""
    return _pairs_meet(
        a.halfspaces,
        b.halfspaces,
        np.asarray(ia, dtype=np.int64),
        np.asarray(ib, dtype=np.int64),
        TOL,
    )


def cone_from_generators(generators: np.ndarray) -> Cone:
    """The cone ``{G^T λ : λ >= 0}`` of the rows of ``generators`` (any count, zero rows ignored).

    Parameters
    ----------
    generators : (k, 3) array_like
        Generating vectors; ``k`` may be 0 (the trivial cone).
    """
    g = np.asarray(generators, dtype=float).reshape(-1, 3)
    return Cone(*_cone_data(np.ascontiguousarray(g), TOL))


def cone_from_halfspaces(inequalities: np.ndarray, equalities: np.ndarray | None = None) -> Cone:
    """The cone ``{x : A x >= 0, E x = 0}``.

    Parameters
    ----------
    inequalities : (m, 3) array_like
        Rows ``A``; zero rows are ignored.
    equalities : (e, 3) array_like, optional
        Rows ``E``.
    """
    a = np.ascontiguousarray(np.asarray(inequalities, dtype=float).reshape(-1, 3))
    e = _EMPTY if equalities is None else np.asarray(equalities, dtype=float).reshape(-1, 3)
    return Cone(*_halfspace_data(Halfspaces(a, np.ascontiguousarray(e)), TOL))


def intersect_cones(a: Cone, b: Cone) -> Cone:
    """Exact intersection ``a ∩ b`` (paper: C_m = C_e ∩ C_h)."""
    return Cone(*_intersection_data(a.halfspaces, b.halfspaces, TOL))


def cone_subset(a: Cone, b: Cone, tol: float = TOL) -> bool:
    """Whether ``a ⊆ b`` (every canonical generator of ``a`` lies in ``b``)."""
    return bool(_subset(a.generators, b.halfspaces, tol))


def cones_equal(a: Cone, b: Cone, tol: float = TOL) -> bool:
    """Whether ``a`` and ``b`` are the same set."""
    return a.dim == b.dim and cone_subset(a, b, tol) and cone_subset(b, a, tol)


def relint_contains_generated(generators: np.ndarray, x: np.ndarray) -> bool:
    """Whether ``x`` lies in ``{G^T λ : λ > 0}`` for rows ``G`` of any dimension.

    This is the strict feasibility test behind goal reachability (docs/method.md §6.2)
    and V-feasibility (§7): both ask whether a point is a strictly positive
    combination of a face's generators mapped through a linear map. When the
    generators and ``x`` span at most three dimensions the test is exact through
    :class:`Cone`; otherwise it is an LP (HiGHS) with a slack.

    Parameters
    ----------
    generators : (k, d) array_like
        Rows are the generators (any ``d``); ``k`` may be 0 (then only ``x = 0`` is inside).
    x : (d,) array_like
    """
    x = np.ascontiguousarray(x, dtype=float).reshape(-1)
    d = x.shape[0]
    g = np.ascontiguousarray(generators, dtype=float).reshape(-1, d)
    if d <= 3:  # a cone in R^d, d <= 3, embeds exactly in R^3
        return bool(_relint_generated(g, x, TOL))
    stacked = np.vstack((g, x[None, :]))
    # Orthonormal coordinates of the joint span (d may exceed 3).
    _, s, vt = np.linalg.svd(stacked, full_matrices=False)
    scale = max(1.0, float(s[0])) if s.size else 1.0
    rank = int(np.sum(s > TOL * scale))
    if rank <= 3:
        basis = vt[:rank]
        coords_g = np.zeros((g.shape[0], 3))
        coords_g[:, :rank] = g @ basis.T
        coords_x = np.zeros(3)
        coords_x[:rank] = basis @ x
        return cone_from_generators(coords_g).relint_contains(coords_x)
    return _relint_lp(g, x)


def _relint_lp(g: np.ndarray, x: np.ndarray) -> bool:
    """LP form of :func:`relint_contains_generated`: max s, G^T λ = x, λ >= s, s <= 1."""
    from scipy.optimize import linprog

    k = g.shape[0]
    norms = np.linalg.norm(g, axis=1)
    keep = norms > TOL
    g = g[keep] / norms[keep, None]
    k = g.shape[0]
    if k == 0:
        return bool(np.linalg.norm(x) <= TOL)
    xn = np.linalg.norm(x)
    xs = x / xn if xn > TOL else np.zeros_like(x)
    # variables: λ (k), s ; minimize -s
    c = np.zeros(k + 1)
    c[-1] = -1.0
    a_eq = np.hstack((g.T, np.zeros((g.shape[1], 1))))
    a_ub = np.hstack((-np.eye(k), np.ones((k, 1))))  # s - λ_i <= 0
    bounds = [(0, None)] * k + [(None, 1.0)]
    res = linprog(c, A_ub=a_ub, b_ub=np.zeros(k), A_eq=a_eq, b_eq=xs, bounds=bounds, method="highs")
    return bool(res.status == 0 and -res.fun > TOL)


# ----------------------------------------------------------- projections to 1-D / 2-D
# The choice of force (docs/method.md §7 steps 4–5) compares cones projected onto the
# 1 or 2 force-controlled rows as sets of directions: a few closed arcs of angles. The
# arc kernels below are the one implementation of that geometry; :class:`AngularSet`
# calls them, and :mod:`planner_service.core.force_choice` runs them for all modes
# of a selection in compiled passes.
_TWO_PI = 2.0 * np.pi

#: :attr:`AngularSet.kind` by its code in the kernels: the kind of the projected cone
#: (:attr:`Cone.kind` of a cone in R^1 or R^2).
ANGULAR_KINDS = ("zero", "ray", "line", "fan", "half-plane", "plane")
ZERO_KIND, RAY_KIND, LINE_KIND, FAN_KIND, HALF_PLANE_KIND, PLANE_KIND = range(6)
_KIND_CODES = {name: code for code, name in enumerate(ANGULAR_KINDS)}


def _angle(v: np.ndarray) -> float:
    """Angle in ``[0, 2π)`` of the 2-vector ``v[:2]``.

    numpy's ``arctan2`` (the same bits for a scalar as for an array: the batched angles
    of :func:`projection_angles`), not ``math.atan2``, which on some CPUs differs from
    it in the last bit.
    """
    return float(np.mod(np.arctan2(v[1], v[0]), _TWO_PI))


def projection_angles(vectors: np.ndarray) -> np.ndarray:
    """:func:`_angle` of every 2-vector ``vectors[..., :]`` at once (last axis of length 2)."""
    return np.mod(np.arctan2(vectors[..., 1], vectors[..., 0]), _TWO_PI)


#: 4π: the arc kernels' angles lie in [0, 2π], so their sums and differences lie in
#: (-2π, 4π), where :func:`_mod_two_pi` needs no division.
_FOUR_PI = 2.0 * _TWO_PI


@kernel(inline=True)
def _mod_two_pi(x: float) -> float:
    """``x % 2π`` (the floored remainder, as Python's and numba's ``%``), the same bits,
    without the ``fmod`` and the division ``%`` spends on the arc kernels' angles.

    ``%`` takes ``r = fmod(x, 2π)``, exact, and adds 2π when ``r`` is non-zero and
    negative. On (0, 2π) ``r`` is ``x``; on [2π, 4π) it is ``x - 2π``, which the
    subtraction gives exactly (Sterbenz: ``2π <= x <= 2·2π``); on (-2π, 0) ``r`` is ``x``
    and the result ``x + 2π``, the same one rounding. Anything else (zeros, whose sign
    ``%`` sets; far angles; ±∞, NaN) takes ``%`` itself.
    """
    if 0.0 < x < _TWO_PI:
        return x
    if _TWO_PI <= x < _FOUR_PI:
        return x - _TWO_PI
    if -_TWO_PI < x < 0.0:
        return x + _TWO_PI
    return x % _TWO_PI


@kernel(inline=True)
def _circular_distance(a: float, b: float) -> float:
    """Angle between the directions at angles ``a`` and ``b`` (in [0, π])."""
    d = _mod_two_pi(abs(a - b))
    return min(d, _TWO_PI - d)


def circular_distance(a: float, b: float) -> float:
    """Angle between the directions at angles ``a`` and ``b`` (radians, in [0, π])."""
    return float(_circular_distance(float(a), float(b)))


# The arc kernels come in two forms: on whole arrays (``_arcs_contain``, what
# :class:`AngularSet` calls), and on the rows ``lo:hi`` of packed arrays
# (``_arcs_contain_rows``), which the choice of force's loops call many times per mode
# (:mod:`planner_service.core.force_choice`): a slice in those loops would cost each
# candidate angle reference-count updates, index bounds cost nothing. The array forms
# call the row forms, so each formula has one implementation.
@kernel(inline=True)
def _arcs_contain_rows(arcs: np.ndarray, lo: int, hi: int, angle: float, tol: float) -> bool:
    """:func:`_arcs_contain` of the arcs ``arcs[lo:hi]``."""
    for i in range(lo, hi):
        d = _mod_two_pi(angle - arcs[i, 0])
        if d <= arcs[i, 1] + tol or d >= _TWO_PI - tol:
            return True
    return False


@kernel(inline=True)
def _arcs_contain(arcs: np.ndarray, angle: float, tol: float) -> bool:
    """Whether the direction at ``angle`` lies on one of the closed arcs (rows ``start,
    width``), within ``tol``."""
    return _arcs_contain_rows(arcs, 0, arcs.shape[0], angle, tol)


@kernel(inline=True)
def _arcs_boundary_into(
    arcs: np.ndarray, lo: int, hi: int, kind: int, out: np.ndarray, k: int
) -> int:
    """:func:`_arcs_boundary` of the arcs ``arcs[lo:hi]`` written to ``out[k:]``
    (``2 (hi - lo)`` entries at most); returns the end."""
    if kind != PLANE_KIND:
        for i in range(lo, hi):
            out[k] = arcs[i, 0]
            k += 1
            if arcs[i, 1] > 0:
                out[k] = _mod_two_pi(arcs[i, 0] + arcs[i, 1])
                k += 1
    return k


@kernel
def _arcs_boundary(arcs: np.ndarray, kind: int) -> np.ndarray:
    """Arc end angles: each start, then its end when the arc is wider than a point
    (none for the whole plane)."""
    out = np.empty(2 * arcs.shape[0])
    return out[: _arcs_boundary_into(arcs, 0, arcs.shape[0], kind, out, 0)]


@kernel(inline=True)
def _arcs_distance_rows(
    arcs: np.ndarray,
    lo: int,
    hi: int,
    ends: np.ndarray,
    end_lo: int,
    end_hi: int,
    angle: float,
    tol: float,
) -> float:
    """:func:`_arcs_distance` of the arcs ``arcs[lo:hi]`` with their ends
    ``ends[end_lo:end_hi]``."""
    if hi <= lo:
        return np.inf
    if _arcs_contain_rows(arcs, lo, hi, angle, tol):
        return 0.0
    best = np.inf
    for i in range(end_lo, end_hi):
        d = _circular_distance(angle, ends[i])
        if d < best:
            best = d
    return best


@kernel(inline=True)
def _arcs_distance(arcs: np.ndarray, ends: np.ndarray, angle: float, tol: float) -> float:
    """Angle from the direction ``angle`` to the arcs (0 on them; +∞ if there are none):
    the nearest of their ``ends`` (:func:`_arcs_boundary`)."""
    return _arcs_distance_rows(arcs, 0, arcs.shape[0], ends, 0, ends.shape[0], angle, tol)


@kernel
def _arcs_middle(arcs: np.ndarray, kind: int, dimension: int, hint: float, has_hint: bool) -> float:
    """A central direction (:meth:`AngularSet.middle`)."""
    if kind == RAY_KIND or kind == FAN_KIND or kind == HALF_PLANE_KIND:
        return (arcs[0, 0] + 0.5 * arcs[0, 1]) % _TWO_PI
    h = hint if has_hint else 0.0
    if kind == LINE_KIND:  # the arc start nearest the hint, the smaller angle on ties
        best = arcs[0, 0]
        best_d = _circular_distance(best, h)
        for i in range(1, arcs.shape[0]):
            a = arcs[i, 0]
            d = _circular_distance(a, h)
            if d < best_d or (d == best_d and a < best):
                best, best_d = a, d
        return best
    if dimension == 1:  # the whole line R^1 is handled as "line"; unreachable
        return 0.0
    return h


@kernel
def _projected(
    generators: np.ndarray, rows: np.ndarray, tol: float
) -> tuple[int, np.ndarray, bool]:
    """The cone of ``generators`` (rows in R^3) projected by the orthonormal ``rows``
    (1 or 2 of them): its kind code (:data:`ANGULAR_KINDS`), the 2-vectors whose angles
    its arcs need (rows: first and second extreme ray, first lineality direction, the
    projected sum of the generators) and whether that sum is non-zero.

    The angles themselves are numpy's (:func:`projection_angles`), taken outside the
    kernels, and made into arcs by :func:`_projection_arcs`.
    """
    return _projected_into(generators, rows, _cone_work(_work_rows(generators.shape[0])), tol)


@kernel
def _projected_into(
    generators: np.ndarray, rows: np.ndarray, w: ConeWork, tol: float
) -> tuple[int, np.ndarray, bool]:
    """:func:`_projected` with the projected cone built in the buffers ``w`` (a batch of
    projections, :func:`~planner_service.core.force_choice._pending_projections`, builds
    them one after another in one :class:`ConeWork`): the same arithmetic, so the same bits."""
    d = rows.shape[0]
    vectors = np.zeros((4, 2))
    m = generators.shape[0]
    if m == 0:
        return ZERO_KIND, vectors, False
    g = generators @ rows.T  # BLAS, as numpy's ``@``: the same bits in both tiers
    padded = _fit(w.gens, m)  # the raw generators of the cone built next (w.gens' role)
    for i in range(m):
        for c in range(3):
            padded[i, c] = g[i, c] if c < d else 0.0
    c = _generated_cone(padded, m, w, tol)
    n_span, n_lin = c.span.shape[0], c.lineality.shape[0]
    kind = ZERO_KIND
    if n_span == 1:
        kind = RAY_KIND if n_lin == 0 else LINE_KIND
    elif n_span == 2:
        kind = FAN_KIND + n_lin
    for r in range(min(2, c.rays.shape[0])):
        vectors[r, 0], vectors[r, 1] = c.rays[r, 0], c.rays[r, 1]
    if n_lin > 0:
        vectors[2, 0], vectors[2, 1] = c.lineality[0, 0], c.lineality[0, 1]
    # The sum in row order, as numpy's ``g.sum(axis=0)`` for two columns; for one column
    # numpy sums pairwise, but then the hint is 0 or π whatever the order.
    total = np.zeros(d)
    for i in range(m):
        for j in range(d):
            total[j] += g[i, j]
    vectors[3, 0] = total[0]
    if d == 2:
        vectors[3, 1] = total[1]
    return kind, vectors, np.sqrt(np.dot(total, total)) > tol


@kernel(inline=True)
def _projection_arcs_into(kind: int, angles: np.ndarray, out: np.ndarray, lo: int) -> int:
    """:func:`_projection_arcs` written to the rows ``out[lo:]`` (two at most); returns
    how many."""
    if kind == ZERO_KIND:
        return 0
    if kind == RAY_KIND:
        out[lo, 0], out[lo, 1] = angles[0], 0.0
        return 1
    if kind == LINE_KIND:  # both directions, in increasing angle
        a = angles[2]
        b = (a + np.pi) % _TWO_PI
        if a <= b:
            out[lo, 0], out[lo + 1, 0] = a, b
        else:
            out[lo, 0], out[lo + 1, 0] = b, a
        out[lo, 1], out[lo + 1, 1] = 0.0, 0.0
        return 2
    if kind == FAN_KIND:  # from the ray the other is less than π counter-clockwise of
        a1, a2 = angles[0], angles[1]
        if (a2 - a1) % _TWO_PI < np.pi:
            out[lo, 0], out[lo, 1] = a1, (a2 - a1) % _TWO_PI
        else:
            out[lo, 0], out[lo, 1] = a2, (a1 - a2) % _TWO_PI
        return 1
    if kind == HALF_PLANE_KIND:  # from the line direction the ray is less than π from
        a = angles[2]
        out[lo, 0] = a if (angles[0] - a) % _TWO_PI < np.pi else (a + np.pi) % _TWO_PI
        out[lo, 1] = np.pi
        return 1
    out[lo, 0], out[lo, 1] = 0.0, _TWO_PI  # the plane
    return 1


@kernel
def _projection_arcs(kind: int, angles: np.ndarray) -> np.ndarray:
    """The arcs (rows ``start, width``) of a projected cone of ``kind`` from the angles of
    its :func:`_projected` vectors."""
    out = np.empty((2, 2))
    return out[: _projection_arcs_into(kind, angles, out, 0)]


@dataclass(frozen=True)
class AngularSet:
    """The unit directions of a cone in R^1 or R^2, as closed arcs of angles.

    The projection of a 3-D cone onto the force-controlled subspace (Procedure
    WrenchStamping, "Projections") is a cone in R^{n_af}, ``n_af`` in {1, 2}. Its unit
    directions form a union of closed arcs on the circle (in R^1 the directions are
    the angles 0 and π): empty for ``{0}``, a point for a ray, two antipodal points
    for a line, an arc of width < π for a fan, π for a half-plane, 2π for the plane.

    Attributes
    ----------
    arcs : tuple of (start, width)
        ``start`` in [0, 2π), ``width`` in [0, 2π].
    kind : str
        The cone kind (see :attr:`Cone.kind`): one of :data:`ANGULAR_KINDS`.
    dimension : int
        1 or 2, the dimension of the space projected onto.
    hint : float or None
        Angle of the projected sum of the cone's unit generators (``None`` if zero),
        used to break the symmetry of a line or plane in :meth:`middle`.
    """

    arcs: tuple[tuple[float, float], ...]
    kind: str
    dimension: int
    hint: float | None = None

    @cached_property
    def arc_array(self) -> np.ndarray:
        """:attr:`arcs` as a (k, 2) array (what the kernels take)."""
        return np.array(self.arcs, dtype=float).reshape(-1, 2)

    @cached_property
    def kind_code(self) -> int:
        """:attr:`kind` as its position in :data:`ANGULAR_KINDS`."""
        return _KIND_CODES[self.kind]

    @property
    def is_empty(self) -> bool:
        """True when the projected cone is ``{0}`` (it contains no direction)."""
        return not self.arcs

    def contains(self, angle: float, tol: float = TOL) -> bool:
        """Whether the direction at ``angle`` is in the set."""
        return bool(_arcs_contain(self.arc_array, float(angle), tol))

    @cached_property
    def ends(self) -> np.ndarray:
        """:meth:`boundary` as an array."""
        return _arcs_boundary(self.arc_array, self.kind_code)

    def boundary(self) -> list[float]:
        """Arc end angles (empty for the whole plane)."""
        return self.ends.tolist()

    def distance(self, angle: float) -> float:
        """Angle from the direction ``angle`` to the set (0 inside; +∞ if empty)."""
        return float(_arcs_distance(self.arc_array, self.ends, float(angle), TOL))

    def middle(self) -> float:
        """A central direction: ray itself, fan bisector, half-plane inward normal;
        for a line or plane the one closest to :attr:`hint`."""
        hint = 0.0 if self.hint is None else float(self.hint)
        return float(
            _arcs_middle(
                self.arc_array, self.kind_code, self.dimension, hint, self.hint is not None
            )
        )


def angular_set(kind: int, dimension: int, angles: np.ndarray, has_hint: bool) -> AngularSet:
    """The :class:`AngularSet` of a projection from :func:`_projected`'s kind code and
    the angles of its vectors (:func:`projection_angles`)."""
    arcs = _projection_arcs(kind, angles)
    return AngularSet(
        arcs=tuple((float(s), float(w)) for s, w in arcs.tolist()),
        kind=ANGULAR_KINDS[kind],
        dimension=dimension,
        hint=float(angles[3]) if has_hint else None,
    )


def angular_projection(cone: Cone, rows: np.ndarray) -> AngularSet:
    """Project ``cone`` by the orthonormal ``rows`` (1 or 2 of them) and return its directions.

    Parameters
    ----------
    cone : Cone
        A cone in R^3.
    rows : (d, 3)
        Orthonormal rows spanning the subspace (``R_a^(af)`` in the scaled space), d in {1, 2}.
    """
    rows = np.ascontiguousarray(np.asarray(rows, dtype=float).reshape(-1, 3))
    d = rows.shape[0]
    if d not in (1, 2):
        raise ValueError(f"rows: project onto 1 or 2 dimensions, got {d}")
    kind, vectors, has_hint = _projected(np.ascontiguousarray(cone.generators), rows, TOL)
    return angular_set(int(kind), d, projection_angles(vectors), bool(has_hint))
