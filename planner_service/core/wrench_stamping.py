"""Procedure WrenchStamping and Algorithm 1, Shared Grasping Control (paper §IV–V;
docs/method.md §6–7).

For a chosen mode ``m*`` (Procedure WrenchStamping):

1. ``m*`` must be F-feasible: ``C_m* = C_e^(m*) ∩ C_h^(m*) ≠ {0}``.
2. The goal must be reachable in ``m*``: some ``V`` of the mode's velocity face
   (``N V = 0``, ``M V < 0``) has ``G V = b`` (docs/method.md §6.2, which the authors'
   code never checked).
3. Hybrid servoing gives ``R_a`` and ``ω_av`` (:mod:`planner_service.core.hybrid_servoing`):
   the velocity half of the :class:`~planner_service.core.hfvc.Hfvc`.
4. Crashing check ``C_AF ∩ C_v = {0}``.
5. V-feasibility: the other F-feasible modes compatible with the velocity command,
   ``∃V: N_m V = 0, M_m V < 0, [0 R_a^(av)] V = ω_av``, decided exactly (not by one
   least-squares solution as in the authors' code): ``ω_av`` must lie in the relative
   interior of ``R_a^(av)`` applied to the hand part of the mode's velocity face.
6. Project ``C_m*`` and every compatible ``C_m`` by ``P = R_a^(af)``; choose the unit
   force direction ``a ∈ P(C_goal)`` farthest in angle from the union of the other
   projections; that angle is ``Φ_c`` (+∞ when nothing competes). Empty choice:
   F-indistinguishable.
7. ``η_af = −K_F a`` and ``Ψ = min(Φ_c, Φ_g)``.

Algorithm 1 runs the procedure on every F-feasible mode and returns the solution of
highest ``Ψ`` (``Ψ > 0``), together with why each other mode dropped out.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum
from functools import cached_property, lru_cache
from itertools import takewhile
from typing import TYPE_CHECKING, Any, Literal, NamedTuple

import numpy as np

from planner_service.core import batch as _b
from planner_service.core import force_choice as _fc
from planner_service.core.algorithm1 import _select_pass, _select_pass_hand
from planner_service.core.cones import (
    TOL,
    AngularSet,
    Cone,
    ConeSet,
    angular_projection,
    circular_distance,
    cone_from_generators,
    relint_contains_generated,
)
from planner_service.core.contacts import ContactSystem
from planner_service.core.hfvc import Hfvc
from planner_service.core.hybrid_servoing import EIGEN_TOL, RANK_TOL, ZERO_VELOCITY_TOL
from planner_service.core.lru import remember, touch
from planner_service.core.modes import (
    _GROUP_CACHE,
    GROUP_CACHE_SIZE,
    GroupModes,
    ModeSpace,
    _codes_to_strings,
    cached_attribute,
)
from planner_service.core.scene import DEFAULT_FORCE_MAGNITUDE, MAX_CONTACTS_PER_GROUP

__all__ = [
    "ANGLE_TOL",
    "STATUSES",
    "STATUS_TEXT",
    "Candidate",
    "ForceProjections",
    "Hfvc",
    "ModeAnalysis",
    "Selection",
    "Status",
    "choose_force_direction",
    "clear_caches",
    "control_margin",
    "direction_angle",
    "force_projections",
    "goal_reachable",
    "kept_hand_group",
    "scaled_goal",
    "select_in_one_pass",
    "shared_grasping_control",
    "velocity_compatible",
    "wrench_stamping",
]


class Status(StrEnum):
    """Outcome of Procedure WrenchStamping for one mode, in the order the procedure checks.

    A ``str`` subclass: a status compares equal to, and serializes as, its value
    (``"solution"``, ...).
    """

    SOLUTION = "solution"
    F_INFEASIBLE = "f_infeasible"
    GOAL_UNREACHABLE = "goal_unreachable"
    NO_HFVC = "no_hfvc"
    CRASHING = "crashing"
    F_INDISTINGUISHABLE = "f_indistinguishable"

    @property
    def text(self) -> str:
        """One-line explanation, for people."""
        return _STATUS_TEXT[self]


_STATUS_TEXT = {
    Status.SOLUTION: "HFVC found",
    Status.F_INFEASIBLE: "no force balance: C_e ∩ C_h = {0}",
    Status.GOAL_UNREACHABLE: "the goal motion is impossible in this mode",
    Status.NO_HFVC: "no velocity-controlled direction can enforce the goal",
    Status.CRASHING: "velocity control could crash into the contacts (C_AF ∩ C_v ≠ {0})",
    Status.F_INDISTINGUISHABLE: "no force keeps the other compatible modes out",
}

#: Candidate statuses (their string values), in the order the procedure checks them.
STATUSES: tuple[str, ...] = tuple(s.value for s in Status)

#: One-line explanation of each status, for people.
STATUS_TEXT: dict[str, str] = {s.value: s.text for s in Status}

#: Control margins below this (radians) mean the goal's projection is covered by others.
ANGLE_TOL = 1e-9


def _encode_angle(x: float) -> float | None:
    return None if math.isinf(x) else float(x)


@dataclass(frozen=True, eq=False)
class Candidate:
    """Outcome of Procedure WrenchStamping for one mode.

    Attributes
    ----------
    mode : str
    status : Status
        A ``str``: one of :data:`STATUSES`.
    phi_g : float
        Geometric margin Φ_g (radians; 0 when F-infeasible; may be +∞).
    phi_c : float
        Control margin Φ_c (radians; +∞ when no other mode competes; 0 unless a solution).
    psi : float
        Ψ = min(Φ_c, Φ_g) for a solution, else 0.
    hfvc : Hfvc or None
        The control, for a solution.
    """

    mode: str
    status: Status
    phi_g: float
    phi_c: float = 0.0
    psi: float = 0.0
    hfvc: Hfvc | None = None

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict; +∞ margins become ``None`` (JSON null)."""
        return {
            "mode": self.mode,
            "status": str(self.status),
            "phi_g": _encode_angle(self.phi_g),
            "phi_c": _encode_angle(self.phi_c),
            "psi": _encode_angle(self.psi),
            "hfvc": None if self.hfvc is None else self.hfvc.to_dict(),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Candidate:
        """Inverse of :meth:`to_dict` (input assumed validated)."""
        h = d.get("hfvc")
        pg, pc, ps = d["phi_g"], d["phi_c"], d["psi"]
        return cls(
            str(d["mode"]),
            Status(d["status"]),
            math.inf if pg is None else float(pg),
            math.inf if pc is None else float(pc),
            math.inf if ps is None else float(ps),
            None if h is None else Hfvc.from_dict(h),
        )


def _sort_candidates(candidates: list[Candidate]) -> tuple[Candidate, ...]:
    """Solutions by decreasing Ψ, then the others by decreasing Φ_g; ties keep the
    input order (``sorted`` is stable), which callers give in mode order."""
    return tuple(sorted(candidates, key=lambda c: (c.status != Status.SOLUTION, -c.psi, -c.phi_g)))


class LazyCandidates:
    """Mixin of a result whose ``candidates`` may be built on first read.

    A result made with a ``_build_candidates`` callable in its ``__dict__`` (and no
    ``candidates`` yet) calls it once, on the first read of ``candidates``, and keeps
    the value: most callers only want ``best``. (Hidden from type checkers, which would
    otherwise accept any attribute.)
    """

    __slots__ = ()

    if not TYPE_CHECKING:

        def __getattr__(self, name: str) -> Any:
            if name == "candidates":
                build = self.__dict__.pop("_build_candidates", None)
                if build is not None:
                    value = build()
                    object.__setattr__(self, "candidates", value)
                    return value
            raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")


#: Which candidates a result document lists: every mode with its status, or only the
#: solutions (a plan request's ``options.candidates``).
CandidateChoice = Literal["all", "solutions"]
CANDIDATE_CHOICES: tuple[str, ...] = ("all", "solutions")


def _is_solution(candidate: Candidate) -> bool:
    return candidate.status == Status.SOLUTION


@dataclass(frozen=True, eq=False)
class Selection(LazyCandidates):
    """Result of Algorithm 1 (or of WrenchStamping for one mode).

    Attributes
    ----------
    scene : str
        Scene name.
    best : Candidate or None
        The solution with the highest Ψ > 0, if any.
    candidates : tuple of Candidate
        Every mode considered: solutions by decreasing Ψ, then the others.
    """

    scene: str
    best: Candidate | None
    candidates: tuple[Candidate, ...]

    # A batched result (:func:`shared_grasping_control`) builds ``candidates`` on first
    # access (LazyCandidates).

    def __getstate__(self) -> dict[str, Any]:
        return {"scene": self.scene, "best": self.best, "candidates": self.candidates}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)

    @classmethod
    def _lazy(
        cls,
        scene: str,
        best: Candidate | None,
        build: Callable[[], tuple[Candidate, ...]],
        solutions: Callable[[], tuple[Candidate, ...]] | None = None,
    ) -> Selection:
        """A selection whose ``candidates`` are ``build()``, called on first access
        (``solutions``: what builds :attr:`solutions` alone, before that)."""
        obj = object.__new__(cls)
        object.__setattr__(obj, "scene", scene)
        object.__setattr__(obj, "best", best)
        obj.__dict__["_build_candidates"] = build
        if solutions is not None:
            obj.__dict__["_build_solutions"] = solutions
        return obj

    @property
    def solutions(self) -> tuple[Candidate, ...]:
        """The candidates with an HFVC (status ``solution``), by decreasing Ψ: the head
        of ``candidates``, which lists the solutions first. A batched result not yet
        asked for its ``candidates`` builds only these (the same objects ``candidates``
        holds once built)."""
        made = self.__dict__.get("_solutions")
        if made is None:
            build = None if "candidates" in self.__dict__ else self.__dict__.get("_build_solutions")
            made = build() if build is not None else tuple(takewhile(_is_solution, self.candidates))
            self.__dict__["_solutions"] = made
        return made

    def to_dict(self, candidates: CandidateChoice = "all") -> dict[str, Any]:
        """The JSON document of ``planner-service select --json``; with ``candidates=
        "solutions"`` its ``candidates`` are :attr:`solutions` only (a plan request's
        ``options.candidates``)."""
        listed = self.candidates if candidates == "all" else self.solutions
        return {
            "scene": self.scene,
            "best": None if self.best is None else self.best.to_dict(),
            "candidates": [c.to_dict() for c in listed],
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any], *, lazy: bool = False) -> Selection:
        """Inverse of :meth:`to_dict` (input assumed validated); ``best`` is the very
        candidate of ``candidates`` with its mode, as in a locally computed result.

        With ``lazy``, only ``best`` is built now and the other candidates when
        :attr:`candidates` is first read (as :func:`shared_grasping_control` does; most
        callers only want ``best``): the same selection.
        """
        docs = d["candidates"]
        if not lazy:
            candidates = tuple(Candidate.from_dict(c) for c in docs)
            best = None
            if d.get("best") is not None:
                mode = d["best"]["mode"]
                best = next((c for c in candidates if c.mode == mode), None)
                if best is None:
                    best = Candidate.from_dict(d["best"])
            return cls(scene=str(d["scene"]), best=best, candidates=candidates)
        best, index = None, -1
        if d.get("best") is not None:
            mode = d["best"]["mode"]
            index = next((i for i, doc in enumerate(docs) if doc["mode"] == mode), -1)
            best = Candidate.from_dict(docs[index] if index >= 0 else d["best"])

        def build() -> tuple[Candidate, ...]:
            return tuple(
                best if i == index and best is not None else Candidate.from_dict(doc)
                for i, doc in enumerate(docs)
            )

        return cls._lazy(str(d["scene"]), best, build)

    @classmethod
    def from_candidates(cls, scene: str, candidates: list[Candidate]) -> Selection:
        """Sort candidates (given in mode order) and pick the best solution (highest
        Ψ > 0, first mode on ties)."""
        ordered = _sort_candidates(candidates)
        best = next((c for c in ordered if c.status == Status.SOLUTION and c.psi > 0), None)
        return cls(scene=scene, best=best, candidates=ordered)


@dataclass(frozen=True, eq=False)
class ModeAnalysis:
    """F-feasibility and Φ_g of every mode of a contact system (Procedure
    WrenchStamping, "Mode filtering by F-feasibility").

    Attributes
    ----------
    space : ModeSpace
        The modes and their per-group cones.
    """

    space: ModeSpace

    @property
    def system(self) -> ContactSystem:
        return self.space.system

    @cached_attribute
    def arrays(self) -> _b.Analysis:
        """F-feasibility, packed ``C_m`` and Φ_g of every mode (one compiled pass,
        :func:`planner_service.core.batch._analyze`); mode ``i * n_h + j`` is
        environment mode ``i`` with hand mode ``j``."""
        env, hand = self.space.env, self.space.hand
        key = (env, hand)  # GroupModes compare by identity; cached ones are shared
        arrays = _ANALYSIS_CACHE.get(key)
        if arrays is None:
            i, j = self._all_fixed
            arrays = _b.analyze_groups(env.wrench_cones.packed, hand.wrench_cones.packed, i, j, TOL)
            remember(_ANALYSIS_CACHE, key, arrays, GROUP_CACHE_SIZE)  # shared by threads
        return arrays

    @cached_attribute
    def _stamp_cache(self) -> OrderedDict[tuple[bytes, bytes], _Stamped]:
        """What :func:`shared_grasping_control` computed for each recent goal on this
        analysis (see :data:`STAMP_CACHE_SIZE`)."""
        return OrderedDict()

    @cached_attribute
    def _all_fixed(self) -> tuple[int, int]:
        """Positions of the all-fixed mode in the two groups' modes (a scan of a few
        strings: a cold select needs no group's :attr:`GroupModes.index`)."""
        s = self.system
        return (
            self.space.env.modes.index("f" * s.n_env),
            self.space.hand.modes.index("f" * s.n_hand),
        )

    @cached_property
    def _mode_cone_set(self) -> ConeSet:
        return ConeSet(self.arrays.mode_cones)

    def mode_index(self, mode: str) -> int:
        """Position of a (valid) mode string in :attr:`ModeSpace.modes`."""
        i, j = self.space.group_indices(mode)
        return i * len(self.space.hand.modes) + j

    def _cone_at(self, index: int) -> Cone:
        k = int(self.arrays.slot[index])
        return self._mode_cone_set[k] if k >= 0 else _ZERO_CONE

    def mode_cone(self, mode: str) -> Cone:
        """``C_m`` of one (valid) mode, without building :attr:`mode_cones`."""
        return self._cone_at(self.mode_index(mode))

    @cached_property
    def mode_cones(self) -> dict[str, Cone]:
        """``C_m = C_e^(m) ∩ C_h^(m)`` for every mode (``{0}`` for F-infeasible ones)."""
        return {m: self._cone_at(k) for k, m in enumerate(self.space.modes)}

    @cached_property
    def f_feasible(self) -> tuple[str, ...]:
        """Modes with ``C_m ≠ {0}``, in mode order."""
        return tuple(
            m for m, f in zip(self.space.modes, self.arrays.feasible.tolist(), strict=True) if f
        )

    @cached_property
    def phi_g(self) -> dict[str, float]:
        """Φ_g of every mode (0 for F-infeasible ones)."""
        return dict(zip(self.space.modes, self.arrays.phi_g.tolist(), strict=True))

    @cached_property
    def all_fixed_cone(self) -> Cone:
        """``C_AF``: the cone of the all-fixed mode."""
        return self.mode_cone("f" * self.system.n_contacts)

    @cached_property
    def velocity_generators(self) -> dict[str, np.ndarray]:
        """Generators of the closure of each F-feasible mode's velocity face (scaled V)."""
        return {m: self.space.velocity_generators(m, checked=True) for m in self.f_feasible}


_ZERO_CONE = cone_from_generators(np.zeros((0, 3)))


def clear_caches() -> None:
    """Forget the replan caches (:meth:`GroupModes.cached`, the analyses of their pairs
    and the planner's analyses by scene geometry, :data:`SCENE_ANALYSES`, with the
    stamps of their goals), and which geometries and hand groups were seen once
    (:data:`SEEN_ONCE`, :data:`HANDS_SEEN_ONCE`)."""
    _ANALYSIS_CACHE.clear()
    _GROUP_CACHE.clear()
    SCENE_ANALYSES.clear()
    SEEN_ONCE.clear()
    HANDS_SEEN_ONCE.clear()


# ModeAnalysis.arrays of a pair of groups (both from GroupModes.cached when the scene
# repeats its contacts): a new goal on the same contacts reuses the analysis.
_ANALYSIS_CACHE: OrderedDict[tuple[GroupModes, GroupModes], _b.Analysis] = OrderedDict()

#: :class:`ModeAnalysis` by the exact bytes of a scene's geometry (contacts, μ, hand
#: pose, L), filled by :func:`planner_service.core.planner.analyze`: the same request
#: again skips the contact rows and the group look-ups. Bounded like the group cache.
SCENE_ANALYSES: OrderedDict[bytes, ModeAnalysis] = OrderedDict()

#: Scene geometries (keys as in :data:`SCENE_ANALYSES`) that
#: :func:`planner_service.core.planner.select` has met once and answered by
#: :func:`select_in_one_pass`, which keeps no analysis; the next request on one of them
#: builds and keeps its :class:`ModeAnalysis`. Bounded like the group cache.
SEEN_ONCE: OrderedDict[bytes, None] = OrderedDict()

#: Hand groups (keys of :meth:`GroupModes.cached`: the exact bytes of the hand rows)
#: that :func:`kept_hand_group` has met once; met again, the group is built and kept,
#: so that the one-pass selections after that enumerate the environment group only.
#: Bounded like the group cache.
HANDS_SEEN_ONCE: OrderedDict[tuple[int, bytes, bytes, bytes], None] = OrderedDict()

#: Goals whose stamps (the kernels' answer up to the force command) each
#: :class:`ModeAnalysis` keeps for :func:`shared_grasping_control`: the same request
#: again, or a control loop alternating between a few goals on one geometry, skips the
#: stamping and the choice of force. Each entry is a few kilobytes (arrays of the modes).
STAMP_CACHE_SIZE = 8


class _Stamped(NamedTuple):
    """The stamps of one goal on one analysis and their choices of force (``None``
    when no mode was pending)."""

    stamps: _b.Stamps
    choices: _fc.ForceChoices | None


def kept_hand_group(system: ContactSystem) -> GroupModes | None:
    """The hand group of ``system`` (rows checked) if it is worth reusing: kept by
    :meth:`GroupModes.cached`, or met once before (:data:`HANDS_SEEN_ONCE`), when it is
    built and kept now; ``None`` the first time these hand rows are met.

    The group depends on the hand rows only (hand contacts in H, their μ, L), which a
    pose change leaves as they are; the key is their exact bytes, as in
    :meth:`GroupModes.cached`.
    """
    n, t, e = system.hand_normal, system.hand_tangent, system.hand_edges
    key = (n.shape[0], n.tobytes(), t.tobytes(), e.tobytes())
    if key not in _GROUP_CACHE and key not in HANDS_SEEN_ONCE:
        remember(HANDS_SEEN_ONCE, key, None, GROUP_CACHE_SIZE)
        return None
    return GroupModes._cached(n, t, e)


def scaled_goal(
    G: np.ndarray, b: np.ndarray, characteristic_length: float
) -> tuple[np.ndarray, np.ndarray]:
    """Goal rows on the scaled ``V``: angular columns divided by ``L`` (docs/method.md §4)."""
    gs = np.array(G, dtype=float).reshape(-1, 6)
    gs[:, 2] /= characteristic_length  # two basic slices: cheaper than one fancy index
    gs[:, 5] /= characteristic_length
    return gs, np.asarray(b, dtype=float).reshape(-1)


def goal_reachable(face_generators: np.ndarray, G: np.ndarray, b: np.ndarray) -> bool:
    """docs/method.md §6.2: does some ``V`` with ``N V = 0, M V < 0`` satisfy ``G V = b``?

    The relatively open velocity face of the mode is ``{Γᵀ λ : λ > 0}`` for the
    generators ``Γ`` (rows, ``face_generators``) of its closure, so the question is
    whether ``b`` is in the relative interior of the cone generated by ``G Γᵀ``
    (scaled ``G``, ``b``).
    """
    g = np.ascontiguousarray(face_generators, dtype=float).reshape(-1, 6)
    G = np.ascontiguousarray(G, dtype=float).reshape(-1, 6)
    b = np.ascontiguousarray(b, dtype=float).reshape(-1)
    if G.shape[0] <= _b.MAX_KERNEL_GOAL_ROWS:
        return bool(_b._goal_reachable(g, G, b, TOL))
    return relint_contains_generated(_b._times_transpose(g, G), b)


def _packed_sets(sets: list[AngularSet]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Angular sets as the kernels take them: all arcs, per-set offsets, kind codes."""
    counts = [len(o.arcs) for o in sets]
    offsets = np.zeros(len(sets) + 1, np.int64)
    offsets[1:] = np.cumsum(counts)
    arcs = np.concatenate([o.arc_array for o in sets]) if sets else np.zeros((0, 2))
    return arcs, offsets, np.array([o.kind_code for o in sets], np.int64)


def choose_force_direction(
    goal: AngularSet, others: list[AngularSet]
) -> tuple[float, float] | None:
    """Direction in ``goal`` farthest in angle from the union of ``others``.

    Implements the set difference ``P(C_goal) − P(C_others)`` with the choice of
    ``η_af`` and ``Φ_c`` (paper eq. choice of force, §IV-B). The objective
    ``min_k dist(θ, S_k)`` is piecewise linear in the angle ``θ`` with slopes ±1, so its
    maximum over the goal's arcs is at an arc end or where two boundary distances
    balance: a midpoint of two boundary angles (either way round the circle); the
    kernel :func:`planner_service.core.force_choice._choose` tries them in order.

    Returns
    -------
    (angle, phi_c) or None
        ``phi_c`` is +∞ when no other projection is non-trivial ("a projection equal
        to {0} excludes nothing"); ``None`` when every goal direction is covered.
    """
    found, angle, phi_c = _fc._choose(
        goal.arc_array,
        goal.kind_code,
        goal.dimension,
        0.0 if goal.hint is None else float(goal.hint),
        goal.hint is not None,
        *_packed_sets(others),
        TOL,
        ANGLE_TOL,
    )
    return (float(angle), float(phi_c)) if found else None


def control_margin(angle: float, others: list[AngularSet]) -> float:
    """Φ_c of the force direction at ``angle``: its angle to the nearest of the other
    compatible modes' projections (+∞ when none is non-trivial; docs/method.md §7 step 5)."""
    arcs, offsets, kinds = _packed_sets(others)
    ends, end_offsets = _fc._boundaries(arcs, offsets, kinds)
    return float(_fc._margin(float(angle), arcs, offsets, ends, end_offsets, TOL))


def _force_command(angle: float, dimension: int, force_magnitude: float) -> list[float]:
    """``η_af = −K_F a`` for the unit force direction ``a`` at ``angle``: in R^2
    ``(cos, sin)``, in R^1 the sign of the nearer of 0 and π; entry by entry on floats."""
    if dimension == 1:
        return [-force_magnitude * (1.0 if circular_distance(angle, 0.0) < 0.5 * math.pi else -1.0)]
    return [-force_magnitude * math.cos(angle), -force_magnitude * math.sin(angle)]


def direction_angle(direction: np.ndarray) -> float:
    """Inverse of the force direction of an angle (:func:`_force_command`): the angle in
    ``[0, 2π)`` of a non-zero direction in R^1 (0 or π) or R^2."""
    a = np.asarray(direction, dtype=float).reshape(-1)
    if a.shape[0] == 1:
        return 0.0 if a[0] > 0 else math.pi
    return math.atan2(a[1], a[0]) % (2 * math.pi)


def wrench_stamping(
    analysis: ModeAnalysis,
    mode: str,
    G: np.ndarray,
    b: np.ndarray,
    force_magnitude: float = DEFAULT_FORCE_MAGNITUDE,
) -> Candidate:
    """Procedure WrenchStamping(m*) for one mode (paper Procedure 1; docs/method.md §7).

    Parameters
    ----------
    analysis : ModeAnalysis
        Modes, cones and Φ_g of the contact system.
    mode : str
        ``m*``; must be a mode of ``analysis.space``.
    G, b : array_like
        Goal ``G V = b`` in SCALED units (see :func:`scaled_goal`).
    force_magnitude : float
        ``K_F`` (N): the force command is ``η_af = −K_F a``.

    Returns
    -------
    Candidate
    """
    analysis.space.split(mode)  # validates the mode string
    return _stamp(analysis, mode, G, b, force_magnitude)


def velocity_compatible(analysis: ModeAnalysis, mode: str, servo: Hfvc) -> bool:
    """V-feasibility (docs/method.md §7 step 3): does some ``V`` of the F-feasible
    ``mode``'s velocity face satisfy ``servo``'s velocity command
    ``[0 R_a^(av)] V = ω_av``?"""
    return bool(
        _b._velocity_compatible(
            analysis.velocity_generators[mode],
            np.ascontiguousarray(servo.scaled_velocity_rows, dtype=float),
            np.ascontiguousarray(servo.omega_av, dtype=float),
            TOL,
        )
    )


def _compatible_modes(analysis: ModeAnalysis, mode: str, servo: Hfvc) -> list[str]:
    """The other F-feasible modes V-feasible under ``servo``'s velocity command (§7 step 3)."""
    return [m for m in analysis.f_feasible if m != mode and velocity_compatible(analysis, m, servo)]


@dataclass(frozen=True, eq=False)
class ForceProjections:
    """What the choice of force compares for one mode (docs/method.md §7 steps 3–4).

    Read-only view for figures (:mod:`planner_service.figures`); the procedure itself
    computes the same sets inside :func:`wrench_stamping`.

    Attributes
    ----------
    goal : AngularSet
        ``P(C_m*)``, the projection of the mode's cone onto the force-controlled subspace.
    others : dict of str to AngularSet
        ``P(C_m)`` of every compatible mode (V-feasible under the velocity command), in
        mode order.
    """

    goal: AngularSet
    others: dict[str, AngularSet]


def force_projections(analysis: ModeAnalysis, mode: str, hfvc: Hfvc) -> ForceProjections:
    """The projections of §7 step 4 for ``mode`` under the velocity half of ``hfvc``.

    ``hfvc`` is the control of a :func:`wrench_stamping` solution for ``mode`` (its
    ``R_a`` and ``omega_av`` are used, ``eta_af`` is not); it must have ``n_af >= 1``.
    """
    analysis.space.split(mode)  # validates the mode string
    if hfvc.n_af == 0:
        raise ValueError("hfvc: n_af is 0, there is no force-controlled subspace")
    p = hfvc.scaled_force_rows
    return ForceProjections(
        goal=angular_projection(analysis.mode_cone(mode), p),
        others={
            m: angular_projection(analysis.mode_cone(m), p)
            for m in _compatible_modes(analysis, mode, hfvc)
        },
    )


def _stamps(analysis: ModeAnalysis, G: np.ndarray, b: np.ndarray, asked: np.ndarray) -> _b.Stamps:
    """:func:`planner_service.core.batch._stamp_modes` on the modes with ``asked``."""
    space, s = analysis.space, analysis.system
    env, hand = space.env, space.hand
    a = analysis.arrays
    G = np.ascontiguousarray(G, dtype=float).reshape(-1, 6)
    b = np.ascontiguousarray(b, dtype=float).reshape(-1)
    reach = np.empty(a.feasible.shape[0], np.int8)
    reach.fill(_b.REACH_UNKNOWN)
    if G.shape[0] > _b.MAX_KERNEL_GOAL_ROWS:  # beyond R^3: SVD / LP, per mode
        for k in np.flatnonzero(a.feasible & asked).tolist():
            m = space.modes[k]
            reach[k] = goal_reachable(analysis.velocity_generators[m], G, b)
    return _b.stamp_modes(
        env.faces.packed,
        hand.faces.packed,
        env.code_array,
        hand.code_array,
        np.ascontiguousarray(s.env_normal),
        np.ascontiguousarray(s.env_tangent),
        np.ascontiguousarray(s.hand_normal),
        np.ascontiguousarray(s.hand_tangent),
        a,
        analysis._all_fixed[0] * len(hand.modes) + analysis._all_fixed[1],
        G,
        b,
        asked,
        reach,
        TOL,
        RANK_TOL,
        EIGEN_TOL,
        ZERO_VELOCITY_TOL,
    )


_KERNEL_STATUS = (
    Status.SOLUTION,
    Status.F_INFEASIBLE,
    Status.GOAL_UNREACHABLE,
    Status.NO_HFVC,
    Status.CRASHING,
    Status.F_INDISTINGUISHABLE,
)


def _new_candidate(
    mode: str,
    status: Status,
    phi_g: float,
    phi_c: float = 0.0,
    psi: float = 0.0,
    hfvc: Hfvc | None = None,
) -> Candidate:
    """``Candidate(mode, status, phi_g, phi_c, psi, hfvc)``, its fields written straight
    into the new object: a frozen dataclass's ``__init__`` sets each through
    ``object.__setattr__`` (about 0.9 µs, 0.35 µs this way), and Algorithm 1 makes one
    candidate per mode (81 on cube-palm). ``Candidate`` has no ``__post_init__``, so
    the object is the one ``__init__`` makes."""
    c = object.__new__(Candidate)
    d = c.__dict__
    d["mode"] = mode
    d["status"] = status
    d["phi_g"] = phi_g
    d["phi_c"] = phi_c
    d["psi"] = psi
    d["hfvc"] = hfvc
    return c


def _dropped(mode: str, code: int, phi_g: float) -> Candidate:
    """The candidate of a mode whose kernel status ``code`` is not a solution (and not
    pending): F-infeasible with Φ_g 0, or the status with its mode's Φ_g."""
    if code == _b.F_INFEASIBLE:
        return _new_candidate(mode, Status.F_INFEASIBLE, 0.0)
    return _new_candidate(mode, _KERNEL_STATUS[code], phi_g)


def _choices(analysis: ModeAnalysis, st: _b.Stamps) -> _fc.ForceChoices:
    """The choice of force (docs/method.md §7 steps 4–5) of every pending mode of ``st``."""
    a = analysis.arrays
    return _fc.choose_forces(
        st.status,
        st.n_av,
        st.R_a,
        st.compatible,
        st.compatible_offsets,
        a.slot,
        a.mode_cones.rays,
        a.mode_cones.lineality,
        a.mode_cones.offsets,
        TOL,
        ANGLE_TOL,
    )


class _Modes(NamedTuple):
    """What a candidate is built from besides the kernels' stamps: the groups' mode
    strings, Φ_g of every mode and the scaling length ``L``."""

    env: tuple[str, ...]
    hand: tuple[str, ...]
    phi_g: np.ndarray
    L: float


def _modes_of(analysis: ModeAnalysis) -> _Modes:
    space = analysis.space
    return _Modes(
        space.env.modes,
        space.hand.modes,
        analysis.arrays.phi_g,
        analysis.system.characteristic_length,
    )


def _candidate(
    analysis: ModeAnalysis,
    st: _b.Stamps,
    choices: _fc.ForceChoices | None,
    k: int,
    force_magnitude: float,
) -> Candidate:
    """The :class:`Candidate` of mode ``k`` from the kernels' stamps and choices of
    force (``choices`` may be ``None`` when no mode is pending)."""
    return _candidate_at(_modes_of(analysis), st, choices, k, force_magnitude)


def _candidate_at(
    modes: _Modes,
    st: _b.Stamps,
    choices: _fc.ForceChoices | None,
    k: int,
    force_magnitude: float,
) -> Candidate:
    """:func:`_candidate` from the modes' strings, Φ_g and ``L`` (:class:`_Modes`)."""
    env, hand = modes.env, modes.hand
    mode = env[k // len(hand)] + hand[k % len(hand)]  # ModeSpace.modes[k], without building them
    code = int(st.status[k])
    phi_g = float(modes.phi_g[k])
    if code == _b.PENDING:
        assert choices is not None
        code = int(choices.status[k])
    if code != _b.SOLUTION:
        return _dropped(mode, code, phi_g)
    n_av = int(st.n_av[k])
    n_af = 3 - n_av
    eta: list[float]
    if n_af == 0:  # no competitor
        eta = []
        phi_c = math.inf
    else:
        assert choices is not None
        angle, phi_c = float(choices.angle[k]), float(choices.phi_c[k])
        # NaN angle: the goal's wrenches have no force-controlled component, η_af = 0.
        eta = [0.0] * n_af if math.isnan(angle) else _force_command(angle, n_af, force_magnitude)
    # R_a orthonormal by construction (hybrid servoing); η_af completes the HFVC
    # (from_scaled copies R_a and ω_av out of the kernels' arrays).
    hfvc = Hfvc.from_scaled(st.R_a[k], n_af, st.omega_av[k, :n_av], eta, modes.L, validate=False)
    return _new_candidate(mode, Status.SOLUTION, phi_g, phi_c, min(phi_c, phi_g), hfvc)


def _stamp(
    analysis: ModeAnalysis, mode: str, G: np.ndarray, b: np.ndarray, force_magnitude: float
) -> Candidate:
    """:func:`wrench_stamping` for a mode known to be one of ``analysis``'s modes."""
    k = analysis.mode_index(mode)
    asked = np.zeros(analysis.arrays.feasible.shape[0], np.bool_)
    asked[k] = True
    st = _stamps(analysis, G, b, asked)
    choices = _choices(analysis, st) if st.status[k] == _b.PENDING else None
    return _candidate(analysis, st, choices, k, force_magnitude)


#: Distinct mode counts whose all-true ``asked`` masks are kept (:func:`_all_asked`).
_ASKED_CACHE_SIZE = 64


@lru_cache(maxsize=_ASKED_CACHE_SIZE)
def _all_asked(n: int) -> np.ndarray:
    """Every one of ``n`` modes asked for (shared: the kernels only read ``asked``;
    writable, as the compiled signature takes it)."""
    return np.ones(n, np.bool_)


def shared_grasping_control(
    analysis: ModeAnalysis,
    G: np.ndarray,
    b: np.ndarray,
    force_magnitude: float = DEFAULT_FORCE_MAGNITUDE,
    scene: str = "",
) -> Selection:
    """Algorithm 1 (Shared Grasping Control): WrenchStamping on every F-feasible mode.

    All modes are stamped in one compiled pass (:mod:`planner_service.core.batch`);
    only the modes that need the choice of force become Python objects here, the
    other candidates when :attr:`Selection.candidates` is first read.

    Parameters
    ----------
    analysis : ModeAnalysis
    G, b : array_like
        Goal in scaled units.
    force_magnitude : float
        ``K_F`` (N).
    scene : str
        Name carried into the result.

    Returns
    -------
    Selection
        All modes with their status; ``best`` is the solution of highest Ψ > 0.
    """
    G = np.ascontiguousarray(G, dtype=float).reshape(-1, 6)
    b = np.ascontiguousarray(b, dtype=float).reshape(-1)
    # Keyed on the goal's exact bytes; the rest of what the stamps depend on is the
    # analysis itself (its contact rows) and the tolerances (module constants).
    # K_F and the scene name only enter the candidates, built fresh below.
    key = (G.tobytes(), b.tobytes())
    cache = analysis._stamp_cache
    kept = cache.get(key)
    if kept is None:
        n = analysis.arrays.feasible.shape[0]
        st = _stamps(analysis, G, b, _all_asked(n))
        choices = _choices(analysis, st) if (st.status == _b.PENDING).any() else None
        kept = remember(cache, key, _Stamped(st, choices), STAMP_CACHE_SIZE)
    else:
        touch(cache, key)
    return _selection(_modes_of(analysis), kept.stamps, kept.choices, force_magnitude, scene)


def _selection(
    modes: _Modes,
    st: _b.Stamps,
    choices: _fc.ForceChoices | None,
    force_magnitude: float,
    scene: str,
) -> Selection:
    """Algorithm 1's :class:`Selection` from the kernels' stamps and choices of force:
    only the best candidate is built now, the others when :attr:`Selection.candidates`
    is first read."""
    status = st.status
    n = status.shape[0]
    finished = ((status == _b.PENDING) | (status == _b.SOLUTION)).nonzero()[0].tolist()
    # Ψ of each solution (mode k), read from the arrays as _candidate_at reads them:
    # Φ_c is +∞ without force-controlled directions, else the choice's.
    psi_of: dict[int, float] = {}
    for k in finished:
        code = int(status[k])
        if code == _b.PENDING:
            assert choices is not None
            code = int(choices.status[k])
        if code == _b.SOLUTION:
            phi_c = math.inf
            if int(st.n_av[k]) < 3:
                assert choices is not None
                phi_c = float(choices.phi_c[k])
            psi_of[k] = min(phi_c, float(modes.phi_g[k]))
    # The best: first in the order of _sort_candidates among the solutions with Ψ > 0
    # (decreasing Ψ, then decreasing Φ_g, then mode order); the full order is built only
    # with the candidates.
    best_k = None
    best_key: tuple[float, float, int] | None = None
    for k, psi_k in psi_of.items():
        if psi_k > 0:
            key = (-psi_k, -float(modes.phi_g[k]), k)
            if best_key is None or key < best_key:
                best_k, best_key = k, key
    best = None if best_k is None else _candidate_at(modes, st, choices, best_k, force_magnitude)
    made: dict[int, Candidate] = {}  # one object per mode, whichever list asks first
    if best_k is not None and best is not None:
        made[best_k] = best

    def candidate(k: int) -> Candidate:
        c = made.get(k)
        if c is None:
            c = made[k] = _candidate_at(modes, st, choices, k, force_magnitude)
        return c

    def solutions() -> tuple[Candidate, ...]:
        # the head of build()'s order: the solutions by (-Ψ, -Φ_g, mode order)
        order = sorted(psi_of, key=lambda k: (-psi_of[k], -float(modes.phi_g[k]), k))
        return tuple(candidate(k) for k in order)

    def build() -> tuple[Candidate, ...]:
        solution = np.zeros(n, np.bool_)
        psi = np.zeros(n)
        for k, psi_k in psi_of.items():
            solution[k] = True
            psi[k] = psi_k
        phi_g = np.where(status == _b.F_INFEASIBLE, 0.0, modes.phi_g)
        # Solutions by decreasing Ψ, then the others by decreasing Φ_g, ties in mode
        # order (the order of _sort_candidates; lexsort is stable, its last key is the first).
        order = np.lexsort((np.arange(n), -phi_g, -psi, ~solution)).tolist()
        # The modes not pending or solved were dropped by the kernels.
        codes, margins = status.tolist(), modes.phi_g.tolist()
        env, hand, nh = modes.env, modes.hand, len(modes.hand)
        done = set(finished)
        return tuple(
            candidate(k)
            if k in done
            else _dropped(env[k // nh] + hand[k % nh], codes[k], margins[k])
            for k in order
        )

    return Selection._lazy(scene, best, build, solutions)


#: ``Stamps.compatible`` of a one-pass selection: the choice of force's first pass
#: used it inside the call, nothing after it reads it.
_NO_COMPATIBLE = np.zeros(0, np.int64)


def select_in_one_pass(
    system: ContactSystem,
    G: np.ndarray,
    b: np.ndarray,
    force_magnitude: float = DEFAULT_FORCE_MAGNITUDE,
    scene: str = "",
    hand: GroupModes | None = None,
) -> Selection:
    """Algorithm 1 on a contact system seen for the first time: the answer of
    :func:`shared_grasping_control` (the same bits) from one compiled call
    (:func:`planner_service.core.algorithm1._select_pass`) and the choice of force's
    last passes, keeping nothing for a later request (no group or analysis cache entry).

    ``system`` must have its rows checked (:attr:`ContactSystem.rows_checked`) and the
    scaled goal at most :data:`~planner_service.core.batch.MAX_KERNEL_GOAL_ROWS` rows.
    ``hand``, if given, must be the hand group of ``system``'s very hand rows (as
    :func:`kept_hand_group` returns it): the call then enumerates the environment group
    only (:func:`~planner_service.core.algorithm1._select_pass_hand`), with the same bits.
    """
    G = np.ascontiguousarray(G, dtype=float).reshape(-1, 6)
    b = np.ascontiguousarray(b, dtype=float).reshape(-1)
    # Rows checked: C-contiguous float64 of the kernels' shapes already.
    if hand is None:
        out = _select_pass(
            system.env_normal,
            system.env_tangent,
            system.env_edges,
            system.hand_normal,
            system.hand_tangent,
            system.hand_edges,
            G,
            b,
            MAX_CONTACTS_PER_GROUP,
            TOL,
            RANK_TOL,
            EIGEN_TOL,
            ZERO_VELOCITY_TOL,
        )
    else:
        out = _select_pass_hand(
            system.env_normal,
            system.env_tangent,
            system.env_edges,
            system.hand_normal,
            system.hand_tangent,
            hand.code_array,
            *hand.wrench_cones.packed,
            *hand.faces.packed,
            G,
            b,
            MAX_CONTACTS_PER_GROUP,
            TOL,
            RANK_TOL,
            EIGEN_TOL,
            ZERO_VELOCITY_TOL,
        )
    (
        env_codes,
        hand_codes,
        phi_g,
        status,
        n_av,
        R_a,
        omega_av,
        compatible_offsets,
        offsets,
        kinds,
        vectors,
        has_hint,
    ) = out
    st = _b.Stamps(status, n_av, R_a, omega_av, _NO_COMPATIBLE, compatible_offsets)
    choices = None
    if offsets[-1] > 0:  # a projection per pending mode at least: some mode is pending
        choices = _fc.finish_choices(
            status, n_av, compatible_offsets, offsets, kinds, vectors, has_hint, TOL, ANGLE_TOL
        )
    modes = _Modes(
        _codes_to_strings(env_codes),
        _codes_to_strings(hand_codes) if hand is None else hand.modes,
        phi_g,
        system.characteristic_length,
    )
    return _selection(modes, st, choices, force_magnitude, scene)
