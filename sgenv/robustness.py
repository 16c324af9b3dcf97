"""Margins against physics: does a larger Ψ survive a larger perturbation of the simulation?

Two experiments of the robustness suite (issue 11 parts 3 and 5; results in
docs/robustness.md):

**Break-away sizes** (:func:`run_robustness`, ``sgenv robustness``). For every entry of
a case -- a mode that Procedure WrenchStamping solves for a goal of a scene (the
scene's own goal, or the entry's), optionally at other scene parameters
(:mod:`planner_service.core.parameters`, e.g. the finger-slide finger at
``hand.0.x``) -- the mode is executed (fixed mode: WrenchStamping of that mode every
control period, :func:`sgenv.loop.run_episode` ``mode=``) in a simulation perturbed
along one field of :class:`sgenv.perturbation.SimPerturbation` at growing sizes. At
each size ``trials`` episodes run (trial ``k`` draws the case's base randomization
with ``(seed, k)`` and resets with :func:`~sgenv.perturbation.trial_seed`, so a result
depends on ``(seed, k)`` only). A trial **keeps the mode** when at least
:data:`KEEP_FRACTION` of its periods after the first realize the planned mode, counted
against the task's whole budget (an episode that ends early by a failure counts its
missing periods as not kept); a size **holds** when at least :data:`HOLD_FRACTION` of its
trials keep the mode. The **break-away size** is the largest size of the sweep up to
which every size holds (:func:`break_away_index`): sizes are distances
``|value - nominal|`` of the field from its nominal value (:class:`PerturbRange`). A
sweep ``FIELD:LO:HI`` with the nominal value at an end grows away from it
(``table_friction_scale:1:3`` grows μ_e, ``external_force_y:-30:0`` pushes along
gravity); one with the nominal value inside must be symmetric about it and tries both
sides of every size, the worse counting (``table_friction_scale:0:2``: μ_e known to
±100 %, ``sensor_rotation:-1:1``: the wrist sensor's axes turned by up to ±1 rad,
``force_direction_error:-0.24:0.24``: the HFVC's force target turned in its force plane,
the error Φ_c is the margin against). A mode that does not hold at the first size has no break-away
(None, ranked below every other); one that holds at the last is censored there
(reported in ``censored``: its true break-away is larger).

Per field, Spearman's rank correlation of Ψ with the break-away size over the entries
(``scipy.stats.spearmanr``; ties share ranks). Beside Ψ, Φ_g, Φ_c each entry reports
the disturbance margin along gravity in newtons
(:func:`planner_service.core.disturbance_margin.disturbance_margin`, the weight as a
load; docs/method.md §9), which a sweep of ``external_force_y`` (a constant force on the
object along gravity, gravity on) measures in the simulation.

**The same control law on other objects** (:func:`run_control_law_map`, paper §VI-D):
the HFVC computed once at the nominal scene is executed unchanged (no replanning) on
boxes whose bottom corners sit at other table positions ``env.0.x`` (right) and
``env.1.x`` (left), gravity on; the simulated outcome (the task done and the mode kept)
is compared with the prediction Ψ > 0 of the fixed nominal control at that scene
(:func:`planner_service.core.parameter_range.parameter_range`
``hfvc_from_nominal=True``), as a confusion matrix and an overlaid map.

Bad input raises :class:`RobustnessError`, one line ``"<where>: <field>: <problem>"``.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import os
from collections.abc import Callable, Sequence
from concurrent.futures import Executor
from dataclasses import dataclass
from functools import partial
from importlib.resources import files
from pathlib import Path
from typing import Any, cast

import numpy as np

from planner_service.core.errors import InputError, SettingsError, show
from planner_service.core.scene import Goal, Scene, load_scene
from planner_service.core.sweeps import chunked_map
from planner_service.core.yaml_files import YamlFileError, parse_yaml
from sgenv.perturbation import (
    FIELDS,
    Randomization,
    SimPerturbation,
    load_randomization,
    randomization_from_dict,
    trial_seed,
)

__all__ = [
    "CASES_PACKAGE",
    "HOLD_FRACTION",
    "KEEP_FRACTION",
    "Case",
    "ControlLawMap",
    "Entry",
    "EntryResult",
    "PerturbRange",
    "RobustnessError",
    "RobustnessResult",
    "break_away_index",
    "case_names",
    "confusion_matrix",
    "goal_task",
    "kept_fraction",
    "load_case",
    "parse_perturb",
    "run_control_law_map",
    "run_robustness",
    "spearman",
]

CASES_PACKAGE = "sgenv.robustness_data"  # configs/robustness, installed

#: A trial keeps the planned mode when at least this fraction of its periods (after the
#: first, the transient of the goal) realize it -- the issue's "≥ 90 % of periods".
KEEP_FRACTION = 0.9
#: A perturbation size holds when at least this fraction of its trials keep the mode
#: (the issue's "in ≥ 90 % of trials").
HOLD_FRACTION = 0.9
#: Largest number of sizes of one sweep (--steps): beyond, the episodes cost more than
#: the resolution is worth (a sweep of 50 sizes already resolves 2 % of its range).
MAX_STEPS = 50
#: Largest number of trials per size (--trials) a command accepts.
MAX_TRIALS = 1000
#: Default length (s) of an episode of a scene's goal: 25 control periods at 50 Hz,
#: 2.5 cm of sliding at 0.1 m/s -- enough periods to count 90 % of.
DEFAULT_DURATION = 0.5
#: Episodes per submitted chunk: one costs ~0.1-0.3 s, a chunk of 4 is long against a
#: pool's hand-over (~1 ms) and a sweep still makes dozens of chunks.
CHUNK_SIZE = 4


class RobustnessError(InputError):
    """Bad robustness input: ``"<where>: <field>: <problem>"``."""


# ------------------------------------------------------------------ perturbations
def _numeric_fields() -> tuple[str, ...]:
    return tuple(f for f in FIELDS if f != "gravity")


#: A range whose ends are this close to equidistant from the nominal value is symmetric
#: (two-sided); the ends are typed with a few decimals.
SYMMETRY_TOL = 1e-9


@dataclass(frozen=True)
class PerturbRange:
    """One swept field (``FIELD:LO:HI``).

    One-sided when the nominal value is an end of ``[lo, hi]`` (or outside it): the
    values run from the end nearer the nominal value to the other, and a size is the
    distance ``|value - nominal|``. Two-sided when the nominal value lies inside: the
    range must then be symmetric about it, size ``s_i`` tests both ``nominal - s_i``
    and ``nominal + s_i`` and holds only if both hold (a friction coefficient known to
    ±s: a sliding contact breaks when it grows, a sticking one when it shrinks).

    Attributes
    ----------
    field : str
        A numeric :class:`~sgenv.perturbation.SimPerturbation` field.
    lo, hi : float
        ``lo < hi``, both within the field's bounds.
    """

    field: str
    lo: float
    hi: float

    @property
    def nominal(self) -> float:
        """The field's nominal (default) value."""
        return float(getattr(SimPerturbation(), self.field))

    @property
    def two_sided(self) -> bool:
        """The nominal value lies strictly inside the range."""
        return self.lo < self.nominal < self.hi

    def sizes(self, steps: int) -> np.ndarray:
        """``steps`` sizes, growing from the one nearest the nominal value."""
        if self.two_sided:
            return np.linspace(0.0, self.hi - self.nominal, steps)
        v = np.linspace(self.lo, self.hi, steps)
        if abs(self.hi - self.nominal) < abs(self.lo - self.nominal):
            v = v[::-1]
        return np.abs(v - self.nominal)

    def values(self, steps: int) -> list[tuple[float, ...]]:
        """The field values of each size: one (one-sided) or two (``nominal -/+ size``)."""
        sizes = self.sizes(steps)
        if self.two_sided:
            return [
                (self.nominal - s, self.nominal + s) if s > 0 else (self.nominal,) for s in sizes
            ]
        v = np.linspace(self.lo, self.hi, steps)
        if abs(self.hi - self.nominal) < abs(self.lo - self.nominal):
            v = v[::-1]
        return [(float(x),) for x in v]

    def text(self) -> str:
        """``FIELD:LO:HI``."""
        return f"{self.field}:{self.lo:g}:{self.hi:g}"


def parse_perturb(text: str, *, where: str = "--perturb") -> PerturbRange:
    """Parse ``FIELD:LO:HI``.

    Raises
    ------
    RobustnessError
        ``"--perturb: <field>: <problem>"`` for a malformed text, an unknown or boolean
        field, a non-number, an inverted or empty range, or a value out of the field's bounds.
    """
    parts = [p.strip() for p in str(text).split(":")]
    if len(parts) != 3:
        raise RobustnessError("perturb", f"expected FIELD:LO:HI, got {show(text)}", source=where)
    name, lo_t, hi_t = parts
    if name not in _numeric_fields():
        close = difflib.get_close_matches(name, _numeric_fields(), n=1)
        hint = f"; did you mean {close[0]!r}?" if close else ""
        raise RobustnessError(
            name or "(empty)",
            f"unknown perturbation field (allowed: {', '.join(_numeric_fields())}){hint}",
            source=where,
        )
    try:
        lo, hi = float(lo_t), float(hi_t)
    except ValueError:
        raise RobustnessError(
            name, f"LO and HI must be numbers, got {lo_t!r} and {hi_t!r}", source=where
        ) from None
    if not (math.isfinite(lo) and math.isfinite(hi)):
        raise RobustnessError(
            name, f"LO and HI must be finite, got {lo_t} and {hi_t}", source=where
        )
    if not lo < hi:
        raise RobustnessError(name, f"HI must be > LO ({lo:g}), got {hi:g}", source=where)
    for v in (lo, hi):
        try:
            SimPerturbation(**cast(dict[str, Any], {name: v}))
        except SettingsError as exc:
            raise RobustnessError(name, exc.problem, source=where) from None
    out = PerturbRange(name, lo, hi)
    if out.two_sided and abs((hi - out.nominal) - (out.nominal - lo)) > SYMMETRY_TOL:
        raise RobustnessError(
            name,
            f"a range around the nominal value {out.nominal:g} must be symmetric about it, got {lo:g}:{hi:g}",
            source=where,
        )
    return out


# ------------------------------------------------------------------ statistics
def break_away_index(holds: Sequence[bool]) -> int | None:
    """Index of the break-away size: the last of the leading run of held sizes.

    ``holds[i]`` says whether size ``i`` (growing) held. None: the first size did not.
    The first failure ends the search even if a larger size holds again (a mode lost
    once is lost: the later hold is luck of the trials, not margin).
    """
    last: int | None = None
    for i, h in enumerate(holds):
        if not h:
            break
        last = i
    return last


def kept_fraction(agreeing: int, periods: int, budget: int) -> float:
    """Fraction of a trial's periods after the first that realized the planned mode,
    over ``max(periods, budget) - 1`` (an early end's missing periods count as lost)."""
    denominator = max(periods, budget) - 1
    return 1.0 if denominator <= 0 else agreeing / denominator


def spearman(x: Sequence[float | None], y: Sequence[float | None]) -> float | None:
    """Spearman's ρ of ``x`` and ``y`` (None entries rank below every number, tied).

    None when fewer than two pairs or either side is constant (ρ undefined).
    """
    if len(x) != len(y):
        raise ValueError(f"spearman: lengths differ ({len(x)} and {len(y)})")
    if len(x) < 2:
        return None

    def finite(v: Sequence[float | None]) -> np.ndarray:
        known = [float(a) for a in v if a is not None and not math.isnan(float(a))]
        low = (min(known) if known else 0.0) - 1.0
        return np.array([low if a is None or math.isnan(float(a)) else float(a) for a in v])

    a, b = finite(x), finite(y)
    a = np.where(np.isinf(a) & (a > 0), np.finfo(float).max, a)
    if np.ptp(a) == 0 or np.ptp(b) == 0:
        return None
    from scipy.stats import spearmanr

    return float(spearmanr(a, b).statistic)


# ------------------------------------------------------------------ tasks of a goal
def goal_task(
    scene: Scene, goal: Goal, duration: float = DEFAULT_DURATION, name: str | None = None
) -> Any:
    """A one-stage task holding ``goal`` (rows in the current H) for ``duration`` s.

    Success: the object is still held at the end (no ``until``: the stage is done
    when its budget has passed).
    """
    from sgenv.tasks import task_from_dict

    rows = [
        {"row": [float(g) for g in row], "b": float(v)}
        for row, v in zip(goal.G, goal.b, strict=True)
    ]
    return task_from_dict(
        {
            "name": name or f"{scene.name}-goal",
            "scene": scene.name,
            "description": "hold the scene's goal G V = b",
            "stages": [{"name": "goal", "goal": rows, "duration": float(duration)}],
            "success": {"held": True},
            "failure": {"dropped": 3},
        },
        source=f"{scene.name} goal",
    )


# ------------------------------------------------------------------ cases
@dataclass(frozen=True)
class Entry:
    """One plan of a case: a mode, its scene (maybe at other parameters) and goal."""

    label: str
    mode: str
    scene: Scene
    goal: Goal
    parameters: tuple[tuple[str, float], ...] = ()


@dataclass(frozen=True)
class Case:
    """A robustness case: entries, perturbation sweeps and Monte-Carlo sizes."""

    name: str
    scene: Scene
    goal: Goal | None
    entries: tuple[Entry, ...]
    perturbations: tuple[PerturbRange, ...]
    steps: int = 9
    trials: int = 3
    seed: int = 0
    duration: float = DEFAULT_DURATION
    base: Randomization = dataclasses.field(default_factory=lambda: load_randomization(None))
    description: str = ""


def _goal_of(data: Any, where: str, field: str) -> Goal:
    if not isinstance(data, dict) or set(data) != {"G", "b"}:
        raise RobustnessError(
            field, "expected a mapping {G: [[6 numbers], ...], b: [numbers]}", source=where
        )
    try:
        G = tuple(tuple(float(v) for v in row) for row in data["G"])
        b = tuple(float(v) for v in data["b"])
    except (TypeError, ValueError):
        raise RobustnessError(field, "G and b must hold numbers", source=where) from None
    if not G or any(len(r) != 6 for r in G) or len(b) != len(G):
        raise RobustnessError(
            field,
            f"G must be k x 6 and b of length k, got {len(G)} rows and {len(b)} values",
            source=where,
        )
    return Goal(G=G, b=b)


def _solves(scene: Scene, mode: str, goal: Goal) -> Any:
    """WrenchStamping's candidate of ``mode`` (None if the mode is impossible)."""
    from planner_service.core.errors import PlannerError
    from planner_service.core.planner import stamp

    try:
        return stamp(scene, mode, goal).candidates[0]
    except PlannerError:
        return None


def solving_modes(scene: Scene, goal: Goal) -> list[str]:
    """The modes Procedure WrenchStamping solves (Ψ > 0) for ``goal``, by Ψ descending."""
    from planner_service.core.planner import select

    sel = select(scene, goal)
    good = [c for c in sel.candidates if str(c.status) == "solution" and c.psi > 0]
    return [c.mode for c in sorted(good, key=lambda c: -c.psi)]


def make_entry(
    scene: Scene,
    goal: Goal,
    mode: str,
    *,
    label: str | None = None,
    parameters: dict[str, float] | None = None,
    where: str = "robustness",
) -> Entry:
    """An entry, checked: ``mode`` must solve ``goal`` (Ψ > 0) at the (varied) scene.

    Raises
    ------
    RobustnessError
        ``"<where>: mode: ..."`` when it does not.
    """
    at = scene
    params = tuple((str(k), float(v)) for k, v in (parameters or {}).items())
    if params:
        from planner_service.core.parameters import ParameterError, ParameterSpace

        try:
            space = ParameterSpace.of(scene, [k for k, _ in params], field="set")
            at = space.scene_at([v for _, v in params])
        except ParameterError as exc:
            raise RobustnessError("set", str(exc), source=where) from None
    cand = _solves(at, mode, goal)
    if cand is None or str(cand.status) != "solution" or not cand.psi > 0:
        why = (
            "not a mode of the scene"
            if cand is None
            else (
                f"{cand.status}" if str(cand.status) != "solution" else f"Psi = {cand.psi:.3g} <= 0"
            )
        )
        raise RobustnessError(
            "mode",
            f"{mode!r} does not solve the goal {show(list(goal.b))} at {scene.name} ({why})",
            source=where,
        )
    text = label or (mode + "".join(f" {k}={v:g}" for k, v in params))
    return Entry(text, mode, at, goal, params)


def case_names() -> list[str]:
    """Names of the bundled cases (``configs/robustness/*.yaml``), sorted."""
    return sorted(e.name[:-5] for e in files(CASES_PACKAGE).iterdir() if e.name.endswith(".yaml"))


_CASE_KEYS = {
    "name",
    "description",
    "scene",
    "goal",
    "duration",
    "entries",
    "perturb",
    "steps",
    "trials",
    "seed",
    "base",
}
_ENTRY_KEYS = {"mode", "label", "goal", "set"}


def _count(value: Any, field: str, lo: int, hi: int, where: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise RobustnessError(
            field, f"must be an integer in {lo}..{hi}, got {show(value)}", source=where
        )
    return value


def case_from_dict(data: Any, *, source: str = "case") -> Case:
    """Validate a case mapping (``configs/robustness/*.yaml``)::

        name: cube-palm-x-velocity
        scene: cube-palm
        goal: {G: [[1, 0, 0, 0, 0, 0]], b: [-0.1]}   # default: the scene's goal
        duration: 0.5                                # s per episode
        entries:                                     # default: every mode that solves the goal
          - {mode: llff}
          - {mode: sfff, goal: {...}, label: ..., set: {hand.0.x: 0.01}}
        perturb: [table_friction_scale:1:3]
        steps: 9
        trials: 3
        seed: 0
        base: {sensor_noise_force: 2.0}              # a randomization mapping

    Raises
    ------
    RobustnessError
        ``"<source>: <field>: <problem>"``.
    """
    if not isinstance(data, dict):
        raise RobustnessError("(top level)", "expected a mapping", source=source)
    for key in data:
        if key not in _CASE_KEYS:
            raise RobustnessError(
                str(key), f"unknown key (allowed: {', '.join(sorted(_CASE_KEYS))})", source=source
            )
    if "scene" not in data:
        raise RobustnessError("scene", "missing", source=source)
    try:
        scene = load_scene(str(data["scene"]))
    except InputError as exc:
        raise RobustnessError("scene", str(exc), source=source) from None
    goal = _goal_of(data["goal"], source, "goal") if "goal" in data else scene.goal
    duration = data.get("duration", DEFAULT_DURATION)
    if (
        isinstance(duration, bool)
        or not isinstance(duration, (int, float))
        or not 0 < duration <= 60
    ):
        raise RobustnessError(
            "duration",
            f"must be a number of seconds in (0, 60], got {show(duration)}",
            source=source,
        )
    perturb = data.get("perturb", [])
    if not isinstance(perturb, list) or not perturb:
        raise RobustnessError("perturb", "must be a non-empty list of FIELD:LO:HI", source=source)
    ranges = tuple(
        parse_perturb(str(p), where=f"{source}: perturb[{i}]") for i, p in enumerate(perturb)
    )
    entries: list[Entry] = []
    raw_entries = data.get("entries")
    if raw_entries is None:
        if goal is None:
            raise RobustnessError(
                "goal", "the scene has no goal and the case gives none", source=source
            )
        entries = [make_entry(scene, goal, m, where=source) for m in solving_modes(scene, goal)]
    else:
        if not isinstance(raw_entries, list) or not raw_entries:
            raise RobustnessError("entries", "must be a non-empty list", source=source)
        for i, e in enumerate(raw_entries):
            where = f"{source}: entries[{i}]"
            if not isinstance(e, dict) or "mode" not in e:
                raise RobustnessError(
                    "mode", "missing (each entry is a mapping with a mode)", source=where
                )
            for key in e:
                if key not in _ENTRY_KEYS:
                    raise RobustnessError(
                        str(key),
                        f"unknown key (allowed: {', '.join(sorted(_ENTRY_KEYS))})",
                        source=where,
                    )
            g = _goal_of(e["goal"], where, "goal") if "goal" in e else goal
            if g is None:
                raise RobustnessError("goal", "missing (the scene has none)", source=where)
            sets = e.get("set") or {}
            if not isinstance(sets, dict):
                raise RobustnessError("set", "must map parameter names to numbers", source=where)
            entries.append(
                make_entry(
                    scene, g, str(e["mode"]), label=e.get("label"), parameters=sets, where=where
                )
            )
    base = randomization_from_dict(data.get("base") or {}, source=f"{source}: base")
    return Case(
        name=str(data.get("name", scene.name)),
        scene=scene,
        goal=goal,
        entries=tuple(entries),
        perturbations=ranges,
        steps=_count(data.get("steps", 9), "steps", 2, MAX_STEPS, source),
        trials=_count(data.get("trials", 3), "trials", 1, MAX_TRIALS, source),
        seed=_count(data.get("seed", 0), "seed", 0, 2**32 - 1, source),
        duration=float(duration),
        base=base,
        description=str(data.get("description", "")),
    )


def case_document(target: str) -> dict[str, Any]:
    """The case mapping ``sgenv robustness TARGET`` starts from: a bundled case's or a
    case file's mapping, or ``{"scene": TARGET}`` for a scene name or scene file (a
    YAML file with ``contacts``).

    Raises
    ------
    RobustnessError
        Neither a case, a scene name nor a readable file.
    """
    from planner_service.core.scene import example_names

    if target in case_names():
        source = f"{target}.yaml"
        data = parse_yaml((files(CASES_PACKAGE) / source).read_text(encoding="utf-8"), source)
    elif target in example_names():
        return {"scene": target}
    else:
        try:
            data = parse_yaml(Path(target).read_text(encoding="utf-8"), target)
        except (OSError, UnicodeDecodeError) as exc:
            raise RobustnessError(
                "target",
                f"{target!r} is no bundled case ({', '.join(case_names())}), scene or readable file: "
                f"{getattr(exc, 'strerror', None) or exc}",
            ) from None
        except YamlFileError as exc:
            raise RobustnessError(exc.field, exc.problem, source=target) from None
    if isinstance(data, dict) and "contacts" in data:
        return {"scene": target}
    if not isinstance(data, dict):
        raise RobustnessError("(top level)", "expected a mapping", source=target)
    return dict(data)


def load_case(path_or_name: str | os.PathLike[str]) -> Case:
    """A bundled case by name or a case file.

    Raises
    ------
    RobustnessError
        Unknown name, unreadable file, bad YAML or a bad field (one line).
    """
    text_arg = os.fspath(path_or_name)
    if text_arg in case_names():
        source = f"{text_arg}.yaml"
        text = (files(CASES_PACKAGE) / source).read_text(encoding="utf-8")
    else:
        source = text_arg
        try:
            text = Path(text_arg).read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise RobustnessError(
                "case",
                f"unknown case {text_arg!r} (known: {', '.join(case_names())}; or a file): "
                f"{getattr(exc, 'strerror', None) or exc}",
            ) from None
    try:
        data = parse_yaml(text, source)
    except YamlFileError as exc:
        raise RobustnessError(exc.field, exc.problem, source=source) from None
    return case_from_dict(data, source=source)


# ------------------------------------------------------------------ one episode
_PLANNER: Any = None  # this process's LocalPlanner


def _planner() -> Any:
    global _PLANNER
    if _PLANNER is None:
        from planner_service.core.local import LocalPlanner

        _PLANNER = LocalPlanner()
    return _PLANNER


@dataclass(frozen=True)
class _Job:
    entry: int
    field: str
    value: float
    trial: int


def _run_job(case: Case, job: _Job) -> tuple[float, bool, str]:
    """One fixed-mode episode: (kept fraction, task success, reason)."""
    from sgenv.env import SharedGraspEnv
    from sgenv.loop import run_episode

    entry = case.entries[job.entry]
    drawn = case.base.draw(case.seed, job.trial)
    perturbation = dataclasses.replace(drawn, **cast(dict[str, Any], {job.field: float(job.value)}))
    task = goal_task(entry.scene, entry.goal, case.duration)
    env = SharedGraspEnv(entry.scene, task, perturbation=perturbation)
    try:
        budget = int(round(case.duration / env.control_period))
        result = run_episode(
            env, _planner(), seed=trial_seed(case.seed, job.trial), mode=entry.mode
        )
    finally:
        env.close()
    agreeing = sum(r.agrees for r in result.records[1:])
    done = bool(result.success)  # a success ran its whole stage: its periods are the budget
    return (
        kept_fraction(agreeing, result.steps, result.steps if done else budget),
        done,
        result.reason,
    )


# ------------------------------------------------------------------ results
@dataclass(frozen=True)
class EntryResult:
    """One entry's margins and break-away sizes.

    Attributes
    ----------
    kept : dict of str to list of list of float
        Per field, per size (growing), the trials' kept fractions.
    break_away : dict of str to float or None
        Per field, the break-away size (None: not even the first size held).
    censored : tuple of str
        Fields whose last size still held (the break-away is at least that).
    """

    label: str
    mode: str
    goal: Goal
    parameters: tuple[tuple[str, float], ...]
    psi: float
    phi_g: float
    phi_c: float
    disturbance_margin: float | None
    kept: dict[str, list[list[float]]]
    holds: dict[str, list[bool]]
    break_away: dict[str, float | None]
    censored: tuple[str, ...]

    def to_dict(self) -> dict[str, Any]:
        def enc(x: float | None) -> float | None:
            return None if x is None or math.isinf(x) else float(x)

        return {
            "mode": self.mode,
            "label": self.label,
            "parameters": dict(self.parameters),
            "goal": {"G": [list(r) for r in self.goal.G], "b": list(self.goal.b)},
            "psi": enc(self.psi),
            "phi_g": enc(self.phi_g),
            "phi_c": enc(self.phi_c),
            "disturbance_margin": enc(self.disturbance_margin),
            "break_away": dict(self.break_away),
            "censored": list(self.censored),
            "holds": {k: list(v) for k, v in self.holds.items()},
            "kept_mean": {k: [float(np.mean(t)) for t in v] for k, v in self.kept.items()},
        }


@dataclass(frozen=True)
class RobustnessResult:
    """The result of :func:`run_robustness` (``to_dict`` is ``sgenv robustness --json``)."""

    case: str
    scene: str
    goal: Goal | None
    perturbations: tuple[PerturbRange, ...]
    steps: int
    trials: int
    seed: int
    entries: tuple[EntryResult, ...]

    @property
    def spearman(self) -> dict[str, float | None]:
        """Per field, Spearman's ρ of Ψ and the break-away size over the entries."""
        psi = [e.psi for e in self.entries]
        return {
            p.field: spearman(psi, [e.break_away[p.field] for e in self.entries])
            for p in self.perturbations
        }

    def to_dict(self) -> dict[str, Any]:
        return {
            "case": self.case,
            "scene": self.scene,
            "goal": None
            if self.goal is None
            else {"G": [list(r) for r in self.goal.G], "b": list(self.goal.b)},
            "perturbations": [p.field for p in self.perturbations],
            "ranges": {
                p.field: {
                    "lo": p.lo,
                    "hi": p.hi,
                    "nominal": p.nominal,
                    "two_sided": p.two_sided,
                    "sizes": p.sizes(self.steps).tolist(),
                }
                for p in self.perturbations
            },
            "steps": self.steps,
            "trials": self.trials,
            "seed": self.seed,
            "keep_fraction": KEEP_FRACTION,
            "hold_fraction": HOLD_FRACTION,
            "modes": [e.to_dict() for e in self.entries],
            "spearman": self.spearman,
        }


def _gravity_margin(entry: Entry) -> float | None:
    from planner_service.core.disturbance_margin import disturbance_margin

    if entry.scene.object is None:
        return None
    try:
        g = disturbance_margin(
            entry.scene, entry.mode, goal=entry.goal, gravity=True, weight_load=True
        ).gravity
    except InputError:
        return None
    return None if g is None else float(g.margin)


def run_robustness(
    case: Case,
    *,
    executor: Executor | None = None,
    on_progress: Callable[[int], Any] | None = None,
    chunk_size: int = CHUNK_SIZE,
) -> RobustnessResult:
    """Every entry x field x size x trial episode of ``case``, and the break-away sizes."""
    jobs: list[_Job] = []
    for i, _ in enumerate(case.entries):
        for p in case.perturbations:
            for size_values in p.values(case.steps):
                for v in size_values:
                    jobs += [_Job(i, p.field, float(v), k) for k in range(case.trials)]
    out = chunked_map(
        partial(_run_job, case),
        jobs,
        executor=executor,
        chunk_size=chunk_size,
        on_progress=on_progress,
    )
    results: dict[tuple[int, str, float], list[float]] = {}
    for job, (fraction, _, _) in zip(jobs, out, strict=True):
        results.setdefault((job.entry, job.field, job.value), []).append(fraction)
    entries: list[EntryResult] = []
    for i, entry in enumerate(case.entries):
        cand = _solves(entry.scene, entry.mode, entry.goal)
        kept_of: dict[str, list[list[float]]] = {}
        holds_of: dict[str, list[bool]] = {}
        breaks: dict[str, float | None] = {}
        censored: list[str] = []
        for p in case.perturbations:
            values, sizes = p.values(case.steps), p.sizes(case.steps)
            # per size, the trials' kept fractions: the worse side of a two-sided size
            kept = [
                [min(results[(i, p.field, float(v))][k] for v in vs) for k in range(case.trials)]
                for vs in values
            ]
            holds = [sum(k >= KEEP_FRACTION for k in t) >= HOLD_FRACTION * len(t) for t in kept]
            idx = break_away_index(holds)
            kept_of[p.field], holds_of[p.field] = kept, holds
            breaks[p.field] = None if idx is None else float(sizes[idx])
            if idx == len(holds) - 1:
                censored.append(p.field)
        entries.append(
            EntryResult(
                label=entry.label,
                mode=entry.mode,
                goal=entry.goal,
                parameters=entry.parameters,
                psi=float(cand.psi),
                phi_g=float(cand.phi_g),
                phi_c=float(cand.phi_c),
                disturbance_margin=_gravity_margin(entry),
                kept=kept_of,
                holds=holds_of,
                break_away=breaks,
                censored=tuple(censored),
            )
        )
    return RobustnessResult(
        case.name,
        case.scene.name,
        case.goal,
        case.perturbations,
        case.steps,
        case.trials,
        case.seed,
        tuple(entries),
    )


# ------------------------------------------------------------------ §VI-D
#: The nominal step-crawl corners and the map's box: the design tools' ``range`` map
#: varies env.0.x and env.1.x over (-0.2, 0.2) m (paper §VI-D); a box needs its right
#: corner right of the finger (x = 0.03) and its left corner left of it, so the
#: simulated map covers the physical part, each corner at least MIN_OVERHANG beyond the
#: finger.
MIN_OVERHANG = 0.005  # m: the finger stays 5 mm inside the top face (its radius is 5 mm)
MAP_RANGES = {"env.0.x": (0.035, 0.2), "env.1.x": (-0.2, 0.025)}


def confusion_matrix(predicted: Sequence[bool], simulated: Sequence[bool]) -> dict[str, int]:
    """``{"tp", "fp", "fn", "tn"}``: predicted positive / simulated positive counts."""
    if len(predicted) != len(simulated):
        raise ValueError("confusion_matrix: lengths differ")
    p, s = np.asarray(predicted, bool), np.asarray(simulated, bool)
    return {
        "tp": int(np.sum(p & s)),
        "fp": int(np.sum(p & ~s)),
        "fn": int(np.sum(~p & s)),
        "tn": int(np.sum(~p & ~s)),
    }


def box_on_corners(
    scene: Scene, right: float, left: float, height: float | None = None, mass: float | None = None
) -> Scene:
    """``scene`` (a box on two table corners, a hand on its top face) with the bottom
    corners at x = ``right``, ``left`` (W), the box's height and mass; the hand keeps its
    contacts' x in W and sits on the new top face."""
    from planner_service.core.scene import BoxObject, Pose

    box = scene.object
    assert box is not None
    h = box.size[1] if height is None else float(height)
    env = list(scene.environment)
    env[0] = dataclasses.replace(env[0], position=(float(right), 0.0))
    env[1] = dataclasses.replace(env[1], position=(float(left), 0.0))
    return dataclasses.replace(
        scene,
        hand=Pose((scene.hand.position[0], h), scene.hand.angle),
        environment=tuple(env),
        object=BoxObject(
            size=(float(right - left), h),
            mass=box.mass if mass is None else float(mass),
            pose=Pose(((right + left) / 2, h / 2), 0.0),
            shape=box.shape,
        ),
    )


def _simulate_fixed(
    scene_name: str, task_name: str, mode: str, hfvc_dict: dict[str, Any], point: tuple[float, ...]
) -> tuple[bool, float, str]:
    """Execute the fixed HFVC on the box at ``point`` = (right, left[, height[, mass]]):
    (success, kept, reason)."""
    from planner_service.core.hfvc import Hfvc
    from sgenv.env import SharedGraspEnv, action_from_hfvc
    from sgenv.tasks import load_task

    scene = box_on_corners(load_scene(scene_name), *point)
    task = load_task(task_name)
    env = SharedGraspEnv(scene, task)
    action = action_from_hfvc(Hfvc.from_dict(hfvc_dict))
    try:
        env.reset(seed=0)
        periods = agree = 0
        info: dict[str, Any] = {}
        terminated = truncated = False
        while not (terminated or truncated):
            _, _, terminated, truncated, info = env.step(action)
            periods += 1
            if periods > 1:
                agree += int(info["realized_mode"] == mode)
        budget = int(round(task.stages[0].duration_s(env.control_period) / env.control_period))
    finally:
        env.close()
    done = bool(info.get("success"))  # reached its end condition: the periods it needed
    return (
        done,
        kept_fraction(agree, periods, periods if done else budget),
        str(info.get("reason", "")),
    )


@dataclass(frozen=True)
class ControlLawMap:
    """The §VI-D comparison: per point, predicted (Ψ > 0 of the fixed control) and simulated."""

    scene: str
    mode: str
    parameters: tuple[str, ...]  # env.0.x, env.1.x[, hand.y][, mass]
    points: np.ndarray  # (n, len(parameters))
    psi: np.ndarray  # (n,) Ψ of the fixed nominal control (0 where not enforced)
    predicted: np.ndarray  # (n,) bool
    success: np.ndarray  # (n,) bool: the task done
    kept: np.ndarray  # (n,) float: fraction of periods in the mode
    reasons: tuple[str, ...]
    nominal: tuple[float, float] = (0.05, -0.05)  # the corners the HFVC was computed at

    @property
    def simulated(self) -> np.ndarray:
        """The task done and the mode kept in ≥ KEEP_FRACTION of the periods."""
        return self.success & (self.kept >= KEEP_FRACTION)

    @property
    def confusion(self) -> dict[str, int]:
        return confusion_matrix(self.predicted.tolist(), self.simulated.tolist())

    @property
    def agreement(self) -> float:
        c = self.confusion
        return (c["tp"] + c["tn"]) / len(self.points)

    def to_dict(self) -> dict[str, Any]:
        return {
            "scene": self.scene,
            "mode": self.mode,
            "parameters": list(self.parameters),
            "samples": len(self.points),
            "nominal": list(self.nominal),
            "confusion": self.confusion,
            "agreement": self.agreement,
            "keep_fraction": KEEP_FRACTION,
            "points": [
                {
                    "values": [float(v) for v in p],
                    "psi": float(s),
                    "predicted": bool(pr),
                    "success": bool(ok),
                    "kept": float(k),
                    "simulated": bool(sim),
                    "reason": r,
                }
                for p, s, pr, ok, k, sim, r in zip(
                    self.points,
                    self.psi,
                    self.predicted,
                    self.success,
                    self.kept,
                    self.simulated,
                    self.reasons,
                    strict=True,
                )
            ],
        }


def run_control_law_map(
    scene_name: str = "step-crawl",
    task_name: str = "step-crawl",
    mode: str = "llf",
    *,
    grid: int | None = 9,
    samples: int | None = None,
    seed: int = 0,
    ranges: dict[str, tuple[float, float]] | None = None,
    mass_range: tuple[float, float] | None = None,
    executor: Executor | None = None,
    on_progress: Callable[[int], Any] | None = None,
) -> ControlLawMap:
    """The nominal HFVC of ``mode`` executed on boxes with other corners (module docstring).

    Parameters
    ----------
    ranges : dict, optional
        ``env.0.x`` and ``env.1.x`` (default :data:`MAP_RANGES`), optionally ``hand.y``:
        the box's height (the hand frame sits on its top face).
    mass_range : (float, float), optional
        kg: each point's box mass uniform in it (``numpy.random.default_rng([seed, i])``);
        the planner's model has no mass, so the prediction does not depend on it.
    """
    from planner_service.core.parameter_range import parameter_range
    from planner_service.core.planner import stamp

    ranges = dict(ranges or MAP_RANGES)
    names = list(ranges)
    if names[:2] != ["env.0.x", "env.1.x"] or not set(names[2:]) <= {"hand.y"}:
        raise RobustnessError(
            "ranges",
            f"expected env.0.x, env.1.x[, hand.y], got {', '.join(names)}",
            source=scene_name,
        )
    scene = load_scene(scene_name)
    cand = stamp(scene, mode).candidates[0]
    if str(cand.status) != "solution" or cand.hfvc is None:
        raise RobustnessError(
            "mode", f"{mode!r} does not solve the nominal goal ({cand.status})", source=scene_name
        )
    pr = parameter_range(
        scene, mode, ranges, grid=grid, samples=samples, seed=seed, hfvc_from_nominal=True
    )
    points = np.asarray(pr.values, dtype=float)
    psi = np.array(
        [
            p if s == "solution" and p is not None else 0.0
            for s, p in zip(pr.status, pr.psi, strict=True)
        ],
        dtype=float,
    )
    hfvc = cand.hfvc.to_dict()
    sim_points = [tuple(map(float, p)) for p in points]
    if len(names) == 2:
        sim_points = [(*p, scene.object.size[1]) for p in sim_points]  # type: ignore[union-attr]
    if mass_range is not None:
        lo, hi = mass_range
        sim_points = [
            (*p, float(np.random.default_rng([seed, i]).uniform(lo, hi)))
            for i, p in enumerate(sim_points)
        ]
        points = np.column_stack((points, [p[-1] for p in sim_points]))
    sims = chunked_map(
        partial(_simulate_fixed, scene_name, task_name, mode, hfvc),
        sim_points,
        executor=executor,
        chunk_size=CHUNK_SIZE,
        on_progress=on_progress,
    )
    return ControlLawMap(
        scene=scene.name,
        mode=mode,
        parameters=tuple(names) + (("mass",) if mass_range is not None else ()),
        points=points,
        psi=psi,
        predicted=psi > 0,
        success=np.array([s[0] for s in sims], bool),
        kept=np.array([s[1] for s in sims], float),
        reasons=tuple(s[2] for s in sims),
        nominal=(float(scene.environment[0].position[0]), float(scene.environment[1].position[0])),
    )
