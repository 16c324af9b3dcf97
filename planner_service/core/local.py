"""The in-process planner: :class:`LocalPlanner` and the :class:`Planner` protocol.

Imports nothing from the network layer: using the method in-process needs numpy,
scipy and numba only. :class:`planner_service.service.client.PlannerClient` has the
same interface over Zenoh.
"""

from __future__ import annotations

import dataclasses
import os
import time
from collections.abc import Mapping
from typing import Any, Protocol, runtime_checkable

import numpy as np

from planner_service.core import planner as _planner
from planner_service.core._jit import compile_kernels
from planner_service.core.planner import ModeTable
from planner_service.core.scene import (
    Goal,
    Scene,
    SceneError,
    example_names,
    load_scene,
    scene_from_dict,
    scene_to_dict,
)
from planner_service.core.wrench_stamping import Selection

NS_PER_MS = 1e6
WARM_UP_SCENE = "cube-palm"  # bundled example run by LocalPlanner.warm_up
#: How far (m) LocalPlanner.warm_up moves the hand for its last plan: a new geometry
#: with the same hand rows (any non-zero shift that keeps the scene valid; 1 mm).
WARM_UP_SHIFT = 1e-3

SceneLike = Scene | Mapping[str, Any] | str | os.PathLike[str]
GoalLike = Goal | Mapping[str, Any] | None


class DeadlineExceededError(TimeoutError):
    """The answer was not ready within ``deadline_ms`` (remote: ``deadline_exceeded``)."""

    code = "deadline_exceeded"  # the wire error code (ErrorCode.DEADLINE_EXCEEDED)


@runtime_checkable
class Planner(Protocol):
    """What a planner offers: :class:`LocalPlanner` in-process, ``PlannerClient`` remote."""

    def plan(
        self,
        scene: SceneLike,
        goal: GoalLike = None,
        mode: str | None = None,
        *,
        characteristic_length: float | None = None,
        force_magnitude: float | None = None,
        deadline_ms: float | None = None,
    ) -> Selection:
        """Algorithm 1 on ``scene`` (or Procedure WrenchStamping of ``mode``)."""
        ...

    def modes(self, scene: SceneLike) -> ModeTable:
        """Every contact mode of ``scene`` with F-feasibility and Phi_g."""
        ...

    def close(self) -> None:
        """Release what the planner holds."""
        ...


def as_scene(scene: SceneLike) -> Scene:
    """A :class:`Scene` from a scene, a scene dict, a scene file or an example name."""
    if isinstance(scene, Scene):
        return scene
    if isinstance(scene, Mapping):
        return scene_from_dict(dict(scene), source="scene")
    if isinstance(scene, (str, os.PathLike)):
        return load_scene(scene)
    raise TypeError(
        f"scene: expected a Scene, a dict, a path or an example name, got {type(scene).__name__}"
    )


def goal_to_dict(goal: GoalLike) -> dict[str, Any] | None:
    """The wire form ``{"G": k x 6, "b": k}`` of a goal (Goal, dict or None)."""
    if goal is None:
        return None
    if isinstance(goal, Goal):
        G, b = goal.G, goal.b
    elif isinstance(goal, Mapping):
        if set(goal) != {"G", "b"}:
            raise SceneError(
                "request", "goal", f"expected keys G and b, got {sorted(map(str, goal))}"
            )
        G, b = goal["G"], goal["b"]
    else:
        raise TypeError(
            f"goal: expected a Goal, a dict with G and b, or None, got {type(goal).__name__}"
        )
    return {"G": np.asarray(G, dtype=float).tolist(), "b": np.asarray(b, dtype=float).tolist()}


def _as_goal(scene: Scene, goal: GoalLike) -> Goal | None:
    if goal is None or isinstance(goal, Goal):
        return goal
    data = scene_to_dict(scene)
    data["goal"] = goal_to_dict(goal)
    return scene_from_dict(data, source="request").goal


class LocalPlanner:
    """The in-process planner with the :class:`PlannerClient` interface.

    Calls :func:`planner_service.core.planner.select`, :func:`~planner_service.core.planner.stamp`
    and :func:`~planner_service.core.planner.mode_table`.
    """

    def plan(
        self,
        scene: SceneLike,
        goal: GoalLike = None,
        mode: str | None = None,
        *,
        characteristic_length: float | None = None,
        force_magnitude: float | None = None,
        deadline_ms: float | None = None,
    ) -> Selection:
        """Algorithm 1 on ``scene`` (or WrenchStamping of ``mode``).

        Parameters
        ----------
        scene : Scene, dict, path or example name
        goal : Goal or dict, optional
            Overrides the scene's goal.
        mode : str, optional
            Stamp this mode instead of selecting one.
        characteristic_length, force_magnitude : float, optional
            Override the scene's L (m) and K_F (N).
        deadline_ms : float, optional
            Raise :class:`DeadlineExceededError` if the answer took longer.

        Raises
        ------
        PlannerError, SceneError
            Bad input (``ValueError``), naming the field.
        DeadlineExceededError
            The computation outlasted ``deadline_ms``.
        """
        t0 = time.perf_counter_ns()
        s = as_scene(scene)
        g = _as_goal(s, goal)
        if mode is None:
            result = _planner.select(
                s, g, characteristic_length=characteristic_length, force_magnitude=force_magnitude
            )
        else:
            result = _planner.stamp(
                s,
                mode,
                g,
                characteristic_length=characteristic_length,
                force_magnitude=force_magnitude,
            )
        elapsed_ms = (time.perf_counter_ns() - t0) / NS_PER_MS
        if deadline_ms is not None and elapsed_ms > deadline_ms:
            raise DeadlineExceededError(
                f"deadline_ms: answer ready after {elapsed_ms:.3f} ms, "
                f"past the deadline of {deadline_ms:g} ms"
            )
        return result

    def modes(self, scene: SceneLike) -> ModeTable:
        """Every contact mode of ``scene`` with F-feasibility and Phi_g."""
        return _planner.mode_table(as_scene(scene))

    def warm_up(self) -> float:
        """Switch to the compiled kernels and plan on a bundled example, so that they
        are loaded before the first request; returns seconds taken.

        Algorithm 1's three paths are loaded: the one compiled pass of a geometry
        seen for the first time, the kernel-by-kernel path with a kept analysis, and
        the one pass with a kept hand group (a new pose of known hand contacts)
        (:func:`planner_service.core.planner.select`).
        """
        t0 = time.perf_counter()
        compile_kernels()  # a long-running planner: never run the kernels interpreted
        names = example_names()
        scene = load_scene(WARM_UP_SCENE if WARM_UP_SCENE in names else names[0])
        if scene.goal is not None:
            self.plan(scene)  # new geometry (unless planned before): the one pass
        self.modes(scene)  # keeps the scene's analysis
        if scene.goal is not None:
            self.plan(scene)  # on the kept analysis
            # The hand moved (a new geometry, the same hand rows): the kept hand group.
            x, y = scene.hand.position
            moved = dataclasses.replace(scene.hand, position=(x + WARM_UP_SHIFT, y))
            self.plan(dataclasses.replace(scene, hand=moved))
        return time.perf_counter() - t0

    def close(self) -> None:
        """Nothing to release (interface parity with :class:`PlannerClient`)."""

    def __enter__(self) -> LocalPlanner:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


__all__ = [
    "DeadlineExceededError",
    "GoalLike",
    "LocalPlanner",
    "Planner",
    "SceneLike",
    "as_scene",
    "goal_to_dict",
]
