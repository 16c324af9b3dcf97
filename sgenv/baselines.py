"""Baselines against the planner under the same randomized physics (issue 11 part 6).

Three controllers run the same tasks under the same randomization and seeds (trial
``k`` of seed ``s`` draws :meth:`~sgenv.perturbation.Randomization.draw` ``(s, k)`` and
resets with :func:`~sgenv.perturbation.trial_seed` ``(s, k)``, as ``sgenv trials``):

``planner``
    Algorithm 1: the mode of largest Ψ and its HFVC, every period
    (:class:`~planner_service.core.local.LocalPlanner`).
``phi_g_only``
    The mode of largest Φ_g among those Procedure WrenchStamping solves for the goal
    (ignoring Φ_c; ties: the planner's order), with its HFVC (:class:`PhiGOnlyPlanner`).
``position``
    Position control, what a user without force control would run: the planner's
    mode, but the hand commanded as pure velocity control (``n_af = 0``) of the hand
    twist that mode's nominal motion has (:class:`PositionControlPlanner`): the
    least-squares ``V*`` of ``N_m V = 0`` and the HFVC's velocity command (unique where
    the contacts and the command pin the hand), its hand part ``v_H``.

Scenes. A task runs on its task file's scene. ``cube-push`` runs on ``cube-palm-rough``
(μ_e = 0.4 instead of cube-palm's 0.25), where ranking the solved modes by Φ_g and by
Ψ picks different modes (the slide llff, Φ_g 0.161 but Φ_c 0.086, against the pivot
sfff, Ψ 0.107); ``cube-push-offset`` on ``cube-palm-narrow`` (a 3 cm palm 6 mm left of
the top face's centre, μ_e = 0.3), where the same two modes part (llff Φ_g 0.113,
Φ_c 0.059; sfff Ψ 0.078, Φ_c 0.143); ``tall-box-push`` on ``tall-box`` (a block
4.35 cm wide and 8 cm high on cube-palm's table, μ_e = 0.25; llff Φ_g 0.151, Φ_c 0.078;
sfff Ψ 0.128). The planner and the simulation both see that scene; every controller
runs on it alike.

Per task and baseline: the success rate with its Wilson 95 % interval
(:func:`sgenv.trials.wilson_interval`), the mean agreement and the failures by reason
(:class:`sgenv.trials.TrialsSummary`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from concurrent.futures import Executor
from dataclasses import dataclass
from functools import partial
from typing import Any

import numpy as np

from planner_service.core.local import LocalPlanner
from planner_service.core.sweeps import chunked_map
from planner_service.core.wrench_stamping import Candidate, Selection, Status
from sgenv.perturbation import Randomization, load_randomization, trial_seed
from sgenv.trials import TrialRow, TrialsSummary

__all__ = [
    "BASELINES",
    "BASELINE_TASKS",
    "BaselinesResult",
    "PhiGOnlyPlanner",
    "PositionControlPlanner",
    "baseline_planner",
    "hand_twist",
    "run_baselines",
]

#: The controllers compared, in report order.
BASELINES = ("position", "phi_g_only", "planner")
#: The tasks of the comparison (issue 11 part 6).
BASELINE_TASKS = (
    "pivot-slide",
    "finger-pivot",
    "step-crawl",
    "cube-flip",
    "cube-push",
    "cube-push-offset",
    "tall-box-push",
)
#: Trials per submitted chunk (a trial costs 0.1 s .. a few s for the cube flip).
CHUNK_SIZE = 2


def hand_twist(scene: Any, mode: str, hfvc: Any) -> np.ndarray:
    """The hand body twist ``(vx, vy, ω)`` in H of the nominal motion of ``mode`` under ``hfvc``.

    The least-squares (minimum-norm) ``V*`` of ``N_m V = 0`` and ``[0 R_a^(av)] V = ω_av``
    in scaled units (docs/method.md §4), hand part unscaled (``ω = V*_6 / L``).
    """
    from planner_service.core.planner import analyze

    analysis = analyze(scene)
    N = analysis.space.constraints(mode)[0]
    rows = np.vstack((N, hfvc.velocity_constraint()))
    rhs = np.concatenate((np.zeros(N.shape[0]), np.asarray(hfvc.omega_av, dtype=float).reshape(-1)))
    v = np.linalg.lstsq(rows, rhs, rcond=None)[0]
    L = analysis.system.characteristic_length
    return np.array([v[3], v[4], v[5] / L])


class PhiGOnlyPlanner(LocalPlanner):
    """Algorithm 1 ranked by Φ_g alone: the solved mode of largest Φ_g (module docstring)."""

    def plan(self, scene: Any, goal: Any = None, mode: str | None = None, **kw: Any) -> Selection:
        sel = super().plan(scene, goal, mode, **kw)
        if mode is not None:
            return sel
        solved = [c for c in sel.candidates if c.status == Status.SOLUTION and c.hfvc is not None]
        if not solved:
            return sel
        best = max(solved, key=lambda c: c.phi_g)  # max keeps the first of ties
        rest = [c for c in sel.candidates if c is not best]
        return Selection(scene=sel.scene, best=best, candidates=(best, *rest))


class PositionControlPlanner(LocalPlanner):
    """The planner's mode, executed as pure velocity control of its nominal hand twist."""

    def plan(self, scene: Any, goal: Any = None, mode: str | None = None, **kw: Any) -> Selection:
        from planner_service.core.hfvc import Hfvc
        from planner_service.core.local import as_scene

        sel = super().plan(scene, goal, mode, **kw)
        best = sel.best
        if best is None or best.hfvc is None:
            return sel
        s = as_scene(scene)
        twist = hand_twist(s, best.mode, best.hfvc)
        control = Hfvc.velocity(twist, s.characteristic_length)
        replaced: Candidate = dataclasses.replace(best, hfvc=control)
        rest = [c for c in sel.candidates if c is not best]
        return Selection(scene=sel.scene, best=replaced, candidates=(replaced, *rest))


def baseline_planner(name: str) -> LocalPlanner:
    """The planner of a baseline name (:data:`BASELINES`)."""
    if name == "planner":
        return LocalPlanner()
    if name == "phi_g_only":
        return PhiGOnlyPlanner()
    if name == "position":
        return PositionControlPlanner()
    raise ValueError(f"baseline: unknown {name!r} (known: {', '.join(BASELINES)})")


_PLANNERS: dict[str, LocalPlanner] = {}  # this process's planners, by baseline


@dataclass(frozen=True)
class _Job:
    task: str
    baseline: str
    trial: int


def _run(randomization: Randomization, seed: int, job: _Job) -> TrialRow:
    from sgenv.env import SharedGraspEnv
    from sgenv.loop import run_episode

    planner = _PLANNERS.get(job.baseline) or _PLANNERS.setdefault(
        job.baseline, baseline_planner(job.baseline)
    )
    values = randomization.draw_values(seed, job.trial)
    env = SharedGraspEnv(None, job.task, perturbation=randomization.draw(seed, job.trial))
    reset_seed = trial_seed(seed, job.trial)
    try:
        result = run_episode(env, planner, seed=reset_seed)
    finally:
        env.close()
    return TrialRow(
        job.trial,
        reset_seed,
        bool(result.success),
        result.agreement(),
        result.reason,
        result.steps,
        values,
    )


@dataclass(frozen=True)
class BaselinesResult:
    """Per (task, baseline) the :class:`~sgenv.trials.TrialsSummary` of the trials."""

    randomization: str
    seed: int
    summaries: tuple[tuple[str, str, TrialsSummary], ...]

    def to_dict(self) -> dict[str, Any]:
        rows = []
        for task, baseline, s in self.summaries:
            d = s.to_dict()
            rows.append(
                {
                    "task": task,
                    "scene": d["scene"],
                    "baseline": baseline,
                    "trials": d["trials"],
                    "successes": d["successes"],
                    "success_rate": d["success_rate"],
                    "ci95": d["ci95"],
                    "agreement_mean": d["agreement_mean"],
                    "failures": d["failures"],
                }
            )
        return {"randomization": self.randomization, "seed": self.seed, "rows": rows}


def run_baselines(
    tasks: Sequence[str] = BASELINE_TASKS,
    *,
    trials: int = 20,
    seed: int = 0,
    randomization: str | Randomization | None = "default",
    baselines: Sequence[str] = BASELINES,
    executor: Executor | None = None,
    on_progress: Callable[[int], Any] | None = None,
) -> BaselinesResult:
    """Trials ``0 .. trials-1`` of every task under every baseline (module docstring)."""
    if trials < 1:
        raise ValueError(f"trials: must be >= 1, got {trials}")
    for b in baselines:
        baseline_planner(b)  # the name is checked here, before any episode
    rand = (
        randomization
        if isinstance(randomization, Randomization)
        else load_randomization(randomization)
    )
    jobs = [_Job(t, b, k) for t in tasks for b in baselines for k in range(trials)]
    rows = chunked_map(
        partial(_run, rand, seed),
        jobs,
        executor=executor,
        chunk_size=CHUNK_SIZE,
        on_progress=on_progress,
    )
    from sgenv.tasks import load_task

    out: list[tuple[str, str, TrialsSummary]] = []
    for t in tasks:
        task = load_task(t)
        for b in baselines:
            mine = tuple(
                r for j, r in zip(jobs, rows, strict=True) if j.task == t and j.baseline == b
            )
            out.append((task.name, b, TrialsSummary(task.name, task.scene, None, mine)))
    return BaselinesResult(rand.source, seed, tuple(out))
