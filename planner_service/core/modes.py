"""Contact modes: enumeration, velocity constraints and cones of a mode (docs/method.md §3).

A mode string lists the environment contacts in input order, then the hand contacts;
one :class:`ModeLetter` per contact: ``s`` separating, ``f`` fixed, ``l`` sliding
left, ``r`` sliding right (of the object relative to the other body). Each group
(environment vs object; hand vs object, on the relative twist ``u = v_O − v_H``) is
enumerated separately and the modes are the product (the change of variables
``(v_O, v_H) → (v_O, u)`` is invertible). Each group's all-separating mode is dropped.

Per group in R^3, the modes are the faces of the non-penetration cone
``{a_i · v >= 0}`` cut by the tangent planes of the active contacts. We enumerate
them exactly: for every non-empty set ``S`` of active contacts, the motions keeping
exactly ``S`` active live in the null space of ``S``'s normal rows (a line or a plane),
where every face of the arrangement of the remaining lines is met by one of a finite
set of directions (the lines' own directions and the bisectors between neighbours).
Visiting every set ``S`` costs ``2^k`` for ``k`` contacts in a group, so a group may
have at most :data:`MAX_CONTACTS_PER_GROUP` contacts; larger groups are refused
with a ``ValueError`` before anything is allocated.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum
from functools import lru_cache
from itertools import product
from typing import Any, Generic, NamedTuple, TypeVar, overload

import numpy as np

from planner_service.core._jit import borrowed, keep_alive, kernel
from planner_service.core.cones import (
    TOL,
    Cone,
    ConeSet,
    PackedCones,
    _borrowed_work,
    _complement,
    _dot3,
    _fit,
    _generated_cone,
    _halfspace_into,
    _new_buffers,
    _pack,
    _packed_result,
    _span_basis,
    _stack,
    _unit_rows,
    _work_owner,
    _work_rows,
    cone_from_generators,
)
from planner_service.core.contacts import ContactSystem
from planner_service.core.lru import remember, touch
from planner_service.core.scene import MAX_CONTACTS_PER_GROUP

# The enumeration below visits all 2^k sets of active contacts of a group and keeps
# up to 8k + 2 candidate motions for each, so its time and memory double with every
# contact; MAX_CONTACTS_PER_GROUP (the scene schema's bound) keeps it well under a
# millisecond. The kernels' own hard limits (2^k subset masks and 2k-bit sort keys in
# an int64) would allow k <= 31.
_KERNEL_MAX_CONTACTS = 31
assert MAX_CONTACTS_PER_GROUP <= _KERNEL_MAX_CONTACTS


class ModeLetter(StrEnum):
    """The mode of one contact: how the object moves relative to the other body there.

    ``v`` is the group twist (the object's for environment contacts, the relative
    twist ``v_O − v_H`` for hand contacts), ``a`` the contact's normal row and ``t``
    its left-tangent row (``t_L = ẑ × n``, docs/method.md §2).
    """

    SEPARATING = "s"
    """``a · v > 0``: the contact opens and carries no force (not "sticking")."""
    FIXED = "f"
    """``a · v = 0, t · v = 0``: sticking; the force may use both friction-cone edges."""
    LEFT_SLIDING = "l"
    """``a · v = 0, t · v > 0``: sliding along ``t_L``; friction opposes it, so the
    force is on the right edge of the friction cone."""
    RIGHT_SLIDING = "r"
    """``a · v = 0, t · v < 0``: sliding against ``t_L``; the force is on the left edge."""

    @property
    def code(self) -> int:
        """Index in :data:`MODE_LETTERS` (the int8 code the kernels use)."""
        return MODE_LETTERS.index(self.value)


#: The contact-mode letters in code order, which is also the order used to sort
#: mode strings (s < f < l < r, contact by contact).
MODE_LETTERS = "".join(letter.value for letter in ModeLetter)
_ORDER = {c: i for i, c in enumerate(MODE_LETTERS)}
# The kernels' int8 letter codes (indices into MODE_LETTERS).
_S, _F, _L, _R = (_ORDER[x.value] for x in ModeLetter)


_T = TypeVar("_T")


class cached_attribute(Generic[_T]):
    """A cached property without :class:`functools.cached_property`'s lock (taken on
    every first access in Python 3.11, a measurable part of a cold select): threads that
    race compute the same value of the frozen instance twice, and one of them is kept."""

    def __init__(self, func: Callable[[Any], _T]) -> None:
        self.func = func
        self.name = func.__name__
        self.__doc__ = func.__doc__

    def __set_name__(self, owner: type, name: str) -> None:
        self.name = name

    @overload
    def __get__(self, obj: None, owner: type | None = None) -> cached_attribute[_T]: ...
    @overload
    def __get__(self, obj: object, owner: type | None = None) -> _T: ...
    def __get__(self, obj: object | None, owner: type | None = None) -> _T | cached_attribute[_T]:
        if obj is None:
            return self
        value: _T = self.func(obj)
        obj.__dict__[self.name] = value  # an instance attribute from now on
        return value


class ModeError(ValueError):
    """A mode string that does not fit the contact system."""


class ImpossibleModeError(ModeError):
    """A well-formed mode string that is not a kinematically feasible mode of the scene."""


class GroupRows(NamedTuple):
    """One contact group's rows on its 3-D (scaled) twist, ``k`` contacts (docs/method.md §2)."""

    normal: np.ndarray
    """(k, 3) normal rows ``a_i``."""
    tangent: np.ndarray
    """(k, 3) left-tangent rows ``t_i``."""
    edges: np.ndarray
    """(k, 2, 3) friction-edge wrenches (left, right) generating the group's cone."""


class FaceRows(NamedTuple):
    """The velocity face of one group mode: ``equalities @ v = 0`` and ``strict @ v < 0``."""

    equalities: np.ndarray
    strict: np.ndarray


class GroupData(NamedTuple):
    """What :func:`_group_data` computes for one group, all modes at once."""

    codes: np.ndarray
    """(n_modes, k) int8 letter codes, sorted like the mode strings."""
    wrench_cones: PackedCones
    """The cone of each mode's edge wrenches."""
    faces: PackedCones
    """The closure of each mode's velocity face."""


def validate_mode(mode: str, n_env: int, n_hand: int) -> str:
    """Check a mode string's letters and length; return it.

    Raises
    ------
    ModeError
        Naming the offending letter or the expected length.
    """
    if not isinstance(mode, str):
        raise ModeError(f"mode: must be a string of the letters {MODE_LETTERS!r}, got {mode!r}")
    bad = sorted({c for c in mode if c not in MODE_LETTERS})
    if bad:
        raise ModeError(
            f"mode: unknown letter(s) {''.join(bad)!r} in {mode!r}; "
            f"use s (separating), f (fixed), l (sliding left), r (sliding right)"
        )
    if len(mode) != n_env + n_hand:
        raise ModeError(
            f"mode: {mode!r} has {len(mode)} letters, the scene has "
            f"{n_env} environment + {n_hand} hand contacts = {n_env + n_hand}"
        )
    return mode


def check_group_rows(
    normal_rows: np.ndarray, tangent_rows: np.ndarray, edges: np.ndarray | None = None
) -> int:
    """Check one group's row shapes and size before any kernel runs; return ``k``.

    Raises
    ------
    ValueError
        If the rows are not (k, 3) (edges (k, 2, 3)) with the same ``k``, or if
        ``k`` exceeds :data:`MAX_CONTACTS_PER_GROUP`.
    """
    normal_rows = np.asarray(normal_rows)
    k = normal_rows.shape[0] if normal_rows.ndim >= 1 else -1
    if normal_rows.shape != (k, 3):
        raise ValueError(
            f"mode enumeration: normal_rows: expected shape (k, 3), got {normal_rows.shape}"
        )
    if k > MAX_CONTACTS_PER_GROUP:
        raise ValueError(
            f"mode enumeration: normal_rows: {k} contacts in one group, at most "
            f"MAX_CONTACTS_PER_GROUP = {MAX_CONTACTS_PER_GROUP} are supported "
            f"(the enumeration visits all 2^k sets of active contacts)"
        )
    if np.shape(tangent_rows) != (k, 3):
        raise ValueError(
            f"mode enumeration: tangent_rows: expected shape ({k}, 3) like "
            f"normal_rows, got {np.shape(tangent_rows)}"
        )
    if edges is not None and np.shape(edges) != (k, 2, 3):
        raise ValueError(
            f"mode enumeration: edges: expected shape ({k}, 2, 3), got {np.shape(edges)}"
        )
    return k


@kernel
def _group_mode_codes(
    normal: np.ndarray, tangent: np.ndarray, max_contacts: int, tol: float
) -> np.ndarray:
    """Letter codes (index into :data:`MODE_LETTERS`) of every face met by a candidate motion.

    ``normal``, ``tangent``: unit rows (k, 3), ``k <= max_contacts`` (else ValueError,
    before allocating). Rows may repeat; the caller removes duplicate codes.
    """
    k = normal.shape[0]
    if k > max_contacts or k > _KERNEL_MAX_CONTACTS or tangent.shape[0] != k:
        raise ValueError(
            "mode enumeration: too many contacts in one group "
            "(see MAX_CONTACTS_PER_GROUP) or tangent rows do not match"
        )
    n_sets = 1 << k
    out = np.empty((1 + n_sets * (8 * k + 2), k), np.int8)
    out[0, :] = _F  # v = 0: all fixed
    n = 1
    for mask in range(1, n_sets):
        active = np.zeros(k, np.bool_)
        for i in range(k):
            active[i] = (mask >> i) & 1 == 1
        null = _complement(_span_basis(np.ascontiguousarray(normal[active]), tol))
        if null.shape[0] == 1:
            cands = _stack(null, -null)
        elif null.shape[0] == 2:
            # Lines in the plane: separating normals (inactive) and active tangents.
            rows = _stack(normal[~active], tangent[active])
            angles = np.empty(2 * rows.shape[0])
            m = 0
            for r in range(rows.shape[0]):
                u0 = _dot3(rows[r], null[0])
                u1 = _dot3(rows[r], null[1])
                if np.sqrt(u0 * u0 + u1 * u1) > tol:
                    angles[m] = math.atan2(u0, -u1) % (2 * np.pi)
                    angles[m + 1] = math.atan2(-u0, u1) % (2 * np.pi)
                    m += 2
            if m == 0:
                thetas = np.zeros(1)
            else:
                crit = np.sort(angles[:m])
                thetas = np.empty(2 * m)
                for i in range(m):
                    nxt = crit[i + 1] if i + 1 < m else crit[0] + 2 * np.pi
                    thetas[2 * i] = crit[i]
                    thetas[2 * i + 1] = 0.5 * (crit[i] + nxt)
            cands = np.empty((thetas.shape[0], 3))
            for i in range(thetas.shape[0]):
                ct, st = np.cos(thetas[i]), np.sin(thetas[i])
                for c in range(3):
                    cands[i, c] = ct * null[0, c] + st * null[1, c]
        else:  # rank 3: only v = 0, the all-fixed mode already recorded
            continue
        for c in range(cands.shape[0]):
            v = cands[c]
            ok = True
            for i in range(k):
                if not active[i] and _dot3(normal[i], v) <= tol:
                    ok = False
                    break
            if not ok:
                continue
            for i in range(k):
                if not active[i]:
                    out[n, i] = _S
                else:
                    tv = _dot3(tangent[i], v)
                    out[n, i] = _F if abs(tv) <= tol else (_L if tv > 0 else _R)
            n += 1
    return out[:n].copy()


@kernel
def _unique_sorted_codes(codes: np.ndarray) -> np.ndarray:
    """Unique rows of letter codes, sorted like the mode strings (first contact first).

    Each row is keyed by its base-4 number, 2 bits per contact in an int64, which
    holds for ``k <= _KERNEL_MAX_CONTACTS = 31`` contacts (:func:`_group_mode_codes` never makes more).
    """
    m, k = codes.shape
    keys = np.zeros(m, np.int64)
    for i in range(m):
        for j in range(k):
            keys[i] = keys[i] * 4 + codes[i, j]
    order = np.argsort(keys)
    out = np.empty((m, k), np.int8)
    n = 0
    for idx in range(m):
        i = order[idx]
        if idx > 0 and keys[i] == keys[order[idx - 1]]:
            continue
        out[n] = codes[i]
        n += 1
    return out[:n].copy()


@kernel
def _face_rows(normal: np.ndarray, tangent: np.ndarray, code: np.ndarray) -> FaceRows:
    """Velocity-face rows of one group mode (docs/method.md §3): ``E v = 0`` (normals of
    f, l, r contacts; tangents of f contacts) and ``M v < 0`` (``−a`` of separating
    contacts, ``−t`` sliding left, ``+t`` sliding right)."""
    k = code.shape[0]
    eq = np.empty((2 * k, 3))
    strict = np.empty((k, 3))
    ne, ns = 0, 0
    for i in range(k):
        c = code[i]
        if c == _S:
            strict[ns] = -normal[i]
            ns += 1
            continue
        eq[ne] = normal[i]
        ne += 1
        if c == _F:
            eq[ne] = tangent[i]
            ne += 1
        elif c == _L:
            strict[ns] = -tangent[i]
            ns += 1
        else:
            strict[ns] = tangent[i]
            ns += 1
    return FaceRows(eq[:ne].copy(), strict[:ns].copy())


@kernel
def _edge_rows(edges: np.ndarray, code: np.ndarray) -> np.ndarray:
    """Edge wrenches kept by one group mode: ``f`` both, ``l`` the right edge
    (friction opposes sliding), ``r`` the left edge, ``s`` none (paper §III-A).
    ``edges`` is (k, 2, 3): (left, right)."""
    out = np.empty((2 * code.shape[0], 3))
    return out[: _edge_rows_into(edges, code, out)].copy()


@kernel(inline=True)
def _edge_rows_into(edges: np.ndarray, code: np.ndarray, out: np.ndarray) -> int:
    """:func:`_edge_rows` written to ``out`` (``2 k`` rows); returns their count."""
    n = 0
    for i in range(code.shape[0]):
        c = code[i]
        if c == _F or c == _R:
            for q in range(3):
                out[n, q] = edges[i, 0, q]
            n += 1
        if c == _F or c == _L:
            for q in range(3):
                out[n, q] = edges[i, 1, q]
            n += 1
    return n


@kernel(inline=True)
def _face_planes_into(
    normal: np.ndarray, tangent: np.ndarray, code: np.ndarray, raw: np.ndarray
) -> tuple[int, int]:
    """The closed velocity face ``{−M v >= 0, E v = 0}`` of one group mode (the rows of
    :func:`_face_rows`, ``M`` negated) written to ``raw`` (``3 k`` rows): ``−M`` first,
    then ``E``; returns their counts. ``−M``: ``a`` of separating contacts, ``t``
    sliding left, ``−t`` sliding right."""
    k = code.shape[0]
    ns = 0
    for i in range(k):
        c = code[i]
        if c == _F:
            continue
        for q in range(3):
            if c == _S:
                raw[ns, q] = normal[i, q]  # −(−a): the same bits
            elif c == _L:
                raw[ns, q] = tangent[i, q]
            else:
                raw[ns, q] = -tangent[i, q]
        ns += 1
    ne = ns
    for i in range(k):
        c = code[i]
        if c == _S:
            continue
        for q in range(3):
            raw[ne, q] = normal[i, q]
        ne += 1
        if c == _F:
            for q in range(3):
                raw[ne, q] = tangent[i, q]
            ne += 1
    return ns, ne - ns


@kernel
def _velocity_generators(env: np.ndarray, hand: np.ndarray) -> np.ndarray:
    """Generators (rows, scaled ``V``) of a mode's velocity face from its groups' face
    generators: ``(e, e)`` for each environment row ``e``, ``(0, −h)`` for each hand row."""
    ne = env.shape[0]
    out = np.zeros((ne + hand.shape[0], 6))
    for i in range(ne):
        for c in range(3):
            out[i, c] = env[i, c]
            out[i, 3 + c] = env[i, c]
    for i in range(hand.shape[0]):
        for c in range(3):
            out[ne + i, 3 + c] = -hand[i, c]
    return out


@kernel(inline=True)
def _scaled_rows(env: np.ndarray, hand: np.ndarray) -> np.ndarray:
    """Rows on scaled ``V`` from a mode's environment rows ``e`` and hand rows ``h``:
    ``[e, 0]`` and ``[h, −h]`` (docs/method.md §3)."""
    m = np.zeros((env.shape[0] + hand.shape[0], 6))
    for i in range(env.shape[0]):
        for c in range(3):
            m[i, c] = env[i, c]
    for i in range(hand.shape[0]):
        for c in range(3):
            m[env.shape[0] + i, c] = hand[i, c]
            m[env.shape[0] + i, 3 + c] = -hand[i, c]
    return m


@kernel
def _natural_constraints(
    env_normal: np.ndarray,
    env_tangent: np.ndarray,
    env_code: np.ndarray,
    hand_normal: np.ndarray,
    hand_tangent: np.ndarray,
    hand_code: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """``(N_m, M_m)`` on scaled ``V``: ``[E_e, 0]`` and ``[E_h, −E_h]`` (docs/method.md §3)."""
    fe = _face_rows(env_normal, env_tangent, env_code)
    fh = _face_rows(hand_normal, hand_tangent, hand_code)
    return _scaled_rows(fe.equalities, fh.equalities), _scaled_rows(fe.strict, fh.strict)


@kernel
def _group_data(rows: GroupRows, max_contacts: int, tol: float) -> GroupData:
    """Modes (letter codes), packed wrench cones and packed velocity faces of a group."""
    codes = _unique_sorted_codes(
        _group_mode_codes(
            _unit_rows(rows.normal, tol), _unit_rows(rows.tangent, tol), max_contacts, tol
        )
    )
    n = codes.shape[0]
    wb_owned, wc, wo = _new_buffers(n)
    fb_owned, fc, fo = _new_buffers(n)
    # The packing reads and writes them through borrowed views (a view per _pack call
    # otherwise); offsets are returned (_packed_result), so they stay owned outside the loop.
    wb, wcb, wob = borrowed(wb_owned), borrowed(wc), borrowed(wo)
    fb, fcb, fob = borrowed(fb_owned), borrowed(fc), borrowed(fo)
    k = codes.shape[1]
    owner = _work_owner(_work_rows(3 * k))
    w = _borrowed_work(owner)  # each cone is built in w, then packed
    raw_owner = np.empty((3 * k, 3))
    raw = borrowed(raw_owner)
    gens = _fit(w.gens, 2 * k)  # w.gens itself (it has >= 2 k rows): rewritten per mode
    edges, normal, tangent = borrowed(rows.edges), borrowed(rows.normal), borrowed(rows.tangent)
    codes_b = borrowed(codes)
    for i in range(n):
        code = codes_b[i]
        n_edges = _edge_rows_into(edges, code, gens)
        wb = _pack(_generated_cone(gens, n_edges, w, tol), wb, wcb, wob, i)
        ns, ne = _face_planes_into(normal, tangent, code, raw)
        fb = _pack(_halfspace_into(raw[:ns], raw[ns : ns + ne], w, tol), fb, fcb, fob, i)
    keep_alive(owner)
    keep_alive(raw_owner)
    wrench_cones, faces = _packed_result(wb, wc, wo), _packed_result(fb, fc, fo)
    keep_alive(wb_owned)  # a grown buffer replaced it in wb, or wb viewed it to here
    keep_alive(fb_owned)
    return GroupData(codes, wrench_cones, faces)


@kernel
def _group_data_flat(
    normal: np.ndarray, tangent: np.ndarray, edges: np.ndarray, max_contacts: int, tol: float
) -> GroupData:
    """:func:`_group_data` of ``GroupRows(normal, tangent, edges)``: the entry point from
    Python (numba types a NamedTuple argument in Python, about 1 µs, arrays in C)."""
    return _group_data(GroupRows(normal, tangent, edges), max_contacts, tol)


def _codes_to_strings(codes: np.ndarray) -> tuple[str, ...]:
    return _strings_of_codes(codes.dtype.str, codes.shape, codes.tobytes())


#: Distinct mode tables whose strings are kept (:func:`_strings_of_codes`, :func:`_full_modes`):
#: a table depends on the contact structure only, so a few cover any run.
_MODE_STRING_CACHE_SIZE = 64


@lru_cache(maxsize=_MODE_STRING_CACHE_SIZE)
def _strings_of_codes(dtype: str, shape: tuple[int, ...], raw: bytes) -> tuple[str, ...]:
    codes = np.frombuffer(raw, dtype).reshape(shape)
    return tuple("".join(MODE_LETTERS[c] for c in row) for row in codes.tolist())


@lru_cache(maxsize=_MODE_STRING_CACHE_SIZE)
def _full_modes(env: tuple[str, ...], hand: tuple[str, ...]) -> tuple[str, ...]:
    return tuple(e + h for e, h in product(env, hand))


def _contiguous(rows: np.ndarray, shape: tuple[int, ...] = (-1, 3)) -> np.ndarray:
    return np.ascontiguousarray(rows, dtype=float).reshape(shape)


def enumerate_group_modes(normal_rows: np.ndarray, tangent_rows: np.ndarray) -> tuple[str, ...]:
    """All feasible modes of one contact group, without the all-separating mode.

    For every non-empty set ``S`` of active contacts, the motions keeping exactly
    ``S`` in contact form the null space of ``S``'s normal rows minus the planes of the
    other normals. In a 1-D null space the candidates are its two directions; in a
    2-D one, every face of the arrangement of lines (inactive normals, active
    tangents) contains one of the lines' directions or a bisector of two angularly
    adjacent ones. Each candidate that keeps the inactive contacts strictly
    separating gives the letters of its face.

    Parameters
    ----------
    normal_rows, tangent_rows : (k, 3)
        Rows ``a_i`` and ``t_i`` acting on the group's twist (docs/method.md §2),
        ``k <= MAX_CONTACTS_PER_GROUP``.

    Returns
    -------
    tuple of str
        Sorted mode strings of length ``k``; always contains the all-fixed mode.

    Raises
    ------
    ValueError
        For more than :data:`MAX_CONTACTS_PER_GROUP` contacts or mismatched rows
        (see :func:`check_group_rows`).
    """
    check_group_rows(normal_rows, tangent_rows)
    # Contact rows are never zero (unit normals/tangents, scaled), so no row is dropped.
    codes = _group_mode_codes(
        _unit_rows(_contiguous(normal_rows), TOL),
        _unit_rows(_contiguous(tangent_rows), TOL),
        MAX_CONTACTS_PER_GROUP,
        TOL,
    )
    return _codes_to_strings(_unique_sorted_codes(codes))


def _mode_codes(mode: str) -> np.ndarray:
    """The int8 letter codes of a (validated) mode string."""
    return np.array([_ORDER[c] for c in mode], dtype=np.int8)


def group_face_constraints(
    normal_rows: np.ndarray, tangent_rows: np.ndarray, mode: str
) -> tuple[np.ndarray, np.ndarray]:
    """Rows ``(E, M)`` of one group mode's face: ``E v = 0`` and ``M v < 0`` (docs/method.md §3)."""
    code = np.array([_ORDER[c] for c in mode], dtype=np.int8)
    face = _face_rows(_contiguous(normal_rows), _contiguous(tangent_rows), code)
    return face.equalities, face.strict


#: Groups kept by :meth:`GroupModes.cached`: a few scenes' worth (a planner serving a
#: handful of tasks), each a few kilobytes.
GROUP_CACHE_SIZE = 32
_GROUP_CACHE: OrderedDict[tuple[int, bytes, bytes, bytes], GroupModes] = OrderedDict()


@dataclass(frozen=True, eq=False)
class GroupModes:
    """Every mode of one contact group with its wrench cone and velocity face.

    Attributes
    ----------
    modes : tuple of str
        The group's modes (:func:`enumerate_group_modes`).
    wrench_cones : ConeSet
        ``C_e^(m)`` (or ``C_h^(m)``) of each mode: the cone of its edge wrenches.
    faces : ConeSet
        Closure of each mode's velocity face ``{E v = 0, M v <= 0}`` (docs/method.md §3);
        its relative interior is the set of group twists realizing the mode.
    """

    modes: tuple[str, ...]
    wrench_cones: ConeSet
    faces: ConeSet
    codes: np.ndarray | None = None
    """(n_modes, k) int8 letter codes of :attr:`modes` (derived from them when not given)."""

    @classmethod
    def cached(
        cls, normal_rows: np.ndarray, tangent_rows: np.ndarray, edges: np.ndarray
    ) -> GroupModes:
        """:meth:`build`, reusing the result of an earlier call on the very same rows.

        The replan cache: a group's modes and cones depend on its rows only, and the
        hand group's rows (hand contacts in H, their μ, L) do not change when only the
        poses do. The key is the rows' exact bytes, so a change of μ, of a contact or
        of the contact count is a different key; at most :data:`GROUP_CACHE_SIZE`
        groups are kept (least recently used dropped first).
        """
        check_group_rows(normal_rows, tangent_rows, edges)
        return cls._cached(
            _contiguous(normal_rows), _contiguous(tangent_rows), _contiguous(edges, (-1, 2, 3))
        )

    @classmethod
    def _cached(cls, n: np.ndarray, t: np.ndarray, e: np.ndarray) -> GroupModes:
        """:meth:`cached` of rows already checked and contiguous float64 (k, 3), (k, 2, 3)."""
        key = (n.shape[0], n.tobytes(), t.tobytes(), e.tobytes())
        group = _GROUP_CACHE.get(key)
        if group is None:  # planner threads share the cache (planner_service.core.lru)
            return remember(_GROUP_CACHE, key, cls._build(n, t, e), GROUP_CACHE_SIZE)
        touch(_GROUP_CACHE, key)
        return group

    @classmethod
    def build(
        cls, normal_rows: np.ndarray, tangent_rows: np.ndarray, edges: np.ndarray
    ) -> GroupModes:
        """Enumerate the group's modes and build all their cones in one compiled pass."""
        check_group_rows(normal_rows, tangent_rows, edges)
        return cls._build(
            _contiguous(normal_rows), _contiguous(tangent_rows), _contiguous(edges, (-1, 2, 3))
        )

    @classmethod
    def _build(cls, normal: np.ndarray, tangent: np.ndarray, edges: np.ndarray) -> GroupModes:
        """:meth:`build` of rows already checked and contiguous float64 (k, 3), (k, 2, 3)."""
        # Arrays, not a GroupRows: see _group_data_flat.
        data = _group_data_flat(normal, tangent, edges, MAX_CONTACTS_PER_GROUP, TOL)
        return cls(
            _codes_to_strings(data.codes),
            ConeSet(data.wrench_cones),
            ConeSet(data.faces),
            data.codes,
        )

    @cached_attribute
    def code_array(self) -> np.ndarray:
        """(n_modes, k) int8 letter codes of :attr:`modes` (what the kernels take)."""
        if self.codes is not None:
            return self.codes
        k = len(self.modes[0]) if self.modes else 0
        return np.array([[_ORDER[c] for c in m] for m in self.modes], dtype=np.int8).reshape(-1, k)

    @cached_attribute
    def index(self) -> dict[str, int]:
        """Position of each mode string."""
        return {m: i for i, m in enumerate(self.modes)}


@dataclass(frozen=True, eq=False)
class ModeSpace:
    """All modes of a contact system, with per-group cones computed once.

    The full mode ``m = m_e + m_h`` has ``C_e^(m)``, ``C_h^(m)`` and the velocity face
    ``{(v_O, v_O − u) : v_O ∈ face_e, u ∈ face_h}`` from its two group modes.
    """

    system: ContactSystem

    @cached_attribute
    def env(self) -> GroupModes:
        """Modes and cones of the environment group (on ``v_O``)."""
        s = self.system
        if getattr(s, "rows_checked", False):  # built by ContactSystem itself
            return GroupModes._cached(s.env_normal, s.env_tangent, s.env_edges)
        return GroupModes.cached(s.env_normal, s.env_tangent, s.env_edges)

    @cached_attribute
    def hand(self) -> GroupModes:
        """Modes and cones of the hand group (on ``u = v_O − v_H``)."""
        s = self.system
        if getattr(s, "rows_checked", False):
            return GroupModes._cached(s.hand_normal, s.hand_tangent, s.hand_edges)
        return GroupModes.cached(s.hand_normal, s.hand_tangent, s.hand_edges)

    @cached_attribute
    def modes(self) -> tuple[str, ...]:
        """All mode strings, environment letters first, sorted."""
        return _full_modes(self.env.modes, self.hand.modes)

    def split(self, mode: str) -> tuple[int, int]:
        """Indices of the environment and hand group modes of a full mode string.

        Raises
        ------
        ModeError
            If the string is malformed; :class:`ImpossibleModeError` if the mode is
            not kinematically feasible.
        """
        s = self.system
        validate_mode(mode, s.n_env, s.n_hand)
        e, h = mode[: s.n_env], mode[s.n_env :]
        if e not in self.env.index or h not in self.hand.index:
            group = "environment" if e not in self.env.index else "hand"
            raise ImpossibleModeError(
                f"mode: {mode!r} is not a feasible contact mode of this "
                f"scene (its {group} part cannot occur)"
            )
        return self.env.index[e], self.hand.index[h]

    def group_indices(self, mode: str) -> tuple[int, int]:
        """Like :meth:`split` for a mode already known to be valid (no checks)."""
        n = self.system.n_env
        return self.env.index[mode[:n]], self.hand.index[mode[n:]]

    def wrench_cones(self, mode: str) -> tuple[Cone, Cone]:
        """``(C_e^(m), C_h^(m))`` of a mode."""
        i, j = self.split(mode)
        return self.env.wrench_cones[i], self.hand.wrench_cones[j]

    def velocity_generators(self, mode: str, checked: bool = False) -> np.ndarray:
        """Generators (rows, scaled ``V = [v_O; v_H]``) of the closure of the mode's velocity face.

        ``V = (v_O, v_O − u)`` with ``v_O`` on the environment face and ``u`` on the hand face.
        ``checked=True`` skips validating ``mode`` (already known to be a mode here).
        """
        i, j = self.group_indices(mode) if checked else self.split(mode)
        return _velocity_generators(self.env.faces[i].generators, self.hand.faces[j].generators)

    def constraints(self, mode: str) -> tuple[np.ndarray, np.ndarray]:
        """``(N_m, M_m)``: ``N_m V = 0`` and ``M_m V < 0`` on scaled ``V`` (docs/method.md §3)."""
        s = self.system
        validate_mode(mode, s.n_env, s.n_hand)
        n = s.n_env
        return _natural_constraints(
            _contiguous(s.env_normal),
            _contiguous(s.env_tangent),
            _mode_codes(mode[:n]),
            _contiguous(s.hand_normal),
            _contiguous(s.hand_tangent),
            _mode_codes(mode[n:]),
        )


def mode_wrench_cones(system: ContactSystem, mode: str) -> tuple[Cone, Cone]:
    """``(C_e^(m), C_h^(m))`` of one mode from its kept edge wrenches (docs/method.md §2),
    without enumerating the other modes. The mode need not be kinematically feasible.

    Raises
    ------
    ModeError
        If the mode string does not fit the contact system.
    """
    n = system.n_env
    validate_mode(mode, n, system.n_hand)
    codes = np.array([_ORDER[c] for c in mode], dtype=np.int8)
    env = _edge_rows(system.env_edges, codes[:n])
    hand = _edge_rows(system.hand_edges, codes[n:])
    return cone_from_generators(env), cone_from_generators(hand)


def enumerate_modes(system: ContactSystem) -> tuple[str, ...]:
    """All contact modes of the system (product of the group enumerations)."""
    return ModeSpace(system).modes
