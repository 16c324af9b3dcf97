"""Staged tasks from task files: what to achieve in a scene, reward, termination.

A task (``configs/tasks/<name>.yaml``; bundled ones resolve by name, ``sgenv tasks``
lists them) names the scene it runs on and a sequence of **stages**. Each stage has
a goal ``G V = b`` (``V = [v_O; v_H]`` in the CURRENT hand frame H, docs/method.md
§1), a time budget and an optional end condition::

    name: pivot-slide
    scene: cube-palm
    description: the palm pivots the cube about its left corner while it slides left
    stages:
      - name: pivot
        goal:                                   # one mapping per row (or block of rows)
          - {object_velocity: -0.1, direction: [1, 0], point: [0, -0.0435]}
          - {object_rotation: 0.5}
        until: {object_angle: 0.3}              # rad since the stage start
        duration: 1.2                           # s: the stage's time budget
    success: {held: true}                       # checked when the last stage ends
    failure: {dropped: 3, tilted: [-0.3, 0.6]}

Goal rows (:data:`ROW_BUILDERS`)
--------------------------------
Each row mapping has exactly ONE template key. Rows are evaluated every control
period at the pose of the moment (the scene of the moment's hand and object pose),
so rows given in the world frame depend on the current hand pose ``(R_WH, p_WH)``,
as the ``Ad_WH`` block of the paper's G2 does. ``frame: hand`` (default) means
the CURRENT H, ``frame: world`` means W.

``object_rotation: w``
    ``[0 0 1 | 0 0 0] V = w`` (rad/s; planar angular rates are frame-free).
``hand_rotation: w``
    ``[0 0 0 | 0 0 1] V = w``.
``object_velocity: v`` with ``direction: [x, y]``, optional ``point``, ``frame``
    The velocity of the object's material point at ``point`` along the unit
    ``direction`` equals v (m/s). ``point`` is ``[x, y]`` in ``frame`` (default:
    the frame's origin), ``"hand[i]"`` (hand contact i's point, fixed in H, as in
    the scene file) or ``"environment[i]"`` (environment contact i's point in W, as
    in the scene file). With ``d``, ``p`` in the current H the row on ``v_O`` is
    ``[d_x, d_y, p x d]`` (velocity of p = v + w z x p).
``hand_velocity: v`` (same options)
    The same on the hand's twist ``v_H``.
``object_still: true``
    Three rows ``[Ad_WH | 0] V = 0``: the object's twist in W is zero (the first
    three rows of the paper's G2, §VI-B). ``Ad_WH = [[R_WH, (p_y, -p_x)^T], [0 0 1]]``.
``hand_still: true``
    Three rows ``[0 | I3] V = 0``.
``row: [g1, ..., g6]`` with ``b: value``, optional ``frame``
    An explicit row. ``frame: world``: ``g`` acts on the twists in W,
    ``[Ad_WH v_O; Ad_WH v_H]``, i.e. the row in H is ``[g[:3] Ad_WH, g[3:] Ad_WH]``.

The paper's G1 is ``[{object_rotation: -0.1}]`` and G2 is
``[{object_still: true}, {hand_rotation: -0.1}]``. A stage has 1..6 rows in all
(``object_still`` and ``hand_still`` count three).

Stage length and end (``duration``, ``steps``, ``until``)
---------------------------------------------------------
Exactly one of ``duration`` (s) or ``steps`` (planning steps, each
``step_duration`` s, default one control period: the planner is asked once per
step and its control held until the next -- :meth:`Stage.planning_periods`).
``until`` is the end condition, measured physically (true poses) from the stage
start: ``object_angle: d`` (rad, signed), ``hand_angle: d`` (rad, signed) or
``displacement: d`` (m, > 0) with ``direction: [x, y]`` (the object's centre, in W).
With ``until`` the stage is done when the condition holds while the object is held
(a hand and an environment contact carry force) and the task is truncated ("time
limit") when the budget runs out first; without ``until`` the stage is done when
its budget has passed. A stage whose progress runs backwards by its whole target
fails the task ("moved backwards").

Task success and failure
------------------------
``default: true`` makes a task its scene's default (``sgenv run SCENE`` without
``--task``; a scene with a single bundled task needs none). ``success`` (checked when the last stage is done): ``held`` (default true: the
object is held at the end), optional ``object_angle: {value, tolerance}`` and
``displacement: {value, direction, tolerance}`` (the object's turn / centre
displacement since the task start), optional ``min_agreement`` (the fraction of
periods after the first whose realized mode was the planned one; the bundled
tasks do not set it: success means what was asked of the object, agreement is
reported beside it). ``failure``: ``dropped: n`` (default 3) consecutive periods
with no hand or no environment contact carrying force; ``tilted: [lo, hi]`` (rad):
the object's turn since the task start leaving this range (default: no check).

Simulation the task needs (``sim``)
-----------------------------------
``sim: {field: value, ...}`` (optional): ``sgenv.sim.SimConfig`` fields the task
needs from the simulator, checked against SimConfig's declared bounds (e.g. the cube
flip's ``{palm_width: 0.174, friction_anchor: true}``). The env built for the task
(:class:`sgenv.env.SharedGraspEnv`) applies them on top of its ``sim_config`` (the
settings' ``sim`` section): the task's values win (:meth:`Task.sim_config`).

Tasks inferred from a scene's goal
----------------------------------
:func:`task_for_scene` (``sgenv run SCENE`` without ``--task``): the scene's default
bundled task, or, when no bundled task runs on the scene, :func:`infer_task`: the
object motion the scene's goal fixes (:func:`goal_motion`: a rotation at ``w``, or a
point's translation at ``v``), target ``rate x INFERRED_NOMINAL_DURATION``, time limit
``INFERRED_TIME_MARGIN`` times that, built by :func:`task_from_dict` as a file is; a
goal that fixes no nonzero object motion is a TaskError naming the rows it needs.

Episode end (Gymnasium semantics): terminated with success, terminated with
failure (dropped, tilted, moved backwards, criteria not met), or truncated (a
stage's time budget ran out). Reward per period: the increment of the stage's
progress fraction (progress / target, or elapsed / duration without ``until``)
divided by the number of stages (a full, straight run collects 1), plus
``SUCCESS_BONUS`` on success, minus ``DROP_PENALTY`` on a failure.

Agreement: :class:`TaskRun` counts, per stage, the periods after the stage's
first whose realized mode was the planned one (the first period of a stage is
the transient of a new goal), and over the episode the periods after its first.

Bad task files raise :class:`TaskError` with one line ``"<file>: <field>: <problem>"``,
e.g. ``"t.yaml: stages[0].goal[0].row: expected 6 items, got 5"``; a task that does
not fit its scene (a row naming a contact the scene does not have, dependent goal
rows) is a TaskError from :meth:`Task.check_scene`.

Adding a row template: add an optional field to :class:`RowDoc`, a builder
``f(doc: RowDoc, ctx: GoalContext) -> (G rows (k, 6), b (k,))`` to
:data:`ROW_BUILDERS` and its companion keys to :data:`ROW_OPTIONS` (same name).
"""

from __future__ import annotations

import functools
import math
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from importlib.resources import files
from pathlib import Path
from typing import Annotated, Any, Literal

import msgspec
import numpy as np

from planner_service.core.errors import (
    FLOAT_MAX,
    InputError,
    YamlFileError,
    field_problem,
    join_field,
    show,
)
from planner_service.core.fields import from_fields
from planner_service.core.scene import Goal, Pose, Scene
from planner_service.core.yaml_files import parse_yaml

__all__ = [
    "DROP_PENALTY",
    "GOAL_RANK_TOLERANCE",
    "ROW_BUILDERS",
    "ROW_OPTIONS",
    "SUCCESS_BONUS",
    "TASKS",
    "EndCondition",
    "FailureConditions",
    "GoalContext",
    "RowDoc",
    "Stage",
    "StageStats",
    "SuccessCriteria",
    "Task",
    "TaskDoc",
    "TaskError",
    "TaskRun",
    "TaskStatus",
    "INFERRED_NOMINAL_DURATION",
    "INFERRED_REQUIREMENT",
    "INFERRED_TIME_MARGIN",
    "INFERRED_TRANSLATION_TILT",
    "GoalMotion",
    "default_task",
    "get_task",
    "goal_motion",
    "infer_task",
    "load_task",
    "task_for_scene",
    "task_from_dict",
    "task_names",
]

SUCCESS_BONUS = 1.0  # reward added at success
DROP_PENALTY = 1.0  # reward subtracted at a failure (dropped, tilted, ...)

# Goal rows are independent when the smallest singular value of the scaled G
# (rows of unit-order entries: directions, lever arms of cm, 0/1 selectors) exceeds
# this. Dependent rows written by hand are exactly dependent (~1e-16); 1e-9 leaves
# seven orders of magnitude to any genuine row.
GOAL_RANK_TOLERANCE = 1e-9
# Times are sums of 1 ms physics steps; a stage's budget is reached when the elapsed
# time is within this (s) of it -- far below one step, far above float round-off.
TIME_TOLERANCE = 1e-9
MAX_STAGES = 100  # a task file with more stages is a mistake, not a plan
MAX_STAGE_DURATION = 3600.0  # s: an hour of simulated time per stage at most
MAX_STEPS = 100_000  # planning steps per stage
TWIST_DIM = 6

_ROOT = "(top level)"
_TASKS_PACKAGE = "sgenv.tasks_data"
_SUFFIXES = (".yaml", ".yml")


class TaskError(InputError):
    """A bad task file, an unknown task or a task that does not fit the scene (one line)."""


# -------------------------------------------------------------- the declaration
Finite = Annotated[float, msgspec.Meta(ge=-FLOAT_MAX, le=FLOAT_MAX)]
Positive = Annotated[float, msgspec.Meta(gt=0.0, le=FLOAT_MAX)]
Vec2 = Annotated[
    list[Finite], msgspec.Meta(min_length=2, max_length=2, extra={"what": "a 2-vector [x, y]"})
]
Point = Annotated[
    Vec2 | Annotated[str, msgspec.Meta(pattern=r"^(hand|environment)\[\d+\]$")],
    msgspec.Meta(
        extra={
            "what": "a 2-vector [x, y] or a contact 'hand[i]' / 'environment[i]'",
            "explain": lambda v: (
                f"must be a 2-vector [x, y] or a contact 'hand[i]' / "
                f"'environment[i]', got {show(v)}"
            ),
        }
    ),
]
Frame = Literal["hand", "world"]
Name = Annotated[
    str,
    msgspec.Meta(
        min_length=1,
        pattern=r"\S",
        extra={
            "what": "a non-empty string",
            "explain": lambda v: f"must be a non-empty string, got {show(v)}",
        },
    ),
]


class Doc(
    msgspec.Struct, forbid_unknown_fields=True, frozen=True, kw_only=True, omit_defaults=True
):
    """Base of the task file declarations: unknown keys rejected, immutable."""


def _nonzero(v: list[float] | None, name: str) -> None:
    if v is not None and v[0] == 0.0 and v[1] == 0.0:
        raise ValueError(f"{name}: must be a nonzero 2-vector, got {show(v)}")


class RowDoc(Doc, frozen=True):
    """One goal row (or block of rows): exactly one template key, see the module docstring."""

    object_rotation: Finite | None = None  # rad/s
    hand_rotation: Finite | None = None  # rad/s
    object_velocity: Finite | None = None  # m/s
    hand_velocity: Finite | None = None  # m/s
    object_still: bool | None = None
    hand_still: bool | None = None
    row: (
        Annotated[
            list[Finite],
            msgspec.Meta(
                min_length=TWIST_DIM,
                max_length=TWIST_DIM,
                extra={"what": "a goal row of 6 numbers (G acts on V = [v_O; v_H])"},
            ),
        ]
        | None
    ) = None
    b: Finite | None = None
    direction: Vec2 | None = None
    point: Point | None = None
    frame: Frame | None = None

    def __post_init__(self) -> None:
        present = [k for k in ROW_BUILDERS if getattr(self, k) is not None]
        if len(present) != 1:
            what = "none" if not present else ", ".join(present)
            raise ValueError(
                f"needs exactly one row template key ({', '.join(ROW_BUILDERS)}), got {what}"
            )
        key = present[0]
        allowed = ROW_OPTIONS[key]
        for option in ("b", "direction", "point", "frame"):
            if getattr(self, option) is not None and option not in allowed:
                raise ValueError(
                    f"{option}: not an option of {key} (its options: "
                    f"{', '.join(allowed) if allowed else 'none'})"
                )
        for option in ROW_REQUIRED.get(key, ()):
            if getattr(self, option) is None:
                raise ValueError(f"{option}: missing (required by {key})")
        if getattr(self, key) is False:
            raise ValueError(f"{key}: must be true (leave the row out otherwise)")
        _nonzero(self.direction, "direction")

    @property
    def template(self) -> str:
        """The row's template key (e.g. ``"object_rotation"``)."""
        return next(k for k in ROW_BUILDERS if getattr(self, k) is not None)

    @property
    def num_rows(self) -> int:
        """Rows of G this entry contributes (3 for ``object_still``/``hand_still``)."""
        return 3 if self.template in ("object_still", "hand_still") else 1


class UntilDoc(Doc, frozen=True):
    """A stage's end condition: exactly one of the keys (``direction`` with ``displacement``)."""

    object_angle: Finite | None = None  # rad since the stage start, signed
    hand_angle: Finite | None = None  # rad since the stage start, signed
    displacement: Positive | None = None  # m of the object's centre along direction (W)
    direction: Vec2 | None = None

    def __post_init__(self) -> None:
        present = [
            k
            for k in ("object_angle", "hand_angle", "displacement")
            if getattr(self, k) is not None
        ]
        if len(present) != 1:
            raise ValueError(
                "needs exactly one of object_angle, hand_angle, displacement, got "
                + (", ".join(present) or "none")
            )
        if present[0] == "displacement" and self.direction is None:
            raise ValueError("direction: missing (required by displacement)")
        if present[0] != "displacement" and self.direction is not None:
            raise ValueError(f"direction: only with displacement, not with {present[0]}")
        for k in ("object_angle", "hand_angle"):
            if getattr(self, k) == 0.0:
                raise ValueError(f"{k}: must be nonzero (the signed turn that ends the stage)")
        _nonzero(self.direction, "direction")


class StageDoc(Doc, frozen=True, kw_only=True):
    """One stage of a task file."""

    name: Name | None = None
    goal: Annotated[
        list[RowDoc],
        msgspec.Meta(
            min_length=1,
            max_length=TWIST_DIM,
            extra={
                "what": "a list of goal rows",
                "too_few": "needs at least one goal row, got an empty list",
                "too_many": "has {got} rows; at most {limit} (G is k x 6)",
            },
        ),
    ]
    until: UntilDoc | None = None
    duration: Annotated[float, msgspec.Meta(gt=0.0, le=MAX_STAGE_DURATION)] | None = None  # s
    steps: Annotated[int, msgspec.Meta(ge=1, le=MAX_STEPS)] | None = None
    step_duration: Annotated[float, msgspec.Meta(gt=0.0, le=MAX_STAGE_DURATION)] | None = None  # s

    def __post_init__(self) -> None:
        rows = sum(r.num_rows for r in self.goal)
        if rows > TWIST_DIM:
            raise ValueError(
                f"goal: has {rows} rows (object_still and hand_still count 3); at most {TWIST_DIM} "
                f"(G is k x 6)"
            )
        if (self.duration is None) == (self.steps is None):
            raise ValueError(
                "needs exactly one of duration (s) or steps (planning steps), got "
                + ("both" if self.duration is not None else "neither")
            )
        if self.step_duration is not None and self.steps is None:
            raise ValueError("step_duration: only with steps")


class AngleCriterion(Doc, frozen=True):
    """The object's turn since the task start is ``value`` within ``tolerance`` (rad)."""

    value: Finite
    tolerance: Positive


class DisplacementCriterion(Doc, frozen=True):
    """The object's centre moved ``value`` (m) along ``direction`` (W) within ``tolerance``."""

    value: Finite
    direction: Vec2
    tolerance: Positive

    def __post_init__(self) -> None:
        _nonzero(self.direction, "direction")


class SuccessDoc(Doc, frozen=True):
    """Task-level success criteria."""

    held: bool = True
    object_angle: AngleCriterion | None = None
    displacement: DisplacementCriterion | None = None
    min_agreement: Annotated[float, msgspec.Meta(ge=0.0, le=1.0)] | None = None


class FailureDoc(Doc, frozen=True):
    """Task-level failure conditions."""

    dropped: Annotated[int, msgspec.Meta(ge=1, le=100_000)] = 3
    tilted: (
        Annotated[
            list[Finite],
            msgspec.Meta(
                min_length=2,
                max_length=2,
                extra={"what": "a range [min, max] of the object's turn (rad)"},
            ),
        ]
        | None
    ) = None

    def __post_init__(self) -> None:
        if self.tilted is not None and not self.tilted[0] < self.tilted[1]:
            raise ValueError(f"tilted: must be [min, max] with min < max, got {show(self.tilted)}")


class TaskDoc(Doc, frozen=True, kw_only=True):
    """A task file (module docstring)."""

    name: Name
    scene: Name
    default: bool = False  # the default task of its scene (sgenv run SCENE without --task)
    description: str = ""
    stages: Annotated[
        list[StageDoc],
        msgspec.Meta(
            min_length=1,
            max_length=MAX_STAGES,
            extra={
                "what": "a list of stages",
                "too_few": "needs at least one stage, got an empty list",
                "too_many": "has {got} stages; at most {limit} (MAX_STAGES)",
            },
        ),
    ]
    success: SuccessDoc = msgspec.field(default_factory=SuccessDoc)
    failure: FailureDoc = msgspec.field(default_factory=FailureDoc)
    sim: dict[str, Any] | None = None  # SimConfig fields the task needs (checked in task_from_dict)

    def __post_init__(self) -> None:
        seen: dict[str, int] = {}
        for i, s in enumerate(self.stages):
            name = s.name if s.name is not None else str(i)
            if name in seen:
                raise ValueError(
                    f"stages[{i}].name: {name!r} repeats the name of stages[{seen[name]}]"
                )
            seen[name] = i


# ------------------------------------------------------------------ goal rows
@dataclass(frozen=True)
class GoalContext:
    """What a row template may depend on: the poses of the moment and the scene's contacts.

    Attributes
    ----------
    hand : Pose
        H in W now (the scene of the moment's hand pose).
    object : Pose or None
        The object's centre in W now.
    scene : Scene
        The task's scene as loaded (``hand[i]`` / ``environment[i]`` points).
    """

    hand: Pose
    object: Pose | None
    scene: Scene

    @property
    def adjoint(self) -> np.ndarray:
        """``Ad_WH = [[R_WH, (p_y, -p_x)^T], [0 0 1]]`` (maps a twist in H to W)."""
        r = self.hand.rotation
        px, py = self.hand.position
        ad = np.zeros((3, 3))
        ad[:2, :2] = r
        ad[:2, 2] = (py, -px)
        ad[2, 2] = 1.0
        return ad

    def to_hand(self, vector: np.ndarray) -> np.ndarray:
        """A direction in W expressed in the current H."""
        return self.hand.rotation.T @ vector

    def point_to_hand(self, point: np.ndarray) -> np.ndarray:
        """A point in W expressed in the current H."""
        return self.hand.rotation.T @ (point - np.asarray(self.hand.position, dtype=float))


def _point_in_hand(doc: RowDoc, ctx: GoalContext) -> np.ndarray:
    world = doc.frame == "world"
    p = doc.point
    if p is None:
        return ctx.point_to_hand(np.zeros(2)) if world else np.zeros(2)
    if isinstance(p, str):
        group, index = p[:-1].split("[")
        if group == "hand":
            return np.asarray(ctx.scene.hand_contacts[int(index)].position, dtype=float)
        return ctx.point_to_hand(
            np.asarray(ctx.scene.environment[int(index)].position, dtype=float)
        )
    v = np.asarray(p, dtype=float)
    return ctx.point_to_hand(v) if world else v


def _velocity_row(
    doc: RowDoc, ctx: GoalContext, value: float, block: int
) -> tuple[np.ndarray, np.ndarray]:
    assert doc.direction is not None
    d = np.asarray(doc.direction, dtype=float)
    d = d / math.hypot(d[0], d[1])
    if doc.frame == "world":
        d = ctx.to_hand(d)
    p = _point_in_hand(doc, ctx)
    g = np.zeros((1, TWIST_DIM))
    g[0, block : block + 3] = (d[0], d[1], p[0] * d[1] - p[1] * d[0])  # d . (v + w z x p)
    return g, np.array([value])


def _selector(column: int, value: float) -> tuple[np.ndarray, np.ndarray]:
    g = np.zeros((1, TWIST_DIM))
    g[0, column] = 1.0
    return g, np.array([value])


def _explicit_row(doc: RowDoc, ctx: GoalContext) -> tuple[np.ndarray, np.ndarray]:
    assert doc.row is not None and doc.b is not None
    g = np.asarray(doc.row, dtype=float)
    if doc.frame == "world":
        ad = ctx.adjoint
        g = np.concatenate([g[:3] @ ad, g[3:] @ ad])
    return g.reshape(1, TWIST_DIM), np.array([doc.b])


def _object_still(doc: RowDoc, ctx: GoalContext) -> tuple[np.ndarray, np.ndarray]:
    return np.hstack([ctx.adjoint, np.zeros((3, 3))]), np.zeros(3)


def _hand_still(doc: RowDoc, ctx: GoalContext) -> tuple[np.ndarray, np.ndarray]:
    return np.hstack([np.zeros((3, 3)), np.eye(3)]), np.zeros(3)


RowBuilder = Callable[[RowDoc, GoalContext], tuple[np.ndarray, np.ndarray]]


def pose_free_row(doc: RowDoc) -> bool:
    """Whether a goal row's builder reads neither the hand's nor the object's pose.

    Rates of rotation and ``hand_still`` never do; a velocity row or an explicit row
    does unless it is given in the hand frame -- and a velocity row's point is then a
    hand contact or a point in H, not an environment contact (turned into H at the
    hand's pose); ``object_still`` (the adjoint of the hand pose) always does.
    """
    template = doc.template
    if template in ("object_rotation", "hand_rotation", "hand_still"):
        return True
    if template in ("object_velocity", "hand_velocity"):
        point = doc.point
        return doc.frame != "world" and not (
            isinstance(point, str) and point.startswith("environment")
        )
    if template == "row":
        return doc.frame != "world"
    return False


def _read_only(part: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """A row builder's (G rows, b), write-protected: kept and reused by :meth:`Stage.goal_at`."""
    for a in part:
        a.flags.writeable = False
    return part


def _goal_of_parts(parts: Sequence[tuple[np.ndarray, np.ndarray]]) -> Goal:
    """The :class:`Goal` of the rows' (G rows, b), stacked in order."""
    G = np.vstack([g for g, _ in parts])
    b = np.concatenate([v for _, v in parts])
    return Goal(G=tuple(tuple(float(x) for x in row) for row in G), b=tuple(float(x) for x in b))


#: Row template key -> builder of its rows (in the current H) and right-hand sides.
ROW_BUILDERS: dict[str, RowBuilder] = {
    "object_rotation": lambda d, ctx: _selector(2, float(d.object_rotation)),  # type: ignore[arg-type]
    "hand_rotation": lambda d, ctx: _selector(5, float(d.hand_rotation)),  # type: ignore[arg-type]
    "object_velocity": lambda d, ctx: _velocity_row(d, ctx, float(d.object_velocity), 0),  # type: ignore[arg-type]
    "hand_velocity": lambda d, ctx: _velocity_row(d, ctx, float(d.hand_velocity), 3),  # type: ignore[arg-type]
    "object_still": _object_still,
    "hand_still": _hand_still,
    "row": _explicit_row,
}
#: Row template key -> the companion keys it accepts.
ROW_OPTIONS: dict[str, tuple[str, ...]] = {
    "object_rotation": (),
    "hand_rotation": (),
    "object_velocity": ("direction", "point", "frame"),
    "hand_velocity": ("direction", "point", "frame"),
    "object_still": (),
    "hand_still": (),
    "row": ("b", "frame"),
}
#: Row template key -> the companion keys it needs.
ROW_REQUIRED: dict[str, tuple[str, ...]] = {
    "object_velocity": ("direction",),
    "hand_velocity": ("direction",),
    "row": ("b",),
}


# --------------------------------------------------------------- the objects
@dataclass(frozen=True)
class EndCondition:
    """A stage's end condition (``until``).

    Attributes
    ----------
    kind : {"object_angle", "hand_angle", "displacement"}
    target : float
        Signed turn (rad) for the angles, distance (m, > 0) for the displacement.
    direction : tuple of float or None
        Unit direction in W (displacement only).
    """

    kind: str
    target: float
    direction: tuple[float, float] | None = None

    @property
    def amount(self) -> float:
        """``|target|``: the progress that ends the stage."""
        return abs(self.target)

    def progress(
        self, start: tuple[np.ndarray, np.ndarray], now: tuple[np.ndarray, np.ndarray]
    ) -> float:
        """Progress towards the target (same unit, > 0 forwards) from ``start`` to ``now``.

        ``start`` and ``now`` are ``(object_pose, hand_pose)``, each (x, y, angle) in W.
        """
        if self.kind == "displacement":
            return float((np.asarray(now[0][:2]) - np.asarray(start[0][:2])) @ self._direction)
        i = 0 if self.kind == "object_angle" else 1
        return float(now[i][2] - start[i][2]) * math.copysign(1.0, self.target)

    @functools.cached_property
    def _direction(self) -> np.ndarray:
        """``np.asarray(direction)``, made once (read every control period)."""
        assert self.direction is not None
        direction = np.asarray(self.direction)
        direction.flags.writeable = False
        return direction

    def describe(self) -> str:
        """E.g. ``"object angle 0.3 rad"``."""
        if self.kind == "displacement":
            return f"displacement {self.target:g} m along {list(self.direction or ())}"
        return f"{self.kind.replace('_', ' ')} {self.target:+g} rad"


@dataclass(frozen=True)
class Stage:
    """One stage: goal rows, time budget and optional end condition (module docstring)."""

    name: str
    rows: tuple[RowDoc, ...]
    until: EndCondition | None
    duration: float | None = None
    steps: int | None = None
    step_duration: float | None = None

    @property
    def num_rows(self) -> int:
        """Rows k of the stage's G."""
        return sum(r.num_rows for r in self.rows)

    def goal_at(self, ctx: GoalContext) -> Goal:
        """The stage's goal ``G V = b`` at the poses of ``ctx`` (G in the current H).

        The rows that do not depend on the poses (:func:`pose_free_row`) are built once
        per scene (``ctx.scene``) and reused, as is the whole goal when none of them
        does (:meth:`pose_free_goal`): the same values as building every row anew.
        """
        parts, goal = self._pose_free_parts(ctx.scene)
        if goal is not None:
            return goal
        return _goal_of_parts(
            [
                part if part is not None else ROW_BUILDERS[r.template](r, ctx)
                for r, part in zip(self.rows, parts, strict=True)
            ]
        )

    def pose_free_goal(self, scene: Scene) -> Goal | None:
        """The stage's goal on ``scene`` when none of its rows depends on the poses, else None.

        Built once per scene (the last one asked about) and then the same :class:`Goal`:
        a stage of such rows (every bundled one but cube-flip's second) has the same
        goal at every moment.
        """
        return self._pose_free_parts(scene)[1]

    def _pose_free_parts(
        self, scene: Scene
    ) -> tuple[tuple[tuple[np.ndarray, np.ndarray] | None, ...], Goal | None]:
        """Per row its (G rows, b) if pose-free (read-only arrays), else None; and the goal
        if every row is. Remembered for the last scene (by identity: scenes are immutable)."""
        memo = self.__dict__.get("_pose_free_memo")
        if memo is not None and memo[0] is scene:
            return memo[1], memo[2]
        ctx = GoalContext(scene.hand, None if scene.object is None else scene.object.pose, scene)
        parts = tuple(
            _read_only(ROW_BUILDERS[r.template](r, ctx)) if pose_free_row(r) else None
            for r in self.rows
        )
        goal = None if any(p is None for p in parts) else _goal_of_parts(parts)  # type: ignore[arg-type]
        # one tuple replaced at once (a frozen dataclass: not through __setattr__)
        self.__dict__["_pose_free_memo"] = (scene, parts, goal)
        return parts, goal

    def duration_s(self, control_period: float) -> float:
        """The stage's time budget (s): ``duration``, or ``steps`` x ``step_duration``."""
        if self.duration is not None:
            return self.duration
        assert self.steps is not None
        return self.steps * (
            self.step_duration if self.step_duration is not None else control_period
        )

    def planning_periods(self, control_period: float) -> int | None:
        """Control periods per planning step (``steps`` stages), None: the loop's own setting."""
        if self.steps is None:
            return None
        step = self.step_duration if self.step_duration is not None else control_period
        return max(1, int(round(step / control_period)))


@dataclass(frozen=True)
class SuccessCriteria:
    """Task-level success criteria (module docstring)."""

    held: bool = True
    object_angle: tuple[float, float] | None = None  # (value, tolerance), rad
    displacement: tuple[float, tuple[float, float], float] | None = (
        None  # (value, unit direction, tolerance)
    )
    min_agreement: float | None = None


@dataclass(frozen=True)
class FailureConditions:
    """Task-level failure conditions (module docstring)."""

    dropped: int = 3
    tilted: tuple[float, float] | None = None


@dataclass(frozen=True)
class Task:
    """A staged task (see the module docstring).

    Attributes
    ----------
    name, scene, description : str
        ``scene``: the scene it runs on by default (bundled name or file).
    default : bool
        The default task of its scene (``default: true`` in the file; a scene with one
        bundled task needs none).
    stages : tuple of Stage
    success : SuccessCriteria
    failure : FailureConditions
    source : str
        Where it was read from (file name), for error messages.
    """

    name: str
    scene: str
    stages: tuple[Stage, ...]
    description: str = ""
    success: SuccessCriteria = field(default_factory=SuccessCriteria)
    failure: FailureConditions = field(default_factory=FailureConditions)
    source: str = "task"
    default: bool = False
    sim: tuple[tuple[str, Any], ...] = ()  # (SimConfig field, value) the task needs, file order

    def sim_config(self, base: Any = None) -> Any:
        """``base`` (a ``sgenv.sim.SimConfig``; None: the defaults) with the task's ``sim`` fields set."""
        import dataclasses

        from sgenv.sim import SimConfig

        config = base if base is not None else SimConfig()
        return dataclasses.replace(config, **dict(self.sim)) if self.sim else config

    @property
    def drop_periods(self) -> int:
        """Consecutive periods without a hold that count as a drop (``failure.dropped``)."""
        return self.failure.dropped

    def check_scene(self, scene: Scene) -> None:
        """Check that the task fits ``scene``.

        Raises
        ------
        TaskError
            ``"<task file>: stages[i].goal[j].point: ..."`` for a row naming a contact the
            scene does not have, ``"<task file>: stages[i].goal: ..."`` for goal rows that are
            dependent at the scene's initial pose, or a scene without an object.
        """
        if scene.object is None:
            raise TaskError(
                "scene",
                f"scene {scene.name!r} has no object; tasks measure the object's motion",
                source=self.source,
            )
        groups = {"hand": len(scene.hand_contacts), "environment": len(scene.environment)}
        ctx = GoalContext(scene.hand, scene.object.pose, scene)
        for i, stage in enumerate(self.stages):
            for j, row in enumerate(stage.rows):
                if isinstance(row.point, str):
                    group, index = row.point[:-1].split("[")
                    if int(index) >= groups[group]:
                        raise TaskError(
                            f"stages[{i}].goal[{j}].point",
                            f"{row.point!r} needs {group} contact {index}, but scene {scene.name!r} has "
                            f"{groups[group]} {group} contact{'s' if groups[group] != 1 else ''}",
                            source=self.source,
                        )
            G = np.array(stage.goal_at(ctx).G, dtype=float)
            G[:, [2, 5]] *= scene.characteristic_length  # scaled units (docs/method.md §4)
            smallest = np.linalg.svd(G, compute_uv=False)[-1]
            if smallest <= GOAL_RANK_TOLERANCE * max(1.0, float(np.abs(G).max())):
                raise TaskError(
                    f"stages[{i}].goal",
                    f"the {stage.num_rows} rows are linearly dependent at scene {scene.name!r}'s "
                    f"initial pose (G V = b cannot pin {stage.num_rows} independent velocities)",
                    source=self.source,
                )


def _unit(v: list[float]) -> tuple[float, float]:
    n = math.hypot(v[0], v[1])
    return (v[0] / n, v[1] / n)


def _task_of(doc: TaskDoc, source: str) -> Task:
    stages = []
    for i, s in enumerate(doc.stages):
        until = None
        if s.until is not None:
            u = s.until
            if u.displacement is not None:
                assert u.direction is not None
                until = EndCondition("displacement", u.displacement, _unit(u.direction))
            elif u.object_angle is not None:
                until = EndCondition("object_angle", u.object_angle)
            else:
                assert u.hand_angle is not None
                until = EndCondition("hand_angle", u.hand_angle)
        stages.append(
            Stage(
                s.name if s.name is not None else str(i),
                tuple(s.goal),
                until,
                s.duration,
                s.steps,
                s.step_duration,
            )
        )
    sd = doc.success
    success = SuccessCriteria(
        held=sd.held,
        object_angle=None
        if sd.object_angle is None
        else (sd.object_angle.value, sd.object_angle.tolerance),
        displacement=None
        if sd.displacement is None
        else (sd.displacement.value, _unit(sd.displacement.direction), sd.displacement.tolerance),
        min_agreement=sd.min_agreement,
    )
    fd = doc.failure
    failure = FailureConditions(
        fd.dropped, None if fd.tilted is None else (fd.tilted[0], fd.tilted[1])
    )
    return Task(
        doc.name,
        doc.scene,
        tuple(stages),
        doc.description,
        success,
        failure,
        source,
        doc.default,
        _sim_fields(doc.sim, source),
    )


def _sim_fields(data: dict[str, Any] | None, source: str) -> tuple[tuple[str, Any], ...]:
    """The task's ``sim`` section checked against ``SimConfig``'s declaration (fields given only)."""
    if not data:
        return ()
    from planner_service.core.errors import shadow_struct
    from sgenv.sim import SimConfig

    declaration = shadow_struct(SimConfig)
    try:
        checked = msgspec.convert(data, declaration)
    except (msgspec.ValidationError, ValueError, TypeError) as exc:
        path, problem = field_problem(exc, declaration, data)
        raise TaskError(join_field("sim", *path), problem, source=source) from None
    return tuple((k, tuple(v) if isinstance(v := getattr(checked, k), list) else v) for k in data)


def task_from_dict(data: Any, *, source: str = "task") -> Task:
    """Validate a task given as plain data (parsed YAML).

    Raises
    ------
    TaskError
        ``"<source>: <field.path>: <problem>"`` for the first problem found.
    """
    if not isinstance(data, Mapping):
        what = "an empty document" if data is None else type(data).__name__
        raise TaskError(_ROOT, f"must be a mapping of task fields, got {what}", source=source)
    try:
        doc = msgspec.convert(data, TaskDoc)
    except (msgspec.ValidationError, ValueError, TypeError) as exc:
        path, problem = field_problem(exc, TaskDoc, data)
        raise TaskError(join_field(*path) or _ROOT, problem, source=source) from None
    return _task_of(doc, source)


# ------------------------------------------------------------------ resolving
def task_names() -> list[str]:
    """Names of the bundled tasks, sorted (file names without ``.yaml``)."""
    return sorted(
        e.name[:-5]
        for e in files(_TASKS_PACKAGE).iterdir()
        if e.name.endswith(".yaml") and e.is_file()
    )


def _from_text(text: str, source: str) -> Task:
    try:
        data = parse_yaml(text, source)
    except YamlFileError as exc:
        raise TaskError(exc.field, exc.problem, source=source) from None
    return task_from_dict(data, source=source)


def load_task(path_or_name: str | os.PathLike[str]) -> Task:
    """Load and validate a task from a YAML file or a bundled task name.

    A path-like, or a string with a path separator or ending in ``.yaml``/``.yml``, is a
    file; another string is a bundled name (:func:`task_names`), failing that an existing file.

    Raises
    ------
    TaskError
        ``"task: unknown task 'x' (known: ...)"``, an unreadable file, or a validation problem.
    """
    text_arg = os.fspath(path_or_name)
    is_path = (
        isinstance(path_or_name, os.PathLike)
        or os.sep in text_arg
        or text_arg.lower().endswith(_SUFFIXES)
    )
    if not is_path and text_arg in task_names():
        resource = files(_TASKS_PACKAGE) / f"{text_arg}.yaml"
        return _from_text(resource.read_text(encoding="utf-8"), f"{text_arg}.yaml")
    path = Path(text_arg)
    if not is_path and not path.is_file():
        raise TaskError(
            "task", f"unknown task {text_arg!r} (known: {', '.join(task_names())}; or a task file)"
        )
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        raise TaskError("file", f"cannot read: {reason}", source=text_arg) from None
    return _from_text(text, text_arg)


def get_task(name: str) -> Task:
    """The bundled task (or task file) ``name``; see :func:`load_task`."""
    return load_task(name)


class _Tasks(Mapping[str, Task]):
    """The bundled tasks by name, read on first use."""

    def __getitem__(self, name: str) -> Task:
        if name not in task_names():
            raise KeyError(name)
        return load_task(name)

    def __iter__(self):
        return iter(task_names())

    def __len__(self) -> int:
        return len(task_names())


#: The bundled tasks by name (a read-only mapping over ``configs/tasks``).
TASKS: Mapping[str, Task] = _Tasks()


def default_task(scene: Scene) -> Task:
    """The default bundled task of this scene's name.

    The bundled task on the scene marked ``default: true``, or the only one on it.

    Raises
    ------
    TaskError
        No bundled task on the scene, or several and none marked default.
    """
    on_scene = [t for t in (load_task(n) for n in task_names()) if t.scene == scene.name]
    marked = [t for t in on_scene if t.default]
    if len(marked) == 1:
        return marked[0]
    if len(on_scene) == 1 and not marked:
        return on_scene[0]
    known = ", ".join(t.name for t in on_scene) or ", ".join(task_names())
    raise TaskError("task", f"scene {scene.name!r} has no default task; choose one of {known}")


# ------------------------------------------------------------ inferred tasks
#: Nominal duration (s) of a task inferred from a scene's goal: its target is the
#: goal's rate times this (the bundled finger-slide: 0.1 m/s x 0.5 s = 5 cm).
INFERRED_NOMINAL_DURATION = 0.5
#: An inferred task's time limit, as a multiple of its nominal duration: the margin of
#: the bundled tasks (pivot-slide: 1.2 s for 0.3 rad at 0.5 rad/s), for tracking lag.
INFERRED_TIME_MARGIN = 2.0
#: Turn (rad) an inferred translation may make before it fails ("tilted"), as the
#: bundled slides: the end condition measures the object's centre, which moves with
#: the goal's point only while the object does not turn.
INFERRED_TRANSLATION_TILT = 0.05
#: A goal rate (rad/s or m/s) at most this is zero: right-hand sides are written
#: numbers, and a zero written with round-off must not become a task of 1e-17 rad.
INFERRED_ZERO_RATE = 1e-9
#: What a task inferred from a goal needs (the end of the error when none can be).
INFERRED_REQUIREMENT = (
    "a task needs a goal row that fixes the object's rotation rate "
    "([0, 0, 1, 0, 0, 0] V = w) or the velocity of an object point p along a direction d "
    "([d_x, d_y, p_x d_y - p_y d_x, 0, 0, 0] V = v), with w or v nonzero; "
    "or give one with --task (see `sgenv tasks`)"
)


@dataclass(frozen=True)
class GoalMotion:
    """The object motion a scene's goal ``G V = b`` prescribes (:func:`goal_motion`).

    Attributes
    ----------
    kind : {"rotation", "translation"}
    rate : float
        rad/s (signed, counter-clockwise positive) for a rotation; m/s (> 0) for a
        translation.
    direction : tuple of float or None
        Translation: unit direction of the motion in W (at the scene's hand pose).
    point : tuple of float or None
        Translation: the object point (in H) whose velocity the goal fixes (the
        object's centre when the goal fixes the rotation rate too).
    rotation_fixed : bool
        The goal fixes the object's rotation rate (for a translation: at zero).
    rows : tuple of int
        The goal rows (0-based) whose combination fixes this motion.
    """

    kind: str
    rate: float
    direction: tuple[float, float] | None = None
    point: tuple[float, float] | None = None
    rotation_fixed: bool = True
    rows: tuple[int, ...] = ()

    def describe(self) -> str:
        """E.g. ``"rotation: the object turns at +0.5 rad/s (goal rows 0, 1)"``."""
        rows = f"goal row{'s' if len(self.rows) != 1 else ''} {', '.join(map(str, self.rows))}"
        if self.kind == "rotation":
            return f"rotation: the object turns at {self.rate:+g} rad/s ({rows})"
        assert self.direction is not None and self.point is not None
        d = ", ".join(f"{x:.4g}" for x in self.direction)
        p = ", ".join(f"{0.0 if abs(x) < _SHOW_ZERO else x:.4g}" for x in self.point)
        where = "centre" if self.rotation_fixed else f"point at [{p}] in H"
        free = "" if self.rotation_fixed else "; its rotation is left free"
        return f"translation: the object's {where} moves at {self.rate:g} m/s along [{d}] in W ({rows}{free})"


_SHOW_ZERO = 1e-12  # m: printed coordinates below this are round-off of exact zeros


def _row_space(a: np.ndarray) -> np.ndarray:
    """Orthonormal basis (rows) of the row space of ``a`` (rank: :data:`GOAL_RANK_TOLERANCE`)."""
    if a.size == 0:
        return np.zeros((0, a.shape[1]))
    _, s, vt = np.linalg.svd(a)
    return vt[: int(np.sum(s > GOAL_RANK_TOLERANCE * max(1.0, float(np.abs(a).max()))))]


def _null_space(a: np.ndarray) -> np.ndarray:
    """Orthonormal basis (rows) of the null space of ``a`` (``a`` has n columns)."""
    n = a.shape[1]
    if a.size == 0:
        return np.eye(n)
    _, s, vt = np.linalg.svd(a)
    return vt[int(np.sum(s > GOAL_RANK_TOLERANCE * max(1.0, float(np.abs(a).max())))) :]


def _tidy(x: float) -> float:
    """``x`` to 12 significant digits: the pseudo-inverse's round-off (1e-16 relative) off."""
    return float(f"{x:.12g}")


def goal_motion(scene: Scene) -> GoalMotion:
    """Solve the scene's goal ``G V = b`` for the object twist components it fixes.

    A functional ``r . v_O`` is fixed by the goal exactly when ``[r, 0]`` lies in G's
    row space: then every V with ``G V = b`` gives it the same value (the hand's twist
    and what the goal leaves free do not matter). A fixed nonzero rotation rate ``w``
    is a rotation. Otherwise the linear velocity: with ``w`` fixed (at zero) the goal
    fixes the velocity of the object's centre along the directions its rows name; with
    ``w`` free it fixes, per direction, the velocity of the object points on a line
    (one row) or of a single point (two rows): the point nearest the object's centre.

    Raises
    ------
    TaskError
        ``"<scene>: goal: ..."``: no goal, or no nonzero object motion fixed
        (ending in :data:`INFERRED_REQUIREMENT`).
    """

    def fail(problem: str) -> TaskError:
        return TaskError(
            "goal",
            f"no bundled task runs on this scene and none can be inferred: the goal {problem}; "
            f"{INFERRED_REQUIREMENT}",
            source=scene.name,
        )

    if scene.goal is None:
        raise fail("is missing")
    scale = np.array(
        [1.0, 1.0, scene.characteristic_length] * 2
    )  # scaled units (docs/method.md §4)
    Gs = scene.goal.G_array * scale  # Gs (V / scale) = G V
    V0 = scale * (
        np.linalg.pinv(Gs) @ scene.goal.b_array
    )  # a solution: the fixed parts agree for all
    free = _null_space(Gs)[:, :3]  # rows: the object parts of the free directions (scaled)
    fixed = _null_space(free) / scale[:3] if free.shape[0] else np.eye(3)  # rows r on v_O

    def rows_of(r: np.ndarray) -> tuple[int, ...]:  # the goal rows combining into [r, 0]
        weights = np.linalg.lstsq(Gs.T, np.concatenate([r, np.zeros(3)]) * scale, rcond=None)[0]
        return tuple(
            int(i)
            for i in np.flatnonzero(np.abs(weights) > GOAL_RANK_TOLERANCE * np.abs(weights).max())
        )

    if fixed.shape[0] == 0:
        raise fail(
            "fixes no object velocity (its rows act on the hand's twist v_H only, or on v_O and v_H together)"
        )
    rotation_fixed = free.shape[0] == 0 or float(np.abs(free[:, 2]).max()) <= GOAL_RANK_TOLERANCE
    omega = _tidy(float(V0[2]))
    if rotation_fixed and abs(omega) > INFERRED_ZERO_RATE:
        return GoalMotion("rotation", omega, rows=rows_of(np.array([0.0, 0.0, 1.0])))
    directions = _row_space(fixed[:, :2])  # rows: the fixed linear directions (in H)
    if directions.shape[0] == 0:
        raise fail("fixes only the object's rotation rate, at 0 rad/s, and no point's velocity")
    centre = np.zeros(2)
    if scene.object is not None:
        offset = np.asarray(scene.object.pose.position, dtype=float) - np.asarray(
            scene.hand.position
        )
        centre = scene.hand.rotation.T @ offset
    point = centre
    if not rotation_fixed:  # rows [a, c] fix the velocity along a of the points with p x a = c
        n = np.stack([fixed[:, 1], -fixed[:, 0]], axis=1)  # p x a = p . (a_y, -a_x)
        point = centre + np.linalg.lstsq(n, fixed[:, 2] - n @ centre, rcond=None)[0]
    velocity = V0[:2] + V0[2] * np.array([-point[1], point[0]])  # of the point, in H
    u = directions.T @ (directions @ velocity)  # its fixed part
    rate = _tidy(float(np.linalg.norm(u)))
    if rate <= INFERRED_ZERO_RATE:
        raise fail("holds the object still (it fixes the object's velocity at zero)")
    world = scene.hand.rotation @ (u / rate)
    r = np.array([u[0], u[1], point[0] * u[1] - point[1] * u[0]]) / rate
    return GoalMotion(
        "translation",
        rate,
        (float(world[0]), float(world[1])),
        (float(point[0]), float(point[1])),
        rotation_fixed,
        rows_of(r),
    )


def infer_task(scene: Scene) -> tuple[Task, GoalMotion]:
    """A task for ``scene`` from its goal (:func:`goal_motion`), built as a task file is.

    One stage with the scene's goal rows (``row``/``b``, in H); ``until`` the object
    turned (rotation) or its centre moved (translation) by the rate times
    :data:`INFERRED_NOMINAL_DURATION`; the time limit :data:`INFERRED_TIME_MARGIN` times
    that; success: held at the end; failure: dropped for 3 periods, or turned outside
    ``[-target, 2 target]`` (rotation, as pivot-slide) or beyond
    :data:`INFERRED_TRANSLATION_TILT` (translation).

    Raises
    ------
    TaskError
        No task can be inferred (:func:`goal_motion`).
    """
    motion = goal_motion(scene)
    assert scene.goal is not None
    nominal = INFERRED_NOMINAL_DURATION
    limit = INFERRED_TIME_MARGIN * nominal
    if motion.kind == "rotation":
        target = motion.rate * nominal
        until: dict[str, Any] = {"object_angle": target}
        tilted = sorted((-target, 2.0 * target))
        what = f"target {target:+.4g} rad"
    else:
        assert motion.direction is not None
        target = motion.rate * nominal
        until = {"displacement": target, "direction": list(motion.direction)}
        tilted = [-INFERRED_TRANSLATION_TILT, INFERRED_TRANSLATION_TILT]
        what = f"target {target:.4g} m"
    description = (
        f"{motion.describe()}; {what} ({nominal:g} s at that rate), time limit {limit:g} s"
    )
    rows = [{"row": list(g), "b": v} for g, v in zip(scene.goal.G, scene.goal.b, strict=True)]
    data = {
        "name": f"{scene.name}-{motion.kind}",
        "scene": scene.name,
        "description": description,
        "stages": [{"name": motion.kind, "goal": rows, "until": until, "duration": limit}],
        "success": {"held": True},
        "failure": {"dropped": 3, "tilted": tilted},
    }
    return task_from_dict(data, source=f"{scene.name} (task inferred from the goal)"), motion


def task_for_scene(scene: Scene) -> tuple[Task, GoalMotion | None]:
    """The scene's default bundled task, or (no bundled task runs on it) one inferred from its goal.

    Returns the task and, when inferred, the goal's motion (None for a bundled task).

    Raises
    ------
    TaskError
        Several bundled tasks on the scene and none the default, or no task can be
        inferred (:func:`infer_task`).
    """
    if any(load_task(n).scene == scene.name for n in task_names()):
        return default_task(scene), None
    return infer_task(scene)


# ------------------------------------------------------------------ running
@dataclass(frozen=True)
class TaskStatus:
    """Outcome of one control period under a task."""

    progress: float  # of the current stage (its end condition's unit; s without one)
    reward: float
    success: bool
    dropped: bool  # failed: dropped, tilted, moved backwards or criteria not met
    truncated: bool
    reason: str
    stage: int  # index of the stage this period belonged to
    stage_done: bool  # this period completed that stage


def _running(progress: float, reward: float, stage: int) -> TaskStatus:
    """``TaskStatus(progress, reward, False, False, False, "", stage, False)`` (a period
    in a running stage, every period but the last of a stage), made as ``copy.copy``
    makes one: its ``__dict__`` at once, without the frozen dataclass's per-field
    ``object.__setattr__`` (the same instance; tests/test_period_fast_paths.py)."""
    return from_fields(
        TaskStatus,
        {
            "progress": progress,
            "reward": reward,
            "success": False,
            "dropped": False,
            "truncated": False,
            "reason": "",
            "stage": stage,
            "stage_done": False,
        },
    )


@dataclass
class StageStats:
    """What happened in one stage (mutable while the episode runs)."""

    name: str
    periods: int = 0
    compared: int = 0  # periods after the stage's first
    agree: int = 0  # of those, realized as planned
    success: bool | None = None  # None: not finished (or not reached)
    reason: str = ""

    @property
    def agreement(self) -> float | None:
        """Fraction of the compared periods realized as planned (None without any)."""
        return None if self.compared == 0 else self.agree / self.compared

    def summary(self) -> dict[str, Any]:
        """``{"name", "success", "periods", "agreement"}``."""
        return {
            "name": self.name,
            "success": bool(self.success),
            "periods": self.periods,
            "agreement": self.agreement,
        }


class TaskRun:
    """A task running in an episode: stage of the moment, progress, agreement, termination.

    Parameters
    ----------
    task : Task
    control_period : float
        s per period (stages given in planning steps).
    object_pose, hand_pose : array (3,)
        The poses at the task start (after the preload).
    """

    def __init__(
        self, task: Task, control_period: float, object_pose: np.ndarray, hand_pose: np.ndarray
    ) -> None:
        self.task = task
        self.control_period = float(control_period)
        self.start = (np.array(object_pose, dtype=float), np.array(hand_pose, dtype=float))
        self.index = 0
        self.stage_start = self.start
        self.stage_time0 = 0.0
        self.fraction = 0.0
        self.lost = 0
        self.periods = 0
        self.compared = 0
        self.agree = 0
        self.finished = False
        self.stage_changed = True  # the first period starts a stage
        self.stats = [StageStats(s.name) for s in task.stages]

    @property
    def stage(self) -> Stage:
        """The stage of the moment (the last one once the task has finished)."""
        return self.task.stages[self.index]

    @property
    def agreement(self) -> float | None:
        """Fraction of the periods after the first realized as planned (None before)."""
        return None if self.compared == 0 else self.agree / self.compared

    def update(
        self,
        object_pose: np.ndarray,
        hand_pose: np.ndarray,
        *,
        held: bool,
        agrees: bool,
        time: float,
    ) -> TaskStatus:
        """Account one control period that ended at ``time`` (s since the task start).

        Parameters
        ----------
        object_pose, hand_pose : array (3,)
            True poses in W after the period.
        held : bool
            A hand and an environment contact both carry force.
        agrees : bool
            The realized mode was the planned one (False without a plan).
        """
        if self.finished:
            raise RuntimeError("the task has finished; reset the environment")
        task, stage, index = self.task, self.stage, self.index
        st = self.stats[index]
        self.stage_changed = False
        st.periods += 1
        if st.periods > 1:
            st.compared += 1
            st.agree += int(agrees)
        self.periods += 1
        if self.periods > 1:
            self.compared += 1
            self.agree += int(agrees)
        self.lost = 0 if held else self.lost + 1
        now = (np.asarray(object_pose, dtype=float), np.asarray(hand_pose, dtype=float))
        elapsed = time - self.stage_time0
        budget = stage.duration_s(self.control_period)
        until = stage.until
        progress = until.progress(self.stage_start, now) if until is not None else elapsed
        fraction = (progress / until.amount) if until is not None else min(1.0, elapsed / budget)
        reward = (fraction - self.fraction) / len(task.stages)
        self.fraction = fraction
        turn = float(now[0][2] - self.start[0][2])

        def end(
            reason: str,
            *,
            success: bool = False,
            failed: bool = False,
            truncated: bool = False,
            bonus: float = 0.0,
        ) -> TaskStatus:
            self.finished = True
            if st.success is None:
                st.success, st.reason = success, reason
            return TaskStatus(
                progress, reward + bonus, success, failed, truncated, reason, index, success
            )

        if self.lost >= task.failure.dropped:
            return end(
                f"dropped: no hand or no environment contact for {self.lost} periods",
                failed=True,
                bonus=-DROP_PENALTY,
            )
        tilted = task.failure.tilted
        if not math.isfinite(turn) or (tilted is not None and not tilted[0] <= turn <= tilted[1]):
            return end(
                f"tilted: object turned {turn:.3f} rad since the start (allowed "
                f"[{tilted[0]:g}, {tilted[1]:g}])"
                if tilted
                else f"tilted: object angle {turn}",
                failed=True,
                bonus=-DROP_PENALTY,
            )
        if until is not None and progress < -until.amount:
            return end(
                f"dropped: object moved backwards by {-progress:.4g} (stage {stage.name}: "
                f"{until.describe()})",
                failed=True,
                bonus=-DROP_PENALTY,
            )
        done = (
            (progress >= until.amount and held)
            if until is not None
            else elapsed >= budget - TIME_TOLERANCE
        )
        if done:
            what = (
                f"progress {progress:.4g} >= target {until.amount:g}"
                if until is not None
                else f"{budget:g} s done"
            )
            st.success, st.reason = True, what
            if index + 1 < len(task.stages):
                self.index += 1
                self.stage_start, self.stage_time0, self.fraction = now, time, 0.0
                self.stage_changed = True
                return TaskStatus(progress, reward, False, False, False, "", index, True)
            problem = self._criteria(now, held)
            if problem:
                return end(f"criteria not met: {problem}", failed=True, bonus=-DROP_PENALTY)
            prefix = f"stage {stage.name}: " if len(task.stages) > 1 else ""
            self.finished = True
            return TaskStatus(
                progress,
                reward + SUCCESS_BONUS,
                True,
                False,
                False,
                f"success: {prefix}{what}",
                index,
                True,
            )
        if until is not None and elapsed >= budget - TIME_TOLERANCE:
            prefix = f"stage {stage.name}: " if len(task.stages) > 1 else ""
            return end(
                f"time limit {budget:g} s: {prefix}progress {progress:.4g} of {until.amount:g}",
                truncated=True,
            )
        return _running(progress, reward, index)

    def _criteria(self, now: tuple[np.ndarray, np.ndarray], held: bool) -> str:
        """Why the task's success criteria fail at the end ('' when they hold)."""
        c = self.task.success
        if c.held and not held:
            return "the object is not held at the end"
        if c.object_angle is not None:
            turn = float(now[0][2] - self.start[0][2])
            value, tol = c.object_angle
            if abs(turn - value) > tol:
                return f"object turned {turn:.4f} rad, wanted {value:g} +- {tol:g}"
        if c.displacement is not None:
            value, direction, tol = c.displacement
            moved = float((now[0][:2] - self.start[0][:2]) @ np.asarray(direction))
            if abs(moved - value) > tol:
                return f"object moved {moved:.4f} m along {list(direction)}, wanted {value:g} +- {tol:g}"
        if c.min_agreement is not None:
            a = self.agreement
            if a is None or a < c.min_agreement:
                return f"agreement {'-' if a is None else f'{a:.3f}'} below {c.min_agreement:g}"
        return ""

    def summaries(self) -> list[dict[str, Any]]:
        """Per stage ``{"name", "success", "periods", "agreement"}`` (not reached: success False, 0 periods)."""
        return [s.summary() for s in self.stats]
