"""Monte-Carlo trials: a task run many times under randomized simulated physics.

One trial is one planner-in-the-loop episode (:func:`sgenv.loop.run_episode`, the
planner in process: :class:`~planner_service.core.local.LocalPlanner`) of a task in
an env whose SIMULATION is perturbed by the randomization's draw for the trial
(:mod:`sgenv.perturbation`); the planner and the task keep the nominal scene.
Trial ``k`` under seed ``s`` draws its perturbation with
:meth:`~sgenv.perturbation.Randomization.draw` ``(s, k)`` and resets the env with
:func:`~sgenv.perturbation.trial_seed` ``(s, k)``, so its result depends on
``(s, k)`` only: a serial run, a process pool and a dask cluster give the same rows
(:func:`run_trials` evaluates the trials with
:func:`planner_service.core.sweeps.chunked_map` on any executor; every worker
process builds its own env and planner).

The summary (:class:`TrialsSummary`) reports the task's success rate with its Wilson
95 % interval (``scipy.stats.binomtest(...).proportion_ci(method="wilson")``),
the mean agreement of planned and realized modes separately (a task can succeed
with modes other than the planned ones), and the failures counted by reason (the
task's reason up to its first colon: ``dropped``, ``tilted``, ``time limit 1.2 s``,
``mode_infeasible``, ...).

With ``log_dir`` every trial is also written as an MCAP episode log
``trial-<k>.mcap`` (:class:`sgenv.episode_log.EpisodeLogger`, readable by ``sgenv replay``).
"""

from __future__ import annotations

import os
from collections import Counter
from collections.abc import Callable
from concurrent.futures import Executor
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING, Any

from planner_service.core.sweeps import chunked_map
from sgenv.perturbation import Randomization, load_randomization, trial_seed

if TYPE_CHECKING:
    from sgenv.physics import Engine

__all__ = [
    "CONFIDENCE",
    "TRIALS_CHUNK_SIZE",
    "TrialRow",
    "TrialsSpec",
    "TrialsSummary",
    "failure_reason",
    "log_path",
    "run_trial",
    "run_trials",
    "wilson_interval",
]

#: Confidence level of the success-rate interval.
CONFIDENCE = 0.95

#: Trials per submitted chunk: a pivot-slide trial costs ~0.15 s, so a chunk of 4 is
#: ~0.6 s of work, long against a pool's hand-over (~1 ms), while 100 trials still
#: make 25 chunks to balance over the workers.
TRIALS_CHUNK_SIZE = 4


@dataclass(frozen=True)
class TrialsSpec:
    """What every trial of a run shares (picklable: it travels to the workers).

    Attributes
    ----------
    task : str
        Task name or file (:func:`sgenv.tasks.load_task`).
    scene : str or None
        Scene name or file; None: the task's scene.
    mode : str or None
        A fixed mode (``sgenv run --mode``), else the planner's choice every period.
    seed : int
        The run's seed (>= 0).
    randomization : Randomization
    steps : int or None
        Stop each episode after this many control periods.
    log_dir : str or None
        Write ``trial-<k>.mcap`` there.
    engine : {"pybullet", "mujoco"}
        The physics engine of every trial (docs/engines.md).
    """

    task: str
    scene: str | None = None
    mode: str | None = None
    seed: int = 0
    randomization: Randomization = field(default_factory=lambda: load_randomization(None))
    steps: int | None = None
    log_dir: str | None = None
    engine: Engine = "pybullet"


@dataclass(frozen=True)
class TrialRow:
    """The outcome of one trial (``agreement`` None: no period after the first)."""

    trial: int
    seed: int
    success: bool
    agreement: float | None
    reason: str
    periods: int
    perturbation: dict[str, bool | float]

    def to_dict(self) -> dict[str, Any]:
        """``{"trial", "seed", "success", "agreement", "reason", "periods", "perturbation"}``."""
        return {
            "trial": self.trial,
            "seed": self.seed,
            "success": self.success,
            "agreement": self.agreement,
            "reason": self.reason,
            "periods": self.periods,
            "perturbation": dict(self.perturbation),
        }


def wilson_interval(
    successes: int, trials: int, confidence: float = CONFIDENCE
) -> tuple[float, float]:
    """Wilson score interval of a success rate (scipy's ``binomtest``).

    Raises
    ------
    ValueError
        If ``trials < 1`` or ``successes`` is not in ``[0, trials]``.
    """
    if trials < 1 or not 0 <= successes <= trials:
        raise ValueError(
            f"wilson_interval: need 0 <= successes <= trials and trials >= 1, got {successes}/{trials}"
        )
    from scipy.stats import binomtest

    ci = binomtest(successes, trials).proportion_ci(confidence_level=confidence, method="wilson")
    return float(ci.low), float(ci.high)


def failure_reason(reason: str) -> str:
    """The failure category of an episode reason: its text up to the first colon."""
    return reason.split(":", 1)[0].strip() or "(no reason)"


@dataclass(frozen=True)
class TrialsSummary:
    """The result of :func:`run_trials` (``to_dict`` is ``sgenv trials --json``)."""

    task: str
    scene: str
    mode: str | None
    rows: tuple[TrialRow, ...]

    @property
    def trials(self) -> int:
        """Number of trials."""
        return len(self.rows)

    @property
    def successes(self) -> int:
        """Trials whose task succeeded."""
        return sum(r.success for r in self.rows)

    @property
    def success_rate(self) -> float:
        """successes / trials."""
        return self.successes / self.trials

    @property
    def ci95(self) -> tuple[float, float]:
        """Wilson 95 % interval of the success rate."""
        return wilson_interval(self.successes, self.trials)

    @property
    def agreement_mean(self) -> float | None:
        """Mean of the trials' agreement (trials without one left out; None: none has one)."""
        values = [r.agreement for r in self.rows if r.agreement is not None]
        return sum(values) / len(values) if values else None

    @property
    def failures(self) -> dict[str, int]:
        """Failed trials by :func:`failure_reason`, most frequent first (ties by name)."""
        counts = Counter(failure_reason(r.reason) for r in self.rows if not r.success)
        return dict(sorted(counts.items(), key=lambda kv: (-kv[1], kv[0])))

    def to_dict(self) -> dict[str, Any]:
        """``{"task", "scene", "mode", "trials", "successes", "success_rate", "ci95",
        "agreement_mean", "failures", "rows"}`` (no wall times: it depends on (seed, trials) only)."""
        lo, hi = self.ci95
        return {
            "task": self.task,
            "scene": self.scene,
            "mode": self.mode,
            "trials": self.trials,
            "successes": self.successes,
            "success_rate": self.success_rate,
            "ci95": [lo, hi],
            "agreement_mean": self.agreement_mean,
            "failures": self.failures,
            "rows": [r.to_dict() for r in self.rows],
        }


# ------------------------------------------------------------------- one trial
_PLANNER: Any = None  # this process's LocalPlanner, made by the first trial


def _planner() -> Any:
    global _PLANNER
    if _PLANNER is None:
        from planner_service.core.local import LocalPlanner

        _PLANNER = LocalPlanner()
        _PLANNER.warm_up()
    return _PLANNER


def log_path(log_dir: str | os.PathLike[str], trial: int) -> Path:
    """The MCAP log of trial ``trial`` in ``log_dir``: ``trial-<k>.mcap`` (4 digits at least)."""
    return Path(log_dir) / f"trial-{trial:04d}.mcap"


def run_trial(spec: TrialsSpec, trial: int) -> TrialRow:
    """Run trial ``trial`` of ``spec`` (deterministic in (spec.seed, trial))."""
    from sgenv.env import SharedGraspEnv
    from sgenv.episode_log import EpisodeLogger
    from sgenv.loop import run_episode
    from sgenv.sim import SimConfig

    values = spec.randomization.draw_values(spec.seed, trial)
    perturbation = spec.randomization.draw(spec.seed, trial)
    seed = trial_seed(spec.seed, trial)
    env = SharedGraspEnv(
        spec.scene, spec.task, perturbation=perturbation, sim_config=SimConfig(engine=spec.engine)
    )
    logger = EpisodeLogger(log_path(spec.log_dir, trial)) if spec.log_dir is not None else None
    try:
        result = run_episode(
            env, _planner(), steps=spec.steps, seed=seed, logger=logger, mode=spec.mode
        )
    finally:
        if logger is not None:
            logger.close()
        env.close()
    return TrialRow(
        trial=trial,
        seed=seed,
        success=bool(result.success),
        agreement=result.agreement(),
        reason=result.reason,
        periods=result.steps,
        perturbation=values,
    )


def run_trials(
    spec: TrialsSpec,
    trials: int,
    *,
    executor: Executor | None = None,
    chunk_size: int = TRIALS_CHUNK_SIZE,
    on_progress: Callable[[int], Any] | None = None,
) -> TrialsSummary:
    """Run trials ``0 .. trials-1`` of ``spec`` on ``executor`` (None: in this process).

    Parameters
    ----------
    spec : TrialsSpec
    trials : int
        Number of trials (>= 1).
    executor : concurrent.futures.Executor, optional
        A process pool or ``distributed.Client.get_executor()``; the rows do not depend on it.
    chunk_size : int
        Trials per submitted task (does not change the result).
    on_progress : callable, optional
        Called with the number of trials done (:func:`~planner_service.core.sweeps.chunked_map`).

    Raises
    ------
    ValueError
        ``trials`` < 1.
    """
    if trials < 1:
        raise ValueError(f"trials: must be >= 1, got {trials}")
    from sgenv.tasks import load_task

    task = load_task(spec.task)
    if spec.log_dir is not None:
        Path(spec.log_dir).mkdir(parents=True, exist_ok=True)
    rows = chunked_map(
        partial(run_trial, spec),
        list(range(trials)),
        executor=executor,
        chunk_size=chunk_size,
        on_progress=on_progress,
    )
    scene = spec.scene if spec.scene is not None else task.scene
    from planner_service.core.scene import load_scene

    return TrialsSummary(task.name, load_scene(scene).name, spec.mode, tuple(rows))
