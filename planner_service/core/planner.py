"""The planner's entry points over scenes: mode table, Algorithm 1, WrenchStamping.

Thin over the method modules (:mod:`contacts`, :mod:`modes`, :mod:`margins`,
:mod:`hybrid_servoing`, :mod:`wrench_stamping`); the CLI, the Zenoh service and the
environment all call these three functions.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import Any

import numpy as np

from planner_service.core.batch import MAX_KERNEL_GOAL_ROWS
from planner_service.core.contacts import ContactSystem
from planner_service.core.errors import InfeasibleModeError, PlannerError
from planner_service.core.lru import remember, touch
from planner_service.core.modes import GROUP_CACHE_SIZE, ImpossibleModeError, ModeError, ModeSpace
from planner_service.core.scene import (
    MAX_CHARACTERISTIC_LENGTH,
    MAX_FORCE_MAGNITUDE,
    MIN_CHARACTERISTIC_LENGTH,
    Goal,
    Scene,
)
from planner_service.core.wrench_stamping import (
    SCENE_ANALYSES,
    SEEN_ONCE,
    Candidate,
    ModeAnalysis,
    Selection,
    kept_hand_group,
    select_in_one_pass,
    shared_grasping_control,
    wrench_stamping,
)

# PlannerError (.source = scene name, .field = "goal" or "mode", .problem) and
# InfeasibleModeError live in core.errors; re-exported here under their usual names.


@dataclass(frozen=True)
class ModeRow:
    """One row of :class:`ModeTable`: a mode, its F-feasibility and Φ_g (radians)."""

    mode: str
    f_feasible: bool
    phi_g: float


@dataclass(frozen=True)
class ModeTable:
    """All contact modes of a scene with F-feasibility and Φ_g (``planner-service modes``)."""

    scene: str
    modes: tuple[ModeRow, ...]

    def to_dict(self) -> dict[str, Any]:
        """``{"scene", "num_modes", "modes": [{"mode", "f_feasible", "phi_g"}]}``; +∞ → null."""
        return {
            "scene": self.scene,
            "num_modes": len(self.modes),
            "modes": [
                {
                    "mode": r.mode,
                    "f_feasible": r.f_feasible,
                    "phi_g": None if math.isinf(r.phi_g) else r.phi_g,
                }
                for r in self.modes
            ],
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ModeTable:
        """Inverse of :meth:`to_dict` (input assumed validated; ``phi_g`` null = +∞)."""
        return cls(
            scene=str(d["scene"]),
            modes=tuple(
                ModeRow(
                    mode=str(r["mode"]),
                    f_feasible=bool(r["f_feasible"]),
                    phi_g=math.inf if r["phi_g"] is None else float(r["phi_g"]),
                )
                for r in d["modes"]
            ),
        )


def _check_override(
    scene: Scene,
    field: str,
    value: float | None,
    low: float,
    high: float,
    low_inclusive: bool = True,
) -> None:
    """An override of L or K_F must lie in the same range as the scene file's value."""
    if value is None:
        return
    ok = math.isfinite(value) and (value >= low if low_inclusive else value > low) and value <= high
    if not ok:
        bracket = "[" if low_inclusive else "("
        raise PlannerError(
            field, f"must be in {bracket}{low:g}, {high:g}], got {value!r}", source=scene.name
        )


def analyze(scene: Scene, characteristic_length: float | None = None) -> ModeAnalysis:
    """Contact rows, modes, cones and Φ_g of a scene (characteristic length overridable)."""
    L = _characteristic_length(scene, characteristic_length)
    return _analysis(scene, L, _geometry_key(scene, L))


def _characteristic_length(scene: Scene, characteristic_length: float | None) -> float:
    _check_override(
        scene,
        "characteristic_length",
        characteristic_length,
        MIN_CHARACTERISTIC_LENGTH,
        MAX_CHARACTERISTIC_LENGTH,
    )
    return scene.characteristic_length if characteristic_length is None else characteristic_length


def _analysis(scene: Scene, L: float, key: bytes) -> ModeAnalysis:
    """:func:`analyze` of the scene whose geometry key is ``key``, kept in SCENE_ANALYSES."""
    a = SCENE_ANALYSES.get(key)
    if a is None:
        analysis = ModeAnalysis(ModeSpace(ContactSystem.from_scene(scene, L)))
        return remember(SCENE_ANALYSES, key, analysis, GROUP_CACHE_SIZE)
    touch(SCENE_ANALYSES, key)
    return a


def _geometry_key(scene: Scene, characteristic_length: float) -> bytes:
    """The exact bytes (signs of zero included) of everything a scene's
    :class:`ContactSystem` depends on: L, the hand pose, the contact counts and each
    contact's position, normal and μ."""
    hand = scene.hand
    env, hc = scene.environment, scene.hand_contacts
    values = [
        characteristic_length,
        hand.position[0],
        hand.position[1],
        hand.angle,
        len(env),
        len(hc),
    ]
    for c in (*env, *hc):
        values += (c.position[0], c.position[1], c.normal[0], c.normal[1], c.friction)
    return struct.pack(f"{len(values)}d", *values)


def analyze_mode(
    scene: Scene, mode: str, characteristic_length: float | None = None
) -> ModeAnalysis:
    """:func:`analyze`, with ``mode`` checked to be a mode of the scene.

    Raises
    ------
    PlannerError
        If ``mode`` is malformed; :class:`InfeasibleModeError` if it is kinematically
        impossible in the scene.
    """
    a = analyze(scene, characteristic_length)
    try:
        a.space.split(mode)
    except ImpossibleModeError as exc:
        raise InfeasibleModeError.wrap(exc, source=scene.name) from None
    except ModeError as exc:
        raise PlannerError.wrap(exc, source=scene.name) from None
    return a


def _force_magnitude(scene: Scene, force_magnitude: float | None) -> float:
    _check_override(
        scene, "force_magnitude", force_magnitude, 0.0, MAX_FORCE_MAGNITUDE, low_inclusive=False
    )
    return scene.force_magnitude if force_magnitude is None else force_magnitude


def mode_table(scene: Scene, characteristic_length: float | None = None) -> ModeTable:
    """Every contact mode of ``scene`` with its F-feasibility and Φ_g."""
    a = analyze(scene, characteristic_length)
    return ModeTable(
        scene.name,
        tuple(
            ModeRow(m, f, p)
            for m, f, p in zip(
                a.space.modes, a.arrays.feasible.tolist(), a.arrays.phi_g.tolist(), strict=True
            )
        ),
    )


def _scaled_goal(goal: Goal, characteristic_length: float) -> tuple[np.ndarray, np.ndarray]:
    """:func:`scaled_goal` of ``goal.G_array``, ``goal.b_array`` without the copies in
    between: the same divisions, so the same bits."""
    G = np.array(goal.G, dtype=float).reshape(len(goal.G), 6)
    G[:, 2] /= characteristic_length
    G[:, 5] /= characteristic_length
    return G, np.array(goal.b, dtype=float).reshape(-1)


def _goal(scene: Scene, goal: Goal | None) -> Goal:
    g = goal if goal is not None else scene.goal
    if g is None:
        raise PlannerError(
            "goal", "the scene has no goal (G, b); add one to plan", source=scene.name
        )
    return g


def select(
    scene: Scene,
    goal: Goal | None = None,
    *,
    characteristic_length: float | None = None,
    force_magnitude: float | None = None,
) -> Selection:
    """Algorithm 1 (Shared Grasping Control) on ``scene``.

    Parameters
    ----------
    scene : Scene
    goal : Goal, optional
        Overrides ``scene.goal``.
    characteristic_length, force_magnitude : float, optional
        Override the scene's ``L`` (m) and ``K_F`` (N).

    Raises
    ------
    PlannerError
        If there is no goal, or an override lies outside the scene format's range.
    """
    g = _goal(scene, goal)
    kf = _force_magnitude(scene, force_magnitude)
    L = _characteristic_length(scene, characteristic_length)
    key = _geometry_key(scene, L)
    if key not in SCENE_ANALYSES and key not in SEEN_ONCE and len(g.G) <= MAX_KERNEL_GOAL_ROWS:
        # A geometry seen for the first time: one compiled pass that keeps nothing
        # but, from the second time its hand rows are met, the hand group (a pose
        # change leaves them as they are: kept_hand_group). Seen again, its analysis is
        # built and kept (below), so that the requests after that reuse its modes and
        # cones, and the same goal again its stamps.
        system = ContactSystem.from_scene(scene, L)
        if system.rows_checked:  # else the checks of the path below raise
            remember(SEEN_ONCE, key, None, GROUP_CACHE_SIZE)
            G, b = _scaled_goal(g, system.characteristic_length)
            return select_in_one_pass(system, G, b, kf, scene.name, kept_hand_group(system))
    a = _analysis(scene, L, key)
    G, b = _scaled_goal(g, a.system.characteristic_length)
    return shared_grasping_control(a, G, b, kf, scene.name)


def stamp(
    scene: Scene,
    mode: str,
    goal: Goal | None = None,
    *,
    characteristic_length: float | None = None,
    force_magnitude: float | None = None,
) -> Selection:
    """Procedure WrenchStamping for the given ``mode`` of ``scene``.

    Returns a :class:`Selection` with that one candidate (``best`` is it when it is a
    solution with Ψ > 0).

    Raises
    ------
    PlannerError
        If there is no goal or ``mode`` is malformed; :class:`InfeasibleModeError` if
        ``mode`` is kinematically impossible in the scene.
    """
    g = _goal(scene, goal)
    kf = _force_magnitude(scene, force_magnitude)
    a = analyze_mode(scene, mode, characteristic_length)
    G, b = _scaled_goal(g, a.system.characteristic_length)
    cand: Candidate = wrench_stamping(a, mode, G, b, kf)
    return Selection.from_candidates(scene.name, [cand])
